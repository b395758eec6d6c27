// syncboard-emulator: plays the Teensy sync board on UDP, running the same portable core
// (core/sync_board.cpp) that the firmware runs. It generates STIM300 0x93 datagrams at the IMU
// rate (or replays a capture file, or forwards a live byte stream from a pty/FIFO), simulates
// the TOV edges, and adds network jitter, packet loss, and board clock offset and drift.
//
// stdout carries one JSON object per line: "ready" (ports, boot id and the true clock model),
// "reboot", "leak", "status" and "exit". stdin accepts: "leak MASK", "reboot", "status",
// "quit". Run with --help for the options.
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <termios.h>
#include <unistd.h>
#ifdef __linux__
#include <sys/prctl.h>
#endif

#include <cmath>
#include <deque>
#include <memory>
#include <queue>
#include <random>
#include <string>
#include <vector>

#include "posix_udp.hpp"
#include "sim_clock.hpp"
#include "stim300.hpp"
#include "sync_board.hpp"

namespace syncboard {
namespace host {
namespace {

volatile sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }

struct Options {
  std::string host_addr = "127.0.0.1";
  uint16_t host_port = 5701;
  std::string board_addr = "127.0.0.1";
  uint16_t board_port = 5700;
  double imu_rate_hz = 125.0;
  long trigger_ratio = 6;
  double jitter_ms = 0.0;
  double drop_prob = 0.0;
  double drift_ppm = 0.0;
  bool has_offset = false;
  double clock_offset_ms = 0.0;
  bool has_seed = false;
  uint64_t seed = 0;
  bool has_boot_id = false;
  uint32_t boot_id = 0;
  std::string stim_source;
  double duration_s = 0.0;
  long trigger_pulse_us = 1000;
  double status_period_ms = 1000.0;
  long uart_baud = 921600;
};

const char* kUsage =
    "usage: syncboard-emulator [options]\n"
    "  --host-addr A        host IPv4 address to send to (127.0.0.1)\n"
    "  --host-port P        host UDP port (5701)\n"
    "  --board-addr A       address the board binds (127.0.0.1)\n"
    "  --board-port P       board UDP port, 0 = any free port (5700)\n"
    "  --imu-rate-hz F      STIM300 sample rate (125)\n"
    "  --trigger-ratio N    camera trigger every N-th sample at boot, 0 = off (6)\n"
    "  --jitter-ms F        uniform [0, F] ms extra delay on every datagram, each way (0)\n"
    "  --drop-prob F        probability of losing each datagram the board sends (0)\n"
    "  --drift-ppm F        board clock rate error (0)\n"
    "  --clock-offset-ms F  host CLOCK_MONOTONIC minus board clock at start; default: the\n"
    "                       board clock starts at 0 like a power-on\n"
    "  --seed N             random seed for jitter, loss and boot id (random)\n"
    "  --boot-id N          boot id of the first boot (random)\n"
    "  --stim-source PATH   regular file: replay its STIM300 datagrams at the IMU rate;\n"
    "                       pty/FIFO/char device: forward datagrams as they arrive\n"
    "  --trigger-pulse-us N camera trigger pulse width (1000)\n"
    "  --status-period-ms F STATUS heartbeat period (1000)\n"
    "  --uart-baud N        STIM300 bit rate, sets the TOV low time (921600)\n"
    "  --duration-s F       exit after F seconds (0 = run until 'quit' or a signal)\n";

bool parse_double(const char* s, double lo, double hi, double* out) {
  char* end = nullptr;
  errno = 0;
  const double v = strtod(s, &end);
  if (errno != 0 || end == s || *end != '\0' || !std::isfinite(v) || v < lo || v > hi) return false;
  *out = v;
  return true;
}

bool parse_long(const char* s, long lo, long hi, long* out) {
  char* end = nullptr;
  errno = 0;
  const long long v = strtoll(s, &end, 0);
  if (errno != 0 || end == s || *end != '\0' || v < lo || v > hi) return false;
  *out = static_cast<long>(v);
  return true;
}

int parse_options(int argc, char** argv, Options& o) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      fputs(kUsage, stdout);
      return 1;
    }
    if (i + 1 >= argc) {
      fprintf(stderr, "syncboard-emulator: option %s needs a value\n%s", a.c_str(), kUsage);
      return 2;
    }
    const char* v = argv[++i];
    long l = 0;
    double d = 0;
    bool ok = true;
    if (a == "--host-addr") {
      o.host_addr = v;
    } else if (a == "--board-addr") {
      o.board_addr = v;
    } else if (a == "--host-port") {
      ok = parse_long(v, 1, 65535, &l);
      o.host_port = static_cast<uint16_t>(l);
    } else if (a == "--board-port") {
      ok = parse_long(v, 0, 65535, &l);
      o.board_port = static_cast<uint16_t>(l);
    } else if (a == "--imu-rate-hz") {
      ok = parse_double(v, 1.0, 2000.0, &o.imu_rate_hz);
    } else if (a == "--trigger-ratio") {
      ok = parse_long(v, 0, kMaxTriggerRatio, &o.trigger_ratio);
    } else if (a == "--jitter-ms") {
      ok = parse_double(v, 0.0, 1000.0, &o.jitter_ms);
    } else if (a == "--drop-prob") {
      ok = parse_double(v, 0.0, 1.0, &o.drop_prob);
    } else if (a == "--drift-ppm") {
      ok = parse_double(v, -10000.0, 10000.0, &o.drift_ppm);
    } else if (a == "--clock-offset-ms") {
      ok = parse_double(v, -1e12, 1e12, &o.clock_offset_ms);
      o.has_offset = true;
    } else if (a == "--seed") {
      ok = parse_long(v, 0, 0x7FFFFFFFFFFFFFFFL, &l);
      o.seed = static_cast<uint64_t>(l);
      o.has_seed = true;
    } else if (a == "--boot-id") {
      ok = parse_long(v, 0, 0xFFFFFFFFL, &l);
      o.boot_id = static_cast<uint32_t>(l);
      o.has_boot_id = true;
    } else if (a == "--stim-source") {
      o.stim_source = v;
    } else if (a == "--trigger-pulse-us") {
      ok = parse_long(v, 1, 100000, &o.trigger_pulse_us);
    } else if (a == "--status-period-ms") {
      ok = parse_double(v, 10.0, 3600000.0, &o.status_period_ms);
    } else if (a == "--uart-baud") {
      ok = parse_long(v, 9600, 10000000, &o.uart_baud);
    } else if (a == "--duration-s") {
      ok = parse_double(v, 0.0, 1e7, &o.duration_s);
    } else {
      fprintf(stderr, "syncboard-emulator: unknown option %s\n%s", a.c_str(), kUsage);
      return 2;
    }
    (void)d;
    if (!ok) {
      fprintf(stderr, "syncboard-emulator: bad value '%s' for %s\n", v, a.c_str());
      return 2;
    }
  }
  if (o.trigger_pulse_us * o.imu_rate_hz >= 1e6) {
    fprintf(stderr, "syncboard-emulator: --trigger-pulse-us must be shorter than an IMU period\n");
    return 2;
  }
  return 0;
}

// Datagrams waiting out their simulated network delay.
class DelayLine {
 public:
  void push(const uint8_t* data, size_t n, int64_t release_ns) {
    q_.push(Item{release_ns, order_++, std::vector<uint8_t>(data, data + n)});
  }
  bool pop_due(int64_t now_ns, std::vector<uint8_t>* out) {
    if (q_.empty() || q_.top().release_ns > now_ns) return false;
    *out = q_.top().data;
    q_.pop();
    return true;
  }
  int64_t next_release_ns() const { return q_.empty() ? INT64_MAX : q_.top().release_ns; }
  void clear() { q_ = {}; }

 private:
  struct Item {
    int64_t release_ns;
    uint64_t order;
    std::vector<uint8_t> data;
  };
  struct Later {
    bool operator()(const Item& a, const Item& b) const {
      return a.release_ns != b.release_ns ? a.release_ns > b.release_ns : a.order > b.order;
    }
  };
  std::priority_queue<Item, std::vector<Item>, Later> q_;
  uint64_t order_ = 0;
};

// Board -> host path with injected jitter and loss.
class JitterLink final : public PacketLink {
 public:
  JitterLink(PosixUdpLink& sock, double jitter_ms, double drop_prob, std::mt19937_64& rng)
      : sock_(sock), jitter_ns_(jitter_ms * 1e6), drop_prob_(drop_prob), rng_(rng) {}

  bool send(const uint8_t* data, size_t len) override {
    ++sent_;
    if (drop_prob_ > 0 && std::uniform_real_distribution<double>(0, 1)(rng_) < drop_prob_) {
      ++dropped_;
      return true;  // lost on the wire: the board cannot tell
    }
    if (jitter_ns_ <= 0) return sock_.send(data, len);
    const double d = std::uniform_real_distribution<double>(0, jitter_ns_)(rng_);
    line_.push(data, len, monotonic_ns() + static_cast<int64_t>(d));
    return true;
  }
  size_t receive(uint8_t*, size_t) override { return 0; }

  void flush(int64_t now_ns) {
    std::vector<uint8_t> p;
    while (line_.pop_due(now_ns, &p)) sock_.send(p.data(), p.size());
  }
  int64_t next_release_ns() const { return line_.next_release_ns(); }
  uint64_t sent() const { return sent_; }
  uint64_t dropped() const { return dropped_; }

 private:
  PosixUdpLink& sock_;
  double jitter_ns_;
  double drop_prob_;
  std::mt19937_64& rng_;
  DelayLine line_;
  uint64_t sent_ = 0;
  uint64_t dropped_ = 0;
};

class EmuOutputs final : public BoardOutputs {
 public:
  void set_camera_trigger(bool active) override {
    if (active && !level_) ++exposures_;
    level_ = active;
  }
  void set_light_level(uint8_t channel, uint16_t level) override {
    if (channel < kLightChannels) light_[channel] = level;
  }
  uint64_t exposures() const { return exposures_; }

 private:
  bool level_ = false;
  uint64_t exposures_ = 0;
  uint16_t light_[kLightChannels] = {0, 0};
};

// Where the STIM300 bytes come from.
class StimSource {
 public:
  enum class Kind { Generator, File, Stream };

  bool open(const Options& o, std::string* err) {
    rate_hz_ = o.imu_rate_hz;
    if (o.stim_source.empty()) return true;
    struct stat st{};
    if (stat(o.stim_source.c_str(), &st) != 0) {
      *err = "cannot open STIM300 source '" + o.stim_source + "': " + strerror(errno);
      return false;
    }
    if (S_ISREG(st.st_mode)) return load_file(o.stim_source, err);
    fd_ = ::open(o.stim_source.c_str(), O_RDONLY | O_NONBLOCK | O_NOCTTY);
    if (fd_ < 0) {
      *err = "cannot open STIM300 source '" + o.stim_source + "': " + strerror(errno);
      return false;
    }
    if (isatty(fd_)) {
      termios t{};
      if (tcgetattr(fd_, &t) == 0) {
        cfmakeraw(&t);
        tcsetattr(fd_, TCSANOW, &t);
      }
    }
    kind_ = Kind::Stream;
    return true;
  }

  Kind kind() const { return kind_; }
  int fd() const { return fd_; }
  size_t file_datagrams() const { return file_.size(); }

  // Next datagram for a paced tick (generator or file replay).
  size_t next_paced(uint8_t* out, size_t cap) {
    if (kind_ == Kind::File) {
      const std::vector<uint8_t>& d = file_[file_pos_];
      file_pos_ = (file_pos_ + 1) % file_.size();
      if (d.size() > cap) return 0;
      for (size_t i = 0; i < d.size(); ++i) out[i] = d[i];
      return d.size();
    }
    const double t = static_cast<double>(tick_) / rate_hz_;
    const double kTwoPi = 6.283185307179586;
    const int32_t gyro[3] = {static_cast<int32_t>(8192 * std::sin(kTwoPi * 0.5 * t)),
                             static_cast<int32_t>(4096 * std::cos(kTwoPi * 0.3 * t)), 123};
    const int32_t acc[3] = {static_cast<int32_t>(5243 * std::sin(kTwoPi * 0.2 * t)), -1311,
                            524288};  // 10 g unit: 2^19 counts per g
    const int32_t incl[3] = {static_cast<int32_t>(41943 * std::sin(kTwoPi * 0.2 * t)), -10486,
                             4194304};  // 2^22 counts per g
    const uint8_t counter = static_cast<uint8_t>(tick_ * static_cast<uint64_t>(2000.0 / rate_hz_));
    ++tick_;
    return stim300::build_rate_acc_incl(gyro, acc, incl, 0x00, counter, 500, out, cap);
  }

  // Reads what the stream has; returns false on end of stream.
  bool read_stream() {
    uint8_t buf[512];
    for (;;) {
      const ssize_t n = ::read(fd_, buf, sizeof buf);
      if (n > 0) {
        size_t off = 0;
        while (off < static_cast<size_t>(n)) {
          const size_t k = scanner_.feed(buf + off, static_cast<size_t>(n) - off);
          off += k;
          uint8_t d[stim300::kMaxDatagram];
          size_t len;
          while ((len = scanner_.next(d, sizeof d)) > 0) ready_.emplace_back(d, d + len);
          if (k == 0) break;
        }
        continue;
      }
      if (n == 0) return false;
      return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR;
    }
  }
  bool pop_stream(std::vector<uint8_t>* out) {
    if (ready_.empty()) return false;
    *out = ready_.front();
    ready_.pop_front();
    return true;
  }
  uint32_t stream_discarded() const { return scanner_.bytes_discarded(); }

 private:
  bool load_file(const std::string& path, std::string* err) {
    FILE* f = fopen(path.c_str(), "rb");
    if (f == nullptr) {
      *err = "cannot open STIM300 source '" + path + "': " + strerror(errno);
      return false;
    }
    stim300::Scanner sc;
    uint8_t buf[4096];
    size_t n;
    uint8_t d[stim300::kMaxDatagram];
    while ((n = fread(buf, 1, sizeof buf, f)) > 0) {
      size_t off = 0;
      while (off < n) {
        off += sc.feed(buf + off, n - off);
        size_t len;
        while ((len = sc.next(d, sizeof d)) > 0) file_.emplace_back(d, d + len);
      }
    }
    fclose(f);
    if (file_.empty()) {
      *err = "no valid STIM300 datagram in '" + path + "'";
      return false;
    }
    kind_ = Kind::File;
    return true;
  }

  Kind kind_ = Kind::Generator;
  double rate_hz_ = 125.0;
  uint64_t tick_ = 0;
  int fd_ = -1;
  std::vector<std::vector<uint8_t>> file_;
  size_t file_pos_ = 0;
  stim300::Scanner scanner_;
  std::deque<std::vector<uint8_t>> ready_;
};

void print_clock(const char* event, uint32_t boot_id, const SimulatedClock& c, const char* extra) {
  printf("{\"event\":\"%s\",\"boot_id\":%u,\"clock_host_ref_ns\":%lld,\"clock_board_ref_us\":%llu,"
         "\"clock_drift_ppm\":%.17g%s}\n",
         event, boot_id, static_cast<long long>(c.host_ref_ns()),
         static_cast<unsigned long long>(c.board_ref_us()), c.drift_ppm(), extra);
  fflush(stdout);
}

class Emulator {
 public:
  explicit Emulator(const Options& o) : o_(o) {}

  int run() {
    std::string err;
    if (!stim_.open(o_, &err)) {
      fprintf(stderr, "syncboard-emulator: %s\n", err.c_str());
      return 2;
    }
    if (!sock_.open(o_.board_addr, o_.board_port, o_.host_addr, o_.host_port)) {
      fprintf(stderr, "syncboard-emulator: %s\n", sock_.error().c_str());
      return 2;
    }
    rng_.seed(o_.has_seed ? o_.seed : std::random_device{}());
    const int64_t h0 = monotonic_ns();
    uint64_t b0 = 0;
    if (o_.has_offset) {
      const long double b = static_cast<long double>(h0) / 1000.0L -
                            static_cast<long double>(o_.clock_offset_ms) * 1000.0L;
      if (b < 0) {
        fprintf(stderr, "syncboard-emulator: --clock-offset-ms %.3f exceeds the host monotonic "
                        "time (%.3f ms); use a smaller or negative offset\n",
                o_.clock_offset_ms, static_cast<double>(h0) / 1e6);
        return 2;
      }
      b0 = static_cast<uint64_t>(llroundl(b));
    }
    clock_ = std::make_unique<SimulatedClock>(h0, b0, o_.drift_ppm);
    link_ = std::make_unique<JitterLink>(sock_, o_.jitter_ms, o_.drop_prob, rng_);
    const uint32_t boot_id = o_.has_boot_id ? o_.boot_id : static_cast<uint32_t>(rng_());
    char extra[512];
    snprintf(extra, sizeof extra,
             ",\"board_port\":%u,\"host_port\":%u,\"imu_rate_hz\":%.17g,\"trigger_ratio\":%ld,"
             "\"jitter_ms\":%.17g,\"drop_prob\":%.17g,\"stim_source\":\"%s\"",
             sock_.local_port(), o_.host_port, o_.imu_rate_hz, o_.trigger_ratio, o_.jitter_ms,
             o_.drop_prob,
             stim_.kind() == StimSource::Kind::Generator ? "generator"
             : stim_.kind() == StimSource::Kind::File    ? "file"
                                                         : "stream");
    print_clock("ready", boot_id, *clock_, extra);
    boot(boot_id, h0);
    const int64_t end_ns = o_.duration_s > 0 ? h0 + static_cast<int64_t>(o_.duration_s * 1e9) : INT64_MAX;
    loop(end_ns);
    printf("{\"event\":\"exit\",\"frames_sent\":%llu,\"frames_dropped\":%llu,\"pulses\":%u,"
           "\"camera_exposures\":%llu,\"host_frames_rejected\":%u}\n",
           static_cast<unsigned long long>(link_->sent()),
           static_cast<unsigned long long>(link_->dropped()), board_->pulse_count(),
           static_cast<unsigned long long>(outputs_.exposures()),
           board_->counters().host_frames_rejected);
    fflush(stdout);
    return 0;
  }

 private:
  void boot(uint32_t boot_id, int64_t now_ns) {
    BoardConfig cfg;
    cfg.boot_id = boot_id;
    cfg.reset_cause = static_cast<uint8_t>(ResetCause::Emulator);
    cfg.imu_rate_hz = static_cast<uint16_t>(std::lround(o_.imu_rate_hz));
    cfg.trigger_ratio = static_cast<uint16_t>(o_.trigger_ratio);
    cfg.trigger_pulse_us = static_cast<uint32_t>(o_.trigger_pulse_us);
    cfg.status_period_us = static_cast<uint32_t>(o_.status_period_ms * 1000.0);
    board_ = std::make_unique<SyncBoard>(cfg, *link_, outputs_, *clock_);
    boot_id_ = boot_id;
    board_->start(clock_->board_us_at(now_ns));
    next_tick_ns_ = now_ns + period_ns();
    tick_index_ = 0;
    tick_origin_ns_ = now_ns;
    rise_.clear();
  }

  void reboot(int64_t now_ns) {
    rx_.clear();
    clock_ = std::make_unique<SimulatedClock>(now_ns, 0, o_.drift_ppm);  // clock restarts at 0
    const uint32_t id = static_cast<uint32_t>(rng_());
    print_clock("reboot", id, *clock_, "");
    boot(id, now_ns);
  }

  double period_ns() const { return 1e9 / o_.imu_rate_hz; }
  int64_t tx_ns(size_t bytes) const {
    return static_cast<int64_t>(static_cast<double>(bytes) * 10.0 * 1e9 / static_cast<double>(o_.uart_baud));
  }

  // Falling edge at the sample tick, the datagram bytes, then the rising edge after the last bit.
  void pulse(int64_t t_fall_ns, const uint8_t* d, size_t n) {
    board_->isr_tov_edge(true, clock_->board_us_at(t_fall_ns));
    Pending p;
    p.t_rise_ns = t_fall_ns + tx_ns(n) + 2000;
    p.bytes.assign(d, d + n);
    rise_.push_back(p);
  }

  void handle_stdin() {
    char buf[256];
    const ssize_t n = ::read(0, buf, sizeof buf);
    if (n <= 0) {
      if (n == 0 || (errno != EAGAIN && errno != EINTR)) stdin_open_ = false;
      return;
    }
    line_.append(buf, static_cast<size_t>(n));
    size_t pos;
    while ((pos = line_.find('\n')) != std::string::npos) {
      const std::string cmd = line_.substr(0, pos);
      line_.erase(0, pos + 1);
      command(cmd);
    }
  }

  void command(const std::string& cmd) {
    if (cmd.rfind("leak", 0) == 0) {
      long m = 0;
      const std::string arg = cmd.size() > 5 ? cmd.substr(5) : "";
      if (!parse_long(arg.c_str(), 0, 255, &m)) {
        fprintf(stderr, "syncboard-emulator: bad leak mask '%s'\n", arg.c_str());
        return;
      }
      leak_mask_ = static_cast<uint8_t>(m);
      printf("{\"event\":\"leak\",\"mask\":%ld}\n", m);
    } else if (cmd == "reboot") {
      reboot(monotonic_ns());
    } else if (cmd == "status") {
      printf("{\"event\":\"status\",\"boot_id\":%u,\"pulses\":%u,\"trigger_ratio\":%u,"
             "\"frames_sent\":%llu,\"frames_dropped\":%llu,\"camera_exposures\":%llu}\n",
             boot_id_, board_->pulse_count(), board_->trigger_ratio(),
             static_cast<unsigned long long>(link_->sent()),
             static_cast<unsigned long long>(link_->dropped()),
             static_cast<unsigned long long>(outputs_.exposures()));
    } else if (cmd == "quit") {
      g_stop = 1;
    } else if (!cmd.empty()) {
      fprintf(stderr, "syncboard-emulator: unknown command '%s'\n", cmd.c_str());
    }
    fflush(stdout);
  }

  void loop(int64_t end_ns) {
    std::vector<uint8_t> pkt;
    uint8_t buf[kMaxFrame + 64];
    uint8_t dg[stim300::kMaxDatagram];
    const bool paced = stim_.kind() != StimSource::Kind::Stream;
    bool stream_open = !paced;
    const double jitter_ns = o_.jitter_ms * 1e6;
    while (!g_stop) {
      int64_t now = monotonic_ns();
      if (now >= end_ns) break;
      // 1. TOV edges and UART bytes due, in time order (as the wires deliver them)
      for (;;) {
        const int64_t t_tick = paced ? next_tick_ns_ : INT64_MAX;
        const int64_t t_rise = rise_.empty() ? INT64_MAX : rise_.front().t_rise_ns;
        if (std::min(t_tick, t_rise) > now) break;
        if (t_rise <= t_tick) {
          const Pending& p = rise_.front();
          board_->on_uart_bytes(p.bytes.data(), p.bytes.size());  // the UART has them first
          board_->isr_tov_edge(false, clock_->board_us_at(p.t_rise_ns));
          rise_.pop_front();
        } else {
          const size_t n = stim_.next_paced(dg, sizeof dg);
          pulse(next_tick_ns_, dg, n);
          ++tick_index_;
          next_tick_ns_ = tick_origin_ns_ +
                          static_cast<int64_t>(static_cast<double>(tick_index_ + 1) * period_ns());
        }
      }
      // 3. host datagrams: network delay, then the board takes them
      size_t n;
      while ((n = sock_.receive(buf, sizeof buf)) > 0) {
        const double d = jitter_ns > 0 ? std::uniform_real_distribution<double>(0, jitter_ns)(rng_) : 0;
        rx_.push(buf, n, now + static_cast<int64_t>(d));
      }
      while (rx_.pop_due(monotonic_ns(), &pkt)) {
        board_->on_host_packet(pkt.data(), pkt.size(), clock_->now_us());
      }
      // 4. inputs and timers
      now = monotonic_ns();
      const uint64_t now_b = clock_->board_us_at(now);
      board_->set_leak_inputs(leak_mask_, now_b);
      board_->poll(now_b);
      link_->flush(monotonic_ns());
      // 5. sleep until the next thing to do
      int64_t wake = end_ns;
      if (paced) wake = std::min(wake, next_tick_ns_);
      if (!rise_.empty()) wake = std::min(wake, rise_.front().t_rise_ns);
      wake = std::min(wake, rx_.next_release_ns());
      wake = std::min(wake, link_->next_release_ns());
      const uint64_t bd = board_->next_deadline_us();
      if (bd != UINT64_MAX) wake = std::min(wake, clock_->host_ns_at(bd));
      int64_t timeout_ns = wake - monotonic_ns();
      if (timeout_ns < 0) timeout_ns = 0;
      if (timeout_ns > 100000000) timeout_ns = 100000000;
      pollfd fds[3];
      nfds_t nf = 0;
      fds[nf++] = pollfd{sock_.fd(), POLLIN, 0};
      const int stdin_idx = stdin_open_ ? static_cast<int>(nf) : -1;
      if (stdin_open_) fds[nf++] = pollfd{0, POLLIN, 0};
      const int stream_idx = stream_open ? static_cast<int>(nf) : -1;
      if (stream_open) fds[nf++] = pollfd{stim_.fd(), POLLIN, 0};
      timespec ts{static_cast<time_t>(timeout_ns / 1000000000), static_cast<long>(timeout_ns % 1000000000)};
      const int r = ppoll(fds, nf, &ts, nullptr);
      if (r <= 0) continue;
      if (stdin_idx >= 0 && (fds[stdin_idx].revents & (POLLIN | POLLHUP | POLLERR)) != 0) handle_stdin();
      if (stream_idx >= 0 && (fds[stream_idx].revents & (POLLIN | POLLHUP | POLLERR)) != 0) {
        if (!stim_.read_stream()) stream_open = false;
        const int64_t t_arrival = monotonic_ns();
        while (stim_.pop_stream(&pkt)) {
          // the datagram has fully arrived: its TOV fell one transmission time earlier
          pulse(t_arrival - tx_ns(pkt.size()) - 2000, pkt.data(), pkt.size());
        }
        if (!stream_open) {
          printf("{\"event\":\"stream_closed\",\"bytes_discarded\":%u}\n", stim_.stream_discarded());
          fflush(stdout);
        }
      }
    }
  }

  struct Pending {
    int64_t t_rise_ns = 0;
    std::vector<uint8_t> bytes;
  };

  Options o_;
  StimSource stim_;
  PosixUdpLink sock_;
  std::mt19937_64 rng_;
  std::unique_ptr<SimulatedClock> clock_;
  std::unique_ptr<JitterLink> link_;
  EmuOutputs outputs_;
  std::unique_ptr<SyncBoard> board_;
  uint32_t boot_id_ = 0;
  DelayLine rx_;
  std::deque<Pending> rise_;
  int64_t next_tick_ns_ = 0;
  int64_t tick_origin_ns_ = 0;
  uint64_t tick_index_ = 0;
  uint8_t leak_mask_ = 0;
  bool stdin_open_ = true;
  std::string line_;
};

}  // namespace
}  // namespace host
}  // namespace syncboard

int main(int argc, char** argv) {
  syncboard::host::Options o;
  const int rc = syncboard::host::parse_options(argc, argv, o);
  if (rc != 0) return rc == 1 ? 0 : rc;
  signal(SIGINT, syncboard::host::on_signal);
  signal(SIGTERM, syncboard::host::on_signal);
  signal(SIGPIPE, SIG_IGN);
#ifdef __linux__
  // Wake on time: the default 50 us timer slack would add to every simulated network delay.
  prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL);
#endif
  syncboard::host::Emulator emu(o);
  return emu.run();
}
