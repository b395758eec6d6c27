// The sync-board core driven through its interfaces by an in-memory link, outputs and clock.
#include <cstring>
#include <vector>

#include "harness.hpp"
#include "protocol.hpp"
#include "stim300.hpp"
#include "sync_board.hpp"

using namespace syncboard;

namespace {

struct Sent {
  FrameView view;
  std::vector<uint8_t> bytes;
};

class RecordingLink final : public PacketLink {
 public:
  bool send(const uint8_t* data, size_t len) override {
    frames.emplace_back(data, data + len);
    return accept;
  }
  size_t receive(uint8_t*, size_t) override { return 0; }
  // All frames of one type, decoded.
  template <typename Msg>
  std::vector<Msg> all(MsgType t) const {
    std::vector<Msg> out;
    for (const auto& f : frames) {
      FrameView v{};
      if (decode_frame(f.data(), f.size(), v) != DecodeStatus::Ok || v.type != static_cast<uint8_t>(t)) continue;
      Msg m{};
      if (decode_payload(v, m)) out.push_back(m);
    }
    return out;
  }
  std::vector<uint32_t> seqs() const {
    std::vector<uint32_t> s;
    for (const auto& f : frames) {
      FrameView v{};
      if (decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok) s.push_back(v.seq);
    }
    return s;
  }
  std::vector<std::vector<uint8_t>> frames;
  bool accept = true;
};

class RecordingOutputs final : public BoardOutputs {
 public:
  void set_camera_trigger(bool active) override {
    if (active && !level) ++rising;
    level = active;
  }
  void set_light_level(uint8_t ch, uint16_t lvl) override { light[ch] = lvl; }
  bool level = false;
  int rising = 0;
  uint16_t light[2] = {0, 0};
};

class ManualClock final : public MicrosClock {
 public:
  uint64_t now_us() override { return t; }
  uint64_t t = 1000;
};

struct Rig {
  explicit Rig(BoardConfig cfg = BoardConfig{}) : board(cfg, link, out, clock) {
    board.start(clock.t);
  }
  // One STIM300 sample: falling edge at t, bytes, rising edge after `low_us`, then poll.
  void sample(uint64_t t, const uint8_t* d, size_t n, uint64_t low_us = 450) {
    clock.t = t;
    board.isr_tov_edge(true, t);
    board.poll(t);
    board.on_uart_bytes(d, n);
    board.isr_tov_edge(false, t + low_us);
    clock.t = t + low_us + 100;
    board.poll(clock.t);
  }
  template <typename Msg>
  void command(MsgType t, const Msg& m, uint32_t seq = 1) {
    uint8_t buf[kMaxFrame];
    const size_t n = encode_message(t, seq, m, buf, sizeof buf);
    board.on_host_packet(buf, n, clock.t);
  }
  void command_empty(MsgType t, uint32_t seq = 1) {
    uint8_t buf[kMaxFrame];
    const size_t n = encode_frame(t, seq, nullptr, 0, buf, sizeof buf);
    board.on_host_packet(buf, n, clock.t);
  }
  RecordingLink link;
  RecordingOutputs out;
  ManualClock clock;
  SyncBoard board;
};

std::vector<uint8_t> stim_datagram(uint8_t counter) {
  const int32_t g[3] = {1, 2, 3}, a[3] = {4, 5, 524288}, i[3] = {6, 7, 4194304};
  std::vector<uint8_t> d(38);
  stim300::build_rate_acc_incl(g, a, i, 0, counter, 500, d.data(), d.size());
  return d;
}

}  // namespace

TEST(boot_message_first_with_seq_zero) {
  BoardConfig cfg;
  cfg.boot_id = 0xCAFE;
  Rig r(cfg);
  const auto boots = r.link.all<BootMsg>(MsgType::Boot);
  CHECK_EQ(boots.size(), 1u);
  CHECK_EQ(boots[0].boot_id, 0xCAFEu);
  CHECK_EQ(boots[0].trigger_ratio, 6);
  CHECK_EQ(r.link.seqs()[0], 0u);
  CHECK_EQ(r.link.all<StatusMsg>(MsgType::Status).size(), 1u);
}

TEST(datagram_forwarded_with_pulse_timestamp) {
  Rig r;
  const auto d = stim_datagram(16);
  r.sample(10000, d.data(), d.size(), 430);
  const auto imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK_EQ(imu.size(), 1u);
  CHECK_EQ(imu[0].t_board_us, 10000u);
  CHECK_EQ(imu[0].pulse_count, 1u);
  CHECK_EQ(imu[0].tov_low_us, 430);
  CHECK_EQ(imu[0].raw_len, 38u);
  CHECK((imu[0].flags & kImuStimValid) != 0);
  CHECK((imu[0].flags & (kImuRiseMissing | kImuEmpty | kImuOverflow)) == 0);
  CHECK_EQ(r.board.counters().datagrams_forwarded, 1u);
  CHECK_EQ(r.board.counters().datagrams_flagged, 0u);
}

TEST(sequence_numbers_increase_by_one) {
  Rig r;
  const auto d = stim_datagram(0);
  for (int k = 0; k < 20; ++k) r.sample(10000 + 8000u * k, d.data(), d.size());
  const auto s = r.link.seqs();
  for (size_t i = 0; i < s.size(); ++i) CHECK_EQ(s[i], i);
}

TEST(triggers_every_nth_pulse_and_ratio_change) {
  Rig r;
  const auto d = stim_datagram(0);
  uint64_t t = 10000;
  for (int k = 0; k < 24; ++k, t += 8000) r.sample(t, d.data(), d.size());
  auto trig = r.link.all<TriggerMsg>(MsgType::Trigger);
  CHECK_EQ(trig.size(), 4u);
  for (size_t i = 0; i < trig.size(); ++i) {
    CHECK_EQ(trig[i].pulse_count, 6u * (i + 1));
    CHECK_EQ(trig[i].trigger_seq, i);
    CHECK_EQ(trig[i].source, static_cast<uint8_t>(TriggerSource::Imu));
  }
  CHECK_EQ(trig[1].t_board_us, 10000u + 11u * 8000u);
  CHECK_EQ(r.out.rising, 4);
  CHECK(r.out.level);  // the last trigger (pulse 24) is still inside its 1 ms pulse
  r.board.poll(t);
  CHECK(!r.out.level);  // released after the pulse width
  const auto imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  int flagged = 0;
  for (const auto& m : imu) flagged += (m.flags & kImuTriggered) ? 1 : 0;
  CHECK_EQ(flagged, 4);

  r.command(MsgType::SetTriggerRatio, SetTriggerRatioMsg{3}, 5);
  const auto acks = r.link.all<AckMsg>(MsgType::Ack);
  CHECK_EQ(acks.size(), 1u);
  CHECK_EQ(acks[0].acked_seq, 5u);
  CHECK_EQ(acks[0].result, static_cast<uint8_t>(AckResult::Ok));
  for (int k = 0; k < 9; ++k, t += 8000) r.sample(t, d.data(), d.size());
  trig = r.link.all<TriggerMsg>(MsgType::Trigger);
  CHECK_EQ(trig.size(), 7u);
  CHECK_EQ(trig[4].pulse_count, 27u);
  CHECK_EQ(trig[5].pulse_count, 30u);
  CHECK_EQ(trig[6].trigger_ratio, 3);

  r.command(MsgType::SetTriggerRatio, SetTriggerRatioMsg{0}, 6);  // off
  for (int k = 0; k < 12; ++k, t += 8000) r.sample(t, d.data(), d.size());
  CHECK_EQ(r.link.all<TriggerMsg>(MsgType::Trigger).size(), 7u);
  r.command(MsgType::SetTriggerRatio, SetTriggerRatioMsg{5000}, 7);
  CHECK_EQ(r.link.all<AckMsg>(MsgType::Ack).back().result, static_cast<uint8_t>(AckResult::BadValue));
  CHECK_EQ(r.board.trigger_ratio(), 0);
}

TEST(missing_rise_and_empty_and_overflow_flags) {
  Rig r;
  const auto d = stim_datagram(0);
  // no rising edge: closed by the next falling edge
  r.clock.t = 10000;
  r.board.isr_tov_edge(true, 10000);
  r.board.on_uart_bytes(d.data(), d.size());
  r.board.poll(10100);
  r.sample(18000, d.data(), d.size());
  auto imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK_EQ(imu.size(), 2u);
  CHECK((imu[0].flags & kImuRiseMissing) != 0);
  CHECK((imu[0].flags & kImuStimValid) != 0);
  CHECK((imu[1].flags & kImuRiseMissing) == 0);
  // no rising edge and no next pulse: closed by the timeout
  r.board.isr_tov_edge(true, 26000);
  r.board.poll(26000);
  r.board.poll(26000 + 3999);
  CHECK_EQ(r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram).size(), 2u);
  r.board.poll(26000 + 4000);
  imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK_EQ(imu.size(), 3u);
  CHECK((imu[2].flags & (kImuRiseMissing | kImuEmpty)) == (kImuRiseMissing | kImuEmpty));
  // too many bytes
  std::vector<uint8_t> big(200, 0xAA);
  r.sample(34000, big.data(), big.size());
  imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK((imu[3].flags & kImuOverflow) != 0);
  CHECK_EQ(imu[3].raw_len, kImuRawMax);
  CHECK_EQ(r.board.counters().uart_bytes_discarded, 200u - kImuRawMax);
  CHECK_EQ(r.board.counters().datagrams_flagged, 3u);
  // bytes outside any pulse are discarded and counted
  r.board.on_uart_bytes(d.data(), 5);
  CHECK_EQ(r.board.counters().uart_bytes_discarded, 200u - kImuRawMax + 5u);
}

TEST(rise_waits_for_guard_so_late_bytes_are_kept) {
  Rig r;
  const auto d = stim_datagram(0);
  r.board.isr_tov_edge(true, 10000);
  r.board.on_uart_bytes(d.data(), 30);
  r.board.isr_tov_edge(false, 10450);
  r.board.poll(10460);  // inside the guard: not closed yet
  CHECK_EQ(r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram).size(), 0u);
  CHECK_EQ(r.board.next_deadline_us(), 10500u);
  r.board.on_uart_bytes(d.data() + 30, 8);
  r.board.poll(10500);
  const auto imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK_EQ(imu.size(), 1u);
  CHECK_EQ(imu[0].raw_len, 38u);
  CHECK((imu[0].flags & kImuStimValid) != 0);
}

TEST(late_main_loop_still_splits_datagrams_by_pulse) {
  Rig r;
  const auto d1 = stim_datagram(1);
  const auto d2 = stim_datagram(2);
  // the main loop stalled for two samples: edges queued, bytes drained in one chunk
  r.board.isr_tov_edge(true, 10000);
  r.board.isr_tov_edge(false, 10420);
  r.board.isr_tov_edge(true, 18000);
  r.board.isr_tov_edge(false, 18420);
  std::vector<uint8_t> both(d1);
  both.insert(both.end(), d2.begin(), d2.end());
  r.board.on_uart_bytes(both.data(), both.size());
  r.board.poll(19000);
  auto imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK_EQ(imu.size(), 2u);
  CHECK_EQ(imu[0].pulse_count, 1u);
  CHECK_EQ(imu[0].tov_low_us, 420);
  CHECK_EQ(imu[1].t_board_us, 18000u);
  for (const auto& m : imu) {
    CHECK_EQ(m.raw_len, 38u);
    CHECK((m.flags & kImuStimValid) != 0);
    CHECK((m.flags & kImuRiseMissing) == 0);
  }
  CHECK(std::memcmp(imu[1].raw, d2.data(), 38) == 0);
  // the same with CR/LF after each datagram
  std::vector<uint8_t> crlf(d1);
  crlf.push_back(0x0D);
  crlf.push_back(0x0A);
  crlf.insert(crlf.end(), d2.begin(), d2.end());
  crlf.push_back(0x0D);
  crlf.push_back(0x0A);
  r.board.isr_tov_edge(true, 26000);
  r.board.isr_tov_edge(false, 26440);
  r.board.isr_tov_edge(true, 34000);
  r.board.isr_tov_edge(false, 34440);
  r.board.on_uart_bytes(crlf.data(), crlf.size());
  r.board.poll(35000);
  imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK_EQ(imu.size(), 4u);
  CHECK_EQ(imu[2].raw_len, 40u);
  CHECK_EQ(imu[3].raw_len, 40u);
  CHECK((imu[2].flags & kImuStimValid) != 0);
  CHECK((imu[3].flags & kImuStimValid) != 0);
}

TEST(edge_queue_overflow_is_reported) {
  Rig r;
  for (int k = 0; k < 40; ++k) r.board.isr_tov_edge(true, 10000 + 8000u * k);
  CHECK_EQ(r.board.events_dropped(), 8u);
  CHECK_EQ(r.board.pulse_count(), 40u);  // counting happens in the ISR, never lost
  r.board.poll(10000 + 8000u * 40);
  const auto imu = r.link.all<ImuDatagramMsg>(MsgType::ImuDatagram);
  CHECK(!imu.empty());
  CHECK((imu[0].flags & kImuEventsLost) != 0);
}

TEST(time_sync_reply_carries_t1_t2_t3) {
  Rig r;
  r.clock.t = 5000000;
  uint8_t buf[kMaxFrame];
  const size_t n = encode_message(MsgType::TimeSyncRequest, 3, TimeSyncRequestMsg{77, 1700000000123456789LL}, buf, sizeof buf);
  r.clock.t = 5000040;  // the reply is stamped later than the reception
  r.board.on_host_packet(buf, n, 5000000);
  const auto rep = r.link.all<TimeSyncReplyMsg>(MsgType::TimeSyncReply);
  CHECK_EQ(rep.size(), 1u);
  CHECK_EQ(rep[0].request_id, 77u);
  CHECK_EQ(rep[0].t1_host_ns, 1700000000123456789LL);
  CHECK_EQ(rep[0].t2_board_us, 5000000u);
  CHECK_EQ(rep[0].t3_board_us, 5000040u);
  CHECK(r.link.all<AckMsg>(MsgType::Ack).empty());
}

TEST(offset_calibration_routine) {
  BoardConfig cfg;
  cfg.status_period_us = 100000000;  // keep the heartbeat out of the way
  Rig r(cfg);
  const auto d = stim_datagram(0);
  r.clock.t = 100000;
  r.command(MsgType::StartOffsetCalibration, StartOffsetCalibrationMsg{2000, 3}, 9);
  CHECK(r.board.calibrating());
  uint64_t t = 100000;
  // 125 Hz samples for 7 s: calibration triggers at 0, 2, 4 s and no IMU triggers meanwhile
  for (int k = 0; k < 875; ++k, t += 8000) r.sample(t, d.data(), d.size());
  const auto trig = r.link.all<TriggerMsg>(MsgType::Trigger);
  std::vector<TriggerMsg> cal, imu;
  for (const auto& m : trig) (m.source == 1 ? cal : imu).push_back(m);
  CHECK_EQ(cal.size(), 3u);
  CHECK(cal[1].t_board_us - cal[0].t_board_us >= 2000000u);
  CHECK(cal[1].t_board_us - cal[0].t_board_us < 2010000u);
  CHECK(cal[2].t_board_us - cal[1].t_board_us < 2010000u);
  CHECK(!r.board.calibrating());
  CHECK(!imu.empty());
  CHECK(imu.front().t_board_us > cal.back().t_board_us);
  for (size_t i = 0; i < trig.size(); ++i) CHECK_EQ(trig[i].trigger_seq, i);
  // bad parameters are refused
  r.command(MsgType::StartOffsetCalibration, StartOffsetCalibrationMsg{50, 3}, 10);
  CHECK_EQ(r.link.all<AckMsg>(MsgType::Ack).back().result, static_cast<uint8_t>(AckResult::BadValue));
  // stop ends it early
  r.command(MsgType::StartOffsetCalibration, StartOffsetCalibrationMsg{2000, 100}, 11);
  r.sample(t, d.data(), d.size());
  t += 8000;
  CHECK(r.board.calibrating());
  r.command_empty(MsgType::StopOffsetCalibration, 12);
  r.sample(t, d.data(), d.size());
  r.board.poll(t + 5000);
  CHECK(!r.board.calibrating());
}

TEST(light_command_sets_output_and_status) {
  Rig r;
  r.command(MsgType::SetLight, SetLightMsg{1, 600}, 4);
  CHECK_EQ(r.out.light[1], 600);
  r.command(MsgType::SetLight, SetLightMsg{2, 600}, 5);
  r.command(MsgType::SetLight, SetLightMsg{0, 1001}, 6);
  const auto acks = r.link.all<AckMsg>(MsgType::Ack);
  CHECK_EQ(acks.size(), 3u);
  CHECK_EQ(acks[0].result, 0);
  CHECK_EQ(acks[1].result, static_cast<uint8_t>(AckResult::BadValue));
  CHECK_EQ(acks[2].result, static_cast<uint8_t>(AckResult::BadValue));
  r.command_empty(MsgType::GetStatus, 7);
  const auto st = r.link.all<StatusMsg>(MsgType::Status);
  CHECK_EQ(st.back().light_level_permille[1], 600);
  CHECK_EQ(st.back().light_level_permille[0], 0);
}

TEST(leak_debounce_alarm_repeat_and_clear) {
  BoardConfig cfg;
  cfg.status_period_us = 100000000;
  Rig r(cfg);
  r.board.set_leak_inputs(1, 10000);
  r.board.set_leak_inputs(0, 15000);  // a 5 ms glitch is ignored
  r.board.set_leak_inputs(0, 60000);
  CHECK(r.link.all<LeakAlarmMsg>(MsgType::LeakAlarm).empty());
  r.board.set_leak_inputs(2, 100000);
  r.board.set_leak_inputs(2, 110000);
  CHECK(r.link.all<LeakAlarmMsg>(MsgType::LeakAlarm).empty());
  r.board.set_leak_inputs(2, 120000);
  auto leak = r.link.all<LeakAlarmMsg>(MsgType::LeakAlarm);
  CHECK_EQ(leak.size(), 1u);
  CHECK_EQ(leak[0].leak_mask, 2);
  CHECK_EQ(leak[0].active, 1);
  CHECK_EQ(leak[0].t_board_us, 120000u);
  r.board.poll(1120000);  // repeated every second while wet
  CHECK_EQ(r.link.all<LeakAlarmMsg>(MsgType::LeakAlarm).size(), 2u);
  r.board.set_leak_inputs(0, 1200000);
  r.board.set_leak_inputs(0, 1220000);
  leak = r.link.all<LeakAlarmMsg>(MsgType::LeakAlarm);
  CHECK_EQ(leak.size(), 3u);
  CHECK_EQ(leak[2].active, 0);
  r.board.poll(5000000);
  CHECK_EQ(r.link.all<LeakAlarmMsg>(MsgType::LeakAlarm).size(), 3u);
}

TEST(status_heartbeat_and_imu_alive) {
  Rig r;
  const auto d = stim_datagram(0);
  r.sample(20000, d.data(), d.size());
  r.board.poll(1000 + 1000000);
  auto st = r.link.all<StatusMsg>(MsgType::Status);
  CHECK_EQ(st.size(), 2u);
  CHECK((st[1].state_flags & kStateImuAlive) == 0);  // last pulse was ~1 s ago
  CHECK((st[1].state_flags & kStateTriggerEnabled) != 0);
  CHECK_EQ(st[1].pulse_count, 1u);
  r.sample(2000000, d.data(), d.size());
  r.board.poll(2001000);
  st = r.link.all<StatusMsg>(MsgType::Status);
  CHECK_EQ(st.size(), 3u);
  CHECK((st[2].state_flags & kStateImuAlive) != 0);
  CHECK_EQ(st[2].datagrams_forwarded, 2u);
}

TEST(bad_host_frames_are_counted_and_answered_when_possible) {
  Rig r;
  uint8_t junk[20] = {0x53, 0x42, 1, 2, 2, 0};
  r.board.on_host_packet(junk, sizeof junk, 0);  // bad CRC / length: silent
  CHECK_EQ(r.board.counters().host_frames_rejected, 1u);
  CHECK(r.link.all<AckMsg>(MsgType::Ack).empty());
  uint8_t buf[kMaxFrame];
  size_t n = encode_frame(static_cast<MsgType>(0x42), 8, nullptr, 0, buf, sizeof buf);
  r.board.on_host_packet(buf, n, 0);
  n = encode_frame(MsgType::Boot, 9, junk, 20, buf, sizeof buf);  // a board->host type
  r.board.on_host_packet(buf, n, 0);
  n = encode_frame(MsgType::SetTriggerRatio, 10, junk, 1, buf, sizeof buf);  // short payload
  r.board.on_host_packet(buf, n, 0);
  const auto acks = r.link.all<AckMsg>(MsgType::Ack);
  CHECK_EQ(acks.size(), 3u);
  CHECK_EQ(acks[0].result, static_cast<uint8_t>(AckResult::UnknownType));
  CHECK_EQ(acks[0].acked_type, 0x42);
  CHECK_EQ(acks[1].result, static_cast<uint8_t>(AckResult::UnknownType));
  CHECK_EQ(acks[2].result, static_cast<uint8_t>(AckResult::BadLength));
  CHECK_EQ(r.board.counters().host_frames_rejected, 4u);
}

TEST(refused_sends_are_counted_and_leave_a_sequence_gap) {
  Rig r;
  r.link.accept = false;
  const auto d = stim_datagram(0);
  r.sample(10000, d.data(), d.size());
  r.link.accept = true;
  r.sample(18000, d.data(), d.size());
  CHECK_EQ(r.board.counters().tx_failures, 1u);
  CHECK_EQ(r.board.tx_seq(), 4u);  // boot, status, 2 datagrams
}

TEST(next_deadline_tracks_timers) {
  BoardConfig cfg;
  Rig r(cfg);
  CHECK_EQ(r.board.next_deadline_us(), 1000u + cfg.status_period_us);
  r.board.isr_tov_edge(true, 5000);
  CHECK_EQ(r.board.next_deadline_us(), 0u);  // a queued falling edge: now
  r.board.poll(5000);
  CHECK_EQ(r.board.next_deadline_us(), 5000u + cfg.tov_timeout_us);
}
