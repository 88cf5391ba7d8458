// The Wire (I2C master) API as the firmware uses it, for the host build;
// shim.cpp answers it with fake MPU-6050 and HMC5883L register files.
#pragma once

#include <stddef.h>
#include <stdint.h>

class TwoWire {
 public:
  void begin();
  void setClock(uint32_t hz);
  void setWireTimeout(uint32_t timeout_us, bool reset_on_timeout);
  void beginTransmission(uint8_t address);
  size_t write(uint8_t byte);
  uint8_t endTransmission(bool stop = true);
  uint8_t requestFrom(uint8_t address, uint8_t count);
  int available();
  int read();
};

extern TwoWire Wire;
