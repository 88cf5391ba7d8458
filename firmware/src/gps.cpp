// GPS reports and health (gps.h).
#include "gps.h"

#include <Arduino.h>
#include <string.h>

#include "clock.h"
#include "config.h"
#include "nmea.h"
#include "status.h"

// An RMC is of the same epoch as a GGA when their UTC times agree, or, when
// a receiver leaves the time out, when it came within this long.
static const uint16_t RMC_MAX_AGE_MS = 1000;

static NmeaParser parser;
static GpsReport report;
static bool report_pending;
static bool healthy;
static bool heard;  // a good sentence has come since start-up
static uint32_t last_fix_ms;
static uint32_t last_report_ms;
static uint32_t rmc_ms;
static bool have_rmc;
static uint16_t dropped;

void gps_begin(uint32_t now_ms) {
  nmea_reset(&parser);
  memset(&report, 0, sizeof report);
  report_pending = false;
  healthy = false;
  heard = false;
  last_fix_ms = now_ms;
  last_report_ms = now_ms;
  have_rmc = false;
  dropped = 0;
}

static void no_fix_report(GpsReport* r, uint8_t fix_type) {
  memset(r, 0, sizeof *r);
  r->time_usec = clock_now_us();
  r->fix_type = fix_type;
  r->eph = 0xFFFF;
  r->vel_cms = 0xFFFF;
  r->cog_cdeg = 0xFFFF;
  r->satellites = 255;
}

static void on_gga(const NmeaGga& g, uint32_t now_ms) {
  GpsReport r;
  no_fix_report(&r, 1);
  r.satellites = g.satellites;
  if (g.quality > 0) {
    r.fix_type = 3;
    r.lat_e7 = g.lat_e7;
    r.lon_e7 = g.lon_e7;
    r.alt_mm = g.alt_mm;
    r.eph = g.hdop_e2;
    const NmeaRmc& m = parser.rmc;
    const bool same_epoch = m.utc_cs >= 0 && g.utc_cs >= 0
                                ? m.utc_cs == g.utc_cs
                                : (uint32_t)(now_ms - rmc_ms) <= RMC_MAX_AGE_MS;
    if (have_rmc && m.valid && same_epoch) {
      r.vel_cms = m.speed_cms;
      r.cog_cdeg = m.course_cdeg;
    }
    last_fix_ms = now_ms;
    if (!healthy) status_post(EV_GPS_BACK, 0);
    healthy = true;
  }
  report = r;
  report_pending = true;
  last_report_ms = now_ms;
}

void gps_poll(uint32_t now_ms) {
  // At most one complete sentence per pass: parsing one costs about a
  // millisecond on the AVR, and the UART's buffer holds the rest meanwhile.
  bool parsed = false;
  for (uint8_t n = 0; n < GPS_RX_BYTES_PER_LOOP && !parsed && Serial1.available() > 0; ++n) {
    const NmeaResult result = nmea_feed(&parser, (char)Serial1.read());
    parsed = result != NMEA_NONE;
    switch (result) {
      case NMEA_GGA:
        heard = true;
        on_gga(parser.gga, now_ms);
        break;
      case NMEA_RMC:
        heard = true;
        have_rmc = true;
        rmc_ms = now_ms;
        break;
      case NMEA_OTHER:
        heard = true;
        break;
      case NMEA_BAD_CHECKSUM:
      case NMEA_ABSURD:
        ++dropped;
        break;
      case NMEA_NONE:
        break;
    }
  }
  if (healthy && (uint32_t)(now_ms - last_fix_ms) >= GPS_TIMEOUT_MS) {
    healthy = false;
    status_post(EV_GPS_LOST, 0);
  }
  if (!healthy && (uint32_t)(now_ms - last_report_ms) >= GPS_NOFIX_PERIOD_MS) {
    no_fix_report(&report, heard ? 1 : 0);
    report_pending = true;
    last_report_ms = now_ms;
  }
}

bool gps_take_report(GpsReport* out) {
  if (!report_pending) return false;
  *out = report;
  report_pending = false;
  return true;
}

bool gps_healthy() { return healthy; }
uint16_t gps_dropped_sentences() { return dropped; }
