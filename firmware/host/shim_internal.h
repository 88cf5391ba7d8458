// Between the shim (shim.cpp) and the host stubs of firmware hardware files
// (hw_host.cpp): the clock, and the pin-change interrupt of A8-A15.
#pragma once

#include <stdint.h>

uint64_t shim_now_us();
// PCINT2: `handler` runs when a pin A8 + i with bit i of `mask` changes level.
void shim_pcint2(uint8_t mask, bool enabled, void (*handler)());
uint8_t shim_port_k();  // bit i = level of A8 + i
void shim_reset_hw();   // hw_host.cpp's registers back to power-on
