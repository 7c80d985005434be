// Runs the Arduino sketch on the host: setup(), then loop() with the stub's clock advancing 50 us
// per call for 60 ms of simulated time. Bytes given as arguments "TIME_US:HEX" arrive at those
// times; the encoder's A pin changes every 10 ms from 20 ms on with B following it (forwards,
// one count per edge); the load cell's ADC reads 530. It prints, one per line: "out HEX" (all
// the sketch wrote), "pwm N dir D" (the motor output just before 10 ms and at the end) and
// "adc_reads N".
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <deque>
#include <string>
#include <vector>

#include "Arduino.h"

void setup();
void loop();

static uint32_t now_us = 0;
static std::deque<uint8_t> input;
static std::vector<uint8_t> output;
static int pins[64];
static void (*isr)() = nullptr;
static int pwm = -1, pwm_before = -1, dir_before = -1, adc_reads = 0;
static uint32_t seed = 1;

SerialPort Serial;

uint32_t micros() { return now_us; }
void pinMode(int, int) {}
int digitalRead(int pin) { return pins[pin]; }
void digitalWrite(int pin, int value) { pins[pin] = value; }
int analogRead(int) { adc_reads++; return 530; }
void analogWrite(int pin, int value) { pins[pin] = value; pwm = value; }
int digitalPinToInterrupt(int pin) { return pin; }
void attachInterrupt(int, void (*handler)(), int) { isr = handler; }
void noInterrupts() {}
void interrupts() {}
void randomSeed(uint32_t s) { seed = s | 1u; }
long random(long low, long high) { seed = seed * 1103515245u + 12345u; return low + (long)(seed % (uint32_t)(high - low)); }
void SerialPort::begin(unsigned long) {}
int SerialPort::available() { return (int)input.size(); }
int SerialPort::read() { int b = input.front(); input.pop_front(); return b; }
size_t SerialPort::write(const uint8_t *data, size_t len) { output.insert(output.end(), data, data + len); return len; }

int main(int argc, char **argv)
{
    std::vector<std::pair<uint32_t, std::string>> arrivals;
    for (int i = 1; i < argc; i++) {
        const char *colon = strchr(argv[i], ':');
        arrivals.emplace_back((uint32_t)strtoul(argv[i], nullptr, 10), std::string(colon + 1));
    }
    setup();
    for (now_us = 0; now_us < 60000; now_us += 50) {
        for (auto &arrival : arrivals) {
            if (arrival.first == now_us) {
                for (size_t k = 0; k + 1 < arrival.second.size(); k += 2) {
                    input.push_back((uint8_t)strtoul(arrival.second.substr(k, 2).c_str(), nullptr, 16));
                }
            }
        }
        if (now_us >= 20000 && now_us % 10000 == 0 && isr) {
            pins[2] = !pins[2];
            pins[3] = pins[2];
            isr();
        }
        loop();
        if (now_us == 9950) {
            pwm_before = pwm;
            dir_before = pins[8];
        }
    }
    printf("out ");
    for (uint8_t b : output) printf("%02x", b);
    printf("\npwm %d dir %d\npwm %d dir %d\nadc_reads %d\n", pwm_before, dir_before, pwm, pins[8],
           adc_reads);
    return 0;
}
