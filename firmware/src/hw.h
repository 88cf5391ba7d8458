// The register-level hardware the Arduino API does not cover: the two PWM
// timers, the sonar echo pin-change interrupt, the AVR watchdog and the reset
// cause. hw_avr.cpp implements it for the ATmega2560; firmware/host/hw_host.cpp
// is the host stub the unit tests drive. Nothing else touches registers.
#pragma once

#include <stdint.h>

// Timer 4, phase-correct PWM with TOP = ICR4 = HB_TOP: 16 MHz / (2 x 400) = 20 kHz.
// OCR4A/OCR4B = duty x HB_TOP (0 = always low, HB_TOP = always high).
static const uint16_t HB_TOP = 400;
// Timer 1, fast PWM with TOP = ICR1 = SERVO_TOP, prescaler 8: 0.5 us per count,
// 20 ms period (50 Hz). OCR1A/OCR1B = pulse width in half microseconds.
static const uint16_t SERVO_TOP = 39999;

// Reads (and clears) the reset cause; call first thing in setup().
void hw_read_reset_cause();
bool hw_reset_by_watchdog();

void hw_watchdog_enable();  // 250 ms
void hw_watchdog_kick();

// Differential frame: Timer 4 on OC4A (pin 6, left) and OC4B (pin 7, right).
void hw_hbridge_begin();
void hw_hbridge_set(uint16_t left_duty, uint16_t right_duty);  // 0..HB_TOP

// Ackermann frame: Timer 1 on OC1A (pin 11, steering) and OC1B (pin 12, ESC).
void hw_servo_begin();
void hw_servo_set(uint16_t steering_half_us, uint16_t esc_half_us);

// Pin-change interrupt PCINT2 on A8-A15 (PCINT16-23) for the echo pins in
// `mask` (bit i = A8 + i); the interrupt calls sonar_echo_isr().
void hw_echo_irq_begin(uint8_t mask);
uint8_t hw_echo_port();  // PINK: bit i = level of A8 + i
