// A host stub of the Arduino API, enough to build examples/arduino/ on a PC: a simulated
// microsecond clock, a serial port with an input queue and a capture of what was written, and
// pins whose writes are recorded (tests/test_firmware_arduino.py drives it from host.cpp).
#ifndef COHESIVE_ARDUINO_STUB_H
#define COHESIVE_ARDUINO_STUB_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>

#define HIGH 1
#define LOW 0
#define INPUT 0
#define OUTPUT 1
#define INPUT_PULLUP 2
#define CHANGE 1
#define A0 14
#define A5 19

uint32_t micros();
void pinMode(int pin, int mode);
int digitalRead(int pin);
void digitalWrite(int pin, int value);
int analogRead(int pin);
void analogWrite(int pin, int value);
int digitalPinToInterrupt(int pin);
void attachInterrupt(int interrupt, void (*handler)(), int mode);
void noInterrupts();
void interrupts();
void randomSeed(uint32_t seed);
long random(long low, long high);

class SerialPort {
  public:
    void begin(unsigned long baud);
    int available();
    int read();
    size_t write(const uint8_t *data, size_t len);
};

extern SerialPort Serial;

#endif
