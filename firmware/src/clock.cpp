// The 64-bit board clock of clock.h.
#include "clock.h"

#include <Arduino.h>

static uint32_t last_us;
static uint32_t high_us;  // wraps of micros() seen

void clock_begin() {
  last_us = micros();
  high_us = 0;
}

void clock_update() {
  const uint32_t now = micros();
  if (now < last_us) ++high_us;
  last_us = now;
}

uint64_t clock_now_us() { return ((uint64_t)high_us << 32) | last_us; }
