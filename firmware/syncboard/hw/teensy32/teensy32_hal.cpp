#include "teensy32_hal.hpp"

#include "crc32.hpp"
#include "mk20dx256.hpp"
#include "protocol.hpp"
#include "teensy32_config.hpp"

namespace syncboard {
namespace teensy32 {

using namespace k20;

namespace {

inline uint32_t irq_save() {
  uint32_t primask;
  __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
  return primask;
}

inline void irq_restore(uint32_t primask) {
  __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");
}

using Isr = void (*)();
// Used only if the start-up code left the vector table in flash.
alignas(512) Isr g_ram_vectors[kNumVectors];

}  // namespace

// --------------------------------------------------------------------------------- clock --

void CycleClock::init() {
  reg32(kDemcr) |= kDemcrTrcena;
  reg32(kDwtCtrl) |= 1u;  // CYCCNTENA
  ext_.reset(reg32(kDwtCyccnt));
}

uint64_t CycleClock::now_cycles() {
  const uint32_t s = irq_save();  // ISR and main loop both read the clock
  const uint64_t c = ext_.extend(reg32(kDwtCyccnt));
  irq_restore(s);
  return c;
}

uint64_t CycleClock::now_us() { return cycles_to_us(now_cycles(), kCpuHz); }

void CycleClock::delay_us(uint32_t us) {
  const uint64_t end = now_cycles() + static_cast<uint64_t>(us) * (kCpuHz / 1000000u);
  while (now_cycles() < end) {
  }
}

// ------------------------------------------------------------------------------- outputs --

void Outputs::init() {
  reg32(kSimScgc5) |= kScgc5PortAll;
  reg32(kSimScgc6) |= kScgc6Ftm0;
  const uint32_t cams = (1u << kCam0Bit) | (1u << kCam1Bit);
  reg32(pcr(kPortD, kCam0Bit)) = pcr_mux(1) | kPcrDse;
  reg32(pcr(kPortD, kCam1Bit)) = pcr_mux(1) | kPcrDse;
  reg32(kGpioD + (kTriggerActiveHigh ? kPcor : kPsor)) = cams;  // idle level first
  reg32(kGpioD + kPddr) |= cams;
  // FTM0: bus clock / 32, period kLightPeriodUs, edge-aligned high-true PWM on two channels.
  const uint32_t ticks_per_ms = kBusHz / 32u / 1000u;
  reg32(kFtm0 + kFtmSc) = 0;
  reg32(kFtm0 + kFtmCntin) = 0;
  reg32(kFtm0 + kFtmCnt) = 0;
  reg32(kFtm0 + kFtmMod) = kLightPeriodUs * ticks_per_ms / 1000u - 1u;
  reg32(kFtm0 + ftm_csc(kLight0Ch)) = kCscEdgePwmHigh;
  reg32(kFtm0 + ftm_csc(kLight1Ch)) = kCscEdgePwmHigh;
  set_light_level(0, 0);
  set_light_level(1, 0);
  reg32(kFtm0 + kFtmSc) = kFtmClksBus | 5u;  // prescaler 2^5
  reg32(pcr(kPortD, kLight0Pin)) = pcr_mux(4) | kPcrDse;
  reg32(pcr(kPortD, kLight1Pin)) = pcr_mux(4) | kPcrDse;
}

void Outputs::set_camera_trigger(bool active) {
  const uint32_t cams = (1u << kCam0Bit) | (1u << kCam1Bit);
  const bool high = active == kTriggerActiveHigh;
  reg32(kGpioD + (high ? kPsor : kPcor)) = cams;  // both cameras in one store
}

void Outputs::set_light_level(uint8_t channel, uint16_t level_permille) {
  if (level_permille > 1000) level_permille = 1000;
  const uint32_t pulse_us =
      kLightPulseOffUs + (kLightPulseFullUs - kLightPulseOffUs) * level_permille / 1000u;
  const uint32_t ticks = pulse_us * (kBusHz / 32u / 1000u) / 1000u;
  reg32(kFtm0 + ftm_cv(channel == 0 ? kLight0Ch : kLight1Ch)) = ticks;
}

// ----------------------------------------------------------------------------------- SPI --

void Spi0::init() {
  reg32(kSimScgc6) |= kScgc6Spi0;
  reg32(pcr(kPortC, 5)) = pcr_mux(2) | kPcrDse;  // SCK
  reg32(pcr(kPortC, 6)) = pcr_mux(2) | kPcrDse;  // MOSI
  reg32(pcr(kPortC, 7)) = pcr_mux(2);            // MISO
  reg32(pcr(kPortC, kSpiCsBit)) = pcr_mux(1) | kPcrDse;
  reg32(kGpioC + kPsor) = 1u << kSpiCsBit;
  reg32(kGpioC + kPddr) |= 1u << kSpiCsBit;
  reg32(pcr(kPortC, kW5500ResetBit)) = pcr_mux(1);
  reg32(kGpioC + kPsor) = 1u << kW5500ResetBit;
  reg32(kGpioC + kPddr) |= 1u << kW5500ResetBit;
  reg32(kSpi0 + kSpiMcr) = kMcrMstr | mcr_pcsis(0x1F) | kMcrClrTxf | kMcrClrRxf | kMcrHalt;
  reg32(kSpi0 + kSpiCtar0) = ctar_fmsz(7);  // 8-bit frames, mode 0, bus/2/2 = 9 MHz
  reg32(kSpi0 + kSpiMcr) = kMcrMstr | mcr_pcsis(0x1F) | kMcrClrTxf | kMcrClrRxf;
}

void Spi0::select(bool selected) {
  reg32(kGpioC + (selected ? kPcor : kPsor)) = 1u << kSpiCsBit;
}

uint8_t Spi0::transfer(uint8_t out) {
  reg32(kSpi0 + kSpiSr) = kSrTcf | kSrEoqf | kSrRfdf;  // write 1 to clear
  reg32(kSpi0 + kSpiPushr) = out;
  while ((reg32(kSpi0 + kSpiSr) & kSrRfdf) == 0) {
  }
  const uint8_t in = static_cast<uint8_t>(reg32(kSpi0 + kSpiPopr));
  reg32(kSpi0 + kSpiSr) = kSrRfdf;
  return in;
}

void Spi0::reset_w5500(CycleClock& clock) {
  reg32(kGpioC + kPcor) = 1u << kW5500ResetBit;
  clock.delay_us(1000);  // RSTn low >= 500 us
  reg32(kGpioC + kPsor) = 1u << kW5500ResetBit;
  clock.delay_us(60000);  // PLL lock and internal start-up
}

// ---------------------------------------------------------------------------------- UART --

void StimUart::init(uint32_t baud) {
  reg32(kSimScgc4) |= kScgc4Uart0;
  reg32(pcr(kPortB, 16)) = kPcrPe | kPcrPs | kPcrPfe | pcr_mux(3);  // RX
  reg32(pcr(kPortB, 17)) = kPcrDse | kPcrSre | pcr_mux(3);           // TX
  // baud = core clock / (16 * (SBR + BRFA/32))
  const uint32_t div32 = (kCpuHz * 2u + baud / 2u) / baud;  // 32 * clock / (16 * baud)
  const uint32_t sbr = div32 >> 5;
  const uint32_t brfa = div32 & 0x1Fu;
  const uint32_t base = kUart0;
  reg8(base + kUartC2) = 0;
  reg8(base + kUartBdh) = static_cast<uint8_t>((sbr >> 8) & 0x1Fu);
  reg8(base + kUartBdl) = static_cast<uint8_t>(sbr & 0xFFu);
  reg8(base + kUartC4) = static_cast<uint8_t>(brfa);
  reg8(base + kUartC1) = kC1Ilt;  // 8N1, idle counted after the stop bit
  reg8(base + kUartPfifo) = kPfifoTxfe | kPfifoRxfe;
  reg8(base + kUartCfifo) = kCfifoTxflush | kCfifoRxflush;
  reg8(base + kUartRwfifo) = 4;  // interrupt at 4 bytes, idle line flushes the rest
  reg8(base + kUartC2) = kC2Te | kC2Re | kC2Rie | kC2Ilie;
}

void StimUart::isr() {
  const uint32_t base = kUart0;
  const uint8_t s1 = reg8(base + kUartS1);
  if ((s1 & kS1Or) != 0) __atomic_store_n(&overruns_, overruns_ + 1, __ATOMIC_RELAXED);
  if ((s1 & (kS1Rdrf | kS1Idle | kS1Or)) == 0) return;
  uint8_t avail = reg8(base + kUartRcfifo);
  if (avail == 0) {
    // idle with an empty FIFO: reading D clears IDLE; flush the underflow it causes
    const uint8_t discard = reg8(base + kUartD);
    (void)discard;
    reg8(base + kUartCfifo) = kCfifoRxflush;
    return;
  }
  while (avail-- > 0) {
    const uint8_t b = reg8(base + kUartD);
    if (!ring_.push(b)) __atomic_store_n(&overruns_, overruns_ + 1, __ATOMIC_RELAXED);
  }
}

size_t StimUart::drain(uint8_t* out, size_t cap) {
  size_t n = 0;
  while (n < cap && ring_.pop(out[n])) ++n;
  return n;
}

// ----------------------------------------------------------------------- inputs and misc --

void init_inputs() {
  reg32(kSimScgc5) |= kScgc5PortAll;
  reg32(pcr(kPortD, kTovBit)) = pcr_mux(1) | kPcrPe | kPcrPs | kPcrPfe | pcr_irqc(kIrqcEitherEdge);
  reg32(kGpioD + kPddr) &= ~(1u << kTovBit);
  reg32(pcr(kPortD, kLeak0Bit)) = pcr_mux(1) | kPcrPe | kPcrPfe;  // pull-down
  reg32(pcr(kPortC, kLeak1Bit)) = pcr_mux(1) | kPcrPe | kPcrPfe;
  reg32(kGpioD + kPddr) &= ~(1u << kLeak0Bit);
  reg32(kGpioC + kPddr) &= ~(1u << kLeak1Bit);
  reg32(isfr(kPortD)) = 1u << kTovBit;
}

bool tov_pin_low() { return (reg32(kGpioD + kPdir) & (1u << kTovBit)) == 0; }

uint8_t read_leak_mask() {
  uint8_t m = 0;
  if ((reg32(kGpioD + kPdir) & (1u << kLeak0Bit)) != 0) m |= 1u;
  if ((reg32(kGpioC + kPdir) & (1u << kLeak1Bit)) != 0) m |= 2u;
  return m;
}

bool tov_isr_ack() {
  const uint32_t flags = reg32(isfr(kPortD));
  reg32(isfr(kPortD)) = flags;  // write 1 to clear
  return (flags & (1u << kTovBit)) != 0;
}

void install_isr(uint32_t irq, void (*handler)(), uint8_t priority) {
  Isr* table = reinterpret_cast<Isr*>(reg32(kScbVtor));
  if (reinterpret_cast<uint32_t>(table) < 0x1FFF8000u) {  // still in flash: move it to RAM
    for (uint32_t i = 0; i < kNumVectors; ++i) g_ram_vectors[i] = table[i];
    table = g_ram_vectors;
    __asm__ volatile("dsb" ::: "memory");
    reg32(kScbVtor) = reinterpret_cast<uint32_t>(table);
  }
  table[16 + irq] = handler;
  reg8(kNvicIpr + irq) = priority;
  reg32(kNvicIcpr + 4u * (irq >> 5)) = 1u << (irq & 31u);
  reg32(kNvicIser + 4u * (irq >> 5)) = 1u << (irq & 31u);
}

uint8_t reset_cause() {
  const uint8_t s0 = reg8(kRcmSrs0);
  const uint8_t s1 = reg8(kRcmSrs1);
  if (s0 & kSrs0Por) return static_cast<uint8_t>(ResetCause::PowerOn);
  if (s0 & kSrs0Wdog) return static_cast<uint8_t>(ResetCause::Watchdog);
  if (s1 & kSrs1Lockup) return static_cast<uint8_t>(ResetCause::Lockup);
  if (s1 & kSrs1Sw) return static_cast<uint8_t>(ResetCause::Software);
  if (s0 & kSrs0Pin) return static_cast<uint8_t>(ResetCause::ResetPin);
  return static_cast<uint8_t>(ResetCause::Unknown);
}

uint32_t unique_id_hash() {
  uint8_t b[16];
  const uint32_t w[4] = {reg32(kSimUidh), reg32(kSimUidmh), reg32(kSimUidml), reg32(kSimUidl)};
  for (int i = 0; i < 4; ++i) {
    for (int k = 0; k < 4; ++k) b[4 * i + k] = static_cast<uint8_t>(w[i] >> (8 * k));
  }
  return crc32_iso_hdlc(b, sizeof b);
}

}  // namespace teensy32
}  // namespace syncboard
