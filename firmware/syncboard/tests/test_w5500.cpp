// The W5500 UDP driver against a behavioural model of the chip's SPI register file.
#include <cstring>
#include <deque>
#include <vector>

#include "byte_order.hpp"
#include "harness.hpp"
#include "w5500.hpp"

using namespace syncboard;

namespace {

// Models the W5500 as the datasheet describes it: SPI frames of address, control byte and
// data; common and socket register blocks; 2 KB TX/RX buffers per socket with wrapping
// addresses; Sn_CR commands OPEN/CLOSE/SEND/RECV, cleared once taken; Sn_IR write-1-to-clear.
class W5500Model final : public SpiBus {
 public:
  W5500Model() {
    common_[0x39] = 0x04;  // VERSIONR
    common_[0x2E] = 0x01;  // PHYCFGR: link up
    for (auto& s : sock_) put_u16be(&s[0x20], 2048);  // Sn_TX_FSR
  }
  void select(bool selected) override {
    selected_ = selected;
    pos_ = 0;
  }
  uint8_t transfer(uint8_t out) override {
    if (!selected_) return 0;
    ++bytes_;
    if (pos_ == 0) { addr_ = static_cast<uint16_t>(out << 8); ++pos_; return 0; }
    if (pos_ == 1) { addr_ |= out; ++pos_; return 0; }
    if (pos_ == 2) { control_ = out; ++pos_; return 0; }
    const uint8_t block = control_ >> 3;
    const bool write = (control_ & 0x04) != 0;
    uint8_t* cell = locate(block, addr_);
    ++addr_;
    if (write) {
      if ((block & 3) == 1 && addr_ - 1 == 0x02) {
        *cell = static_cast<uint8_t>(*cell & ~out);  // Sn_IR: write 1 to clear
      } else {
        *cell = out;
      }
      after_write(block, static_cast<uint16_t>(addr_ - 1));
      return 0;
    }
    return *cell;
  }
  // The network delivers a datagram from ip:port into socket 0's RX buffer.
  void deliver(const uint8_t ip[4], uint16_t port, const std::vector<uint8_t>& data) {
    auto& s = sock_[0];
    uint16_t wr = rx_wr_;
    uint8_t hdr[8];
    std::memcpy(hdr, ip, 4);
    put_u16be(hdr + 4, port);
    put_u16be(hdr + 6, static_cast<uint16_t>(data.size()));
    for (uint8_t b : hdr) rx_[0][wr++ & 2047] = b;
    for (uint8_t b : data) rx_[0][wr++ & 2047] = b;
    rx_wr_ = wr;
    put_u16be(&s[0x26], static_cast<uint16_t>(get_u16be(&s[0x26]) + 8 + data.size()));
  }
  struct Sent {
    uint8_t ip[4];
    uint16_t port;
    std::vector<uint8_t> data;
  };
  std::vector<Sent> sent;
  bool complete_sends = true;
  uint8_t common_[0x40] = {};
  uint8_t sock_[8][0x30] = {};
  long bytes_ = 0;

 private:
  uint8_t* locate(uint8_t block, uint16_t addr) {
    if (block == 0) return &common_[addr % sizeof common_];
    const uint8_t s = block >> 2;
    switch (block & 3) {
      case 1: return &sock_[s][addr % 0x30];
      case 2: return &tx_[s][addr & 2047];
      default: return &rx_[s][addr & 2047];
    }
  }
  void after_write(uint8_t block, uint16_t addr) {
    if (block == 0 && addr == 0x00 && (common_[0] & 0x80)) common_[0] &= 0x7F;  // reset done
    if ((block & 3) != 1 || addr != 0x01) return;
    auto& s = sock_[block >> 2];
    switch (s[0x01]) {
      case 0x01: s[0x03] = (s[0x00] & 0x0F) == 0x02 ? 0x22 : 0x00; break;  // OPEN
      case 0x10: s[0x03] = 0x00; break;                                     // CLOSE
      case 0x20: {                                                          // SEND
        const uint16_t rd = get_u16be(&s[0x22]);
        const uint16_t wr = get_u16be(&s[0x24]);
        Sent p;
        std::memcpy(p.ip, &s[0x0C], 4);
        p.port = get_u16be(&s[0x10]);
        for (uint16_t a = rd; a != wr; ++a) p.data.push_back(tx_[block >> 2][a & 2047]);
        sent.push_back(p);
        put_u16be(&s[0x22], wr);
        if (complete_sends) s[0x02] |= 0x10;  // SEND_OK
        break;
      }
      case 0x40: {  // RECV: the host moved Sn_RX_RD; recompute the received size
        const uint16_t rd = get_u16be(&s[0x28]);
        put_u16be(&s[0x26], static_cast<uint16_t>(rx_wr_ - rd));
        break;
      }
      default: break;
    }
    s[0x01] = 0;
  }
  bool selected_ = false;
  int pos_ = 0;
  uint16_t addr_ = 0;
  uint8_t control_ = 0;
  uint8_t tx_[8][2048] = {};
  uint8_t rx_[8][2048] = {};
  uint16_t rx_wr_ = 0;
};

NetConfig config() {
  NetConfig c{{0x02, 0x53, 0x42, 1, 2, 3}, {192, 168, 1, 20}, {255, 255, 255, 0}, {192, 168, 1, 1},
              5700, {192, 168, 1, 10}, 5701};
  return c;
}

}  // namespace

TEST(w5500_init_programs_addresses_and_opens_udp) {
  W5500Model chip;
  W5500Udp net(chip);
  CHECK(net.init(config()) == W5500InitResult::Ok);
  CHECK_EQ(chip.common_[0x0F], 192);
  CHECK_EQ(chip.common_[0x12], 20);   // SIPR last byte
  CHECK_EQ(chip.common_[0x09], 0x02);  // SHAR first byte
  CHECK_EQ(chip.common_[0x08], 0);     // SUBR last byte
  CHECK_EQ(chip.sock_[0][0x00], 0x02);  // UDP mode
  CHECK_EQ(get_u16be(&chip.sock_[0][0x04]), 5700);
  CHECK_EQ(get_u16be(&chip.sock_[0][0x10]), 5701);
  CHECK_EQ(chip.sock_[0][0x03], 0x22);  // SOCK_UDP
  CHECK(net.link_up());
}

TEST(w5500_reports_missing_chip) {
  W5500Model chip;
  chip.common_[0x39] = 0x00;
  W5500Udp net(chip);
  CHECK(net.init(config()) == W5500InitResult::NoChip);
}

TEST(w5500_send_and_wraparound) {
  W5500Model chip;
  W5500Udp net(chip);
  CHECK(net.init(config()) == W5500InitResult::Ok);
  std::vector<uint8_t> d(700);
  for (int round = 0; round < 5; ++round) {  // 3500 bytes through a 2 KB buffer
    for (size_t i = 0; i < d.size(); ++i) d[i] = static_cast<uint8_t>(i + round);
    CHECK(net.send(d.data(), d.size()));
    CHECK(chip.sent.back().data == d);
  }
  CHECK_EQ(chip.sent.size(), 5u);
  CHECK_EQ(chip.sent[0].ip[3], 10);
  CHECK_EQ(chip.sent[0].port, 5701);
  CHECK(!net.send(d.data(), 0));
  std::vector<uint8_t> huge(W5500Udp::kMaxUdpPayload + 1);
  CHECK(!net.send(huge.data(), huge.size()));
  // a send the chip has not completed makes the next one fail fast
  chip.complete_sends = false;
  CHECK(net.send(d.data(), 10));
  CHECK(!net.send(d.data(), 10));
  CHECK_EQ(chip.sent.size(), 6u);
  chip.sock_[0][0x02] |= 0x10;
  CHECK(net.send(d.data(), 10));
  CHECK_EQ(chip.sent.size(), 7u);
}

TEST(w5500_receive_datagrams) {
  W5500Model chip;
  W5500Udp net(chip);
  CHECK(net.init(config()) == W5500InitResult::Ok);
  uint8_t buf[2048];
  CHECK_EQ(net.receive(buf, sizeof buf), 0u);
  const uint8_t host[4] = {192, 168, 1, 10};
  for (int round = 0; round < 6; ++round) {  // wraps the 2 KB RX buffer
    std::vector<uint8_t> a(500, static_cast<uint8_t>(round)), b(3, 0xEE);
    chip.deliver(host, 5701, a);
    chip.deliver(host, 5701, b);
    CHECK_EQ(net.receive(buf, sizeof buf), 500u);
    CHECK(std::memcmp(buf, a.data(), 500) == 0);
    CHECK_EQ(net.receive(buf, sizeof buf), 3u);
    CHECK_EQ(buf[2], 0xEE);
    CHECK_EQ(net.receive(buf, sizeof buf), 0u);
  }
  // truncation to the caller's buffer still consumes the whole entry
  std::vector<uint8_t> c(100, 0x11), e(4, 0x22);
  chip.deliver(host, 1, c);
  chip.deliver(host, 1, e);
  CHECK_EQ(net.receive(buf, 10), 10u);
  CHECK_EQ(net.receive(buf, sizeof buf), 4u);
  CHECK_EQ(buf[0], 0x22);
}
