// Thin Teensy 3.2 hardware layer: implements the core's interfaces on MK20DX256 registers.
// Runs on top of the Teensyduino start-up code (clock set-up, vector table copied to RAM,
// static constructors), which calls setup()/loop() in teensy32_main.cpp.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "clock64.hpp"
#include "interfaces.hpp"
#include "spsc_ring.hpp"

namespace syncboard {
namespace teensy32 {

// 64-bit microsecond clock from the DWT cycle counter (72 MHz: 14 ns resolution).
class CycleClock final : public MicrosClock {
 public:
  void init();
  uint64_t now_us() override;
  uint64_t now_cycles();
  void delay_us(uint32_t us);

 private:
  WrapExtender32 ext_;
};

class Outputs final : public BoardOutputs {
 public:
  void init();
  void set_camera_trigger(bool active) override;
  void set_light_level(uint8_t channel, uint16_t level_permille) override;
};

class Spi0 final : public SpiBus {
 public:
  void init();
  void select(bool selected) override;
  uint8_t transfer(uint8_t out) override;
  void reset_w5500(CycleClock& clock);
};

// STIM300 receive path: UART0 interrupt -> byte ring -> main loop.
class StimUart {
 public:
  void init(uint32_t baud);
  void isr();
  size_t drain(uint8_t* out, size_t cap);
  uint32_t overruns() const { return __atomic_load_n(&overruns_, __ATOMIC_RELAXED); }

 private:
  SpscRing<uint8_t, 1024> ring_;
  uint32_t overruns_ = 0;
};

// TOV input and leak inputs.
void init_inputs();
bool tov_pin_low();
uint8_t read_leak_mask();
// Puts `handler` in the vector table (in RAM) and enables the interrupt at `priority` (0 = highest,
// steps of 16 on the K20's 4 priority bits).
void install_isr(uint32_t irq, void (*handler)(), uint8_t priority);
// Acknowledges the TOV pin interrupt; true if it was the TOV pin.
bool tov_isr_ack();
uint8_t reset_cause();
uint32_t unique_id_hash();

}  // namespace teensy32
}  // namespace syncboard
