// The two CRC-32 variants the board needs. Portable C++17, freestanding headers only.
//  - CRC-32/ISO-HDLC (the zlib/Ethernet CRC: reflected, poly 0x04C11DB7, init and xor-out
//    0xFFFFFFFF) protects every sync-board protocol frame (docs/syncboard-protocol.md).
//  - CRC-32/MPEG-2 (MSB first, init 0xFFFFFFFF, no xor-out) is the STIM300 datagram CRC
//    (reference stim300.md section 4).
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace syncboard {

// Chainable: pass the previous result as `crc` to continue a running CRC (start with 0).
uint32_t crc32_iso_hdlc(const uint8_t* data, size_t n, uint32_t crc = 0);

// Raw MPEG-2 register update; start with 0xFFFFFFFF. The result is the CRC (no final xor).
uint32_t crc32_mpeg2(const uint8_t* data, size_t n, uint32_t crc = 0xFFFFFFFFu);

}  // namespace syncboard
