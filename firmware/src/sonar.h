// The HC-SR04 ring: the staggered firing schedule (slots of SONAR_SLOT_MS;
// sonars at least SONAR_SEPARATION_DEG apart share a slot, grouped first-fit in
// the ring's order), 10 us trigger pulses, echo timing by the PCINT2
// pin-change interrupt with micros() (never pulseIn), and one reading per
// sonar per slot: the distance, or "no echo" (max + 1) when none came back
// within the slot. An echo line still high at the end of its slot (or already
// high when its slot starts) marks that sonar stuck: unhealthy, announced.
#pragma once

#include <stdint.h>

struct SonarReading {
  uint32_t time_ms;  // the end of the slot that took it
  uint16_t distance_cm;
  uint8_t id;
  uint8_t orientation;  // MAV_SENSOR_ROTATION: nearest 45 degrees, clockwise
};

void sonar_begin(uint32_t now_ms);
void sonar_update(uint32_t now_ms);
void sonar_echo_isr();  // the PCINT2 handler (hw.h)
// The oldest reading not yet sent, if any.
bool sonar_take_reading(SonarReading* out);
bool sonar_healthy();  // no echo line stuck high
uint8_t sonar_slot_count();
uint8_t sonar_slot_members(uint8_t slot);  // bit i = sonar i fires in that slot
