// host_api.h's probes: firmware modules called directly, for the unit tests
// of the filter, the NMEA parser, the sonar schedule and the double encoding.
#include "host_api.h"
#include "mavlink_io.h"
#include "nmea.h"
#include "sonar.h"
#include "yaw_kalman.h"

extern "C" {

void host_kalman_run(int wrap, float start_angle, int n, const float* angle, const float* rate,
                     const float* dt, float* out_angle, float* out_bias, float* out_rate) {
  YawKalman kf(wrap != 0);
  kf.set_angle(start_angle);
  for (int i = 0; i < n; ++i) {
    out_angle[i] = kf.update(angle[i], rate[i], dt[i]);
    out_bias[i] = kf.bias_degps();
    out_rate[i] = kf.rate_degps();
  }
}

float host_wrap_deg(float x) { return wrap_deg(x); }

uint64_t host_double_bits(float x) {
  uint32_t low;
  uint32_t high;
  link_double_words(x, &low, &high);
  return ((uint64_t)high << 32) | low;
}

int host_nmea_parse(const char* sentence, int32_t* out) {
  static NmeaParser parser;
  nmea_reset(&parser);
  NmeaResult result = NMEA_NONE;
  for (const char* c = sentence; *c != 0; ++c) {
    const NmeaResult r = nmea_feed(&parser, *c);
    if (r != NMEA_NONE) result = r;
  }
  for (int i = 0; i < 10; ++i) out[i] = 0;
  if (result == NMEA_GGA) {
    const NmeaGga& g = parser.gga;
    out[0] = g.quality;
    out[1] = g.lat_e7;
    out[2] = g.lon_e7;
    out[3] = g.alt_mm;
    out[4] = g.hdop_e2;
    out[5] = g.satellites;
    out[6] = g.utc_cs;
  } else if (result == NMEA_RMC) {
    const NmeaRmc& r = parser.rmc;
    out[0] = r.valid;
    out[7] = r.speed_cms;
    out[8] = r.course_cdeg;
    out[6] = r.utc_cs;
  }
  return result;
}

uint8_t host_sonar_slot_count(void) { return sonar_slot_count(); }
uint8_t host_sonar_slot_members(uint8_t slot) { return sonar_slot_members(slot); }

}  // extern "C"
