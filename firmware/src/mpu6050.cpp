// MPU-6050 registers (mpu6050.h).
#include "mpu6050.h"

#include "config.h"
#include "i2c.h"

static const uint8_t REG_SMPLRT_DIV = 0x19;
static const uint8_t REG_CONFIG = 0x1A;
static const uint8_t REG_GYRO_CONFIG = 0x1B;
static const uint8_t REG_ACCEL_CONFIG = 0x1C;
static const uint8_t REG_ACCEL_XOUT_H = 0x3B;
static const uint8_t REG_PWR_MGMT_1 = 0x6B;
static const uint8_t REG_WHO_AM_I = 0x75;

bool mpu6050_init() {
  uint8_t who = 0;
  if (!i2c_read_regs(MPU6050_ADDR, REG_WHO_AM_I, &who, 1)) return false;
  // 0x68 is the MPU-6050; 0x70 and 0x72 are the register-compatible parts
  // sold on the same breakout boards.
  if (who != 0x68 && who != 0x70 && who != 0x72) return false;
  return i2c_write_reg(MPU6050_ADDR, REG_PWR_MGMT_1, 0x01) &&  // awake, PLL on gyro X
         i2c_write_reg(MPU6050_ADDR, REG_CONFIG, 0x03) &&      // DLPF 44 Hz, 1 kHz rate
         i2c_write_reg(MPU6050_ADDR, REG_SMPLRT_DIV, 9) &&     // 100 Hz output
         i2c_write_reg(MPU6050_ADDR, REG_GYRO_CONFIG, 0x08) &&  // +-500 deg/s
         i2c_write_reg(MPU6050_ADDR, REG_ACCEL_CONFIG, 0x08);   // +-4 g
}

static int16_t be16(const uint8_t* p) { return (int16_t)((uint16_t)(p[0] << 8) | p[1]); }

bool mpu6050_read(Mpu6050Raw* out) {
  uint8_t b[14];
  if (!i2c_read_regs(MPU6050_ADDR, REG_ACCEL_XOUT_H, b, sizeof b)) return false;
  for (uint8_t i = 0; i < 3; ++i) {
    out->accel[i] = be16(b + 2 * i);
    out->gyro[i] = be16(b + 8 + 2 * i);
  }
  out->temperature = be16(b + 6);
  return true;
}

int16_t mpu6050_temperature_cdeg(int16_t raw) {
  const float cdeg = (float)raw * (100.0f / 340.0f) + 3653.0f;
  return (int16_t)(cdeg >= 0.0f ? cdeg + 0.5f : cdeg - 0.5f);
}
