// Motor outputs (motors.h) through hw.h's timers and the H-bridge pins.
#include "motors.h"

#include <Arduino.h>

#include "config.h"
#include "hw.h"

static uint16_t servo1_us;
static uint16_t servo3_us;

static float clamp1(float v) { return v > 1.0f ? 1.0f : (v < -1.0f ? -1.0f : v); }

static int16_t round_i(float x) {
  return x >= 0.0f ? (int16_t)(x + 0.5f) : (int16_t)-(int16_t)(-x + 0.5f);
}

#ifndef ROVER_FRAME_ACKERMANN

static void drive_pins(uint8_t in_a, uint8_t in_b, float v) {
  digitalWrite(in_a, v > 0.0f ? HIGH : LOW);
  digitalWrite(in_b, v < 0.0f ? HIGH : LOW);
}

static uint16_t duty(float v) {
  const float m = v < 0.0f ? -v : v;
  return (uint16_t)(m * HB_TOP + 0.5f);
}

void motors_begin() {
  const uint8_t outputs[] = {PIN_HB_IN1, PIN_HB_IN2, PIN_HB_IN3, PIN_HB_IN4};
  for (uint8_t pin : outputs) {
    digitalWrite(pin, LOW);
    pinMode(pin, OUTPUT);
  }
  pinMode(PIN_HB_LEFT_PWM, OUTPUT);
  pinMode(PIN_HB_RIGHT_PWM, OUTPUT);
  hw_hbridge_begin();
  motors_stop();
}

void motors_stop() {
  hw_hbridge_set(0, 0);
  drive_pins(PIN_HB_IN1, PIN_HB_IN2, 0.0f);
  drive_pins(PIN_HB_IN3, PIN_HB_IN4, 0.0f);
  servo1_us = 1500;
  servo3_us = 1500;
}

void motors_apply(float left, float right) {
  left = clamp1(left);
  right = clamp1(right);
  hw_hbridge_set(duty(left), duty(right));
  drive_pins(PIN_HB_IN1, PIN_HB_IN2, left);
  drive_pins(PIN_HB_IN3, PIN_HB_IN4, right);
  servo1_us = (uint16_t)(1500 + round_i(500.0f * left));
  servo3_us = (uint16_t)(1500 + round_i(500.0f * right));
}

#else  // ROVER_FRAME_ACKERMANN

static uint16_t half_us(float v) { return (uint16_t)(3000 + round_i(1000.0f * v)); }

void motors_begin() {
  pinMode(PIN_STEERING, OUTPUT);
  pinMode(PIN_ESC, OUTPUT);
  hw_servo_begin();
  motors_stop();
}

void motors_stop() {
  hw_servo_set(3000, 3000);
  servo1_us = 1500;
  servo3_us = 1500;
}

void motors_apply(float throttle, float steering) {
  const uint16_t steering_half = half_us(clamp1(steering));
  const uint16_t esc_half = half_us(clamp1(throttle));
  hw_servo_set(steering_half, esc_half);
  servo1_us = (uint16_t)((steering_half + 1) / 2);
  servo3_us = (uint16_t)((esc_half + 1) / 2);
}

#endif

void motors_servo_raw(uint16_t* s1, uint16_t* s3) {
  *s1 = servo1_us;
  *s3 = servo3_us;
}
