/* <DynamixelSDK.h> after <Arduino.h>: Arduino.h defines min/max as macros, and with
 * gcc >= 12 the C++ headers DynamixelSDK pulls in (<algorithm>, <vector>) fail on them. */
#ifndef BALBOT_DYNAMIXEL_SDK_GUARDED_H
#define BALBOT_DYNAMIXEL_SDK_GUARDED_H
#pragma push_macro("min")
#pragma push_macro("max")
#undef min
#undef max
#include <DynamixelSDK.h>
#pragma pop_macro("max")
#pragma pop_macro("min")
#endif
