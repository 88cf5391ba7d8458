// Battery voltage from A0 through the divider (and current from A1 when a
// sensor is configured): an 8-sample average, sampled every BATTERY_SAMPLE_MS.
#pragma once

#include <stdint.h>

void battery_begin();
void battery_update(uint32_t now_ms);
uint16_t battery_mv();
int16_t battery_ca();  // centiamps, -1 when not measured
