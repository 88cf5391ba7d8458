// The companion's actuator commands and the 0.5 s motor watchdog: checks a
// SET_ACTUATOR_CONTROL_TARGET addressed to the board (its frame's group,
// controls[0] and [1] finite; controls[2..7] are ignored), applies the newest
// good one at the end of the same loop pass (command_update), and stops the
// motors when no good one has come
// for COMMAND_TIMEOUT_MS, whatever else arrives. Refusals and stops are
// counted and announced (status.h).
#pragma once

#include <stdint.h>

void command_begin();  // motors stopped until the first good command
void command_handle(uint8_t group_mlx, const float controls[8], uint32_t now_ms);
void command_update(uint32_t now_ms);  // applies, or the watchdog; every loop, after link_poll
bool command_active();                 // obeying (false: before the first, or stopped)
uint16_t command_refused();            // SYS_STATUS errors_count2
uint16_t command_watchdog_stops();     // SYS_STATUS errors_count3
