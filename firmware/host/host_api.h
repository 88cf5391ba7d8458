// The C API of the host library (librover_host_*.so) that the Python tests
// load with ctypes: a virtual clock the test steps, pins the test drives (with
// the interrupts they would raise), UART wires at their baud rates, fake I2C
// devices, ADC values, the hw.h register stub, and a few probes into firmware
// modules. Nothing here runs by itself: time moves only when the test (or the
// firmware, through delayMicroseconds and bus transfers) moves it.
#pragma once

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

// ---- board ---------------------------------------------------------------------
// Power-on: clock at start_us, pins low, UARTs empty, both I2C devices
// present, ADCs 0, sonar models off. The firmware's own state is reset by
// setup() (load a fresh copy of the library for a clean board).
void host_reset(uint64_t start_us);
void host_setup(void);
void host_loop(void);
// loop() every period_us for duration_us (a loop longer than the period
// delays the next one).
void host_run(uint64_t duration_us, uint32_t period_us);
void host_advance_us(uint64_t us);  // time passes, no loop runs
uint64_t host_now_us(void);
uint32_t host_loops(void);

// ---- UARTs (0: Serial, the companion link; 1: Serial1, the GPS) -------------------
// Bytes put on the wire towards the board, arriving one byte time apart after
// whatever is already on the wire; a full receive buffer drops (and counts).
void host_serial_feed(int port, const uint8_t* data, size_t count);
// Bytes the board has finished sending, oldest first.
size_t host_serial_take(int port, uint8_t* out, size_t max);
uint32_t host_serial_baud(int port);
uint32_t host_serial_rx_overflows(int port);
uint32_t host_serial_blocked_writes(int port);  // writes that would have blocked
size_t host_serial_wire_pending(int port);      // bytes still on the wire in

// ---- pins ------------------------------------------------------------------------
void host_pin_set(int pin, int level);  // drive an input now (interrupts fire)
void host_pin_schedule(int pin, int level, uint64_t at_us);
int host_pin_get(int pin);   // what the pin reads (an output's level)
int host_pin_mode(int pin);  // -1 never set
// Level changes the firmware made with digitalWrite, oldest first.
size_t host_pin_log_take(uint64_t* time_us, uint8_t* pin, uint8_t* level, size_t max);

// ---- HC-SR04 models (sonar i: trigger pin 30 + i, echo pin A8 + i) ----------------------
// mode 0: off (the echo line stays low), 1: an echo of width_us after each
// trigger pulse of at least 10 us, 2: the echo line stuck high.
void host_sonar_set(int index, int mode, uint32_t width_us);
uint32_t host_sonar_triggers(int index);       // good (>= 10 us) pulses seen
uint32_t host_sonar_short_triggers(int index);  // pulses under 10 us

// ---- I2C --------------------------------------------------------------------------
void host_i2c_present(int address, int present);
void host_i2c_stall_us(uint32_t us);  // extra time every transfer takes (clock stretching)
uint8_t host_i2c_reg(int address, int reg);
uint32_t host_i2c_transfers(int address);  // addressed to it, answered or not
uint32_t host_i2c_clock_hz(void);
void host_mpu_set(int16_t ax, int16_t ay, int16_t az, int16_t temp, int16_t gx, int16_t gy,
                  int16_t gz);
void host_hmc_set(int16_t x, int16_t y, int16_t z);

// ---- ADC --------------------------------------------------------------------------
void host_adc_set(int pin, int value);  // pin A0.. or channel 0..

// ---- interrupts -------------------------------------------------------------------
uint32_t host_irq_while_disabled(void);  // interrupts raised inside noInterrupts()

// ---- hw.h register stub (hw_host.cpp) ------------------------------------------------
enum {
  HOST_HW_OCR4A,
  HOST_HW_OCR4B,
  HOST_HW_ICR4,
  HOST_HW_OCR1A,
  HOST_HW_OCR1B,
  HOST_HW_ICR1,
  HOST_HW_PCMSK2,
  HOST_HW_PCINT2_ON,
  HOST_HW_WDT_ON,
  HOST_HW_WDT_KICKS,
  HOST_HW_HBRIDGE_ON,
  HOST_HW_SERVO_ON,
};
uint32_t host_hw(int which);
void host_set_reset_by_watchdog(int yes);  // before host_setup()
uint64_t host_wdt_max_gap_us(void);        // longest time between two kicks

// ---- probes into firmware modules (probes.cpp) --------------------------------------------
// Runs the firmware's YawKalman over n steps; writes angle, bias and rate per step.
void host_kalman_run(int wrap, float start_angle, int n, const float* angle, const float* rate,
                     const float* dt, float* out_angle, float* out_bias, float* out_rate);
float host_wrap_deg(float x);
uint64_t host_double_bits(float x);
// Feeds one NMEA sentence (with its CR LF) to a fresh parser; returns the
// NmeaResult and fills out[10]: quality, lat_e7, lon_e7, alt_mm, hdop_e2,
// satellites, utc_cs (GGA); RMC: out[0] valid, out[6] utc_cs, out[7] speed_cms,
// out[8] course_cdeg.
int host_nmea_parse(const char* sentence, int32_t* out);
uint8_t host_sonar_slot_count(void);
uint8_t host_sonar_slot_members(uint8_t slot);

#ifdef __cplusplus
}
#endif
