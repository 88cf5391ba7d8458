// Wheel encoder interrupts and tick counts (encoders.h).
#include "encoders.h"

#include <Arduino.h>

#include "config.h"

static volatile int32_t left_ticks;
static volatile int32_t right_ticks;

static void on_left_a() {
  if (digitalRead(PIN_ENC_LEFT_B) == LOW) {
    ++left_ticks;
  } else {
    --left_ticks;
  }
}

static void on_right_a() {
  if (digitalRead(PIN_ENC_RIGHT_B) == LOW) {
    ++right_ticks;
  } else {
    --right_ticks;
  }
}

void encoders_begin() {
  left_ticks = 0;
  right_ticks = 0;
  pinMode(PIN_ENC_LEFT_A, INPUT_PULLUP);
  pinMode(PIN_ENC_LEFT_B, INPUT_PULLUP);
  pinMode(PIN_ENC_RIGHT_A, INPUT_PULLUP);
  pinMode(PIN_ENC_RIGHT_B, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(PIN_ENC_LEFT_A), on_left_a, RISING);
  attachInterrupt(digitalPinToInterrupt(PIN_ENC_RIGHT_A), on_right_a, RISING);
}

void encoders_read(int32_t* left, int32_t* right) {
  noInterrupts();  // 32-bit counts are four bytes on the AVR
  *left = left_ticks;
  *right = right_ticks;
  interrupts();
}
