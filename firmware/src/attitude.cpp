// Yaw from gyro and compass through the seed's filter (attitude.h).
#include "attitude.h"

#include "yaw_kalman.h"

static const float DEG_TO_RAD_F = 0.01745329252f;
static const float PI_F = 3.14159265f;

static YawKalman filter;
static bool valid;      // the angle was set from a first compass heading
static bool have_last;  // last_us is the time of the previous good sample
static uint32_t last_us;
static uint32_t time_ms;

void attitude_begin() {
  filter = YawKalman(true);
  valid = false;
  have_last = false;
  last_us = 0;
  time_ms = 0;
}

void attitude_update(const ImuSample& s) {
  if (!s.imu_ok || !s.mag_ok) {
    have_last = false;
    return;
  }
  time_ms = s.time_ms;
  if (!valid) {
    filter.set_angle(s.heading_deg);
    valid = true;
  } else if (have_last) {
    const float dt_s = (float)(uint32_t)(s.time_us - last_us) * 1e-6f;
    filter.update(s.heading_deg, s.gyro_z_degps, dt_s);
  }
  last_us = s.time_us;
  have_last = true;
}

float attitude_yaw_rad() {
  float yaw = filter.angle_deg() * DEG_TO_RAD_F;
  if (yaw <= -PI_F) yaw += 2.0f * PI_F;
  if (yaw > PI_F) yaw = PI_F;
  return yaw;
}

float attitude_yawspeed_radps() { return filter.rate_degps() * DEG_TO_RAD_F; }
uint32_t attitude_time_ms() { return time_ms; }
