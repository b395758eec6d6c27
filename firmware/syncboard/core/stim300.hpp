// STIM300 datagram framing facts the board and the emulator need (reference stim300.md,
// sections 1.4, 2.1 and 4): identifier -> length, CRC-32/MPEG-2 with the dummy-byte rule,
// a builder for the 0x93 rate+acc+incl normal-mode datagram, and a resynchronising scanner.
// Portable C++17, freestanding headers only.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace syncboard {
namespace stim300 {

constexpr size_t kMaxDatagram = 67;  // 0xAF/0xF7 with CR/LF is 65; two bytes of margin
constexpr uint8_t kIdRateAccIncl = 0x93;
constexpr size_t kRateAccInclLength = 38;

// Bytes covered by the CRC (identifier included) for a known identifier; 0 if unknown.
size_t bytes_before_crc(uint8_t id);

// Total datagram length without CR/LF (covered bytes + 4 CRC bytes); 0 if unknown.
size_t datagram_length(uint8_t id);

// CRC over `covered` bytes followed by (4 - covered % 4) % 4 zero dummy bytes.
uint32_t datagram_crc(const uint8_t* d, size_t covered);

// True if [d, d+n) is exactly one datagram with a known identifier and a matching CRC,
// optionally followed by CR LF.
bool is_valid_datagram(const uint8_t* d, size_t n);

// Builds a 0x93 datagram (rate, acceleration, inclination; 38 bytes, no CR/LF) from raw
// counts. Returns 38, or 0 if cap < 38.
size_t build_rate_acc_incl(const int32_t gyro[3], const int32_t acc[3], const int32_t incl[3],
                           uint8_t status, uint8_t counter, uint16_t latency_us, uint8_t* out,
                           size_t cap);

// Splits a byte stream into datagrams: at the buffer head, a known identifier whose CRC
// matches is emitted; otherwise exactly one byte is discarded and the search goes on, so a
// false identifier or a truncated datagram never costs the next valid one. A CR LF pair right
// after a datagram is consumed as its trailer.
class Scanner {
 public:
  // Appends bytes; returns how many were taken (stops when the internal buffer is full).
  size_t feed(const uint8_t* data, size_t n);
  // Extracts the next complete datagram into out (cap >= kMaxDatagram); returns its length,
  // 0 if none is complete yet.
  size_t next(uint8_t* out, size_t cap);
  uint32_t bytes_discarded() const { return discarded_; }
  uint32_t datagrams() const { return datagrams_; }

 private:
  void drop(size_t k);
  uint8_t buf_[256] = {};
  size_t n_ = 0;
  uint32_t discarded_ = 0;
  uint32_t datagrams_ = 0;
};

}  // namespace stim300
}  // namespace syncboard
