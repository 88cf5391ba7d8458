// Register access to I2C devices over Wire, for the sensor drivers: every
// call returns false when the device does not answer (NACK, short read or bus
// timeout), never waits longer than the Wire timeout.
#pragma once

#include <stdint.h>

bool i2c_write_reg(uint8_t addr, uint8_t reg, uint8_t value);
bool i2c_read_regs(uint8_t addr, uint8_t reg, uint8_t* out, uint8_t count);
