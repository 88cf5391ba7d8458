// MAVLink I/O (mavlink_io.h). The message-entry lookup (MAVLINK_GET_MSG_ENTRY)
// reads the generated flash tables of rover_msg_entries.h: full entries of
// the messages the board uses, CRC extras of all of common.xml. A frame whose
// id is in neither cannot be checked and is counted as corrupt.
#include "mavlink_io.h"

#include <Arduino.h>
#include <string.h>

#include "command.h"
#include "config.h"
#include "status.h"

#define MAVLINK_COMM_NUM_BUFFERS 1
#define MAVLINK_USE_CONVENIENCE_FUNCTIONS
#define MAVLINK_GET_MSG_ENTRY
#define MAVLINK_NO_SIGN_PACKET
#define MAVLINK_NO_SIGNATURE_CHECK

// MAVLink's CRC (CRC-16/MCRF4XX) is avr-libc's _crc_ccitt_update, a few
// instructions of assembly; the C version costs ~5 us a byte on the AVR.
#define HAVE_CRC_ACCUMULATE
#ifdef __AVR__
#include <util/crc16.h>
static inline void crc_accumulate(uint8_t data, uint16_t* crc_accum) {
  *crc_accum = _crc_ccitt_update(*crc_accum, data);
}
#else
static inline void crc_accumulate(uint8_t data, uint16_t* crc_accum) {
  uint8_t tmp = (uint8_t)(data ^ (uint8_t)(*crc_accum & 0xff));
  tmp = (uint8_t)(tmp ^ (uint8_t)(tmp << 4));
  *crc_accum = (uint16_t)((*crc_accum >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4));
}
#endif

#include "mavlink_types.h"

static void tx_start(uint16_t length);
static void tx_bytes(const uint8_t* bytes, uint16_t length);
static void tx_end();

#define MAVLINK_START_UART_SEND(chan, length) tx_start(length)
#define MAVLINK_SEND_UART_BYTES(chan, bytes, length) tx_bytes(bytes, length)
#define MAVLINK_END_UART_SEND(chan, length) tx_end()

mavlink_system_t mavlink_system = {BOARD_SYSTEM_ID, BOARD_COMPONENT_ID};
static inline const mavlink_msg_entry_t* mavlink_get_msg_entry(uint32_t msgid);

#include "common/mavlink.h"
#include "rover_msg_entries.h"

static mavlink_msg_entry_t entry;  // the one looked up last, copied out of flash

static inline const mavlink_msg_entry_t* mavlink_get_msg_entry(uint32_t msgid) {
  for (uint8_t i = 0; i < ROVER_MSG_ENTRY_COUNT; ++i) {
    memcpy_P(&entry, &rover_msg_entries[i], sizeof entry);
    if (entry.msgid == msgid) return &entry;
  }
  if (msgid > 0xFFFF) return NULL;
  uint16_t lo = 0;
  uint16_t hi = ROVER_CRC_EXTRA_COUNT;
  while (lo < hi) {
    const uint16_t mid = (uint16_t)((lo + hi) / 2);
    const uint16_t id = (uint16_t)(pgm_read_byte(&rover_crc_extras[3 * mid]) |
                                   (pgm_read_byte(&rover_crc_extras[3 * mid + 1]) << 8));
    if (id == msgid) {
      // Enough to check the frame; min/max 0: its payload is never decoded.
      memset(&entry, 0, sizeof entry);
      entry.msgid = msgid;
      entry.crc_extra = pgm_read_byte(&rover_crc_extras[3 * mid + 2]);
      return &entry;
    }
    if (id < msgid) {
      lo = (uint16_t)(mid + 1);
    } else {
      hi = mid;
    }
  }
  return NULL;
}

// The largest frame the board sends: WHEEL_DISTANCE, unsigned.
static const uint8_t TX_FRAME_MAX =
    MAVLINK_MSG_ID_WHEEL_DISTANCE_LEN + MAVLINK_NUM_NON_PAYLOAD_BYTES;
static_assert(MAVLINK_MSG_ID_STATUSTEXT_LEN + MAVLINK_NUM_NON_PAYLOAD_BYTES <= TX_FRAME_MAX,
              "frame buffer too small");

static uint8_t tx_buf[TX_FRAME_MAX];
static uint8_t tx_len;
static uint8_t tx_pos;
static bool tx_overflow;

static mavlink_message_t rx_msg;
static LinkCounters counters;
static uint32_t last_rx_ms;  // when the last byte was read

static void tx_start(uint16_t length) {
  tx_overflow = length > TX_FRAME_MAX || tx_len != tx_pos;
  tx_len = 0;
  tx_pos = 0;
}

static void tx_bytes(const uint8_t* bytes, uint16_t length) {
  if (tx_overflow) return;
  memcpy(tx_buf + tx_len, bytes, length);
  tx_len = (uint8_t)(tx_len + length);
}

static void tx_end() {
  if (tx_overflow) {
    ++counters.tx_dropped;
    tx_len = 0;
    tx_pos = 0;
  }
}

void link_begin() {
  memset(&counters, 0, sizeof counters);
  memset(mavlink_get_channel_status(MAVLINK_COMM_0), 0, sizeof(mavlink_status_t));
  tx_len = 0;
  tx_pos = 0;
  tx_overflow = false;
  last_rx_ms = millis();
}

bool link_idle() { return tx_pos == tx_len; }

void link_pump() {
  while (tx_pos < tx_len) {
    const int room = Serial.availableForWrite();
    if (room <= 0) return;
    uint8_t n = (uint8_t)(tx_len - tx_pos);
    if (room < n) n = (uint8_t)room;
    Serial.write(tx_buf + tx_pos, n);
    tx_pos = (uint8_t)(tx_pos + n);
  }
  tx_len = 0;
  tx_pos = 0;
}

const LinkCounters& link_counters() { return counters; }

static void handle_set_actuator_control_target(const mavlink_message_t* msg, uint32_t now_ms) {
  mavlink_set_actuator_control_target_t cmd;
  mavlink_msg_set_actuator_control_target_decode(msg, &cmd);
  const bool to_us = (cmd.target_system == 0 || cmd.target_system == BOARD_SYSTEM_ID) &&
                     (cmd.target_component == 0 || cmd.target_component == BOARD_COMPONENT_ID);
  if (!to_us) return;
  command_handle(cmd.group_mlx, cmd.controls, now_ms);
}

static void handle(const mavlink_message_t* msg, uint32_t now_ms) {
  if (msg->magic == MAVLINK_STX_MAVLINK1) return;  // MAVLink 1: ignored
  ++counters.frames;
  switch (msg->msgid) {
    case MAVLINK_MSG_ID_HEARTBEAT:
      break;  // the companion's: nothing to do (it does not feed the watchdog)
    case MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
      handle_set_actuator_control_target(msg, now_ms);
      break;
    default:
      ++counters.unhandled;
      break;
  }
}

void link_poll(uint32_t now_ms) {
  mavlink_status_t* status = mavlink_get_channel_status(MAVLINK_COMM_0);
  const bool in_frame = status->parse_state != MAVLINK_PARSE_STATE_UNINIT &&
                        status->parse_state != MAVLINK_PARSE_STATE_IDLE;
  if (in_frame && (uint32_t)(now_ms - last_rx_ms) >= LINK_RX_GAP_MS) {
    status->parse_state = MAVLINK_PARSE_STATE_IDLE;  // cut short
    ++counters.errors_comm;
  }
  for (uint8_t n = 0; n < LINK_RX_BYTES_PER_LOOP; ++n) {
    const int got = Serial.read();
    if (got < 0) break;
    last_rx_ms = now_ms;
    const uint8_t c = (uint8_t)got;
    mavlink_status_t seen;
    const uint8_t result = mavlink_frame_char_buffer(&rx_msg, status, c, NULL, &seen);
    // parse errors of this byte: unknown header flags, an oversized length
    counters.errors_comm = (uint16_t)(counters.errors_comm + seen.packet_rx_drop_count);
    if (result == MAVLINK_FRAMING_BAD_CRC || result == MAVLINK_FRAMING_BAD_SIGNATURE) {
      ++counters.errors_comm;
    } else if (result == MAVLINK_FRAMING_OK) {
      handle(&rx_msg, now_ms);
    }
  }
}

// ---- sending -------------------------------------------------------------------

static const mavlink_channel_t CHAN = MAVLINK_COMM_0;

// Each message is filled as its struct, zeroed first: a later pymavlink that
// adds extension fields leaves them 0 (and the frame truncates them away).
#define ZEROED(type, name) \
  type name;               \
  memset(&name, 0, sizeof name)

void link_send_heartbeat(uint8_t system_status) {
  ZEROED(mavlink_heartbeat_t, m);
  m.type = MAV_TYPE_ONBOARD_CONTROLLER;
  m.autopilot = MAV_AUTOPILOT_INVALID;
  m.base_mode = 0;
  m.custom_mode = BOARD_FRAME;
  m.system_status = system_status;
  m.mavlink_version = 3;
  mavlink_msg_heartbeat_send_struct(CHAN, &m);
}

void link_send_scaled_imu(const ImuSample& s) {
  ZEROED(mavlink_scaled_imu_t, m);
  m.time_boot_ms = s.time_ms;
  m.xacc = s.accel_mg[0];
  m.yacc = s.accel_mg[1];
  m.zacc = s.accel_mg[2];
  m.xgyro = s.gyro_mradps[0];
  m.ygyro = s.gyro_mradps[1];
  m.zgyro = s.gyro_mradps[2];
  m.xmag = s.mag_mgauss[0];
  m.ymag = s.mag_mgauss[1];
  m.zmag = s.mag_mgauss[2];
  m.temperature = s.temperature_cdeg;
  mavlink_msg_scaled_imu_send_struct(CHAN, &m);
}

void link_send_attitude(uint32_t time_ms, float yaw_rad, float yawspeed_radps) {
  ZEROED(mavlink_attitude_t, m);
  m.time_boot_ms = time_ms;
  m.yaw = yaw_rad;
  m.yawspeed = yawspeed_radps;
  mavlink_msg_attitude_send_struct(CHAN, &m);
}

void link_send_gps(const GpsReport& r) {
  ZEROED(mavlink_gps_raw_int_t, m);
  m.time_usec = r.time_usec;
  m.fix_type = r.fix_type;
  m.lat = r.lat_e7;
  m.lon = r.lon_e7;
  m.alt = r.alt_mm;
  m.eph = r.eph;
  m.epv = 0xFFFF;
  m.vel = r.vel_cms;
  m.cog = r.cog_cdeg;
  m.satellites_visible = r.satellites;
  mavlink_msg_gps_raw_int_send_struct(CHAN, &m);
}

void link_double_words(float value, uint32_t* low, uint32_t* high) {
  uint32_t f;
  memcpy(&f, &value, sizeof f);
  const uint32_t sign = f & 0x80000000UL;
  uint32_t exponent = (f >> 23) & 0xFF;
  uint32_t mantissa = f & 0x7FFFFFUL;
  if (exponent == 0) {
    if (mantissa == 0) {  // +-0
      *low = 0;
      *high = sign;
      return;
    }
    // A subnormal float: normalised (every float is exact as a double). Its
    // exponent is that of 2^-126, one less per shift; rebiased below.
    int16_t e = 1;
    while (!(mantissa & 0x800000UL)) {
      mantissa <<= 1;
      --e;
    }
    mantissa &= 0x7FFFFFUL;
    *high = sign | ((uint32_t)(e + (1023 - 127)) << 20) | (mantissa >> 3);
    *low = mantissa << 29;
    return;
  }
  // rebias 127 -> 1023; all ones (inf, NaN) stays all ones
  const uint32_t e = exponent == 0xFF ? 0x7FFUL : exponent + (1023 - 127);
  *high = sign | (e << 20) | (mantissa >> 3);
  *low = mantissa << 29;
}

// The wire is little endian, as the AVR and the host are (the MAVLink C
// library copies fields the same way when MAVLINK_NEED_BYTE_SWAP is off).
static_assert(!MAVLINK_NEED_BYTE_SWAP, "a big-endian target needs byte swaps here");

static void put_double(char* p, float value) {
  uint32_t low;
  uint32_t high;
  link_double_words(value, &low, &high);
  memcpy(p, &low, 4);
  memcpy(p + 4, &high, 4);
}

void link_send_wheel_distance(uint64_t time_usec, float left_m, float right_m) {
  // Wire order: time_usec (0), distance[16] (8, doubles), count (136).
  char payload[MAVLINK_MSG_ID_WHEEL_DISTANCE_LEN];
  memset(payload, 0, sizeof payload);
  memcpy(payload, &time_usec, 8);
  put_double(payload + 8, left_m);
  put_double(payload + 16, right_m);
  payload[136] = 2;
  _mav_finalize_message_chan_send(CHAN, MAVLINK_MSG_ID_WHEEL_DISTANCE, payload,
                                  MAVLINK_MSG_ID_WHEEL_DISTANCE_MIN_LEN,
                                  MAVLINK_MSG_ID_WHEEL_DISTANCE_LEN,
                                  MAVLINK_MSG_ID_WHEEL_DISTANCE_CRC);
}

void link_send_distance(const SonarReading& r) {
  ZEROED(mavlink_distance_sensor_t, m);
  m.time_boot_ms = r.time_ms;
  m.min_distance = SONAR_MIN_CM;
  m.max_distance = SONAR_MAX_CM;
  m.current_distance = r.distance_cm;
  m.type = MAV_DISTANCE_SENSOR_ULTRASOUND;
  m.id = r.id;
  m.orientation = r.orientation;
  m.covariance = 255;
  mavlink_msg_distance_sensor_send_struct(CHAN, &m);
}

void link_send_sys_status(const SysStatusReport& r) {
  ZEROED(mavlink_sys_status_t, m);
  m.onboard_control_sensors_present = r.present;
  m.onboard_control_sensors_enabled = r.enabled;
  m.onboard_control_sensors_health = r.health;
  m.load = r.load;
  m.voltage_battery = r.voltage_mv;
  m.current_battery = r.current_ca;
  m.battery_remaining = -1;
  m.errors_comm = r.errors_comm;
  m.errors_count1 = r.errors_count[0];
  m.errors_count2 = r.errors_count[1];
  m.errors_count3 = r.errors_count[2];
  m.errors_count4 = r.errors_count[3];
  mavlink_msg_sys_status_send_struct(CHAN, &m);
}

void link_send_battery(uint16_t voltage_mv, int16_t current_ca) {
  ZEROED(mavlink_battery_status_t, m);
  m.id = 0;
  m.battery_function = MAV_BATTERY_FUNCTION_UNKNOWN;
  m.type = MAV_BATTERY_TYPE_UNKNOWN;
  m.temperature = INT16_MAX;
  for (uint8_t i = 0; i < 10; ++i) m.voltages[i] = 0xFFFF;
  m.voltages[0] = voltage_mv;
  m.current_battery = current_ca;
  m.current_consumed = -1;
  m.energy_consumed = -1;
  m.battery_remaining = -1;
  mavlink_msg_battery_status_send_struct(CHAN, &m);
}

void link_send_servo_output(uint32_t time_usec, uint16_t servo1_us, uint16_t servo3_us) {
  ZEROED(mavlink_servo_output_raw_t, m);
  m.time_usec = time_usec;
  m.servo1_raw = servo1_us;
  m.servo3_raw = servo3_us;
  mavlink_msg_servo_output_raw_send_struct(CHAN, &m);
}

static_assert(STATUS_TEXT_LEN == MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN, "STATUSTEXT text length");

void link_send_statustext(uint8_t severity, const char* text) {
  ZEROED(mavlink_statustext_t, m);
  m.severity = severity;
  memcpy(m.text, text, sizeof m.text);
  mavlink_msg_statustext_send_struct(CHAN, &m);
}
