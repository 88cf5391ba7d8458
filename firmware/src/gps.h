// The GPS on UART1: reads NMEA (nmea.h), makes one GPS_RAW_INT report per
// good GGA (speed and course from the RMC of the same epoch), keeps the GPS
// health (no fix for GPS_TIMEOUT_MS: unhealthy, announced) and, while there is
// no fix and no GGA says so, reports "no fix" once per GPS_NOFIX_PERIOD_MS.
#pragma once

#include <stdint.h>

struct GpsReport {
  uint64_t time_usec;  // board time the fix arrived
  uint8_t fix_type;    // 0 no GPS, 1 no fix, 3 3D
  int32_t lat_e7;
  int32_t lon_e7;
  int32_t alt_mm;
  uint16_t eph;  // HDOP x 100, UINT16_MAX unknown
  uint16_t vel_cms;   // UINT16_MAX unknown
  uint16_t cog_cdeg;  // UINT16_MAX unknown
  uint8_t satellites;  // 255 unknown
};

void gps_begin(uint32_t now_ms);
void gps_poll(uint32_t now_ms);
bool gps_take_report(GpsReport* out);  // the newest report not yet sent
bool gps_healthy();
uint16_t gps_dropped_sentences();  // bad checksum or absurd
