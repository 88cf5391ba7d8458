// The inertial sensors at 50 Hz: samples the MPU-6050 and the HMC5883L every
// IMU_PERIOD_MS, turns chip axes into the body frame (forward, right, down:
// both boards mounted flat, chip X forward, chip Y left, component side up)
// and SCALED_IMU units, and keeps each device's health: a device that stops
// answering reads zeros, is announced, and is retried every I2C_RETRY_MS.
#pragma once

#include <stdint.h>

struct ImuSample {
  uint32_t seq;  // one more per sample taken
  uint32_t time_ms;
  uint32_t time_us;
  int16_t accel_mg[3];     // forward, right, down
  int16_t gyro_mradps[3];  // forward, right, down (z + = clockwise yaw)
  int16_t mag_mgauss[3];   // forward, right, down
  int16_t temperature_cdeg;
  bool imu_ok;    // accel and gyro were read this sample
  bool mag_ok;    // the field was read this sample and did not saturate
  float gyro_z_degps;   // body z rate, unrounded (the yaw filter's input)
  float heading_deg;    // atan2(-mag right, mag forward), unrounded
};

void imu_begin(uint32_t now_ms);
bool imu_update(uint32_t now_ms);  // true when a sample was taken
const ImuSample& imu_sample();
bool imu_healthy();  // the MPU-6050 answers
bool mag_healthy();  // the HMC5883L answers
