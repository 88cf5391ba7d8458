// The board's STATUSTEXT events: a small queue of (event, argument) pairs,
// posted by the modules when something happens and turned into text only when
// the telemetry sends it (the texts live in flash). A full queue drops the new
// event and counts it.
#pragma once

#include <stdint.h>

enum StatusEvent : uint8_t {
  EV_STARTUP,
  EV_RESET_BY_WATCHDOG,
  EV_IMU_LOST,
  EV_IMU_BACK,
  EV_MAG_LOST,
  EV_MAG_BACK,
  EV_GPS_LOST,
  EV_GPS_BACK,
  EV_SONAR_STUCK,  // arg: sonar index
  EV_SONAR_BACK,   // arg: sonar index
  EV_WATCHDOG_STOP,
  EV_COMMANDS_RESUMED,
  EV_REFUSED_GROUP,  // arg: the group_mlx refused
  EV_REFUSED_NOT_FINITE,
};

// MAV_SEVERITY values used here.
static const uint8_t SEVERITY_WARNING = 4;
static const uint8_t SEVERITY_INFO = 6;

static const uint8_t STATUS_TEXT_LEN = 50;  // STATUSTEXT.text, no NUL needed when full

void status_begin();
void status_post(StatusEvent event, uint8_t arg);
// The oldest event, if any; status_pop() removes it once sent.
bool status_peek(StatusEvent* event, uint8_t* arg);
void status_pop();
uint16_t status_dropped();
// Writes the event's text (NUL-padded to STATUS_TEXT_LEN) and returns its severity.
uint8_t status_format(StatusEvent event, uint8_t arg, char text[STATUS_TEXT_LEN]);
