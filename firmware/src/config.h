// Build-time configuration of the board: identity, frame, wiring, rates and
// sensor constants. Everything here is fixed by firmware/PROTOCOL.md unless it
// says otherwise; a build overrides the ROVER_* macros with -D flags.
#pragma once

#include <stdint.h>

// ---- identity -------------------------------------------------------------
#define ROVER_FIRMWARE_VERSION "0.1.0"
static const uint8_t BOARD_SYSTEM_ID = 1;
static const uint8_t BOARD_COMPONENT_ID = 158;  // MAV_COMP_ID_PERIPHERAL

// ---- frame (build time) -----------------------------------------------------
// -DROVER_FRAME_ACKERMANN: ESC + steering servo on Timer 1; otherwise
// differential: H-bridge on Timer 4. BOARD_FRAME is HEARTBEAT.custom_mode
// (0 differential, 1 Ackermann); BOARD_GROUP_MLX the group_mlx a command must
// carry (1 differential: left/right wheels, 0 Ackermann: throttle/steering).
#ifdef ROVER_FRAME_ACKERMANN
static const uint8_t BOARD_FRAME = 1;
static const uint8_t BOARD_GROUP_MLX = 0;
#else
static const uint8_t BOARD_FRAME = 0;
static const uint8_t BOARD_GROUP_MLX = 1;
#endif

// ---- link -----------------------------------------------------------------
static const uint32_t LINK_BAUD = 115200;
static const uint32_t GPS_BAUD = 38400;
// Bytes taken from each UART per loop: bounds one loop's work under a flood
// (64 B are 5.6 ms of line at 115200 baud; the loop runs far faster).
static const uint8_t LINK_RX_BYTES_PER_LOOP = 64;
// A frame whose bytes stop coming for this long was cut short: the parser
// drops it and waits for the next start byte (a frame's bytes come back to
// back; at 115200 baud even the longest takes 25 ms).
static const uint16_t LINK_RX_GAP_MS = 20;
static const uint8_t GPS_RX_BYTES_PER_LOOP = 64;

// ---- wiring (PROTOCOL.md, "The board's wiring") ------------------------------
static const uint8_t PIN_SONAR_TRIG_FIRST = 30;  // sonar i triggers on pin 30 + i
static const uint8_t PIN_SONAR_ECHO_FIRST = 62;  // A8 = digital 62 on the Mega; PCINT16 + i
static const uint8_t PIN_ENC_LEFT_A = 2;         // INT4
static const uint8_t PIN_ENC_LEFT_B = 26;
static const uint8_t PIN_ENC_RIGHT_A = 3;  // INT5
static const uint8_t PIN_ENC_RIGHT_B = 27;
static const uint8_t PIN_HB_LEFT_PWM = 6;  // OC4A
static const uint8_t PIN_HB_IN1 = 22;
static const uint8_t PIN_HB_IN2 = 23;
static const uint8_t PIN_HB_RIGHT_PWM = 7;  // OC4B
static const uint8_t PIN_HB_IN3 = 24;
static const uint8_t PIN_HB_IN4 = 25;
static const uint8_t PIN_STEERING = 11;  // OC1A
static const uint8_t PIN_ESC = 12;       // OC1B
static const uint8_t PIN_BATTERY = 54;   // A0
static const uint8_t PIN_CURRENT = 55;   // A1

// ---- rates ----------------------------------------------------------------
static const uint16_t IMU_PERIOD_MS = 20;  // SCALED_IMU 50 Hz, one per sample
static const uint16_t HEARTBEAT_PERIOD_MS = 1000;
static const uint16_t ATTITUDE_PERIOD_MS = 100;
static const uint16_t WHEEL_PERIOD_MS = 50;
static const uint16_t SERVO_PERIOD_MS = 100;
static const uint16_t SYS_STATUS_PERIOD_MS = 1000;
static const uint16_t BATTERY_PERIOD_MS = 1000;
static const uint16_t BATTERY_SAMPLE_MS = 100;
static const uint16_t GPS_TIMEOUT_MS = 2000;       // no fix this long: GPS unhealthy
static const uint16_t GPS_NOFIX_PERIOD_MS = 1000;  // GPS_RAW_INT while no fix comes
static const uint16_t I2C_RETRY_MS = 1000;         // a silent device is retried this often
static const uint16_t COMMAND_TIMEOUT_MS = 500;    // the motor watchdog
static const uint32_t LOOP_OVERRUN_US = 10000;     // SYS_STATUS errors_count4

// ---- sonar ring -------------------------------------------------------------
// The default ring: ids 0-4 on the front bumper at -60, -30, 0, 30, 60 degrees
// from forward (clockwise positive), 5 and 6 on the sides at -90 and 90.
#ifndef ROVER_SONAR_COUNT
#define ROVER_SONAR_COUNT 7
#endif
#ifndef ROVER_SONAR_ANGLES_DEG
#define ROVER_SONAR_ANGLES_DEG {-60, -30, 0, 30, 60, -90, 90}
#endif
#ifndef ROVER_SONAR_MAX_CM
#define ROVER_SONAR_MAX_CM 200
#endif
static const uint8_t SONAR_COUNT = ROVER_SONAR_COUNT;
static const uint16_t SONAR_MIN_CM = 2;
static const uint16_t SONAR_MAX_CM = ROVER_SONAR_MAX_CM;
static const uint16_t SONAR_SLOT_MS = 60;
static const uint16_t SONAR_SEPARATION_DEG = 90;  // sonars at least this far apart share a slot
// Echo time to distance: sound at 343 m/s, there and back: 0.01715 cm per us.
static const float SONAR_CM_PER_US = 0.01715f;

// ---- wheel encoders -------------------------------------------------------------
// Counted on the rising edge of A; B low there means forward (wire each
// encoder so). Ticks per metre rolled: the SITL's consumer profile's default.
#ifndef ROVER_TICKS_PER_M
#define ROVER_TICKS_PER_M 500.0f
#endif
static const float ENCODER_TICKS_PER_M = ROVER_TICKS_PER_M;

// ---- battery --------------------------------------------------------------------
// Pack V = ADC V x 5.7 (the divider), ADC full scale 5 V at 1023.
static const float BATTERY_DIVIDER = 5.7f;
static const float ADC_FULL_SCALE_V = 5.0f;
// -DROVER_CURRENT_SENSOR_A_PER_V=...: a current sensor on A1 (amps per volt
// above ROVER_CURRENT_SENSOR_ZERO_V); none by default (current -1).
#ifndef ROVER_CURRENT_SENSOR_ZERO_V
#define ROVER_CURRENT_SENSOR_ZERO_V 0.0f
#endif

// ---- I2C devices ----------------------------------------------------------------
static const uint8_t MPU6050_ADDR = 0x68;
static const uint8_t HMC5883L_ADDR = 0x1E;
static const uint32_t I2C_CLOCK_HZ = 400000;
static const uint32_t I2C_TIMEOUT_US = 3000;  // a bus that hangs is reset after this
