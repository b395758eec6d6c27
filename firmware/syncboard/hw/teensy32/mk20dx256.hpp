// The few MK20DX256 (Teensy 3.2) and Cortex-M4 registers the hardware layer touches.
// Addresses and bit positions from the K20 72 MHz reference manual (K20P64M72SF1RM) and the
// ARMv7-M architecture manual. No vendor header is used, so the layer compiles with a bare
// arm-none-eabi toolchain.
#pragma once

#include <stdint.h>

namespace syncboard {
namespace k20 {

inline volatile uint32_t& reg32(uint32_t addr) { return *reinterpret_cast<volatile uint32_t*>(addr); }
inline volatile uint8_t& reg8(uint32_t addr) { return *reinterpret_cast<volatile uint8_t*>(addr); }

// System integration module: clock gates, unique id.
constexpr uint32_t kSimScgc4 = 0x40048034;  // bit 10: UART0
constexpr uint32_t kSimScgc5 = 0x40048038;  // bits 9..13: PORTA..PORTE
constexpr uint32_t kSimScgc6 = 0x4004803C;  // bit 12: SPI0, bit 24: FTM0
constexpr uint32_t kSimUidh = 0x40048054;
constexpr uint32_t kSimUidmh = 0x40048058;
constexpr uint32_t kSimUidml = 0x4004805C;
constexpr uint32_t kSimUidl = 0x40048060;
constexpr uint32_t kScgc4Uart0 = 1u << 10;
constexpr uint32_t kScgc5PortAll = 0x1Fu << 9;
constexpr uint32_t kScgc6Spi0 = 1u << 12;
constexpr uint32_t kScgc6Ftm0 = 1u << 24;

// Port control (pin mux, pull, pin interrupt).
constexpr uint32_t kPortA = 0x40049000;
constexpr uint32_t kPortB = 0x4004A000;
constexpr uint32_t kPortC = 0x4004B000;
constexpr uint32_t kPortD = 0x4004C000;
constexpr uint32_t kPortE = 0x4004D000;
constexpr uint32_t pcr(uint32_t port, uint32_t pin) { return port + 4u * pin; }
constexpr uint32_t isfr(uint32_t port) { return port + 0xA0u; }
constexpr uint32_t kPcrPs = 1u << 0;   // pull select: 1 = up
constexpr uint32_t kPcrPe = 1u << 1;   // pull enable
constexpr uint32_t kPcrSre = 1u << 2;  // slow slew
constexpr uint32_t kPcrPfe = 1u << 4;  // passive filter
constexpr uint32_t kPcrDse = 1u << 6;  // high drive strength
constexpr uint32_t pcr_mux(uint32_t alt) { return (alt & 7u) << 8; }
constexpr uint32_t pcr_irqc(uint32_t mode) { return (mode & 0xFu) << 16; }
constexpr uint32_t kIrqcEitherEdge = 0xB;
constexpr uint32_t kPcrIsf = 1u << 24;

// GPIO.
constexpr uint32_t kGpioA = 0x400FF000;
constexpr uint32_t kGpioB = 0x400FF040;
constexpr uint32_t kGpioC = 0x400FF080;
constexpr uint32_t kGpioD = 0x400FF0C0;
constexpr uint32_t kGpioE = 0x400FF100;
constexpr uint32_t kPdor = 0x00, kPsor = 0x04, kPcor = 0x08, kPtor = 0x0C, kPdir = 0x10, kPddr = 0x14;

// UART0 (8-byte FIFOs, clocked from the core clock).
constexpr uint32_t kUart0 = 0x4006A000;
constexpr uint32_t kUartBdh = 0x00, kUartBdl = 0x01, kUartC1 = 0x02, kUartC2 = 0x03,
                   kUartS1 = 0x04, kUartD = 0x07, kUartC4 = 0x0A, kUartPfifo = 0x10,
                   kUartCfifo = 0x11, kUartRwfifo = 0x15, kUartRcfifo = 0x16;
constexpr uint8_t kC1Ilt = 1u << 2;
constexpr uint8_t kC2Rie = 1u << 5, kC2Ilie = 1u << 4, kC2Te = 1u << 3, kC2Re = 1u << 2;
constexpr uint8_t kS1Rdrf = 1u << 5, kS1Idle = 1u << 4, kS1Or = 1u << 3, kS1Fe = 1u << 1;
constexpr uint8_t kPfifoTxfe = 1u << 7, kPfifoRxfe = 1u << 3;
constexpr uint8_t kCfifoTxflush = 1u << 7, kCfifoRxflush = 1u << 6;

// FlexTimer 0 (light PWM).
constexpr uint32_t kFtm0 = 0x40038000;
constexpr uint32_t kFtmSc = 0x00, kFtmCnt = 0x04, kFtmMod = 0x08, kFtmCntin = 0x4C;
constexpr uint32_t ftm_csc(uint32_t ch) { return 0x0Cu + 8u * ch; }
constexpr uint32_t ftm_cv(uint32_t ch) { return 0x10u + 8u * ch; }
constexpr uint32_t kFtmClksBus = 1u << 3;
constexpr uint32_t kCscEdgePwmHigh = (1u << 5) | (1u << 3);  // MSB | ELSB

// SPI0 (DSPI).
constexpr uint32_t kSpi0 = 0x4002C000;
constexpr uint32_t kSpiMcr = 0x00, kSpiCtar0 = 0x0C, kSpiSr = 0x2C, kSpiPushr = 0x34, kSpiPopr = 0x38;
constexpr uint32_t kMcrMstr = 1u << 31, kMcrClrTxf = 1u << 11, kMcrClrRxf = 1u << 10,
                   kMcrHalt = 1u << 0;
constexpr uint32_t mcr_pcsis(uint32_t m) { return (m & 0x1Fu) << 16; }
constexpr uint32_t ctar_fmsz(uint32_t bits_minus_1) { return (bits_minus_1 & 0xFu) << 27; }
constexpr uint32_t kSrTcf = 1u << 31, kSrEoqf = 1u << 28, kSrRfdf = 1u << 17;

// Reset control module.
constexpr uint32_t kRcmSrs0 = 0x4007F000;
constexpr uint32_t kRcmSrs1 = 0x4007F001;
constexpr uint8_t kSrs0Por = 0x80, kSrs0Pin = 0x40, kSrs0Wdog = 0x20;
constexpr uint8_t kSrs1Sw = 0x04, kSrs1Lockup = 0x02;

// Cortex-M4 core peripherals.
constexpr uint32_t kScbVtor = 0xE000ED08;
constexpr uint32_t kDemcr = 0xE000EDFC;
constexpr uint32_t kDemcrTrcena = 1u << 24;
constexpr uint32_t kDwtCtrl = 0xE0001000;
constexpr uint32_t kDwtCyccnt = 0xE0001004;
constexpr uint32_t kNvicIser = 0xE000E100;
constexpr uint32_t kNvicIcpr = 0xE000E280;
constexpr uint32_t kNvicIpr = 0xE000E400;

// Interrupt numbers (MK20DX256 vector table; exception number = irq + 16).
constexpr uint32_t kIrqUart0Status = 45;
constexpr uint32_t kIrqPortC = 61;
constexpr uint32_t kIrqPortD = 62;
constexpr uint32_t kNumVectors = 16 + 95;

}  // namespace k20
}  // namespace syncboard
