// MAVLink I/O on UART0, the only code that includes the generated MAVLink
// headers: parses what arrives (mavlink_frame_char_buffer, the byte parser
// behind mavlink_parse_char) and hands the board's commands to command.h;
// encodes the board's messages into one frame buffer that is drained into the
// UART only as fast as availableForWrite() allows, never blocking.
#pragma once

#include <stdint.h>

#include "gps.h"
#include "imu.h"
#include "sonar.h"

struct LinkCounters {
  uint16_t errors_comm;  // bad CRC, unknown CRC extra, cut short, bad header flags
  uint16_t unhandled;    // good frames of messages the board does not handle
  uint16_t frames;       // good frames received
  uint16_t tx_dropped;   // frames that did not fit the frame buffer (none should)
};

struct SysStatusReport {
  uint32_t present;
  uint32_t enabled;
  uint32_t health;
  uint16_t load;  // per mille
  uint16_t voltage_mv;
  int16_t current_ca;
  uint16_t errors_comm;
  uint16_t errors_count[4];
};

void link_begin();
void link_poll(uint32_t now_ms);  // at most LINK_RX_BYTES_PER_LOOP bytes
void link_pump();                 // frame buffer -> UART, as room allows
bool link_idle();                 // the frame buffer is empty: a new frame may be sent
const LinkCounters& link_counters();

// Each encodes one frame into the frame buffer; call only when link_idle().
void link_send_heartbeat(uint8_t system_status);
void link_send_scaled_imu(const ImuSample& s);
void link_send_attitude(uint32_t time_ms, float yaw_rad, float yawspeed_radps);
void link_send_gps(const GpsReport& r);
void link_send_wheel_distance(uint64_t time_usec, float left_m, float right_m);
void link_send_distance(const SonarReading& r);
void link_send_sys_status(const SysStatusReport& r);
void link_send_battery(uint16_t voltage_mv, int16_t current_ca);
void link_send_servo_output(uint32_t time_usec, uint16_t servo1_us, uint16_t servo3_us);
void link_send_statustext(uint8_t severity, const char* text);  // STATUS_TEXT_LEN chars

// The IEEE 754 binary64 bits of a float, as two 32-bit words (double is 32
// bits on the AVR, so WHEEL_DISTANCE's doubles are built by hand, and 64-bit
// shifts are slow there).
void link_double_words(float value, uint32_t* low, uint32_t* high);
