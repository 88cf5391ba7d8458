// HMC5883L registers (hmc5883l.h).
#include "hmc5883l.h"

#include "config.h"
#include "i2c.h"

static const uint8_t REG_CONFIG_A = 0x00;
static const uint8_t REG_CONFIG_B = 0x01;
static const uint8_t REG_MODE = 0x02;
static const uint8_t REG_DATA_X_MSB = 0x03;
static const uint8_t REG_ID_A = 0x0A;
static const int16_t OVERFLOW = -4096;

bool hmc5883l_init() {
  uint8_t id[3];
  if (!i2c_read_regs(HMC5883L_ADDR, REG_ID_A, id, sizeof id)) return false;
  if (id[0] != 'H' || id[1] != '4' || id[2] != '3') return false;
  return i2c_write_reg(HMC5883L_ADDR, REG_CONFIG_A, 0x18) &&  // 1 sample, 75 Hz
         i2c_write_reg(HMC5883L_ADDR, REG_CONFIG_B, 0x20) &&  // +-1.3 Ga
         i2c_write_reg(HMC5883L_ADDR, REG_MODE, 0x00);        // continuous
}

static int16_t be16(const uint8_t* p) { return (int16_t)((uint16_t)(p[0] << 8) | p[1]); }

bool hmc5883l_read(int16_t field[3], bool* overflow) {
  uint8_t b[6];
  if (!i2c_read_regs(HMC5883L_ADDR, REG_DATA_X_MSB, b, sizeof b)) return false;
  field[0] = be16(b);      // X
  field[2] = be16(b + 2);  // Z comes before Y on this chip
  field[1] = be16(b + 4);  // Y
  *overflow = field[0] == OVERFLOW || field[1] == OVERFLOW || field[2] == OVERFLOW;
  return true;
}
