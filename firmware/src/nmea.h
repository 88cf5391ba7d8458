// NMEA 0183 sentence parser for GGA and RMC (any talker: GP, GN, GL, ...),
// fed one character at a time. A sentence counts only with a correct "*hh"
// checksum; one with absurd values (latitude beyond +-90, longitude beyond
// +-180, minutes >= 60, HDOP <= 0, ...) is dropped. Pure: no I/O, no clock.
#pragma once

#include <stdint.h>

static const uint16_t NMEA_UNKNOWN_U16 = 0xFFFF;

struct NmeaGga {
  int32_t utc_cs;   // centiseconds into the UTC day, -1 unknown
  uint8_t quality;  // 0 no fix, 1 GPS, 2 DGPS, ...
  int32_t lat_e7;   // degE7, + north (0 without a fix)
  int32_t lon_e7;   // degE7, + east
  int32_t alt_mm;   // above mean sea level
  uint16_t hdop_e2;  // HDOP x 100 (UINT16_MAX without a fix)
  uint8_t satellites;  // 255 unknown
};

struct NmeaRmc {
  int32_t utc_cs;
  bool valid;           // status A
  uint16_t speed_cms;   // ground speed, NMEA_UNKNOWN_U16 unknown
  uint16_t course_cdeg;  // 0-35999, NMEA_UNKNOWN_U16 unknown
};

enum NmeaResult : uint8_t {
  NMEA_NONE,          // nothing complete yet
  NMEA_GGA,           // parser.gga holds it
  NMEA_RMC,           // parser.rmc holds it
  NMEA_OTHER,         // a good sentence of another kind
  NMEA_BAD_CHECKSUM,  // missing or wrong checksum, or too long
  NMEA_ABSURD,        // checksum fine, values not
};

static const uint8_t NMEA_MAX_LEN = 82;  // '$' to the checksum, the standard's limit

struct NmeaParser {
  char buf[NMEA_MAX_LEN + 1];
  uint8_t len;
  bool in_sentence;
  bool overlong;
  NmeaGga gga;
  NmeaRmc rmc;
};

void nmea_reset(NmeaParser* p);
NmeaResult nmea_feed(NmeaParser* p, char c);
