// The NMEA GGA/RMC parser (nmea.h). Numbers are read as fixed point integers
// (degE7 and mm come out exact), never through floats or strtod.
#include "nmea.h"

#include <string.h>

static const uint8_t MAX_FIELDS = 20;

struct Field {
  const char* s;
  uint8_t len;
};

void nmea_reset(NmeaParser* p) { memset(p, 0, sizeof *p); }

static int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  return -1;
}

// "[-]digits[.digits]" as an integer scaled by 10^decimals (extra decimals
// cut). False for an empty, malformed or too large (> 2e9 after scaling) field.
static bool parse_fixed(Field f, uint8_t decimals, int32_t* out) {
  uint8_t i = 0;
  bool negative = false;
  if (i < f.len && f.s[i] == '-') {
    negative = true;
    ++i;
  }
  uint32_t value = 0;
  bool digits = false;
  bool point = false;
  uint8_t frac = 0;
  for (; i < f.len; ++i) {
    const char c = f.s[i];
    if (c == '.' && !point) {
      point = true;
      continue;
    }
    if (c < '0' || c > '9') return false;
    digits = true;
    if (point) {
      if (frac == decimals) continue;
      ++frac;
    }
    if (value > 200000000UL) return false;
    value = value * 10 + (uint32_t)(c - '0');
  }
  if (!digits) return false;
  for (; frac < decimals; ++frac) {
    if (value > 200000000UL) return false;
    value *= 10;
  }
  *out = negative ? -(int32_t)value : (int32_t)value;
  return true;
}

static bool parse_uint(Field f, uint32_t max, uint32_t* out) {
  int32_t v;
  if (!parse_fixed(f, 0, &v) || v < 0 || (uint32_t)v > max) return false;
  for (uint8_t i = 0; i < f.len; ++i) {
    if (f.s[i] == '.' || f.s[i] == '-') return false;
  }
  *out = (uint32_t)v;
  return true;
}

// "ddmm.mmmm" / "dddmm.mmmm" with its hemisphere letter, as degE7 (minutes
// read to six decimals, exactly; more are cut). Few divisions: each 32-bit
// one costs ~40 us on the AVR.
static bool parse_angle(Field value, Field hemi, char plus, char minus, uint32_t max_deg,
                        int32_t* out) {
  if (hemi.len != 1 || (hemi.s[0] != plus && hemi.s[0] != minus)) return false;
  int32_t check;
  if (!parse_fixed(value, 0, &check) || check < 0 || value.s[0] == '-') return false;
  uint32_t whole = 0;  // ddmm
  uint32_t frac_e6 = 0;
  uint8_t frac_digits = 0;
  bool point = false;
  for (uint8_t i = 0; i < value.len; ++i) {
    const char c = value.s[i];
    if (c == '.') {
      point = true;
    } else if (!point) {
      whole = whole * 10 + (uint32_t)(c - '0');
      if (whole > 99999UL) return false;
    } else if (frac_digits < 6) {
      frac_e6 = frac_e6 * 10 + (uint32_t)(c - '0');
      ++frac_digits;
    }
  }
  for (; frac_digits < 6; ++frac_digits) frac_e6 *= 10;
  const uint32_t deg = whole / 100;
  const uint32_t minutes = whole - deg * 100;
  if (minutes >= 60 || deg > max_deg) return false;
  const uint32_t min_e6 = minutes * 1000000UL + frac_e6;
  // degE7 = deg x 1e7 + minutes x 1e7 / 60 = deg x 1e7 + min_e6 / 6, rounded half up
  const uint32_t e7 = deg * 10000000UL + (min_e6 + 3) / 6;
  if (e7 > max_deg * 10000000UL) return false;
  *out = hemi.s[0] == minus ? -(int32_t)e7 : (int32_t)e7;
  return true;
}

// "hhmmss[.ss]" as centiseconds of the day; -1 when empty, false when malformed.
static bool parse_time(Field f, int32_t* out) {
  if (f.len == 0) {
    *out = -1;
    return true;
  }
  int32_t v;
  if (f.len < 6 || !parse_fixed(f, 2, &v) || v < 0) return false;
  const int32_t hh = v / 1000000;
  const int32_t rest = v - hh * 1000000;
  const int32_t mm = rest / 10000;
  const int32_t ss = rest - mm * 10000;  // seconds x 100
  if (hh > 23 || mm > 59 || ss >= 6100) return false;
  *out = (hh * 3600 + mm * 60) * 100 + ss;
  return true;
}

static bool is(Field f, const char* type) {
  // the address field: two talker letters and the sentence type
  return f.len == 5 && memcmp(f.s + 2, type, 3) == 0;
}

static NmeaResult parse_gga(NmeaParser* p, const Field* f, uint8_t n) {
  if (n < 10) return NMEA_ABSURD;
  NmeaGga g;
  memset(&g, 0, sizeof g);
  g.hdop_e2 = NMEA_UNKNOWN_U16;
  g.satellites = 255;
  uint32_t quality;
  if (!parse_time(f[1], &g.utc_cs) || !parse_uint(f[6], 9, &quality)) return NMEA_ABSURD;
  g.quality = (uint8_t)quality;
  uint32_t sats;
  if (f[7].len > 0) {
    if (!parse_uint(f[7], 99, &sats)) return NMEA_ABSURD;
    g.satellites = (uint8_t)sats;
  }
  if (g.quality > 0) {
    int32_t hdop;
    int32_t alt;
    if (!parse_angle(f[2], f[3], 'N', 'S', 90, &g.lat_e7) ||
        !parse_angle(f[4], f[5], 'E', 'W', 180, &g.lon_e7) || !parse_fixed(f[8], 2, &hdop) ||
        hdop <= 0 || !parse_fixed(f[9], 3, &alt) || alt < -1000000L || alt > 100000000L) {
      return NMEA_ABSURD;
    }
    g.hdop_e2 = hdop >= 65535 ? 65534 : (uint16_t)hdop;
    g.alt_mm = alt;
  }
  p->gga = g;
  return NMEA_GGA;
}

static NmeaResult parse_rmc(NmeaParser* p, const Field* f, uint8_t n) {
  if (n < 9) return NMEA_ABSURD;
  NmeaRmc r;
  r.speed_cms = NMEA_UNKNOWN_U16;
  r.course_cdeg = NMEA_UNKNOWN_U16;
  if (!parse_time(f[1], &r.utc_cs) || f[2].len != 1) return NMEA_ABSURD;
  r.valid = f[2].s[0] == 'A';
  if (r.valid) {
    int32_t lat;
    int32_t lon;
    if (!parse_angle(f[3], f[4], 'N', 'S', 90, &lat) ||
        !parse_angle(f[5], f[6], 'E', 'W', 180, &lon)) {
      return NMEA_ABSURD;
    }
    int32_t knots_e3;
    if (f[7].len > 0) {
      // 1 knot = 51.4444 cm/s; beyond 1000 knots is no rover
      if (!parse_fixed(f[7], 3, &knots_e3) || knots_e3 < 0 || knots_e3 > 1000000L) {
        return NMEA_ABSURD;
      }
      r.speed_cms = (uint16_t)((float)knots_e3 * 0.0514444f + 0.5f);
    }
    int32_t course_e2;
    if (f[8].len > 0) {
      if (!parse_fixed(f[8], 2, &course_e2) || course_e2 < 0 || course_e2 > 36000) {
        return NMEA_ABSURD;
      }
      r.course_cdeg = (uint16_t)(course_e2 == 36000 ? 0 : course_e2);
    }
  }
  p->rmc = r;
  return NMEA_RMC;
}

static NmeaResult finish(NmeaParser* p) {
  // buf holds "$...*hh" (without CR LF)
  const uint8_t len = p->len;
  if (len < 4 || p->buf[len - 3] != '*') return NMEA_BAD_CHECKSUM;
  const int hi = hex_value(p->buf[len - 2]);
  const int lo = hex_value(p->buf[len - 1]);
  if (hi < 0 || lo < 0) return NMEA_BAD_CHECKSUM;
  uint8_t sum = 0;
  for (uint8_t i = 1; i < len - 3; ++i) sum ^= (uint8_t)p->buf[i];
  if (sum != (uint8_t)(hi * 16 + lo)) return NMEA_BAD_CHECKSUM;

  Field fields[MAX_FIELDS];
  uint8_t n = 0;
  const char* start = p->buf + 1;
  const char* end = p->buf + len - 3;
  for (const char* c = start;; ++c) {
    if (c == end || *c == ',') {
      if (n == MAX_FIELDS) return NMEA_ABSURD;
      fields[n].s = start;
      fields[n].len = (uint8_t)(c - start);
      ++n;
      start = c + 1;
      if (c == end) break;
    }
  }
  if (is(fields[0], "GGA")) return parse_gga(p, fields, n);
  if (is(fields[0], "RMC")) return parse_rmc(p, fields, n);
  return NMEA_OTHER;
}

NmeaResult nmea_feed(NmeaParser* p, char c) {
  if (c == '$') {
    // a new sentence; an unfinished one before it is lost (and counted)
    const bool cut = p->in_sentence;
    p->in_sentence = true;
    p->overlong = false;
    p->len = 0;
    p->buf[p->len++] = c;
    return cut ? NMEA_BAD_CHECKSUM : NMEA_NONE;
  }
  if (!p->in_sentence) return NMEA_NONE;
  if (c == '\r' || c == '\n') {
    p->in_sentence = false;
    if (p->overlong) return NMEA_BAD_CHECKSUM;
    p->buf[p->len] = 0;
    return finish(p);
  }
  if (p->len >= NMEA_MAX_LEN) {
    p->overlong = true;
    return NMEA_NONE;
  }
  p->buf[p->len++] = c;
  return NMEA_NONE;
}
