// The emulated board clock: a linear map from host CLOCK_MONOTONIC to board microseconds with
// an offset and a rate error (drift), so the host's clock-sync estimator can be checked
// against a known truth:  board_us(h) = board_ref_us + (h - host_ref_ns) * (1 + drift) / 1000.
#pragma once

#include <math.h>
#include <stdint.h>
#include <time.h>

#include "interfaces.hpp"

namespace syncboard {
namespace host {

inline int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

class SimulatedClock final : public MicrosClock {
 public:
  SimulatedClock(int64_t host_ref_ns, uint64_t board_ref_us, double drift_ppm)
      : host_ref_ns_(host_ref_ns), board_ref_us_(board_ref_us), drift_ppm_(drift_ppm) {}

  uint64_t board_us_at(int64_t host_ns) const {
    const long double dt_us = static_cast<long double>(host_ns - host_ref_ns_) / 1000.0L *
                              (1.0L + static_cast<long double>(drift_ppm_) * 1e-6L);
    const long double b = static_cast<long double>(board_ref_us_) + floorl(dt_us);
    return b <= 0.0L ? 0 : static_cast<uint64_t>(b);
  }

  int64_t host_ns_at(uint64_t board_us) const {
    const long double db = static_cast<long double>(board_us) - static_cast<long double>(board_ref_us_);
    const long double dh = db * 1000.0L / (1.0L + static_cast<long double>(drift_ppm_) * 1e-6L);
    return host_ref_ns_ + static_cast<int64_t>(ceill(dh));
  }

  uint64_t now_us() override { return board_us_at(monotonic_ns()); }

  int64_t host_ref_ns() const { return host_ref_ns_; }
  uint64_t board_ref_us() const { return board_ref_us_; }
  double drift_ppm() const { return drift_ppm_; }

 private:
  int64_t host_ref_ns_;
  uint64_t board_ref_us_;
  double drift_ppm_;
};

}  // namespace host
}  // namespace syncboard
