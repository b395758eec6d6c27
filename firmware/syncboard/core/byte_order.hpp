// Little-endian wire helpers (the sync-board protocol) and big-endian helpers (STIM300 fields).
// Portable C++17: freestanding headers only.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace syncboard {

inline void put_u16le(uint8_t* p, uint16_t v) {
  p[0] = static_cast<uint8_t>(v);
  p[1] = static_cast<uint8_t>(v >> 8);
}

inline void put_u32le(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}

inline void put_u64le(uint8_t* p, uint64_t v) {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}

inline uint16_t get_u16le(const uint8_t* p) {
  return static_cast<uint16_t>(p[0] | (p[1] << 8));
}

inline uint32_t get_u32le(const uint8_t* p) {
  uint32_t v = 0;
  for (int i = 3; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

inline uint64_t get_u64le(const uint8_t* p) {
  uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

inline void put_u16be(uint8_t* p, uint16_t v) {
  p[0] = static_cast<uint8_t>(v >> 8);
  p[1] = static_cast<uint8_t>(v);
}

inline void put_u32be(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<uint8_t>(v >> (24 - 8 * i));
}

inline uint16_t get_u16be(const uint8_t* p) {
  return static_cast<uint16_t>((p[0] << 8) | p[1]);
}

inline uint32_t get_u32be(const uint8_t* p) {
  return (static_cast<uint32_t>(p[0]) << 24) | (static_cast<uint32_t>(p[1]) << 16) |
         (static_cast<uint32_t>(p[2]) << 8) | p[3];
}

// 24-bit two's complement, most significant byte first (STIM300 sensor fields).
inline void put_s24be(uint8_t* p, int32_t v) {
  const uint32_t u = static_cast<uint32_t>(v) & 0xFFFFFFu;
  p[0] = static_cast<uint8_t>(u >> 16);
  p[1] = static_cast<uint8_t>(u >> 8);
  p[2] = static_cast<uint8_t>(u);
}

inline int32_t get_s24be(const uint8_t* p) {
  uint32_t u = (static_cast<uint32_t>(p[0]) << 16) | (static_cast<uint32_t>(p[1]) << 8) | p[2];
  if (u & 0x800000u) u |= 0xFF000000u;
  return static_cast<int32_t>(u);
}

// Bounded sequential writer; once an operation would overflow, ok() stays false.
class ByteWriter {
 public:
  ByteWriter(uint8_t* buf, size_t cap) : buf_(buf), cap_(cap) {}
  void u8(uint8_t v) {
    if (room(1)) buf_[n_++] = v;
  }
  void u16(uint16_t v) {
    if (room(2)) { put_u16le(buf_ + n_, v); n_ += 2; }
  }
  void u32(uint32_t v) {
    if (room(4)) { put_u32le(buf_ + n_, v); n_ += 4; }
  }
  void u64(uint64_t v) {
    if (room(8)) { put_u64le(buf_ + n_, v); n_ += 8; }
  }
  void i64(int64_t v) { u64(static_cast<uint64_t>(v)); }
  void bytes(const uint8_t* p, size_t n) {
    if (!room(n)) return;
    for (size_t i = 0; i < n; ++i) buf_[n_ + i] = p[i];
    n_ += n;
  }
  size_t size() const { return n_; }
  bool ok() const { return ok_; }

 private:
  bool room(size_t k) {
    if (!ok_ || cap_ - n_ < k) { ok_ = false; return false; }
    return true;
  }
  uint8_t* buf_;
  size_t cap_;
  size_t n_ = 0;
  bool ok_ = true;
};

// Bounded sequential reader; reading past the end yields zeros and clears ok().
class ByteReader {
 public:
  ByteReader(const uint8_t* buf, size_t n) : buf_(buf), n_(n) {}
  uint8_t u8() { return room(1) ? buf_[pos_++] : 0; }
  uint16_t u16() {
    if (!room(2)) return 0;
    const uint16_t v = get_u16le(buf_ + pos_);
    pos_ += 2;
    return v;
  }
  uint32_t u32() {
    if (!room(4)) return 0;
    const uint32_t v = get_u32le(buf_ + pos_);
    pos_ += 4;
    return v;
  }
  uint64_t u64() {
    if (!room(8)) return 0;
    const uint64_t v = get_u64le(buf_ + pos_);
    pos_ += 8;
    return v;
  }
  int64_t i64() { return static_cast<int64_t>(u64()); }
  const uint8_t* rest(size_t* n) const {
    *n = n_ - pos_;
    return buf_ + pos_;
  }
  bool ok() const { return ok_; }

 private:
  bool room(size_t k) {
    if (!ok_ || n_ - pos_ < k) { ok_ = false; return false; }
    return true;
  }
  const uint8_t* buf_;
  size_t n_;
  size_t pos_ = 0;
  bool ok_ = true;
};

}  // namespace syncboard
