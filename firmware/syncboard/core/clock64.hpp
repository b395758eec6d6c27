// Extends a wrapping 32-bit hardware counter (the Cortex-M4 DWT cycle counter) to 64 bits.
// Calls must be serialised by the caller (the Teensy layer disables interrupts around them)
// and come at least once per wrap period of the counter.
#pragma once

#include <stdint.h>

namespace syncboard {

class WrapExtender32 {
 public:
  uint64_t extend(uint32_t raw) {
    total_ += static_cast<uint32_t>(raw - last_);  // modular difference handles one wrap
    last_ = raw;
    return total_;
  }
  void reset(uint32_t raw) {
    last_ = raw;
    total_ = 0;
  }

 private:
  uint32_t last_ = 0;
  uint64_t total_ = 0;
};

// Converts a 64-bit cycle count to microseconds without overflowing for any realistic uptime.
inline uint64_t cycles_to_us(uint64_t cycles, uint32_t cpu_hz) {
  const uint32_t per_us = cpu_hz / 1000000u;
  return cycles / per_us;
}

}  // namespace syncboard
