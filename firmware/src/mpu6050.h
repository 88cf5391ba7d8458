// MPU-6050 driver: set-up (gyro +-500 deg/s, accel +-4 g, 44 Hz low-pass) and
// one burst read of accel, temperature and gyro, in the chip's axes, raw.
#pragma once

#include <stdint.h>

static const float MPU6050_ACCEL_LSB_PER_G = 8192.0f;   // +-4 g
static const float MPU6050_GYRO_LSB_PER_DEGPS = 65.5f;  // +-500 deg/s

struct Mpu6050Raw {
  int16_t accel[3];
  int16_t temperature;
  int16_t gyro[3];
};

bool mpu6050_init();  // false: no answer, or not an MPU-6050
bool mpu6050_read(Mpu6050Raw* out);
// Temperature in cdegC from the raw register (datasheet: raw / 340 + 36.53).
int16_t mpu6050_temperature_cdeg(int16_t raw);
