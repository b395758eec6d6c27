// Single-producer single-consumer ring buffer: an interrupt handler produces, the main loop
// consumes. Indices are accessed with GCC atomic builtins (plain 32-bit loads and stores on a
// Cortex-M4, which has one core; the release/acquire orders keep the compiler from moving the
// slot access across the index update).
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace syncboard {

template <typename T, uint32_t N>
class SpscRing {
  static_assert(N >= 2 && (N & (N - 1)) == 0, "capacity must be a power of two");

 public:
  // Producer side. False (item dropped) when full.
  bool push(const T& item) {
    const uint32_t head = __atomic_load_n(&head_, __ATOMIC_RELAXED);
    const uint32_t tail = __atomic_load_n(&tail_, __ATOMIC_ACQUIRE);
    if (head - tail >= N) return false;
    slots_[head & (N - 1)] = item;
    __atomic_store_n(&head_, head + 1, __ATOMIC_RELEASE);
    return true;
  }
  // Consumer side.
  bool peek(T& item) const {
    const uint32_t tail = __atomic_load_n(&tail_, __ATOMIC_RELAXED);
    const uint32_t head = __atomic_load_n(&head_, __ATOMIC_ACQUIRE);
    if (head == tail) return false;
    item = slots_[tail & (N - 1)];
    return true;
  }
  // The k-th queued item (0 = front), consumer side.
  bool peek_at(uint32_t k, T& item) const {
    const uint32_t tail = __atomic_load_n(&tail_, __ATOMIC_RELAXED);
    const uint32_t head = __atomic_load_n(&head_, __ATOMIC_ACQUIRE);
    if (head - tail <= k) return false;
    item = slots_[(tail + k) & (N - 1)];
    return true;
  }
  void pop() {
    const uint32_t tail = __atomic_load_n(&tail_, __ATOMIC_RELAXED);
    const uint32_t head = __atomic_load_n(&head_, __ATOMIC_ACQUIRE);
    if (head != tail) __atomic_store_n(&tail_, tail + 1, __ATOMIC_RELEASE);
  }
  bool pop(T& item) {
    if (!peek(item)) return false;
    pop();
    return true;
  }
  uint32_t size() const {
    return __atomic_load_n(&head_, __ATOMIC_ACQUIRE) - __atomic_load_n(&tail_, __ATOMIC_ACQUIRE);
  }
  static constexpr uint32_t capacity() { return N; }

 private:
  T slots_[N] = {};
  uint32_t head_ = 0;
  uint32_t tail_ = 0;
};

}  // namespace syncboard
