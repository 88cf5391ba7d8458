// hw.h for the host build: the timer compare registers and the PCINT2 mask
// kept as plain values for the tests to read (host_hw), the watchdog's kicks
// timed on the virtual clock, the reset cause set by the test.
#include <Arduino.h>

#include "host_api.h"
#include "hw.h"
#include "shim_internal.h"
#include "sonar.h"

namespace {
uint32_t regs[HOST_HW_SERVO_ON + 1];
bool reset_by_watchdog_flag = false;  // what the next setup() reads
bool watchdog_reset = false;
uint64_t last_kick_us = 0;
uint64_t max_gap_us = 0;
}  // namespace

void shim_reset_hw() {
  for (uint32_t& r : regs) r = 0;
  reset_by_watchdog_flag = false;
  watchdog_reset = false;
  last_kick_us = 0;
  max_gap_us = 0;
}

void hw_read_reset_cause() {
  watchdog_reset = reset_by_watchdog_flag;
  reset_by_watchdog_flag = false;  // MCUSR is cleared once read
}

bool hw_reset_by_watchdog() { return watchdog_reset; }

void hw_watchdog_enable() {
  regs[HOST_HW_WDT_ON] = 1;
  last_kick_us = shim_now_us();
}

void hw_watchdog_kick() {
  const uint64_t now = shim_now_us();
  if (regs[HOST_HW_WDT_ON] && now - last_kick_us > max_gap_us) max_gap_us = now - last_kick_us;
  last_kick_us = now;
  ++regs[HOST_HW_WDT_KICKS];
}

void hw_hbridge_begin() {
  regs[HOST_HW_ICR4] = HB_TOP;
  regs[HOST_HW_OCR4A] = 0;
  regs[HOST_HW_OCR4B] = 0;
  regs[HOST_HW_HBRIDGE_ON] = 1;
}

void hw_hbridge_set(uint16_t left_duty, uint16_t right_duty) {
  regs[HOST_HW_OCR4A] = left_duty;
  regs[HOST_HW_OCR4B] = right_duty;
}

void hw_servo_begin() {
  regs[HOST_HW_ICR1] = SERVO_TOP;
  regs[HOST_HW_OCR1A] = 3000;
  regs[HOST_HW_OCR1B] = 3000;
  regs[HOST_HW_SERVO_ON] = 1;
}

void hw_servo_set(uint16_t steering_half_us, uint16_t esc_half_us) {
  regs[HOST_HW_OCR1A] = steering_half_us;
  regs[HOST_HW_OCR1B] = esc_half_us;
}

void hw_echo_irq_begin(uint8_t mask) {
  regs[HOST_HW_PCMSK2] = mask;
  regs[HOST_HW_PCINT2_ON] = 1;
  shim_pcint2(mask, true, sonar_echo_isr);
}

uint8_t hw_echo_port() { return shim_port_k(); }

extern "C" {

uint32_t host_hw(int which) {
  return which >= 0 && which <= HOST_HW_SERVO_ON ? regs[which] : 0;
}

void host_set_reset_by_watchdog(int yes) { reset_by_watchdog_flag = yes != 0; }

uint64_t host_wdt_max_gap_us(void) { return max_gap_us; }

}  // extern "C"
