// The two quadrature wheel encoders: channel A of each on an external
// interrupt (left A pin 2 = INT4, right A pin 3 = INT5), counted on A's rising
// edge, +1 when B is low there (forward), -1 when B is high.
#pragma once

#include <stdint.h>

void encoders_begin();
void encoders_read(int32_t* left_ticks, int32_t* right_ticks);  // since start-up
