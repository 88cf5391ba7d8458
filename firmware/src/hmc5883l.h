// HMC5883L compass driver: set-up (+-1.3 Ga, 75 Hz continuous) and one read
// of the field in the chip's axes, raw (1090 LSB per gauss).
#pragma once

#include <stdint.h>

static const float HMC5883L_LSB_PER_GAUSS = 1090.0f;

bool hmc5883l_init();  // false: no answer, or not an HMC5883L
// False when the device does not answer. *overflow is set when an axis
// saturated (-4096): the sample is then unusable, the device still fine.
bool hmc5883l_read(int16_t field[3], bool* overflow);
