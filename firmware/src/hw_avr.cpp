// hw.h on the ATmega2560: timer registers, PCINT2, the watchdog and MCUSR.
// Each timer is stopped, given its TOP (ICRn) and compare values, and only
// then started: the Arduino core's init() leaves Timers 1 and 4 running, and
// simavr 1.6 mishandles a TOP written while the clock runs.
#ifdef __AVR__

#include "hw.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>

#include "sonar.h"

// MCUSR survives in .noinit; read and cleared in .init3, before the C runtime
// and long before setup(), and the watchdog turned off (after a watchdog
// reset it stays on at its shortest period).
static uint8_t reset_flags __attribute__((section(".noinit")));

extern "C" void hw_early_reset_cause() __attribute__((naked, used, section(".init3")));
extern "C" void hw_early_reset_cause() {
  reset_flags = MCUSR;
  MCUSR = 0;
  wdt_disable();
}

static bool watchdog_reset = false;

void hw_read_reset_cause() { watchdog_reset = (reset_flags & _BV(WDRF)) != 0; }

bool hw_reset_by_watchdog() { return watchdog_reset; }

void hw_watchdog_enable() { wdt_enable(WDTO_250MS); }

void hw_watchdog_kick() { wdt_reset(); }

void hw_hbridge_begin() {
  TCCR4B = 0;  // clock stopped
  TCCR4A = 0;
  TCNT4 = 0;
  ICR4 = HB_TOP;
  OCR4A = 0;
  OCR4B = 0;
  // Phase-correct PWM, TOP = ICR4 (mode 10), non-inverting on OC4A and OC4B.
  TCCR4A = _BV(COM4A1) | _BV(COM4B1) | _BV(WGM41);
  TCCR4B = _BV(WGM43) | _BV(CS40);  // prescaler 1: clock starts
}

void hw_hbridge_set(uint16_t left_duty, uint16_t right_duty) {
  OCR4A = left_duty;
  OCR4B = right_duty;
}

void hw_servo_begin() {
  TCCR1B = 0;
  TCCR1A = 0;
  TCNT1 = 0;
  ICR1 = SERVO_TOP;
  OCR1A = 3000;  // 1500 us, neutral
  OCR1B = 3000;
  // Fast PWM, TOP = ICR1 (mode 14), non-inverting on OC1A and OC1B.
  TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM11);
  TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);  // prescaler 8: clock starts
}

void hw_servo_set(uint16_t steering_half_us, uint16_t esc_half_us) {
  OCR1A = steering_half_us;
  OCR1B = esc_half_us;
}

void hw_echo_irq_begin(uint8_t mask) {
  PCMSK2 = mask;
  PCIFR = _BV(PCIF2);
  PCICR |= _BV(PCIE2);
}

uint8_t hw_echo_port() { return PINK; }

ISR(PCINT2_vect) { sonar_echo_isr(); }

#endif  // __AVR__
