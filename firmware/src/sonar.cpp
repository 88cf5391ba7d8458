// The sonar ring (sonar.h). The interrupt records, per sonar of the slot in
// flight, the time its echo rose and how long it stayed high; the loop starts
// and ends slots and turns widths into readings.
#include "sonar.h"

#include <Arduino.h>

#include "config.h"
#include "hw.h"
#include "status.h"

static const int16_t ANGLES_DEG[] = ROVER_SONAR_ANGLES_DEG;
static_assert(sizeof(ANGLES_DEG) / sizeof(ANGLES_DEG[0]) >= ROVER_SONAR_COUNT,
              "ROVER_SONAR_ANGLES_DEG has fewer angles than ROVER_SONAR_COUNT");
static_assert(ROVER_SONAR_COUNT <= 8, "at most 8 sonars (A8-A15)");

static uint8_t slot_members[8];
static uint8_t slot_count;
static uint8_t slot;  // the slot in flight
static uint32_t slot_start_ms;

// Written by the interrupt.
static volatile uint8_t armed;  // sonars of the slot in flight, waiting for their echo
static volatile uint8_t rose;
static volatile uint8_t fell;
static volatile uint32_t rise_us[8];
static volatile uint32_t width_us[8];
static volatile uint8_t last_port;

static uint8_t stuck;  // bit i: sonar i's echo line stuck high
static uint16_t reading_cm[8];
static uint32_t reading_ms[8];
static uint8_t pending;  // readings not yet taken

static uint16_t angle_between(int16_t a, int16_t b) {
  int16_t d = (int16_t)((a - b) % 360);
  if (d < 0) d = (int16_t)(d + 360);
  return (uint16_t)(d > 180 ? 360 - d : d);
}

static uint8_t orientation(int16_t angle_deg) {
  // nearest multiple of 45, 0..7 clockwise from forward
  int16_t a = (int16_t)(angle_deg % 360);
  if (a < 0) a = (int16_t)(a + 360);
  return (uint8_t)(((a + 22) / 45) % 8);
}

static void build_schedule() {
  slot_count = 0;
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    uint8_t s = 0;
    for (; s < slot_count; ++s) {
      bool fits = true;
      for (uint8_t j = 0; j < SONAR_COUNT; ++j) {
        if ((slot_members[s] & (1u << j)) &&
            angle_between(ANGLES_DEG[i], ANGLES_DEG[j]) < SONAR_SEPARATION_DEG) {
          fits = false;
        }
      }
      if (fits) break;
    }
    if (s == slot_count) slot_members[slot_count++] = 0;
    slot_members[s] = (uint8_t)(slot_members[s] | (1u << i));
  }
}

void sonar_echo_isr() {
  const uint8_t port = hw_echo_port();
  const uint32_t now = micros();
  const uint8_t changed = (uint8_t)(port ^ last_port);
  last_port = port;
  const uint8_t up = (uint8_t)(changed & port & armed & ~rose);
  const uint8_t down = (uint8_t)(changed & ~port & rose & ~fell);
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    const uint8_t bit = (uint8_t)(1u << i);
    if (up & bit) rise_us[i] = now;
    if (down & bit) width_us[i] = now - rise_us[i];
  }
  rose = (uint8_t)(rose | up);
  fell = (uint8_t)(fell | down);
}

static void start_slot(uint32_t now_ms) {
  const uint8_t members = slot_members[slot];
  const uint8_t port = hw_echo_port();
  noInterrupts();
  rose = (uint8_t)(rose & ~members);
  fell = (uint8_t)(fell & ~members);
  // A line already high cannot time an echo: that sonar is not fired.
  armed = (uint8_t)(members & ~port);
  last_port = port;
  interrupts();
  const uint8_t fire = (uint8_t)(members & ~port);
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    if (fire & (1u << i)) digitalWrite(PIN_SONAR_TRIG_FIRST + i, HIGH);
  }
  delayMicroseconds(10);
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    if (fire & (1u << i)) digitalWrite(PIN_SONAR_TRIG_FIRST + i, LOW);
  }
  slot_start_ms = now_ms;
}

static void end_slot(uint32_t now_ms) {
  const uint8_t members = slot_members[slot];
  noInterrupts();
  const uint8_t done = (uint8_t)(fell & members);
  const uint8_t high = (uint8_t)(members & ~done & (rose | ~armed));
  armed = (uint8_t)(armed & ~members);
  uint32_t widths[8];
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) widths[i] = width_us[i];
  interrupts();
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    const uint8_t bit = (uint8_t)(1u << i);
    if (!(members & bit)) continue;
    uint16_t cm = SONAR_MAX_CM + 1;  // no echo
    if (done & bit) {
      const float d = (float)widths[i] * SONAR_CM_PER_US + 0.5f;  // rounded to the cm
      if (d < SONAR_MAX_CM + 1) cm = d < SONAR_MIN_CM ? SONAR_MIN_CM : (uint16_t)d;
    }
    reading_cm[i] = cm;
    reading_ms[i] = now_ms;
    pending = (uint8_t)(pending | bit);
    if ((high & bit) && !(stuck & bit)) {
      stuck = (uint8_t)(stuck | bit);
      status_post(EV_SONAR_STUCK, i);
    } else if (!(high & bit) && (stuck & bit)) {
      stuck = (uint8_t)(stuck & ~bit);
      status_post(EV_SONAR_BACK, i);
    }
  }
}

void sonar_begin(uint32_t now_ms) {
  build_schedule();
  uint8_t mask = 0;
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    digitalWrite(PIN_SONAR_TRIG_FIRST + i, LOW);
    pinMode(PIN_SONAR_TRIG_FIRST + i, OUTPUT);
    pinMode(PIN_SONAR_ECHO_FIRST + i, INPUT);
    mask = (uint8_t)(mask | (1u << i));
  }
  armed = rose = fell = 0;
  stuck = 0;
  pending = 0;
  slot = 0;
  last_port = hw_echo_port();
  if (SONAR_COUNT == 0) return;
  hw_echo_irq_begin(mask);
  start_slot(now_ms);
}

void sonar_update(uint32_t now_ms) {
  if (SONAR_COUNT == 0) return;
  if ((uint32_t)(now_ms - slot_start_ms) < SONAR_SLOT_MS) return;
  end_slot(now_ms);
  // Slots keep their nominal times (slot k of cycle c at c x cycle + k x slot,
  // as the simulator fires them); a loop late by a whole slot restarts the
  // schedule from now.
  uint32_t next_ms = slot_start_ms + SONAR_SLOT_MS;
  if ((uint32_t)(now_ms - next_ms) >= SONAR_SLOT_MS) next_ms = now_ms;
  slot = (uint8_t)((slot + 1) % slot_count);
  start_slot(now_ms);
  slot_start_ms = next_ms;
}

bool sonar_take_reading(SonarReading* out) {
  for (uint8_t i = 0; i < SONAR_COUNT; ++i) {
    const uint8_t bit = (uint8_t)(1u << i);
    if (pending & bit) {
      pending = (uint8_t)(pending & ~bit);
      out->time_ms = reading_ms[i];
      out->distance_cm = reading_cm[i];
      out->id = i;
      out->orientation = orientation(ANGLES_DEG[i]);
      return true;
    }
  }
  return false;
}

bool sonar_healthy() { return stuck == 0; }
uint8_t sonar_slot_count() { return slot_count; }
uint8_t sonar_slot_members(uint8_t s) { return s < slot_count ? slot_members[s] : 0; }
