// The host shim of the Arduino API (Arduino.h, Wire.h) and the C API of
// host_api.h: a virtual clock in nanoseconds that moves only when the test
// or the firmware (delayMicroseconds, bus transfers, analogRead) moves it;
// events (scheduled pin changes, bytes arriving and leaving on the UART wires)
// are applied in time order as it moves, interrupts fired at their instant.
// Host code: the standard containers are fine here, never in firmware/src.
#include <Arduino.h>
#include <Wire.h>

#include <algorithm>
#include <deque>
#include <queue>
#include <vector>

#include "host_api.h"
#include "shim_internal.h"

namespace {

const int PIN_COUNT = 70;
const uint8_t MPU_ADDR = 0x68;
const uint8_t HMC_ADDR = 0x1E;

uint64_t now_ns = 0;
uint32_t loops = 0;
bool irq_enabled = true;
uint32_t irq_while_disabled = 0;

// ---- pins ------------------------------------------------------------------------
struct Pin {
  int mode = -1;
  uint8_t out = LOW;     // what digitalWrite set
  uint8_t in = LOW;      // what the outside drives
  bool driven = false;   // the test (or a model) drives it
};
Pin pins[PIN_COUNT];

struct LogEntry {
  uint64_t time_us;
  uint8_t pin;
  uint8_t level;
};
std::vector<LogEntry> pin_log;

struct PinEvent {
  uint64_t t_ns;
  uint64_t seq;
  int pin;
  uint8_t level;
  bool operator>(const PinEvent& o) const { return t_ns != o.t_ns ? t_ns > o.t_ns : seq > o.seq; }
};
std::priority_queue<PinEvent, std::vector<PinEvent>, std::greater<PinEvent>> pin_events;
uint64_t event_seq = 0;

void (*ext_isr[6])() = {nullptr, nullptr, nullptr, nullptr, nullptr, nullptr};
int ext_mode[6] = {0, 0, 0, 0, 0, 0};
const int EXT_PIN[6] = {2, 3, 21, 20, 19, 18};  // the Mega's INT4, INT5, INT0, INT1, INT2, INT3

uint8_t pcint2_mask = 0;
bool pcint2_enabled = false;
void (*pcint2_handler)() = nullptr;

int level_of(int pin) {
  const Pin& p = pins[pin];
  if (p.mode == OUTPUT) return p.out;
  if (p.driven) return p.in;
  return p.mode == INPUT_PULLUP ? HIGH : LOW;
}

void raise(void (*isr)()) {
  if (isr == nullptr) return;
  if (!irq_enabled) ++irq_while_disabled;
  isr();
}

void input_changed(int pin, int before, int after) {
  if (before == after) return;
  for (int i = 0; i < 6; ++i) {
    if (EXT_PIN[i] != pin || ext_isr[i] == nullptr) continue;
    const int m = ext_mode[i];
    if (m == CHANGE || (m == RISING && after == HIGH) || (m == FALLING && after == LOW)) {
      raise(ext_isr[i]);
    }
  }
  if (pin >= A8 && pin <= A15 && pcint2_enabled && (pcint2_mask & (1u << (pin - A8)))) {
    raise(pcint2_handler);
  }
}

void drive(int pin, int level) {
  if (pin < 0 || pin >= PIN_COUNT) return;
  const int before = level_of(pin);
  pins[pin].in = level ? HIGH : LOW;
  pins[pin].driven = true;
  input_changed(pin, before, level_of(pin));
}

// ---- UARTs -----------------------------------------------------------------------
struct Port {
  uint32_t baud = 0;
  std::deque<std::pair<uint64_t, uint8_t>> wire_in;  // arrival time, byte
  uint64_t wire_in_free_ns = 0;
  std::deque<uint8_t> rx;
  uint32_t rx_overflows = 0;
  std::deque<uint8_t> tx;
  uint64_t tx_done_ns = 0;  // when tx.front() has left
  std::deque<uint8_t> sent;
  uint32_t blocked = 0;
};
Port ports[2];

uint64_t byte_ns(const Port& p, int index) {
  const uint32_t baud = p.baud ? p.baud : (index == 0 ? 115200 : 38400);
  return (10ULL * 1000000000ULL + baud / 2) / baud;
}

void sync_port(int index) {
  Port& p = ports[index];
  while (!p.wire_in.empty() && p.wire_in.front().first <= now_ns) {
    // the core's ring keeps one slot free
    if (p.rx.size() < SERIAL_RX_BUFFER_SIZE - 1) {
      p.rx.push_back(p.wire_in.front().second);
    } else {
      ++p.rx_overflows;
    }
    p.wire_in.pop_front();
  }
  while (!p.tx.empty() && p.tx_done_ns <= now_ns) {
    p.sent.push_back(p.tx.front());
    p.tx.pop_front();
    if (!p.tx.empty()) p.tx_done_ns += byte_ns(p, index);
  }
}

void sync_ports() {
  sync_port(0);
  sync_port(1);
}

void sonar_on_trigger_edge(int pin, uint8_t level);

void advance_to(uint64_t t_ns) {
  while (!pin_events.empty() && pin_events.top().t_ns <= t_ns) {
    const PinEvent e = pin_events.top();
    pin_events.pop();
    if (e.t_ns > now_ns) now_ns = e.t_ns;
    sync_ports();
    drive(e.pin, e.level);
  }
  if (t_ns > now_ns) now_ns = t_ns;
  sync_ports();
}

void advance_us(uint64_t us) { advance_to(now_ns + us * 1000); }

// ---- HC-SR04 models --------------------------------------------------------------------
const int SONAR_TRIG_FIRST = 30;
const uint32_t SONAR_ECHO_DELAY_US = 460;  // trigger fall to echo rise, as the HC-SR04
struct Sonar {
  int mode = 0;
  uint32_t width_us = 0;
  uint64_t rise_ns = 0;
  bool high = false;
  uint32_t triggers = 0;
  uint32_t short_triggers = 0;
};
Sonar sonars[8];

void sonar_on_trigger_edge(int pin, uint8_t level) {
  const int i = pin - SONAR_TRIG_FIRST;
  if (i < 0 || i >= 8) return;
  Sonar& s = sonars[i];
  if (level == HIGH) {
    s.rise_ns = now_ns;
    s.high = true;
    return;
  }
  if (!s.high) return;
  s.high = false;
  if (now_ns - s.rise_ns < 10000) {
    ++s.short_triggers;
    return;
  }
  ++s.triggers;
  if (s.mode == 1) {
    const uint64_t rise = now_ns + SONAR_ECHO_DELAY_US * 1000ULL;
    pin_events.push({rise, event_seq++, A8 + i, HIGH});
    pin_events.push({rise + s.width_us * 1000ULL, event_seq++, A8 + i, LOW});
  }
}

// ---- I2C ---------------------------------------------------------------------------
struct Device {
  bool present = true;
  uint8_t regs[256] = {};
  uint8_t ptr = 0;
  uint32_t transfers = 0;
};
Device mpu_dev;
Device hmc_dev;
uint32_t i2c_clock_hz = 100000;
uint32_t i2c_stall_us = 0;
uint8_t tx_addr = 0;
std::vector<uint8_t> i2c_tx;
std::deque<uint8_t> i2c_rx;

Device* device(uint8_t addr) {
  if (addr == MPU_ADDR) return &mpu_dev;
  if (addr == HMC_ADDR) return &hmc_dev;
  return nullptr;
}

void bus_time(size_t bytes) {
  // 9 bits a byte (8 + ACK), the address byte included, plus any stretching
  advance_to(now_ns + (uint64_t)(bytes + 1) * 9ULL * 1000000000ULL / i2c_clock_hz +
             i2c_stall_us * 1000ULL);
}

void reset_devices() {
  mpu_dev = Device();
  hmc_dev = Device();
  mpu_dev.regs[0x75] = 0x68;  // WHO_AM_I
  mpu_dev.regs[0x6B] = 0x40;  // asleep at power-on
  hmc_dev.regs[10] = 'H';
  hmc_dev.regs[11] = '4';
  hmc_dev.regs[12] = '3';
  hmc_dev.regs[2] = 0x01;  // single-measurement mode at power-on
  i2c_clock_hz = 100000;
  i2c_stall_us = 0;
  i2c_tx.clear();
  i2c_rx.clear();
}

void put_be16(uint8_t* p, int16_t v) {
  p[0] = (uint8_t)((uint16_t)v >> 8);
  p[1] = (uint8_t)v;
}

int adc[16] = {};

}  // namespace

// ---- the Arduino API -------------------------------------------------------------------
uint32_t millis() { return (uint32_t)(now_ns / 1000000ULL); }
uint32_t micros() { return (uint32_t)(now_ns / 1000ULL); }
void delayMicroseconds(unsigned int us) { advance_us(us); }

void pinMode(uint8_t pin, uint8_t mode) {
  if (pin >= PIN_COUNT) return;
  const int before = level_of(pin);
  pins[pin].mode = mode;
  if (mode != OUTPUT) input_changed(pin, before, level_of(pin));
}

void digitalWrite(uint8_t pin, uint8_t level) {
  if (pin >= PIN_COUNT) return;
  level = level ? HIGH : LOW;
  if (pins[pin].out != level) {
    pins[pin].out = level;
    pin_log.push_back({now_ns / 1000, pin, level});
    if (pins[pin].mode == OUTPUT) sonar_on_trigger_edge(pin, level);
  }
}

int digitalRead(uint8_t pin) { return pin < PIN_COUNT ? level_of(pin) : LOW; }

int analogRead(uint8_t pin) {
  const int channel = pin >= A0 ? pin - A0 : pin;
  advance_us(112);  // one conversion at the core's prescaler of 128
  return channel >= 0 && channel < 16 ? adc[channel] : 0;
}

int digitalPinToInterrupt(uint8_t pin) {
  // Arduino's numbering on the Mega: 0 = pin 2 (INT4), 1 = pin 3 (INT5), ...
  for (int i = 0; i < 6; ++i) {
    if (EXT_PIN[i] == pin) return i;
  }
  return NOT_AN_INTERRUPT;
}

void attachInterrupt(uint8_t interrupt, void (*isr)(), int mode) {
  if (interrupt >= 6) return;
  ext_isr[interrupt] = isr;
  ext_mode[interrupt] = mode;
}

void detachInterrupt(uint8_t interrupt) {
  if (interrupt < 6) ext_isr[interrupt] = nullptr;
}

void noInterrupts() { irq_enabled = false; }
void interrupts() { irq_enabled = true; }

HardwareSerial Serial(0);
HardwareSerial Serial1(1);

void HardwareSerial::begin(unsigned long baud) {
  ports[port_].baud = (uint32_t)baud;
  ports[port_].rx.clear();
}

int HardwareSerial::available() {
  sync_port(port_);
  return (int)ports[port_].rx.size();
}

int HardwareSerial::read() {
  Port& p = ports[port_];
  sync_port(port_);
  if (p.rx.empty()) return -1;
  const uint8_t b = p.rx.front();
  p.rx.pop_front();
  return b;
}

int HardwareSerial::peek() {
  sync_port(port_);
  return ports[port_].rx.empty() ? -1 : ports[port_].rx.front();
}

int HardwareSerial::availableForWrite() {
  sync_port(port_);
  return (int)(SERIAL_TX_BUFFER_SIZE - 1) - (int)ports[port_].tx.size();
}

size_t HardwareSerial::write(uint8_t byte) {
  Port& p = ports[port_];
  sync_port(port_);
  if (p.tx.size() >= SERIAL_TX_BUFFER_SIZE - 1) {
    // The core would spin here until a byte leaves: count it, and wait.
    ++p.blocked;
    advance_to(p.tx_done_ns);
  }
  if (p.tx.empty()) p.tx_done_ns = now_ns + byte_ns(p, port_);
  p.tx.push_back(byte);
  return 1;
}

size_t HardwareSerial::write(const uint8_t* bytes, size_t count) {
  for (size_t i = 0; i < count; ++i) write(bytes[i]);
  return count;
}

TwoWire Wire;

void TwoWire::begin() {}
void TwoWire::setClock(uint32_t hz) { i2c_clock_hz = hz ? hz : 100000; }
void TwoWire::setWireTimeout(uint32_t, bool) {}

void TwoWire::beginTransmission(uint8_t address) {
  tx_addr = address;
  i2c_tx.clear();
}

size_t TwoWire::write(uint8_t byte) {
  if (i2c_tx.size() >= 32) return 0;  // the Wire buffer
  i2c_tx.push_back(byte);
  return 1;
}

uint8_t TwoWire::endTransmission(bool) {
  Device* d = device(tx_addr);
  if (d != nullptr) ++d->transfers;
  if (d == nullptr || !d->present) {
    bus_time(0);
    return 2;  // address NACK
  }
  bus_time(i2c_tx.size());
  if (!i2c_tx.empty()) {
    d->ptr = i2c_tx[0];
    for (size_t i = 1; i < i2c_tx.size(); ++i) d->regs[d->ptr++] = i2c_tx[i];
  }
  return 0;
}

uint8_t TwoWire::requestFrom(uint8_t address, uint8_t count) {
  i2c_rx.clear();
  Device* d = device(address);
  if (d != nullptr) ++d->transfers;
  if (d == nullptr || !d->present) {
    bus_time(0);
    return 0;
  }
  bus_time(count);
  for (uint8_t i = 0; i < count; ++i) i2c_rx.push_back(d->regs[d->ptr++]);
  return count;
}

int TwoWire::available() { return (int)i2c_rx.size(); }

int TwoWire::read() {
  if (i2c_rx.empty()) return -1;
  const uint8_t b = i2c_rx.front();
  i2c_rx.pop_front();
  return b;
}

// ---- shim_internal.h --------------------------------------------------------------------
uint64_t shim_now_us() { return now_ns / 1000; }

void shim_pcint2(uint8_t mask, bool enabled, void (*handler)()) {
  pcint2_mask = mask;
  pcint2_enabled = enabled;
  pcint2_handler = handler;
}

uint8_t shim_port_k() {
  uint8_t v = 0;
  for (int i = 0; i < 8; ++i) {
    if (level_of(A8 + i)) v = (uint8_t)(v | (1u << i));
  }
  return v;
}

// ---- host_api.h --------------------------------------------------------------------------
extern "C" {

void host_reset(uint64_t start_us) {
  now_ns = start_us * 1000;
  loops = 0;
  irq_enabled = true;
  irq_while_disabled = 0;
  for (Pin& p : pins) p = Pin();
  pin_log.clear();
  while (!pin_events.empty()) pin_events.pop();
  for (int i = 0; i < 6; ++i) {
    ext_isr[i] = nullptr;
    ext_mode[i] = 0;
  }
  pcint2_mask = 0;
  pcint2_enabled = false;
  pcint2_handler = nullptr;
  ports[0] = Port();
  ports[1] = Port();
  for (Sonar& s : sonars) s = Sonar();
  reset_devices();
  for (int& a : adc) a = 0;
  shim_reset_hw();
}

void host_setup(void) { setup(); }

void host_loop(void) {
  ++loops;
  loop();
}

void host_run(uint64_t duration_us, uint32_t period_us) {
  const uint64_t end = now_ns + duration_us * 1000;
  while (now_ns < end) {
    const uint64_t start = now_ns;
    host_loop();
    advance_to(std::min(end, std::max(now_ns, start + (uint64_t)period_us * 1000)));
  }
}

void host_advance_us(uint64_t us) { advance_us(us); }
uint64_t host_now_us(void) { return now_ns / 1000; }
uint32_t host_loops(void) { return loops; }

void host_serial_feed(int port, const uint8_t* data, size_t count) {
  if (port < 0 || port > 1) return;
  Port& p = ports[port];
  uint64_t t = std::max(now_ns, p.wire_in_free_ns);
  const uint64_t step = byte_ns(p, port);
  for (size_t i = 0; i < count; ++i) {
    t += step;
    p.wire_in.push_back({t, data[i]});
  }
  p.wire_in_free_ns = t;
  sync_port(port);
}

size_t host_serial_take(int port, uint8_t* out, size_t max) {
  if (port < 0 || port > 1) return 0;
  Port& p = ports[port];
  sync_port(port);
  size_t n = 0;
  while (n < max && !p.sent.empty()) {
    out[n++] = p.sent.front();
    p.sent.pop_front();
  }
  return n;
}

uint32_t host_serial_baud(int port) { return port == 0 || port == 1 ? ports[port].baud : 0; }
uint32_t host_serial_rx_overflows(int port) {
  return port == 0 || port == 1 ? ports[port].rx_overflows : 0;
}
uint32_t host_serial_blocked_writes(int port) {
  return port == 0 || port == 1 ? ports[port].blocked : 0;
}
size_t host_serial_wire_pending(int port) {
  return port == 0 || port == 1 ? ports[port].wire_in.size() : 0;
}

void host_pin_set(int pin, int level) { drive(pin, level); }

void host_pin_schedule(int pin, int level, uint64_t at_us) {
  pin_events.push({at_us * 1000, event_seq++, pin, (uint8_t)(level ? HIGH : LOW)});
}

int host_pin_get(int pin) { return pin >= 0 && pin < PIN_COUNT ? level_of(pin) : -1; }
int host_pin_mode(int pin) { return pin >= 0 && pin < PIN_COUNT ? pins[pin].mode : -1; }

size_t host_pin_log_take(uint64_t* time_us, uint8_t* pin, uint8_t* level, size_t max) {
  const size_t n = std::min(max, pin_log.size());
  for (size_t i = 0; i < n; ++i) {
    time_us[i] = pin_log[i].time_us;
    pin[i] = pin_log[i].pin;
    level[i] = pin_log[i].level;
  }
  pin_log.erase(pin_log.begin(), pin_log.begin() + (long)n);
  return n;
}

void host_sonar_set(int index, int mode, uint32_t width_us) {
  if (index < 0 || index >= 8) return;
  sonars[index].mode = mode;
  sonars[index].width_us = width_us;
  if (mode == 2) {
    drive(A8 + index, HIGH);
  } else if (level_of(A8 + index)) {
    drive(A8 + index, LOW);
  }
}

uint32_t host_sonar_triggers(int index) {
  return index >= 0 && index < 8 ? sonars[index].triggers : 0;
}
uint32_t host_sonar_short_triggers(int index) {
  return index >= 0 && index < 8 ? sonars[index].short_triggers : 0;
}

void host_i2c_present(int address, int present) {
  Device* d = device((uint8_t)address);
  if (d != nullptr) d->present = present != 0;
}

void host_i2c_stall_us(uint32_t us) { i2c_stall_us = us; }

uint8_t host_i2c_reg(int address, int reg) {
  Device* d = device((uint8_t)address);
  return d != nullptr && reg >= 0 && reg < 256 ? d->regs[reg] : 0;
}

uint32_t host_i2c_transfers(int address) {
  Device* d = device((uint8_t)address);
  return d != nullptr ? d->transfers : 0;
}

uint32_t host_i2c_clock_hz(void) { return i2c_clock_hz; }

void host_mpu_set(int16_t ax, int16_t ay, int16_t az, int16_t temp, int16_t gx, int16_t gy,
                  int16_t gz) {
  const int16_t values[7] = {ax, ay, az, temp, gx, gy, gz};
  for (int i = 0; i < 7; ++i) put_be16(&mpu_dev.regs[0x3B + 2 * i], values[i]);
}

void host_hmc_set(int16_t x, int16_t y, int16_t z) {
  put_be16(&hmc_dev.regs[3], x);  // the chip's order: X, Z, Y
  put_be16(&hmc_dev.regs[5], z);
  put_be16(&hmc_dev.regs[7], y);
}

void host_adc_set(int pin, int value) {
  const int channel = pin >= A0 ? pin - A0 : pin;
  if (channel >= 0 && channel < 16) adc[channel] = value;
}

uint32_t host_irq_while_disabled(void) { return irq_while_disabled; }

}  // extern "C"
