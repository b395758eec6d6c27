#include "w5500.hpp"

#include "byte_order.hpp"

namespace syncboard {

namespace {
// common registers
constexpr uint16_t kMR = 0x0000;
constexpr uint16_t kGAR = 0x0001;
constexpr uint16_t kSUBR = 0x0005;
constexpr uint16_t kSHAR = 0x0009;
constexpr uint16_t kSIPR = 0x000F;
constexpr uint16_t kPHYCFGR = 0x002E;
constexpr uint16_t kVERSIONR = 0x0039;
constexpr uint8_t kMrReset = 0x80;
constexpr uint8_t kChipVersion = 0x04;
// socket registers
constexpr uint16_t kSnMR = 0x0000;
constexpr uint16_t kSnCR = 0x0001;
constexpr uint16_t kSnIR = 0x0002;
constexpr uint16_t kSnSR = 0x0003;
constexpr uint16_t kSnPORT = 0x0004;
constexpr uint16_t kSnDIPR = 0x000C;
constexpr uint16_t kSnDPORT = 0x0010;
constexpr uint16_t kSnTxFSR = 0x0020;
constexpr uint16_t kSnTxWR = 0x0024;
constexpr uint16_t kSnRxRSR = 0x0026;
constexpr uint16_t kSnRxRD = 0x0028;
constexpr uint8_t kModeUdp = 0x02;
constexpr uint8_t kCmdOpen = 0x01;
constexpr uint8_t kCmdClose = 0x10;
constexpr uint8_t kCmdSend = 0x20;
constexpr uint8_t kCmdRecv = 0x40;
constexpr uint8_t kIrSendOk = 0x10;
constexpr uint8_t kIrTimeout = 0x08;
constexpr uint8_t kStatusUdp = 0x22;
constexpr uint32_t kSpinLimit = 20000;  // bounded waits: never hang the main loop forever
}  // namespace

// One SPI frame: address, control byte, then n data bytes written from `wdata` (write frame)
// or read into `rdata` (read frame).
void W5500Udp::access(uint16_t addr, uint8_t block, const uint8_t* wdata, uint8_t* rdata,
                      size_t n) {
  spi_.select(true);
  spi_.transfer(static_cast<uint8_t>(addr >> 8));
  spi_.transfer(static_cast<uint8_t>(addr));
  spi_.transfer(static_cast<uint8_t>((block << 3) | (wdata != nullptr ? 0x04u : 0x00u)));
  for (size_t i = 0; i < n; ++i) {
    if (wdata != nullptr) {
      spi_.transfer(wdata[i]);
    } else {
      rdata[i] = spi_.transfer(0x00);
    }
  }
  spi_.select(false);
}

void W5500Udp::write_bytes(uint16_t addr, uint8_t block, const uint8_t* data, size_t n) {
  access(addr, block, data, nullptr, n);
}

void W5500Udp::read_bytes(uint16_t addr, uint8_t block, uint8_t* data, size_t n) {
  access(addr, block, nullptr, data, n);
}

uint8_t W5500Udp::read8(uint16_t addr, uint8_t block) {
  uint8_t v = 0;
  read_bytes(addr, block, &v, 1);
  return v;
}

void W5500Udp::write8(uint16_t addr, uint8_t block, uint8_t v) { write_bytes(addr, block, &v, 1); }

// 16-bit counters that the chip updates on its own are read until two reads agree.
uint16_t W5500Udp::read16_stable(uint16_t addr, uint8_t block) {
  uint8_t b[2];
  read_bytes(addr, block, b, 2);
  uint16_t v = get_u16be(b);
  for (int i = 0; i < 8; ++i) {
    read_bytes(addr, block, b, 2);
    const uint16_t w = get_u16be(b);
    if (w == v) break;
    v = w;
  }
  return v;
}

void W5500Udp::write16(uint16_t addr, uint8_t block, uint16_t v) {
  uint8_t b[2];
  put_u16be(b, v);
  write_bytes(addr, block, b, 2);
}

bool W5500Udp::command(uint8_t cmd) {
  const uint8_t sb = block_socket(socket_);
  write8(kSnCR, sb, cmd);
  for (uint32_t i = 0; i < kSpinLimit; ++i) {
    if (read8(kSnCR, sb) == 0) return true;  // the chip clears Sn_CR once it took the command
  }
  return false;
}

W5500InitResult W5500Udp::init(const NetConfig& cfg) {
  write8(kMR, kBlockCommon, kMrReset);
  bool reset_done = false;
  for (uint32_t i = 0; i < kSpinLimit; ++i) {
    if ((read8(kMR, kBlockCommon) & kMrReset) == 0) {
      reset_done = true;
      break;
    }
  }
  if (read8(kVERSIONR, kBlockCommon) != kChipVersion) return W5500InitResult::NoChip;
  if (!reset_done) return W5500InitResult::ResetTimeout;
  write_bytes(kGAR, kBlockCommon, cfg.gateway, 4);
  write_bytes(kSUBR, kBlockCommon, cfg.subnet, 4);
  write_bytes(kSHAR, kBlockCommon, cfg.mac, 6);
  write_bytes(kSIPR, kBlockCommon, cfg.ip, 4);
  const uint8_t sb = block_socket(socket_);
  command(kCmdClose);
  write8(kSnMR, sb, kModeUdp);
  write16(kSnPORT, sb, cfg.local_port);
  write_bytes(kSnDIPR, sb, cfg.dest_ip, 4);
  write16(kSnDPORT, sb, cfg.dest_port);
  if (!command(kCmdOpen)) return W5500InitResult::SocketFailed;
  if (read8(kSnSR, sb) != kStatusUdp) return W5500InitResult::SocketFailed;
  return W5500InitResult::Ok;
}

bool W5500Udp::link_up() { return (read8(kPHYCFGR, kBlockCommon) & 0x01u) != 0; }

// Non-blocking: a SEND the chip has not finished yet (e.g. while it resolves the host's MAC
// address by ARP) makes the next send() fail fast instead of stalling the main loop.
bool W5500Udp::send(const uint8_t* data, size_t len) {
  const uint8_t sb = block_socket(socket_);
  if (send_pending_) {
    const uint8_t ir = read8(kSnIR, sb);
    if ((ir & (kIrSendOk | kIrTimeout)) == 0) {
      ++send_failures_;
      return false;
    }
    write8(kSnIR, sb, static_cast<uint8_t>(ir & (kIrSendOk | kIrTimeout)));  // write 1 to clear
    if ((ir & kIrTimeout) != 0) ++send_failures_;  // the previous datagram never left
    send_pending_ = false;
  }
  if (len == 0 || len > kMaxUdpPayload || read16_stable(kSnTxFSR, sb) < len) {
    ++send_failures_;
    return false;
  }
  const uint16_t wr = read16_stable(kSnTxWR, sb);
  write_bytes(wr, block_tx(socket_), data, len);  // buffer addresses wrap inside the chip
  write16(kSnTxWR, sb, static_cast<uint16_t>(wr + len));
  if (!command(kCmdSend)) {
    ++send_failures_;
    return false;
  }
  send_pending_ = true;
  return true;
}

size_t W5500Udp::receive(uint8_t* buf, size_t cap) {
  const uint8_t sb = block_socket(socket_);
  const uint16_t rsr = read16_stable(kSnRxRSR, sb);
  if (rsr < 8) return 0;
  const uint16_t rd = read16_stable(kSnRxRD, sb);
  uint8_t hdr[8];
  read_bytes(rd, block_rx(socket_), hdr, 8);
  uint16_t len = get_u16be(hdr + 6);
  uint16_t consumed = static_cast<uint16_t>(8 + len);
  size_t copied = len < cap ? len : cap;
  if (len > rsr - 8) {  // inconsistent entry: drop everything that is queued
    ++receive_errors_;
    consumed = rsr;
    copied = 0;
  }
  if (copied > 0) read_bytes(static_cast<uint16_t>(rd + 8), block_rx(socket_), buf, copied);
  write16(kSnRxRD, sb, static_cast<uint16_t>(rd + consumed));
  command(kCmdRecv);
  return copied;
}

}  // namespace syncboard
