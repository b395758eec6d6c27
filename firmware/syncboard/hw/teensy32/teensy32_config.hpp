// Build-time configuration of the Teensy 3.2 sync board: pins, clocks, network.
#pragma once

#include <stdint.h>

namespace syncboard {
namespace teensy32 {

// Clocks (Teensyduino default: 72 MHz core, 36 MHz bus). Must match the core's F_CPU/F_BUS.
#ifdef F_CPU
constexpr uint32_t kCpuHz = F_CPU;
#else
constexpr uint32_t kCpuHz = 72000000;
#endif
#ifdef F_BUS
constexpr uint32_t kBusHz = F_BUS;
#else
constexpr uint32_t kBusHz = 36000000;
#endif

constexpr uint32_t kStimBaud = 921600;  // STIM300 RS422 bit rate (stim300.md section 1.1)

// Pins (Teensy pin number -> port/bit):
//  TOV (STIM300 sync out, open drain, 3.3 V)  pin 2  = PTD0, pull-up, either-edge interrupt
//  camera trigger 0 / 1                      pin 7  = PTD2 / pin 8 = PTD3 (same port: one write)
//  leak sensor 0 / 1                          pin 14 = PTD1 / pin 15 = PTC0, pull-down
//  light PWM 0 / 1                            pin 5  = PTD7 (FTM0_CH7) / pin 6 = PTD4 (FTM0_CH4)
//  STIM300 UART0 RX / TX                      pin 0  = PTB16 / pin 1 = PTB17 (ALT3)
//  W5500 SPI0 SCK / MOSI / MISO / CS / RESET  pin 13 = PTC5, 11 = PTC6, 12 = PTC7 (ALT2),
//                                             pin 10 = PTC4 (GPIO CS), pin 9 = PTC3 (reset)
constexpr uint32_t kTovBit = 0;         // PTD0
constexpr uint32_t kCam0Bit = 2;        // PTD2
constexpr uint32_t kCam1Bit = 3;        // PTD3
constexpr bool kTriggerActiveHigh = true;
constexpr uint32_t kLeak0Bit = 1;       // PTD1
constexpr uint32_t kLeak1Bit = 0;       // PTC0
constexpr uint32_t kLight0Pin = 7, kLight0Ch = 7;  // PTD7, FTM0 channel 7
constexpr uint32_t kLight1Pin = 4, kLight1Ch = 4;  // PTD4, FTM0 channel 4
constexpr uint32_t kSpiCsBit = 4;       // PTC4
constexpr uint32_t kW5500ResetBit = 3;  // PTC3

// Light drivers take a servo-style pulse: 1100 us = off ... 1900 us = full, 50 Hz.
constexpr uint32_t kLightPeriodUs = 20000;
constexpr uint32_t kLightPulseOffUs = 1100;
constexpr uint32_t kLightPulseFullUs = 1900;

// Network (static addresses on the vehicle's sensor network).
constexpr uint8_t kBoardIp[4] = {192, 168, 1, 20};
constexpr uint8_t kSubnet[4] = {255, 255, 255, 0};
constexpr uint8_t kGateway[4] = {192, 168, 1, 1};
constexpr uint8_t kHostIp[4] = {192, 168, 1, 10};
constexpr uint16_t kBoardPort = 5700;
constexpr uint16_t kHostPort = 5701;

}  // namespace teensy32
}  // namespace syncboard
