// What the board sends and when (PROTOCOL.md, "Board -> companion"): periodic
// streams on fixed phases so that they never pile up in one instant, event
// messages (SCALED_IMU per sample, GPS_RAW_INT per fix, DISTANCE_SENSOR per
// reading, STATUSTEXT per event) as they come. One frame at a time, by
// priority, only when the link's frame buffer is free: a saturated link
// delays messages and thins the periodic ones, it never blocks the loop.
#pragma once

#include <stdint.h>

void telemetry_begin(uint32_t now_ms);
void telemetry_update(uint32_t now_ms);
// The duration of one loop pass: the longest of each second goes out as
// SYS_STATUS.load (per mille of LOOP_OVERRUN_US), one over it counts as an overrun.
void telemetry_note_loop(uint32_t duration_us);
uint16_t telemetry_loop_overruns();
