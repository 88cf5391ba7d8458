// The motor outputs of the board's frame (build time, config.h): the
// H-bridge of a differential rover (Timer 4 PWM duty, direction pins) or the
// ESC and steering servo of an Ackermann rover (Timer 1 pulses). Knows nothing
// of commands or the watchdog; it drives what it is told and reports it.
#pragma once

#include <stdint.h>

void motors_begin();  // outputs stopped
void motors_stop();   // neutral: H-bridge off (duty 0, IN pins low) / 1500 us
// Normalised outputs, clamped to [-1, 1]. Differential: a = left wheel,
// b = right wheel (+ forward). Ackermann: a = throttle (+ forward),
// b = steering (+ right). Values must be finite (the caller checks).
void motors_apply(float a, float b);
// What was applied as PWM microseconds (SERVO_OUTPUT_RAW): servo1 = left
// wheel / steering, servo3 = right wheel / throttle.
void motors_servo_raw(uint16_t* servo1_us, uint16_t* servo3_us);
