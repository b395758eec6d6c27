// UDP over a WIZnet W5500 (WIZ850io on the PJRC adaptor for the Teensy 3.2), driven through
// the SpiBus interface, so it is portable and host-testable. One socket in UDP mode, fixed
// destination (the host). W5500 datasheet facts used: SPI frame = 16-bit address, control
// byte (block select << 3 | read/write << 2 | operation mode 00 = variable length), data;
// common registers MR 0x0000, GAR 0x0001, SUBR 0x0005, SHAR 0x0009, SIPR 0x000F,
// PHYCFGR 0x002E, VERSIONR 0x0039 (= 0x04); socket registers Sn_MR 0x00, Sn_CR 0x01,
// Sn_IR 0x02, Sn_SR 0x03, Sn_PORT 0x04, Sn_DIPR 0x0C, Sn_DPORT 0x10, Sn_TX_FSR 0x20,
// Sn_TX_WR 0x24, Sn_RX_RSR 0x26, Sn_RX_RD 0x28; UDP receive entries start with an 8-byte
// header (source IP, source port, length; big-endian).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "interfaces.hpp"

namespace syncboard {

struct NetConfig {
  uint8_t mac[6];
  uint8_t ip[4];
  uint8_t subnet[4];
  uint8_t gateway[4];
  uint16_t local_port;
  uint8_t dest_ip[4];
  uint16_t dest_port;
};

enum class W5500InitResult : uint8_t { Ok = 0, NoChip = 1, ResetTimeout = 2, SocketFailed = 3 };

class W5500Udp final : public PacketLink {
 public:
  static constexpr size_t kMaxUdpPayload = 1472;

  explicit W5500Udp(SpiBus& spi, uint8_t socket = 0) : spi_(spi), socket_(socket & 7u) {}

  // Soft-resets the chip, programs the addresses and opens the UDP socket. The hardware
  // layer pulses the reset pin and waits for the PLL before calling this.
  W5500InitResult init(const NetConfig& cfg);
  bool link_up();

  bool send(const uint8_t* data, size_t len) override;
  size_t receive(uint8_t* buf, size_t cap) override;

  uint32_t send_failures() const { return send_failures_; }
  uint32_t receive_errors() const { return receive_errors_; }

  // Control-byte block selects (exposed for the tests' W5500 model).
  static constexpr uint8_t kBlockCommon = 0x00;
  static constexpr uint8_t block_socket(uint8_t s) { return static_cast<uint8_t>((s << 2) | 1u); }
  static constexpr uint8_t block_tx(uint8_t s) { return static_cast<uint8_t>((s << 2) | 2u); }
  static constexpr uint8_t block_rx(uint8_t s) { return static_cast<uint8_t>((s << 2) | 3u); }

 private:
  void access(uint16_t addr, uint8_t block, const uint8_t* wdata, uint8_t* rdata, size_t n);
  void write_bytes(uint16_t addr, uint8_t block, const uint8_t* data, size_t n);
  void read_bytes(uint16_t addr, uint8_t block, uint8_t* data, size_t n);
  uint8_t read8(uint16_t addr, uint8_t block);
  void write8(uint16_t addr, uint8_t block, uint8_t v);
  uint16_t read16_stable(uint16_t addr, uint8_t block);
  void write16(uint16_t addr, uint8_t block, uint16_t v);
  bool command(uint8_t cmd);

  SpiBus& spi_;
  uint8_t socket_;
  bool send_pending_ = false;
  uint32_t send_failures_ = 0;
  uint32_t receive_errors_ = 0;
};

}  // namespace syncboard
