// STATUSTEXT events (status.h): the queue and the texts, all prefixed "Board: ",
// worded as the simulated board (sitl/protocol_board.py) words the same events.
#include "status.h"

#include <Arduino.h>
#include <string.h>

#include "config.h"

static const uint8_t QUEUE_LEN = 8;

static StatusEvent queue_event[QUEUE_LEN];
static uint8_t queue_arg[QUEUE_LEN];
static uint8_t queue_head;
static uint8_t queue_count;
static uint16_t dropped;

void status_begin() {
  queue_head = 0;
  queue_count = 0;
  dropped = 0;
}

void status_post(StatusEvent event, uint8_t arg) {
  if (queue_count == QUEUE_LEN) {
    ++dropped;
    return;
  }
  const uint8_t i = (uint8_t)((queue_head + queue_count) % QUEUE_LEN);
  queue_event[i] = event;
  queue_arg[i] = arg;
  ++queue_count;
}

bool status_peek(StatusEvent* event, uint8_t* arg) {
  if (queue_count == 0) return false;
  *event = queue_event[queue_head];
  *arg = queue_arg[queue_head];
  return true;
}

void status_pop() {
  if (queue_count == 0) return;
  queue_head = (uint8_t)((queue_head + 1) % QUEUE_LEN);
  --queue_count;
}

uint16_t status_dropped() { return dropped; }

// A tiny text builder: flash strings and small numbers, never past the field.
struct Text {
  char* out;
  uint8_t len;
  void add_P(const char* flash) {
    char c;
    while ((c = (char)pgm_read_byte(flash++)) != 0 && len < STATUS_TEXT_LEN) out[len++] = c;
  }
  void add_uint(uint16_t v) {
    char digits[5];
    uint8_t n = 0;
    do {
      digits[n++] = (char)('0' + v % 10);
      v /= 10;
    } while (v != 0 && n < sizeof digits);
    while (n > 0 && len < STATUS_TEXT_LEN) out[len++] = digits[--n];
  }
};

static const char T_BOARD[] PROGMEM = "Board: ";
static const char T_FIRMWARE[] PROGMEM = "firmware " ROVER_FIRMWARE_VERSION ", ";
static const char T_DIFFERENTIAL[] PROGMEM = "differential frame";
static const char T_ACKERMANN[] PROGMEM = "ackermann frame";
static const char T_RESET_WDT[] PROGMEM = "reset by watchdog";
static const char T_IMU[] PROGMEM = "IMU ";
static const char T_COMPASS[] PROGMEM = "compass ";
static const char T_NOT_ANSWERING[] PROGMEM = "not answering";
static const char T_ANSWERING[] PROGMEM = "answering again";
static const char T_GPS_LOST[] PROGMEM = "GPS lost";
static const char T_GPS_BACK[] PROGMEM = "GPS recovered";
static const char T_SONAR[] PROGMEM = "sonar ";
static const char T_STUCK[] PROGMEM = " echo stuck high";
static const char T_BACK[] PROGMEM = " echo back";
static const char T_WDT_STOP[] PROGMEM = "watchdog stop";
static const char T_RESUMED[] PROGMEM = "commands resumed";
static const char T_REFUSED_GROUP[] PROGMEM = "refused group ";
static const char T_FRAME_OPEN[] PROGMEM = " (frame ";
static const char T_DIFFERENTIAL_NAME[] PROGMEM = "differential)";
static const char T_ACKERMANN_NAME[] PROGMEM = "ackermann)";
static const char T_REFUSED_NAN[] PROGMEM = "refused command: NaN or infinite control";

uint8_t status_format(StatusEvent event, uint8_t arg, char text[STATUS_TEXT_LEN]) {
  memset(text, 0, STATUS_TEXT_LEN);
  Text t = {text, 0};
  t.add_P(T_BOARD);
  uint8_t severity = SEVERITY_INFO;
  switch (event) {
    case EV_STARTUP:
      t.add_P(T_FIRMWARE);
      t.add_P(BOARD_FRAME == 1 ? T_ACKERMANN : T_DIFFERENTIAL);
      break;
    case EV_RESET_BY_WATCHDOG:
      t.add_P(T_RESET_WDT);
      severity = SEVERITY_WARNING;
      break;
    case EV_IMU_LOST:
    case EV_IMU_BACK:
    case EV_MAG_LOST:
    case EV_MAG_BACK: {
      const bool imu = event == EV_IMU_LOST || event == EV_IMU_BACK;
      const bool lost = event == EV_IMU_LOST || event == EV_MAG_LOST;
      t.add_P(imu ? T_IMU : T_COMPASS);
      t.add_P(lost ? T_NOT_ANSWERING : T_ANSWERING);
      if (lost) severity = SEVERITY_WARNING;
      break;
    }
    case EV_GPS_LOST:
      t.add_P(T_GPS_LOST);
      severity = SEVERITY_WARNING;
      break;
    case EV_GPS_BACK:
      t.add_P(T_GPS_BACK);
      break;
    case EV_SONAR_STUCK:
    case EV_SONAR_BACK:
      t.add_P(T_SONAR);
      t.add_uint(arg);
      t.add_P(event == EV_SONAR_STUCK ? T_STUCK : T_BACK);
      if (event == EV_SONAR_STUCK) severity = SEVERITY_WARNING;
      break;
    case EV_WATCHDOG_STOP:
      t.add_P(T_WDT_STOP);
      severity = SEVERITY_WARNING;
      break;
    case EV_COMMANDS_RESUMED:
      t.add_P(T_RESUMED);
      break;
    case EV_REFUSED_GROUP:
      t.add_P(T_REFUSED_GROUP);
      t.add_uint(arg);
      t.add_P(T_FRAME_OPEN);
      t.add_P(BOARD_FRAME == 1 ? T_ACKERMANN_NAME : T_DIFFERENTIAL_NAME);
      severity = SEVERITY_WARNING;
      break;
    case EV_REFUSED_NOT_FINITE:
      t.add_P(T_REFUSED_NAN);
      severity = SEVERITY_WARNING;
      break;
  }
  return severity;
}
