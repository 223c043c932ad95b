/* Declarations of the DynamixelSDK (OpenCR libraries/DynamixelSDK) API balbot uses; a
 * subset of the real classes, checked against them by tests/firmware/c/opencr_api_decls.cpp.
 * The real getPortHandler returns a PortHandlerArduino on Serial3 whose constructor switches
 * the Dynamixel power off, openPort() switches it on and waits 1.1 s, setBaudRate() another
 * 0.1 s; tests/firmware/c/opencr_model.cpp models that. */
#ifndef BALBOT_TEST_DYNAMIXELSDK_H
#define BALBOT_TEST_DYNAMIXELSDK_H

#include <stdint.h>

/* The real SDK headers include <algorithm>/<vector>, whose std::min/std::max declarations
 * break on Arduino's function-like min/max macros (gcc >= 12). These two declarations break
 * the same way, so a missing include guard fails here too (without needing libstdc++,
 * which arm-none-eabi toolchains often lack). */
namespace dynamixel_detail {
template <class T> const T &min(const T &a, const T &b);
template <class T> const T &max(const T &a, const T &b);
}  // namespace dynamixel_detail

#define COMM_SUCCESS 0

namespace dynamixel {

class PortHandler {
 public:
  static PortHandler *getPortHandler(const char *port_name);
  virtual ~PortHandler() {}
  virtual bool openPort() = 0;
  virtual void closePort() = 0;
  virtual bool setBaudRate(const int baudrate) = 0;
  virtual void setPacketTimeout(uint16_t packet_length) = 0;
  virtual void setPacketTimeout(double msec) = 0;
};

class PacketHandler {
 public:
  static PacketHandler *getPacketHandler(float protocol_version = 2.0);
  virtual ~PacketHandler() {}
  virtual int read1ByteTxRx(PortHandler *port, uint8_t id, uint16_t address, uint8_t *data,
                            uint8_t *error = 0) = 0;
  virtual int read2ByteTxRx(PortHandler *port, uint8_t id, uint16_t address, uint16_t *data,
                            uint8_t *error = 0) = 0;
  virtual int write1ByteTxRx(PortHandler *port, uint8_t id, uint16_t address, uint8_t data,
                             uint8_t *error = 0) = 0;
  virtual int write2ByteTxRx(PortHandler *port, uint8_t id, uint16_t address, uint16_t data,
                             uint8_t *error = 0) = 0;
  virtual int readRx(PortHandler *port, uint8_t id, uint16_t length, uint8_t *data,
                     uint8_t *error = 0) = 0;
  virtual int syncReadTx(PortHandler *port, uint16_t start_address, uint16_t data_length,
                         uint8_t *param, uint16_t param_length) = 0;
  virtual int syncWriteTxOnly(PortHandler *port, uint16_t start_address, uint16_t data_length,
                              uint8_t *param, uint16_t param_length) = 0;
  /* issue 22's servo set-up and Reboot (packet_handler.h of the SDK 3.x in the core) */
  virtual int ping(PortHandler *port, uint8_t id, uint16_t *model_number,
                   uint8_t *error = 0) = 0;
  virtual int reboot(PortHandler *port, uint8_t id, uint8_t *error = 0) = 0;
  virtual int readTxRx(PortHandler *port, uint8_t id, uint16_t address, uint16_t length,
                       uint8_t *data, uint8_t *error = 0) = 0;
  virtual int writeTxRx(PortHandler *port, uint8_t id, uint16_t address, uint16_t length,
                        uint8_t *data, uint8_t *error = 0) = 0;
};

class GroupSyncWrite {
 public:
  GroupSyncWrite(PortHandler *port, PacketHandler *ph, uint16_t start_address,
                 uint16_t data_length);
  bool addParam(uint8_t id, uint8_t *data);
  bool changeParam(uint8_t id, uint8_t *data);
  void clearParam();
  int txPacket();
};

class GroupSyncRead {
 public:
  GroupSyncRead(PortHandler *port, PacketHandler *ph, uint16_t start_address,
                uint16_t data_length);
  bool addParam(uint8_t id);
  void clearParam();
  int txRxPacket();
  bool isAvailable(uint8_t id, uint16_t address, uint16_t data_length);
  uint32_t getData(uint8_t id, uint16_t address, uint16_t data_length);
  bool getError(uint8_t id, uint8_t *error);
};

}  // namespace dynamixel

#endif
