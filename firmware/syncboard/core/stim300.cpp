#include "stim300.hpp"

#include "byte_order.hpp"
#include "crc32.hpp"

namespace syncboard {
namespace stim300 {

size_t bytes_before_crc(uint8_t id) {
  switch (id) {
    // normal mode, AUX-era and rev.31 base identifiers
    case 0x90: return 14;
    case 0x91: return 24;
    case 0x92: return 24;
    case 0x93: return 34;
    case 0x94: return 21;
    case 0xA5: return 38;
    case 0xA6: return 38;
    case 0xA7: return 55;
    // + AUX (older units)
    case 0x98: return 18;
    case 0x99: return 28;
    case 0x9A: return 28;
    case 0x9B: return 38;
    case 0x9C: return 25;
    case 0xAD: return 42;
    case 0xAE: return 42;
    case 0xAF: return 59;
    // + PPS (rev.31 units)
    case 0xF0: return 18;
    case 0xF1: return 28;
    case 0xF2: return 28;
    case 0xF3: return 38;
    case 0xF4: return 25;
    case 0xF5: return 42;
    case 0xF6: return 42;
    case 0xF7: return 59;
    // special datagrams (no CR/LF, CR/LF identifiers)
    case 0xB1: case 0xB3: return 16;  // part number
    case 0xB5: case 0xB7: return 16;  // serial number
    case 0xBC: case 0xBD: return 22;  // configuration
    case 0xD1: case 0xD2: return 36;  // bias trim offset
    case 0xBE: case 0xBF: return 17;  // extended error
    default: return 0;
  }
}

size_t datagram_length(uint8_t id) {
  const size_t covered = bytes_before_crc(id);
  return covered == 0 ? 0 : covered + 4;
}

uint32_t datagram_crc(const uint8_t* d, size_t covered) {
  static const uint8_t kZeros[3] = {0, 0, 0};
  const uint32_t c = crc32_mpeg2(d, covered);
  return crc32_mpeg2(kZeros, (4 - covered % 4) % 4, c);
}

bool is_valid_datagram(const uint8_t* d, size_t n) {
  if (n == 0) return false;
  const size_t covered = bytes_before_crc(d[0]);
  if (covered == 0) return false;
  const size_t len = covered + 4;
  if (n == len + 2) {
    if (d[len] != 0x0D || d[len + 1] != 0x0A) return false;
  } else if (n != len) {
    return false;
  }
  return datagram_crc(d, covered) == get_u32be(d + covered);
}

size_t build_rate_acc_incl(const int32_t gyro[3], const int32_t acc[3], const int32_t incl[3],
                           uint8_t status, uint8_t counter, uint16_t latency_us, uint8_t* out,
                           size_t cap) {
  if (cap < kRateAccInclLength) return 0;
  out[0] = kIdRateAccIncl;
  for (int i = 0; i < 3; ++i) put_s24be(out + 1 + 3 * i, gyro[i]);
  out[10] = status;
  for (int i = 0; i < 3; ++i) put_s24be(out + 11 + 3 * i, acc[i]);
  out[20] = status;
  for (int i = 0; i < 3; ++i) put_s24be(out + 21 + 3 * i, incl[i]);
  out[30] = status;
  out[31] = counter;
  put_u16be(out + 32, latency_us);
  put_u32be(out + 34, datagram_crc(out, 34));
  return kRateAccInclLength;
}

size_t Scanner::feed(const uint8_t* data, size_t n) {
  size_t k = sizeof buf_ - n_;
  if (k > n) k = n;
  for (size_t i = 0; i < k; ++i) buf_[n_ + i] = data[i];
  n_ += k;
  return k;
}

void Scanner::drop(size_t k) {
  for (size_t i = k; i < n_; ++i) buf_[i - k] = buf_[i];
  n_ -= k;
}

size_t Scanner::next(uint8_t* out, size_t cap) {
  while (n_ > 0) {
    if (n_ >= 2 && buf_[0] == 0x0D && buf_[1] == 0x0A) {  // trailer of the previous datagram
      drop(2);
      continue;
    }
    const size_t covered = bytes_before_crc(buf_[0]);
    if (covered == 0) {
      if (buf_[0] == 0x0D && n_ == 1) return 0;  // maybe the first half of a trailer
      drop(1);
      ++discarded_;
      continue;
    }
    const size_t len = covered + 4;
    if (n_ < len) return 0;
    if (datagram_crc(buf_, covered) != get_u32be(buf_ + covered) || cap < len) {
      drop(1);
      ++discarded_;
      continue;
    }
    for (size_t i = 0; i < len; ++i) out[i] = buf_[i];
    drop(len);
    ++datagrams_;
    return len;
  }
  return 0;
}

}  // namespace stim300
}  // namespace syncboard
