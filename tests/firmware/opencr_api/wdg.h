/* The declarations of the OpenCR core's variants/OpenCR/hw/driver/wdg.h that balbot's
 * OpenCR layer uses (checked against the real header by tests/firmware/test_opencr_core.py:
 * opencr_api_decls.cpp). BOOL is hw/def.h's uint8_t. */
#ifndef BALBOT_TEST_WDG_H
#define BALBOT_TEST_WDG_H
#include <stdint.h>
#ifdef __cplusplus
extern "C" {
#endif
#ifndef BOOL
#define BOOL uint8_t
#endif
BOOL wdg_setup(uint32_t reload_time); /* 1 ms ticks; starts the IWDG */
BOOL wdg_refresh(void);
#ifdef __cplusplus
}
#endif
#endif
