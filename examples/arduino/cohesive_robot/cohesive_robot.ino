// A cohesive robot on a typical 32-bit Arduino-style board (Teensy 4.x, Arduino Due, an STM32
// or ESP32 core): one driven axis (x), a quadrature wheel encoder on two interrupt pins, a
// strain-gauge load cell through an instrumentation amplifier on an analogue pin, and a DC
// motor on a PWM + direction driver. It implements hal.h; everything else is firmware/'s
// portable core (see firmware/README.md, "Porting to a board").
//
// Build: copy firmware/cohesive_link.{h,c}, cohesive_fw.{h,c}, cohesive_run.{h,c} and hal.h
// into this folder (or into a library folder, libraries/cohesive/src), then build and flash
// with the board's Arduino core. tests/test_firmware_arduino.py builds it on the host against
// a stub of the Arduino API.

#include <Arduino.h>

#include "cohesive_run.h"
#include "hal.h"

// Pins of this board's wiring.
const int ENCODER_A = 2;  // interrupt-capable
const int ENCODER_B = 3;  // interrupt-capable
const int LOAD_CELL = A0; // amplifier output, mid-scale at no load
const int MOTOR_PWM = 9;
const int MOTOR_DIR = 8;
const int NOISE_PIN = A5; // left floating: seeds the boot id

// Calibration of this robot (measure them; firmware/README.md says how).
const float COUNT_METRES = 0.0001f;  // wheel circumference / counts per turn [m]
const float LOAD_CELL_ZERO = 512.0f; // ADC reading with no load [ADC counts]
const float LOAD_CELL_RANGE = 500.0f; // largest |reading - zero| before the ADC clips
const float MAX_SPEED = 0.05f;       // [m/s] the drive's full PWM speed and the limit
const int PWM_FULL = 255;            // analogWrite value of MAX_SPEED

static volatile int32_t encoder_counts = 0;
static cfw_runner runner;

static void on_encoder_a()
{
    // Quadrature, x2: A's edge, B's level gives the direction.
    bool a = digitalRead(ENCODER_A), b = digitalRead(ENCODER_B);
    encoder_counts += (a == b) ? 1 : -1;
}

extern "C" {

uint32_t hal_micros(void)
{
    return micros();
}

void hal_encoder(int32_t counts[3])
{
    noInterrupts();
    counts[0] = encoder_counts;
    interrupts();
    counts[1] = 0;
    counts[2] = 0;
}

void hal_load_cell(float force[3])
{
    // Raw ADC counts from the zero: the host scales them (force_unit 1, its force_scale [N per
    // count]); analogRead blocks ~10 us on most cores, well inside a 1 ms loop period.
    force[0] = (float)analogRead(LOAD_CELL) - LOAD_CELL_ZERO;
    force[1] = 0.0f;
    force[2] = 0.0f;
}

void hal_motor(const float velocity[3])
{
    float duty = velocity[0] / MAX_SPEED;
    if (duty > 1.0f) {
        duty = 1.0f;
    } else if (duty < -1.0f) {
        duty = -1.0f;
    }
    digitalWrite(MOTOR_DIR, duty >= 0.0f ? HIGH : LOW);
    analogWrite(MOTOR_PWM, (int)(fabsf(duty) * PWM_FULL + 0.5f));
}

size_t hal_serial_read(uint8_t *buf, size_t cap)
{
    size_t n = 0;
    while (n < cap && Serial.available() > 0) {
        buf[n++] = (uint8_t)Serial.read();
    }
    return n;
}

void hal_serial_write(const uint8_t *buf, size_t len)
{
    if (len > 0) {
        Serial.write(buf, len);
    }
}

} // extern "C"

void setup()
{
    Serial.begin(115200);
    pinMode(ENCODER_A, INPUT_PULLUP);
    pinMode(ENCODER_B, INPUT_PULLUP);
    pinMode(MOTOR_PWM, OUTPUT);
    pinMode(MOTOR_DIR, OUTPUT);
    attachInterrupt(digitalPinToInterrupt(ENCODER_A), on_encoder_a, CHANGE);
    randomSeed(((uint32_t)analogRead(NOISE_PIN) << 16) ^ micros());

    cfw_config config;
    config.axes = 1;                  // x only
    config.loop_rate_hz = 1000;
    config.report_period_us = 5000;   // 200 Hz: 38 B each, 66 % of 115 200 baud with commands
    config.watchdog_us = 90000;       // three periods of a 30 ms update
    config.kp = 0.5f;
    config.ki = 30.0f;
    config.kff = 1.0f;
    config.velocity_filter = 0.005f;
    config.max_speed = MAX_SPEED;
    config.encoder_resolution = COUNT_METRES;
    config.force_range = LOAD_CELL_RANGE;
    config.force_unit = 1;            // raw ADC counts
    config.force_sign = 0;            // the host's configured force_sign decides
    config.boot_id = (uint32_t)random(1, 0x7FFFFFFF); // C2: new at each power-up, never 0
    cfw_start(&runner, &config);
}

void loop()
{
    cfw_poll(&runner);
}
