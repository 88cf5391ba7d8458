// The seed's two-state angle/bias Kalman filter (TKJ Electronics' Kalman by
// K. Lauszus), in float, exactly as autopilot/seed_kalman.py's AngleBiasKalman:
// same model, same defaults (Q_angle 0.001, Q_bias 0.0001, R_measure 0.11),
// the covariance correction reading only the prior P, the same refusals and
// the same heading wrap into [-180, 180). Units are the seed's: degrees,
// degrees per second, seconds. Pure: no I/O, no clock.
#pragma once

#include <stdint.h>

class YawKalman {
 public:
  explicit YawKalman(bool wrap = true);

  // Start angle (deg); P and the bias are kept. A non-finite angle is ignored.
  void set_angle(float angle_deg);
  // Predict with `rate_degps` over `dt_s`, correct with `angle_deg`; returns
  // the angle. Non-finite input, dt <= 0 or an overflowing result changes
  // nothing and counts one in rejected().
  float update(float angle_deg, float rate_degps, float dt_s);

  float angle_deg() const { return angle_; }
  float bias_degps() const { return bias_; }
  float rate_degps() const { return rate_; }  // the last rate less the prior bias
  uint16_t rejected() const { return rejected_; }
  float p(uint8_t i, uint8_t j) const { return P_[i][j]; }

 private:
  float q_angle_;
  float q_bias_;
  float r_measure_;
  bool wrap_;
  float angle_;
  float bias_;
  float rate_;
  float P_[2][2];
  uint16_t rejected_;
};

// True when x is neither NaN nor infinite (by its bits: immune to compiler flags).
bool finite_f(float x);
// x wrapped into [-180, 180).
float wrap_deg(float x);
