// The board's setup() and loop(): start-up in a safe state, then one pass
// per loop over every module, none of which waits. The AVR watchdog resets a
// board whose loop stops coming round; each pass is timed (SYS_STATUS load and
// errors_count4, telemetry.h).
#include <Arduino.h>
#include <Wire.h>

#include "attitude.h"
#include "battery.h"
#include "clock.h"
#include "command.h"
#include "config.h"
#include "encoders.h"
#include "gps.h"
#include "hw.h"
#include "imu.h"
#include "mavlink_io.h"
#include "motors.h"
#include "sonar.h"
#include "status.h"
#include "telemetry.h"

void setup() {
  hw_read_reset_cause();
  motors_begin();  // stopped before anything else
  command_begin();
  status_begin();
  status_post(EV_STARTUP, 0);
  if (hw_reset_by_watchdog()) status_post(EV_RESET_BY_WATCHDOG, 0);
  Serial.begin(LINK_BAUD);
  Serial1.begin(GPS_BAUD);
  Wire.begin();
  Wire.setClock(I2C_CLOCK_HZ);
  Wire.setWireTimeout(I2C_TIMEOUT_US, true);
  clock_begin();
  const uint32_t now_ms = millis();
  imu_begin(now_ms);
  attitude_begin();
  gps_begin(now_ms);
  encoders_begin();
  battery_begin();
  link_begin();
  sonar_begin(now_ms);
  telemetry_begin(now_ms);
  hw_watchdog_enable();
}

void loop() {
  const uint32_t start_us = micros();
  hw_watchdog_kick();
  clock_update();
  const uint32_t now_ms = millis();
  link_poll(now_ms);
  command_update(now_ms);
  gps_poll(now_ms);
  if (imu_update(now_ms)) attitude_update(imu_sample());
  sonar_update(now_ms);
  battery_update(now_ms);
  telemetry_update(now_ms);
  telemetry_note_loop(micros() - start_us);
}
