// The angle/bias Kalman filter of yaw_kalman.h; the lines follow
// autopilot/seed_kalman.py one for one so that the two agree to float rounding.
#include "yaw_kalman.h"

#include <math.h>
#include <string.h>

bool finite_f(float x) {
  uint32_t bits;
  memcpy(&bits, &x, sizeof bits);
  return (bits & 0x7F800000UL) != 0x7F800000UL;
}

float wrap_deg(float x) {
  if ((x >= -180.0f && x < 180.0f) || !finite_f(x)) return x;
  // fmodf is exact (sign of x), and so are the shifts below (Sterbenz), so no
  // rounding can push the result out of range: Python's math.remainder, exactly.
  float r = fmodf(x, 360.0f);
  if (r >= 180.0f) r -= 360.0f;
  if (r < -180.0f) r += 360.0f;
  return r;
}

YawKalman::YawKalman(bool wrap)
    : q_angle_(0.001f),
      q_bias_(0.0001f),
      r_measure_(0.11f),
      wrap_(wrap),
      angle_(0.0f),
      bias_(0.0f),
      rate_(0.0f),
      rejected_(0) {
  P_[0][0] = P_[0][1] = P_[1][0] = P_[1][1] = 0.0f;
}

void YawKalman::set_angle(float angle_deg) {
  if (!finite_f(angle_deg)) return;
  angle_ = wrap_ ? wrap_deg(angle_deg) : angle_deg;
}

float YawKalman::update(float new_angle, float new_rate, float dt) {
  if (!(dt > 0.0f && finite_f(dt) && finite_f(new_angle) && finite_f(new_rate))) {
    ++rejected_;
    return angle_;
  }
  // Predict: x = Fx + Bu, P = FPF' + Q.
  float bias = bias_;
  const float rate = new_rate - bias;
  float angle = angle_ + dt * rate;
  float p11 = P_[1][1];
  const float p00 = P_[0][0] + dt * (dt * p11 - P_[0][1] - P_[1][0] + q_angle_);
  const float p01 = P_[0][1] - dt * p11;
  const float p10 = P_[1][0] - dt * p11;
  p11 += q_bias_ * dt;

  // Correct: S = P00 + R, K = P[:, 0] / S; the covariance reads the prior P.
  const float s = p00 + r_measure_;
  const float k0 = p00 / s;
  const float k1 = p10 / s;
  float y = new_angle - angle;
  if (wrap_ && !(y >= -180.0f && y < 180.0f)) y = wrap_deg(y);
  angle += k0 * y;
  bias += k1 * y;
  if (wrap_ && !(angle >= -180.0f && angle < 180.0f)) angle = wrap_deg(angle);
  const float n00 = p00 - k0 * p00;
  const float n01 = p01 - k0 * p01;
  const float n10 = p10 - k1 * p00;
  const float n11 = p11 - k1 * p01;

  if (!(finite_f(angle) && finite_f(bias) && finite_f(n00) && finite_f(n01) && finite_f(n10) &&
        finite_f(n11))) {
    ++rejected_;
    return angle_;
  }
  angle_ = angle;
  bias_ = bias;
  rate_ = rate;
  P_[0][0] = n00;
  P_[0][1] = n01;
  P_[1][0] = n10;
  P_[1][1] = n11;
  return angle;
}
