// The board's yaw estimate: the seed's angle/bias Kalman filter (yaw_kalman.h)
// fed with each IMU sample's gyro z rate and compass heading, as the
// companion's pose module feeds autopilot/seed_kalman.py: the first good
// sample sets the angle, each later one predicts over the time since the
// previous and corrects. A sample without gyro or compass is skipped, and the
// next good one only restarts the clock. Output for ATTITUDE.
#pragma once

#include <stdint.h>

#include "imu.h"

void attitude_begin();
void attitude_update(const ImuSample& s);
float attitude_yaw_rad();         // from north, clockwise, in (-pi, pi]
float attitude_yawspeed_radps();  // gyro minus the estimated bias
uint32_t attitude_time_ms();      // the sample of the last update
