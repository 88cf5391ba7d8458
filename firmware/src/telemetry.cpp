// The board's message schedule (telemetry.h).
#include "telemetry.h"

#include <Arduino.h>

#include "attitude.h"
#include "battery.h"
#include "clock.h"
#include "command.h"
#include "config.h"
#include "encoders.h"
#include "gps.h"
#include "imu.h"
#include "mavlink_io.h"
#include "motors.h"
#include "sonar.h"
#include "status.h"

// MAV_STATE
static const uint8_t STATE_STANDBY = 3;
static const uint8_t STATE_ACTIVE = 4;
static const uint8_t STATE_CRITICAL = 5;

// MAV_SYS_STATUS_SENSOR bits
static const uint32_t SENSOR_GYRO = 0x1;
static const uint32_t SENSOR_ACCEL = 0x2;
static const uint32_t SENSOR_MAG = 0x4;
static const uint32_t SENSOR_GPS = 0x20;
static const uint32_t SENSOR_MOTORS = 0x8000;
static const uint32_t SENSOR_PROXIMITY = 0x4000000;

struct Schedule {
  uint32_t next_ms;
  uint16_t period_ms;
};

enum { S_HEARTBEAT, S_WHEEL, S_ATTITUDE, S_SERVO, S_SYS_STATUS, S_BATTERY, S_COUNT };

// Phases (ms after start-up) spread the periodic frames over each 100 ms.
static const uint16_t PHASE_MS[S_COUNT] = {0, 15, 5, 35, 45, 75};
static const uint16_t PERIOD_MS[S_COUNT] = {HEARTBEAT_PERIOD_MS, WHEEL_PERIOD_MS,
                                            ATTITUDE_PERIOD_MS,  SERVO_PERIOD_MS,
                                            SYS_STATUS_PERIOD_MS, BATTERY_PERIOD_MS};

static Schedule streams[S_COUNT];
static uint32_t imu_sent_seq;
static uint16_t loop_overruns;
static uint32_t longest_loop_us;  // since the last SYS_STATUS

void telemetry_begin(uint32_t now_ms) {
  for (uint8_t i = 0; i < S_COUNT; ++i) {
    streams[i].next_ms = now_ms + PHASE_MS[i];
    streams[i].period_ms = PERIOD_MS[i];
  }
  imu_sent_seq = imu_sample().seq;
  loop_overruns = 0;
  longest_loop_us = 0;
}

void telemetry_note_loop(uint32_t duration_us) {
  if (duration_us > LOOP_OVERRUN_US) ++loop_overruns;
  if (duration_us > longest_loop_us) longest_loop_us = duration_us;
}
uint16_t telemetry_loop_overruns() { return loop_overruns; }

static bool due(uint8_t i, uint32_t now_ms) {
  Schedule& s = streams[i];
  if ((int32_t)(now_ms - s.next_ms) < 0) return false;
  s.next_ms += s.period_ms;
  // More than a period late (a saturated link): skip to the next due time.
  if ((int32_t)(now_ms - s.next_ms) >= 0) s.next_ms = now_ms + s.period_ms;
  return true;
}

static uint32_t sensors_present() {
  uint32_t bits = SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_GPS | SENSOR_MOTORS;
  if (SONAR_COUNT > 0) bits |= SENSOR_PROXIMITY;
  return bits;
}

static uint32_t sensors_healthy() {
  uint32_t bits = SENSOR_MOTORS;
  if (imu_healthy()) bits |= SENSOR_GYRO | SENSOR_ACCEL;
  if (mag_healthy()) bits |= SENSOR_MAG;
  if (gps_healthy()) bits |= SENSOR_GPS;
  if (SONAR_COUNT > 0 && sonar_healthy()) bits |= SENSOR_PROXIMITY;
  return bits;
}

static uint8_t system_status() {
  if ((sensors_present() & ~sensors_healthy()) != 0) return STATE_CRITICAL;
  return command_active() ? STATE_ACTIVE : STATE_STANDBY;
}

static void send_sys_status() {
  SysStatusReport r;
  r.present = sensors_present();
  r.enabled = r.present;
  r.health = sensors_healthy();
  r.voltage_mv = battery_mv();
  r.current_ca = battery_ca();
  const LinkCounters& c = link_counters();
  r.errors_comm = c.errors_comm;
  r.errors_count[0] = c.unhandled;
  r.errors_count[1] = command_refused();
  r.errors_count[2] = command_watchdog_stops();
  r.errors_count[3] = loop_overruns;
  const uint32_t load = longest_loop_us * 1000 / LOOP_OVERRUN_US;
  r.load = (uint16_t)(load > 1000 ? 1000 : load);
  longest_loop_us = 0;
  link_send_sys_status(r);
}

static void send_wheels() {
  int32_t left;
  int32_t right;
  encoders_read(&left, &right);
  link_send_wheel_distance(clock_now_us(), (float)left / ENCODER_TICKS_PER_M,
                           (float)right / ENCODER_TICKS_PER_M);
}

// One frame, the most urgent due one; false when nothing is due.
static bool send_next(uint32_t now_ms) {
  if (due(S_HEARTBEAT, now_ms)) {
    link_send_heartbeat(system_status());
    return true;
  }
  const ImuSample& imu = imu_sample();
  if (imu.seq != imu_sent_seq) {
    imu_sent_seq = imu.seq;
    link_send_scaled_imu(imu);
    return true;
  }
  SonarReading reading;
  if (sonar_take_reading(&reading)) {
    link_send_distance(reading);
    return true;
  }
  GpsReport fix;
  if (gps_take_report(&fix)) {
    link_send_gps(fix);
    return true;
  }
  if (due(S_WHEEL, now_ms)) {
    send_wheels();
    return true;
  }
  if (due(S_ATTITUDE, now_ms)) {
    link_send_attitude(attitude_time_ms(), attitude_yaw_rad(), attitude_yawspeed_radps());
    return true;
  }
  if (due(S_SERVO, now_ms)) {
    uint16_t s1;
    uint16_t s3;
    motors_servo_raw(&s1, &s3);
    link_send_servo_output((uint32_t)clock_now_us(), s1, s3);
    return true;
  }
  if (due(S_SYS_STATUS, now_ms)) {
    send_sys_status();
    return true;
  }
  if (due(S_BATTERY, now_ms)) {
    link_send_battery(battery_mv(), battery_ca());
    return true;
  }
  StatusEvent event;
  uint8_t arg;
  if (status_peek(&event, &arg)) {
    char text[STATUS_TEXT_LEN];
    const uint8_t severity = status_format(event, arg, text);
    status_pop();
    link_send_statustext(severity, text);
    return true;
  }
  return false;
}

void telemetry_update(uint32_t now_ms) {
  // Two frames per pass at most (encoding one costs up to ~0.7 ms on the AVR);
  // each goes out only once the previous one has been handed to the UART.
  for (uint8_t i = 0; i < 2; ++i) {
    link_pump();
    if (!link_idle() || !send_next(now_ms)) break;
  }
  link_pump();
}
