// Actuator commands and the motor watchdog (command.h).
#include "command.h"

#include "config.h"
#include "motors.h"
#include "status.h"
#include "yaw_kalman.h"

static bool active;
static bool stopped_by_watchdog;
static uint32_t last_good_ms;
static uint16_t refused;
static uint16_t watchdog_stops;
static bool announced_group;  // a refusal is announced once per kind until a good command
static bool announced_not_finite;
static bool pending;  // a good command came this pass: applied by command_update()
static float pending_a;
static float pending_b;

void command_begin() {
  active = false;
  stopped_by_watchdog = false;
  last_good_ms = 0;
  refused = 0;
  watchdog_stops = 0;
  announced_group = false;
  announced_not_finite = false;
  pending = false;
  motors_stop();
}

void command_handle(uint8_t group_mlx, const float controls[8], uint32_t now_ms) {
  // controls[2..7] are ignored, NaN or not: only the two in use can refuse a command
  if (!finite_f(controls[0]) || !finite_f(controls[1])) {
    ++refused;
    if (!announced_not_finite) status_post(EV_REFUSED_NOT_FINITE, 0);
    announced_not_finite = true;
    return;
  }
  if (group_mlx != BOARD_GROUP_MLX) {
    ++refused;
    if (!announced_group) status_post(EV_REFUSED_GROUP, group_mlx);
    announced_group = true;
    return;
  }
  announced_group = false;
  announced_not_finite = false;
  pending_a = controls[0];
  pending_b = controls[1];
  pending = true;
  last_good_ms = now_ms;
}

void command_update(uint32_t now_ms) {
  if (pending) {
    // Only the newest good command of the pass is applied: under a flood the
    // others would be overwritten within the same millisecond anyway.
    pending = false;
    motors_apply(pending_a, pending_b);
    if (stopped_by_watchdog) status_post(EV_COMMANDS_RESUMED, 0);
    stopped_by_watchdog = false;
    active = true;
    return;
  }
  if (active && (uint32_t)(now_ms - last_good_ms) >= COMMAND_TIMEOUT_MS) {
    motors_stop();
    active = false;
    stopped_by_watchdog = true;
    ++watchdog_stops;
    status_post(EV_WATCHDOG_STOP, 0);
  }
}

bool command_active() { return active; }
uint16_t command_refused() { return refused; }
uint16_t command_watchdog_stops() { return watchdog_stops; }
