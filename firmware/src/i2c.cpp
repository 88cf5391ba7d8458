// I2C register helpers (i2c.h) over the Arduino Wire library.
#include "i2c.h"

#include <Arduino.h>
#include <Wire.h>

bool i2c_write_reg(uint8_t addr, uint8_t reg, uint8_t value) {
  Wire.beginTransmission(addr);
  Wire.write(reg);
  Wire.write(value);
  return Wire.endTransmission() == 0;
}

bool i2c_read_regs(uint8_t addr, uint8_t reg, uint8_t* out, uint8_t count) {
  Wire.beginTransmission(addr);
  Wire.write(reg);
  if (Wire.endTransmission(false) != 0) return false;
  if (Wire.requestFrom(addr, count) != count) return false;
  for (uint8_t i = 0; i < count; ++i) {
    const int b = Wire.read();
    if (b < 0) return false;
    out[i] = (uint8_t)b;
  }
  return true;
}
