// The sync-board application core (issue 4 item 3; thesis section 5.1.1).
//
//  - counts STIM300 TOV pulses (falling edge = sample tick) and timestamps each datagram at
//    its pulse with the 64-bit board microsecond clock;
//  - collects the datagram bytes that arrive between the falling and the rising TOV edge and
//    forwards timestamp + pulse counter + raw bytes to the host;
//  - triggers both cameras on every n-th pulse (n from the host, default 6) and reports each
//    trigger with a trigger sequence number;
//  - answers NTP-style time-sync requests with (t1, t2, t3);
//  - runs the start-up camera-offset routine (a trigger every period, 2 s by default);
//  - sets the light levels, debounces the leak inputs into alarm messages, and sends a boot
//    message and a 1 Hz status heartbeat. Every frame carries a sequence number.
//
// Concurrency: isr_tov_edge() runs in the TOV pin interrupt; everything else runs in the main
// loop. They share only the edge ring (SPSC) and a few word-sized fields accessed atomically.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "interfaces.hpp"
#include "protocol.hpp"
#include "spsc_ring.hpp"

namespace syncboard {

constexpr uint8_t kFirmwareMajor = 1;
constexpr uint8_t kFirmwareMinor = 0;
constexpr uint16_t kMaxTriggerRatio = 1000;
constexpr uint16_t kMaxLightLevel = 1000;
constexpr uint8_t kLightChannels = 2;
constexpr uint32_t kMinCalibrationPeriodMs = 100;
constexpr uint32_t kMaxCalibrationPeriodMs = 60000;
constexpr uint16_t kMaxCalibrationCount = 1000;

struct BoardConfig {
  uint32_t boot_id = 0;
  uint8_t reset_cause = 0;
  uint16_t imu_rate_hz = 125;           // nominal, reported in BOOT
  uint16_t trigger_ratio = 6;           // trigger the cameras every n-th pulse (0 = off)
  uint32_t trigger_pulse_us = 1000;     // width of the camera trigger pulse
  uint32_t status_period_us = 1000000;  // STATUS heartbeat period
  uint32_t leak_debounce_us = 20000;    // leak input must be stable this long
  uint32_t leak_repeat_us = 1000000;    // LEAK_ALARM repeat period while wet
  uint32_t tov_rise_guard_us = 50;      // wait after the TOV rise for the last UART bytes
  uint32_t tov_timeout_us = 4000;       // close a datagram without a rise after this
  uint32_t imu_alive_timeout_us = 100000;
};

struct BoardCounters {
  uint32_t datagrams_forwarded = 0;
  uint32_t datagrams_flagged = 0;
  uint32_t host_frames_rejected = 0;
  uint32_t uart_bytes_discarded = 0;
  uint32_t tx_failures = 0;
};

class SyncBoard {
 public:
  SyncBoard(const BoardConfig& cfg, PacketLink& link, BoardOutputs& outputs, MicrosClock& clock);

  // Sets the boot id and reset cause when they are only known after construction (the Teensy
  // derives the boot id at run time). Call before start().
  void set_boot_identity(uint32_t boot_id, uint8_t reset_cause);
  // Sends BOOT and the first STATUS. Call once before anything else.
  void start(uint64_t now_us);

  // --- TOV interrupt context -------------------------------------------------------------
  // One TOV edge: low = true for the falling edge (sample tick), false for the rising edge.
  void isr_tov_edge(bool low, uint64_t t_us);

  // --- main-loop context -------------------------------------------------------------------
  // Bytes from the STIM300 UART, in arrival order. The hardware layer drains its UART buffer
  // into here before each poll(), so bytes are seen before the rising edge is handled.
  void on_uart_bytes(const uint8_t* data, size_t n);
  // One datagram from the host, received at board time t_rx_us.
  void on_host_packet(const uint8_t* data, size_t n, uint64_t t_rx_us);
  // Raw leak-sensor inputs (bit i = sensor i wet), sampled at now_us.
  void set_leak_inputs(uint8_t mask, uint64_t now_us);
  // Processes queued edges and timers.
  void poll(uint64_t now_us);
  // Earliest board time at which poll() has work to do (UINT64_MAX if none).
  uint64_t next_deadline_us() const;

  const BoardCounters& counters() const { return counters_; }
  uint32_t pulse_count() const { return __atomic_load_n(&isr_pulse_count_, __ATOMIC_RELAXED); }
  uint16_t trigger_ratio() const { return __atomic_load_n(&ratio_, __ATOMIC_RELAXED); }
  bool calibrating() const { return calibrating_; }
  uint32_t events_dropped() const { return __atomic_load_n(&isr_events_dropped_, __ATOMIC_RELAXED); }
  uint32_t tx_seq() const { return tx_seq_; }

 private:
  struct TovEvent {
    uint64_t t_us;
    uint32_t pulse;
    uint8_t low;
    uint8_t triggered;
  };

  void handle_edge(const TovEvent& e);
  bool datagram_complete(uint8_t next) const;
  bool advance_to_queued_pulse();
  void close_datagram(uint16_t extra_flags, uint64_t t_rise_us);
  void fire_calibration_trigger();
  void end_calibration();
  void send_trigger(uint64_t t_us, uint32_t pulse, uint8_t source);
  void send_status(uint64_t now_us);
  void send_leak(uint64_t now_us);
  void send_ack(uint32_t seq, uint8_t type, AckResult r);
  void handle_command(const FrameView& f, uint64_t t_rx_us);
  template <typename Msg>
  void send(MsgType type, const Msg& m);
  void send_frame(size_t n);

  BoardConfig cfg_;
  PacketLink& link_;
  BoardOutputs& out_;
  MicrosClock& clock_;

  // shared with the ISR
  SpscRing<TovEvent, 32> edges_;
  uint32_t isr_pulse_count_ = 0;
  uint32_t isr_divider_ = 0;
  uint32_t isr_events_dropped_ = 0;
  uint16_t ratio_ = 6;
  uint8_t divider_reset_request_ = 0;
  uint8_t isr_triggering_enabled_ = 1;  // 0 while the offset routine owns the trigger line

  // main loop only
  uint32_t tx_seq_ = 0;
  uint8_t tx_buf_[kMaxFrame] = {};
  BoardCounters counters_;
  uint32_t events_dropped_seen_ = 0;

  bool open_ = false;
  TovEvent cur_ = {};
  uint8_t raw_[kImuRawMax] = {};
  size_t raw_len_ = 0;
  bool raw_overflow_ = false;
  bool cur_events_lost_ = false;
  uint64_t last_pulse_us_ = 0;
  bool seen_pulse_ = false;

  uint32_t triggers_fired_ = 0;
  bool trigger_high_ = false;
  uint64_t trigger_release_us_ = 0;

  bool calibrating_ = false;
  uint64_t cal_next_us_ = 0;
  uint32_t cal_period_us_ = 0;
  uint16_t cal_remaining_ = 0;

  uint16_t light_[kLightChannels] = {0, 0};

  uint8_t leak_candidate_ = 0;
  uint64_t leak_candidate_since_us_ = 0;
  uint8_t leak_stable_ = 0;
  uint64_t leak_next_repeat_us_ = 0;

  uint64_t next_status_us_ = 0;
};

}  // namespace syncboard
