#include "crc32.hpp"

namespace syncboard {
namespace {

struct CrcTable {
  uint32_t v[256];
};

constexpr CrcTable make_reflected_table(uint32_t poly_reflected) {
  CrcTable t{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? (c >> 1) ^ poly_reflected : (c >> 1);
    t.v[i] = c;
  }
  return t;
}

constexpr CrcTable make_msb_first_table(uint32_t poly) {
  CrcTable t{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i << 24;
    for (int k = 0; k < 8; ++k) c = (c & 0x80000000u) ? (c << 1) ^ poly : (c << 1);
    t.v[i] = c;
  }
  return t;
}

// Built at compile time, placed in flash (.rodata) on the Teensy.
constexpr CrcTable kIsoHdlc = make_reflected_table(0xEDB88320u);
constexpr CrcTable kMpeg2 = make_msb_first_table(0x04C11DB7u);

}  // namespace

uint32_t crc32_iso_hdlc(const uint8_t* data, size_t n, uint32_t crc) {
  uint32_t c = ~crc;
  for (size_t i = 0; i < n; ++i) c = kIsoHdlc.v[(c ^ data[i]) & 0xFFu] ^ (c >> 8);
  return ~c;
}

uint32_t crc32_mpeg2(const uint8_t* data, size_t n, uint32_t crc) {
  uint32_t c = crc;
  for (size_t i = 0; i < n; ++i) c = kMpeg2.v[((c >> 24) ^ data[i]) & 0xFFu] ^ (c << 8);
  return c;
}

}  // namespace syncboard
