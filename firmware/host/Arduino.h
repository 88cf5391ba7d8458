// The Arduino API as the firmware uses it, for the host build of the unit
// tests (shim.cpp implements it against a virtual clock; host_api.h is the
// tests' side). Only what the firmware needs is declared, so that a blocking
// call (delay, pulseIn) creeping into firmware/src fails to compile here.
#pragma once

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define HIGH 0x1
#define LOW 0x0
#define INPUT 0x0
#define OUTPUT 0x1
#define INPUT_PULLUP 0x2
#define CHANGE 1
#define FALLING 2
#define RISING 3
#define NOT_AN_INTERRUPT -1

// Flash is ordinary memory here.
#define PROGMEM
#define PSTR(s) (s)
#define pgm_read_byte(p) (*(const uint8_t*)(p))
#define memcpy_P memcpy

// The Mega's analog pins.
#define A0 54
#define A1 55
#define A8 62
#define A15 69

#ifndef SERIAL_TX_BUFFER_SIZE
#define SERIAL_TX_BUFFER_SIZE 64
#endif
#ifndef SERIAL_RX_BUFFER_SIZE
#define SERIAL_RX_BUFFER_SIZE 64
#endif

typedef uint8_t byte;

uint32_t millis();
uint32_t micros();
void delayMicroseconds(unsigned int us);

void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t level);
int digitalRead(uint8_t pin);
int analogRead(uint8_t pin);

int digitalPinToInterrupt(uint8_t pin);
void attachInterrupt(uint8_t interrupt, void (*isr)(), int mode);
void detachInterrupt(uint8_t interrupt);
void noInterrupts();
void interrupts();

class HardwareSerial {
 public:
  explicit HardwareSerial(int port) : port_(port) {}
  void begin(unsigned long baud);
  int available();
  int read();
  int peek();
  int availableForWrite();
  size_t write(uint8_t byte);
  size_t write(const uint8_t* bytes, size_t count);

 private:
  int port_;
};

extern HardwareSerial Serial;
extern HardwareSerial Serial1;

void setup();
void loop();
