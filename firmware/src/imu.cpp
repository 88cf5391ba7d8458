// Inertial sampling, scaling and device health (imu.h).
#include "imu.h"

#include <Arduino.h>
#include <math.h>
#include <string.h>

#include "config.h"
#include "hmc5883l.h"
#include "mpu6050.h"
#include "status.h"

static const float RAD_TO_DEG_F = 57.29577951f;
static const float DEG_TO_MRAD_F = 17.45329252f;

struct Device {
  bool healthy;
  uint32_t retry_ms;
};

static Device mpu;
static Device mag;
static ImuSample sample;
static uint32_t next_ms;

static int16_t round16(float x) {
  if (x >= 32767.0f) return 32767;
  if (x <= -32768.0f) return -32768;
  return (int16_t)(x >= 0.0f ? x + 0.5f : x - 0.5f);
}

// Chip axes (X forward, Y left, Z up) to forward, right, down.
static void to_body(const int16_t chip[3], float out[3]) {
  out[0] = (float)chip[0];
  out[1] = -(float)chip[1];
  out[2] = -(float)chip[2];
}

static void set_health(Device* d, bool ok, uint32_t now_ms, StatusEvent lost, StatusEvent back) {
  if (d->healthy && !ok) status_post(lost, 0);
  if (!d->healthy && ok) status_post(back, 0);
  d->healthy = ok;
  if (!ok) d->retry_ms = now_ms + I2C_RETRY_MS;
}

void imu_begin(uint32_t now_ms) {
  memset(&sample, 0, sizeof sample);
  mpu.healthy = true;  // so that a device missing at start-up is announced
  mag.healthy = true;
  set_health(&mpu, mpu6050_init(), now_ms, EV_IMU_LOST, EV_IMU_BACK);
  set_health(&mag, hmc5883l_init(), now_ms, EV_MAG_LOST, EV_MAG_BACK);
  next_ms = now_ms;
}

static bool retry_due(const Device& d, uint32_t now_ms) {
  return !d.healthy && (int32_t)(now_ms - d.retry_ms) >= 0;
}

bool imu_update(uint32_t now_ms) {
  if ((int32_t)(now_ms - next_ms) < 0) return false;
  next_ms += IMU_PERIOD_MS;
  if ((int32_t)(now_ms - next_ms) >= 0) next_ms = now_ms + IMU_PERIOD_MS;

  if (retry_due(mpu, now_ms)) set_health(&mpu, mpu6050_init(), now_ms, EV_IMU_LOST, EV_IMU_BACK);
  if (retry_due(mag, now_ms)) set_health(&mag, hmc5883l_init(), now_ms, EV_MAG_LOST, EV_MAG_BACK);

  ImuSample s;
  memset(&s, 0, sizeof s);
  s.seq = sample.seq + 1;
  s.time_ms = now_ms;
  s.time_us = micros();

  Mpu6050Raw raw;
  if (mpu.healthy) {
    const bool ok = mpu6050_read(&raw);
    set_health(&mpu, ok, now_ms, EV_IMU_LOST, EV_IMU_BACK);
    if (ok) {
      float a[3];
      float g[3];
      to_body(raw.accel, a);
      to_body(raw.gyro, g);
      for (uint8_t i = 0; i < 3; ++i) {
        s.accel_mg[i] = round16(a[i] * (1000.0f / MPU6050_ACCEL_LSB_PER_G));
        s.gyro_mradps[i] = round16(g[i] * (DEG_TO_MRAD_F / MPU6050_GYRO_LSB_PER_DEGPS));
      }
      s.gyro_z_degps = g[2] / MPU6050_GYRO_LSB_PER_DEGPS;
      s.temperature_cdeg = mpu6050_temperature_cdeg(raw.temperature);
      s.imu_ok = true;
    }
  }
  if (mag.healthy) {
    int16_t field[3];
    bool overflow = false;
    const bool ok = hmc5883l_read(field, &overflow);
    set_health(&mag, ok, now_ms, EV_MAG_LOST, EV_MAG_BACK);
    if (ok && !overflow) {
      float m[3];
      to_body(field, m);
      for (uint8_t i = 0; i < 3; ++i) {
        s.mag_mgauss[i] = round16(m[i] * (1000.0f / HMC5883L_LSB_PER_GAUSS));
      }
      s.heading_deg = atan2f(-m[1], m[0]) * RAD_TO_DEG_F;
      s.mag_ok = true;
    }
  }
  sample = s;
  return true;
}

const ImuSample& imu_sample() { return sample; }
bool imu_healthy() { return mpu.healthy; }
bool mag_healthy() { return mag.healthy; }
