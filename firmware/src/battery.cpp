// Battery ADC sampling and scaling (battery.h).
#include "battery.h"

#include <Arduino.h>

#include "config.h"

static const uint8_t SAMPLES = 8;

static uint16_t voltage_adc[SAMPLES];
static uint16_t current_adc[SAMPLES];
static uint8_t next_sample;
static uint32_t next_ms;

static void sample(uint8_t i) {
  voltage_adc[i] = (uint16_t)analogRead(PIN_BATTERY);
#ifdef ROVER_CURRENT_SENSOR_A_PER_V
  current_adc[i] = (uint16_t)analogRead(PIN_CURRENT);
#else
  current_adc[i] = 0;
#endif
}

static uint32_t sum(const uint16_t* values) {
  uint32_t total = 0;
  for (uint8_t i = 0; i < SAMPLES; ++i) total += values[i];
  return total;
}

void battery_begin() {
  sample(0);
  for (uint8_t i = 1; i < SAMPLES; ++i) {
    voltage_adc[i] = voltage_adc[0];
    current_adc[i] = current_adc[0];
  }
  next_sample = 0;
  next_ms = millis() + BATTERY_SAMPLE_MS;
}

void battery_update(uint32_t now_ms) {
  if ((int32_t)(now_ms - next_ms) < 0) return;
  next_ms += BATTERY_SAMPLE_MS;
  if ((int32_t)(now_ms - next_ms) >= 0) next_ms = now_ms + BATTERY_SAMPLE_MS;
  sample(next_sample);
  next_sample = (uint8_t)((next_sample + 1) % SAMPLES);
}

uint16_t battery_mv() {
  // mean ADC x 5000 mV / 1023 x divider, rounded
  const float mv = (float)sum(voltage_adc) / SAMPLES * (ADC_FULL_SCALE_V * 1000.0f / 1023.0f) *
                   BATTERY_DIVIDER;
  return mv >= 65535.0f ? 65534 : (uint16_t)(mv + 0.5f);
}

int16_t battery_ca() {
#ifdef ROVER_CURRENT_SENSOR_A_PER_V
  const float volts = (float)sum(current_adc) / SAMPLES * (ADC_FULL_SCALE_V / 1023.0f);
  const float amps = (volts - ROVER_CURRENT_SENSOR_ZERO_V) * ROVER_CURRENT_SENSOR_A_PER_V;
  const float ca = amps * 100.0f;
  if (ca < 0.0f) return 0;
  return ca > 32000.0f ? 32000 : (int16_t)(ca + 0.5f);
#else
  return -1;
#endif
}
