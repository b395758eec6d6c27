// Teensy 3.2 firmware entry points. The Teensyduino start-up code (clocks at F_CPU/F_BUS,
// vector table in RAM, static constructors) calls setup() once and loop() forever.
#include "crc32.hpp"
#include "mk20dx256.hpp"
#include "protocol.hpp"
#include "sync_board.hpp"
#include "teensy32_config.hpp"
#include "teensy32_hal.hpp"
#include "w5500.hpp"

void setup();
void loop();

namespace syncboard {
namespace teensy32 {
namespace {

CycleClock g_clock;
Outputs g_outputs;
Spi0 g_spi;
StimUart g_uart;
W5500Udp g_net(g_spi, 0);
SyncBoard g_board_obj(BoardConfig{}, g_net, g_outputs, g_clock);
SyncBoard* g_board = nullptr;  // set once setup() has started the core
bool g_net_ok = false;
uint64_t g_next_net_retry_us = 0;

void tov_isr() {
  if (!tov_isr_ack()) return;
  const uint64_t t = g_clock.now_us();
  if (g_board != nullptr) g_board->isr_tov_edge(tov_pin_low(), t);
}

void uart_isr() { g_uart.isr(); }

NetConfig net_config() {
  NetConfig c{};
  const uint32_t uid = unique_id_hash();
  const uint8_t mac[6] = {0x02, 0x53, 0x42, static_cast<uint8_t>(uid >> 16),
                          static_cast<uint8_t>(uid >> 8), static_cast<uint8_t>(uid)};
  for (int i = 0; i < 6; ++i) c.mac[i] = mac[i];  // locally administered, from the chip UID
  for (int i = 0; i < 4; ++i) {
    c.ip[i] = kBoardIp[i];
    c.subnet[i] = kSubnet[i];
    c.gateway[i] = kGateway[i];
    c.dest_ip[i] = kHostIp[i];
  }
  c.local_port = kBoardPort;
  c.dest_port = kHostPort;
  return c;
}

bool bring_up_network() {
  g_spi.reset_w5500(g_clock);
  return g_net.init(net_config()) == W5500InitResult::Ok;
}

}  // namespace
}  // namespace teensy32
}  // namespace syncboard

void setup() {
  using namespace syncboard;
  using namespace syncboard::teensy32;
  g_clock.init();
  g_outputs.init();
  init_inputs();
  g_spi.init();
  g_net_ok = bring_up_network();
  // Boot id: chip UID mixed with the cycle count after the W5500 start-up, the reset cause
  // and the network result. The reset timing varies by microseconds from boot to boot; the
  // host also detects a reboot from the sequence and pulse counters restarting.
  uint8_t seed[12];
  const uint64_t cyc = g_clock.now_cycles();
  const uint32_t uid = unique_id_hash();
  for (int i = 0; i < 8; ++i) seed[i] = static_cast<uint8_t>(cyc >> (8 * i));
  for (int i = 0; i < 4; ++i) seed[8 + i] = static_cast<uint8_t>(uid >> (8 * i));
  g_board_obj.set_boot_identity(crc32_iso_hdlc(seed, sizeof seed), reset_cause());
  g_uart.init(kStimBaud);
  install_isr(k20::kIrqUart0Status, uart_isr, 32);
  g_board_obj.start(g_clock.now_us());
  g_board = &g_board_obj;
  install_isr(k20::kIrqPortD, tov_isr, 0);  // highest priority: the timestamp is taken here
}

void loop() {
  using namespace syncboard;
  using namespace syncboard::teensy32;
  uint8_t buf[kMaxFrame];
  // 1. UART bytes first, so the core sees them before it handles the edges that follow.
  size_t n;
  while ((n = g_uart.drain(buf, sizeof buf)) > 0) g_board->on_uart_bytes(buf, n);
  // 2. host datagrams, stamped when taken from the W5500
  if (g_net_ok) {
    while ((n = g_net.receive(buf, sizeof buf)) > 0) g_board->on_host_packet(buf, n, g_clock.now_us());
  }
  // 3. inputs and timers
  const uint64_t now = g_clock.now_us();
  g_board->set_leak_inputs(read_leak_mask(), now);
  g_board->poll(now);
  if (!g_net_ok && now >= g_next_net_retry_us) {
    g_net_ok = bring_up_network();
    g_next_net_retry_us = g_clock.now_us() + 1000000u;
  }
}
