// Board time: micros() extended to 64 bits (time_usec fields) and millis().
// clock_update() must run at least once per 71 minutes (the loop runs it each
// pass); it is not for interrupt context.
#pragma once

#include <stdint.h>

void clock_begin();
void clock_update();
uint64_t clock_now_us();  // as of the last clock_update()
