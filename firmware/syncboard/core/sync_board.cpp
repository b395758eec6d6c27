#include "sync_board.hpp"

#include "stim300.hpp"

namespace syncboard {

namespace {
constexpr uint64_t kNever = ~static_cast<uint64_t>(0);
inline uint64_t min_u64(uint64_t a, uint64_t b) { return a < b ? a : b; }
}  // namespace

SyncBoard::SyncBoard(const BoardConfig& cfg, PacketLink& link, BoardOutputs& outputs,
                     MicrosClock& clock)
    : cfg_(cfg), link_(link), out_(outputs), clock_(clock) {
  ratio_ = cfg.trigger_ratio <= kMaxTriggerRatio ? cfg.trigger_ratio : kMaxTriggerRatio;
}

void SyncBoard::set_boot_identity(uint32_t boot_id, uint8_t reset_cause) {
  cfg_.boot_id = boot_id;
  cfg_.reset_cause = reset_cause;
}

void SyncBoard::start(uint64_t now_us) {
  BootMsg b{};
  b.boot_id = cfg_.boot_id;
  b.firmware_major = kFirmwareMajor;
  b.firmware_minor = kFirmwareMinor;
  b.protocol_minor = kProtocolMinor;
  b.reset_cause = cfg_.reset_cause;
  b.t_board_us = now_us;
  b.trigger_ratio = trigger_ratio();
  b.imu_rate_hz = cfg_.imu_rate_hz;
  out_.set_camera_trigger(false);
  for (uint8_t ch = 0; ch < kLightChannels; ++ch) out_.set_light_level(ch, 0);
  send(MsgType::Boot, b);
  send_status(now_us);
  next_status_us_ = now_us + cfg_.status_period_us;
}

// ---------------------------------------------------------------- TOV interrupt context --

void SyncBoard::isr_tov_edge(bool low, uint64_t t_us) {
  TovEvent e{t_us, 0, static_cast<uint8_t>(low ? 1 : 0), 0};
  if (low) {
    const uint32_t pulse = isr_pulse_count_ + 1;
    __atomic_store_n(&isr_pulse_count_, pulse, __ATOMIC_RELAXED);
    if (__atomic_load_n(&divider_reset_request_, __ATOMIC_ACQUIRE) != 0) {
      isr_divider_ = 0;
      __atomic_store_n(&divider_reset_request_, 0, __ATOMIC_RELAXED);
    }
    const uint16_t ratio = __atomic_load_n(&ratio_, __ATOMIC_RELAXED);
    if (__atomic_load_n(&isr_triggering_enabled_, __ATOMIC_RELAXED) != 0 && ratio > 0) {
      if (++isr_divider_ >= ratio) {
        isr_divider_ = 0;
        out_.set_camera_trigger(true);
        e.triggered = 1;
      }
    }
    e.pulse = pulse;
  } else {
    e.pulse = isr_pulse_count_;
  }
  if (!edges_.push(e)) {
    __atomic_store_n(&isr_events_dropped_, isr_events_dropped_ + 1, __ATOMIC_RELAXED);
  }
}

// ---------------------------------------------------------------------- main-loop context --

// Bytes are attributed to the earliest pulse that is still collecting: the open datagram, or
// the next queued pulse once nothing is open or the open datagram is complete. Normally the
// main loop keeps up and each pulse's bytes arrive while it is open. If the loop fell behind
// by more than a sample, the STIM300 datagram length splits the bytes between the pulses.
void SyncBoard::on_uart_bytes(const uint8_t* data, size_t n) {
  size_t i = 0;
  while (i < n) {
    if ((!open_ || datagram_complete(data[i])) && advance_to_queued_pulse()) continue;
    if (!open_) {
      counters_.uart_bytes_discarded += static_cast<uint32_t>(n - i);
      return;
    }
    if (raw_len_ < kImuRawMax) {
      raw_[raw_len_++] = data[i];
    } else {
      raw_overflow_ = true;
      ++counters_.uart_bytes_discarded;
    }
    ++i;
  }
}

bool SyncBoard::datagram_complete(uint8_t next) const {
  if (raw_len_ == 0) return false;
  const size_t len = stim300::datagram_length(raw_[0]);
  if (len == 0) return false;
  if (raw_len_ == len) return next != 0x0D;      // a CR would start the optional CR LF
  if (raw_len_ == len + 1) return next != 0x0A;
  return raw_len_ >= len + 2;
}

bool SyncBoard::advance_to_queued_pulse() {
  TovEvent e;
  uint32_t k = 0;
  bool falling = false;
  while (edges_.peek_at(k, e)) {
    if (e.low) {
      falling = true;
      break;
    }
    ++k;
  }
  if (!falling) return false;
  while (edges_.pop(e)) {
    handle_edge(e);
    if (e.low) break;
  }
  return true;
}

void SyncBoard::handle_edge(const TovEvent& e) {
  if (e.low) {
    if (open_) close_datagram(kImuRiseMissing, 0);
    open_ = true;
    cur_ = e;
    raw_len_ = 0;
    raw_overflow_ = false;
    const uint32_t dropped = events_dropped();
    cur_events_lost_ = dropped != events_dropped_seen_;
    events_dropped_seen_ = dropped;
    last_pulse_us_ = e.t_us;
    seen_pulse_ = true;
    if (e.triggered) {
      trigger_high_ = true;
      trigger_release_us_ = e.t_us + cfg_.trigger_pulse_us;
      send_trigger(e.t_us, e.pulse, static_cast<uint8_t>(TriggerSource::Imu));
    }
  } else if (open_ && e.pulse == cur_.pulse) {
    close_datagram(0, e.t_us);
  }
}

void SyncBoard::close_datagram(uint16_t extra_flags, uint64_t t_rise_us) {
  uint16_t flags = extra_flags;
  if (cur_.triggered) flags |= kImuTriggered;
  if (raw_overflow_) flags |= kImuOverflow;
  if (raw_len_ == 0) flags |= kImuEmpty;
  if (cur_events_lost_) flags |= kImuEventsLost;
  if (!raw_overflow_ && stim300::is_valid_datagram(raw_, raw_len_)) flags |= kImuStimValid;
  uint16_t low_us = 0;
  if (t_rise_us > cur_.t_us) {
    const uint64_t d = t_rise_us - cur_.t_us;
    low_us = d > 0xFFFFu ? 0xFFFFu : static_cast<uint16_t>(d);
  }
  ImuDatagramMsg m{cur_.t_us, cur_.pulse, low_us, flags, raw_, raw_len_};
  send(MsgType::ImuDatagram, m);
  ++counters_.datagrams_forwarded;
  if ((flags & (kImuRiseMissing | kImuOverflow | kImuEmpty)) != 0 || (flags & kImuStimValid) == 0) {
    ++counters_.datagrams_flagged;
  }
  open_ = false;
}

void SyncBoard::poll(uint64_t now_us) {
  TovEvent e;
  while (edges_.peek(e)) {
    if (!e.low && now_us < e.t_us + cfg_.tov_rise_guard_us) break;
    edges_.pop();
    handle_edge(e);
  }
  if (open_ && !edges_.peek(e) && now_us >= cur_.t_us + cfg_.tov_timeout_us) {
    close_datagram(kImuRiseMissing, 0);
  }
  if (trigger_high_ && now_us >= trigger_release_us_) {
    out_.set_camera_trigger(false);
    trigger_high_ = false;
  }
  if (calibrating_) {
    if (cal_remaining_ > 0 && !trigger_high_ && now_us >= cal_next_us_) {
      fire_calibration_trigger();
    } else if (cal_remaining_ == 0 && !trigger_high_) {
      end_calibration();
    }
  }
  if (leak_stable_ != 0 && now_us >= leak_next_repeat_us_) {
    send_leak(now_us);
    leak_next_repeat_us_ += cfg_.leak_repeat_us;
    if (leak_next_repeat_us_ <= now_us) leak_next_repeat_us_ = now_us + cfg_.leak_repeat_us;
  }
  if (now_us >= next_status_us_) {
    send_status(now_us);
    next_status_us_ += cfg_.status_period_us;
    if (next_status_us_ <= now_us) next_status_us_ = now_us + cfg_.status_period_us;
  }
}

uint64_t SyncBoard::next_deadline_us() const {
  uint64_t d = kNever;
  TovEvent e;
  if (edges_.peek(e)) {
    d = e.low ? 0 : e.t_us + cfg_.tov_rise_guard_us;
  } else if (open_) {
    d = cur_.t_us + cfg_.tov_timeout_us;
  }
  if (trigger_high_) d = min_u64(d, trigger_release_us_);
  if (calibrating_ && !trigger_high_) d = min_u64(d, cal_remaining_ > 0 ? cal_next_us_ : 0);
  if (leak_stable_ != 0) d = min_u64(d, leak_next_repeat_us_);
  if (leak_candidate_ != leak_stable_) d = min_u64(d, leak_candidate_since_us_ + cfg_.leak_debounce_us);
  d = min_u64(d, next_status_us_);
  return d;
}

void SyncBoard::set_leak_inputs(uint8_t mask, uint64_t now_us) {
  if (mask != leak_candidate_) {
    leak_candidate_ = mask;
    leak_candidate_since_us_ = now_us;
  }
  if (leak_candidate_ != leak_stable_ &&
      now_us >= leak_candidate_since_us_ + cfg_.leak_debounce_us) {
    leak_stable_ = leak_candidate_;
    send_leak(now_us);
    leak_next_repeat_us_ = now_us + cfg_.leak_repeat_us;
  }
}

void SyncBoard::on_host_packet(const uint8_t* data, size_t n, uint64_t t_rx_us) {
  FrameView f{};
  switch (decode_frame(data, n, f)) {
    case DecodeStatus::Ok:
      handle_command(f, t_rx_us);
      return;
    case DecodeStatus::BadVersion:
      ++counters_.host_frames_rejected;
      send_ack(f.seq, f.type, AckResult::BadVersion);
      return;
    case DecodeStatus::UnknownType:
      ++counters_.host_frames_rejected;
      send_ack(f.seq, f.type, AckResult::UnknownType);
      return;
    case DecodeStatus::BadPayload:
      ++counters_.host_frames_rejected;
      send_ack(f.seq, f.type, AckResult::BadLength);
      return;
    default:  // not a trustworthy frame: nothing to acknowledge
      ++counters_.host_frames_rejected;
      return;
  }
}

void SyncBoard::handle_command(const FrameView& f, uint64_t t_rx_us) {
  switch (static_cast<MsgType>(f.type)) {
    case MsgType::TimeSyncRequest: {
      TimeSyncRequestMsg q{};
      decode_payload(f, q);
      TimeSyncReplyMsg r{q.request_id, q.t1_host_ns, t_rx_us, 0};
      r.t3_board_us = clock_.now_us();  // as late as possible before the frame leaves
      send(MsgType::TimeSyncReply, r);
      return;
    }
    case MsgType::SetTriggerRatio: {
      SetTriggerRatioMsg m{};
      decode_payload(f, m);
      if (m.ratio > kMaxTriggerRatio) {
        send_ack(f.seq, f.type, AckResult::BadValue);
        return;
      }
      __atomic_store_n(&ratio_, m.ratio, __ATOMIC_RELAXED);
      __atomic_store_n(&divider_reset_request_, 1, __ATOMIC_RELEASE);
      send_ack(f.seq, f.type, AckResult::Ok);
      return;
    }
    case MsgType::SetLight: {
      SetLightMsg m{};
      decode_payload(f, m);
      if (m.channel >= kLightChannels || m.level_permille > kMaxLightLevel) {
        send_ack(f.seq, f.type, AckResult::BadValue);
        return;
      }
      light_[m.channel] = m.level_permille;
      out_.set_light_level(m.channel, m.level_permille);
      send_ack(f.seq, f.type, AckResult::Ok);
      return;
    }
    case MsgType::StartOffsetCalibration: {
      StartOffsetCalibrationMsg m{};
      decode_payload(f, m);
      if (m.period_ms < kMinCalibrationPeriodMs || m.period_ms > kMaxCalibrationPeriodMs ||
          m.count == 0 || m.count > kMaxCalibrationCount) {
        send_ack(f.seq, f.type, AckResult::BadValue);
        return;
      }
      __atomic_store_n(&isr_triggering_enabled_, 0, __ATOMIC_RELEASE);
      calibrating_ = true;
      cal_period_us_ = m.period_ms * 1000u;
      cal_remaining_ = m.count;
      cal_next_us_ = t_rx_us;  // first trigger as soon as the line is free
      send_ack(f.seq, f.type, AckResult::Ok);
      return;
    }
    case MsgType::StopOffsetCalibration:
      if (calibrating_) cal_remaining_ = 0;  // ends once the current pulse is released
      send_ack(f.seq, f.type, AckResult::Ok);
      return;
    case MsgType::GetStatus:
      send_status(clock_.now_us());
      return;
    default:  // a board->host type sent to the board
      ++counters_.host_frames_rejected;
      send_ack(f.seq, f.type, AckResult::UnknownType);
      return;
  }
}

void SyncBoard::fire_calibration_trigger() {
  const uint64_t t = clock_.now_us();
  out_.set_camera_trigger(true);
  trigger_high_ = true;
  trigger_release_us_ = t + cfg_.trigger_pulse_us;
  --cal_remaining_;
  cal_next_us_ = t + cal_period_us_;  // from the actual edge: triggers are >= one period apart
  send_trigger(t, pulse_count(), static_cast<uint8_t>(TriggerSource::OffsetCalibration));
}

void SyncBoard::end_calibration() {
  calibrating_ = false;
  __atomic_store_n(&divider_reset_request_, 1, __ATOMIC_RELEASE);
  __atomic_store_n(&isr_triggering_enabled_, 1, __ATOMIC_RELEASE);
  send_status(clock_.now_us());
}

void SyncBoard::send_trigger(uint64_t t_us, uint32_t pulse, uint8_t source) {
  TriggerMsg m{triggers_fired_, t_us, pulse, trigger_ratio(), source};
  ++triggers_fired_;
  send(MsgType::Trigger, m);
}

void SyncBoard::send_status(uint64_t now_us) {
  StatusMsg s{};
  s.t_board_us = now_us;
  s.boot_id = cfg_.boot_id;
  s.pulse_count = pulse_count();
  s.triggers_fired = triggers_fired_;
  s.datagrams_forwarded = counters_.datagrams_forwarded;
  s.datagrams_flagged = counters_.datagrams_flagged;
  s.host_frames_rejected = counters_.host_frames_rejected;
  s.uart_bytes_discarded = counters_.uart_bytes_discarded;
  s.events_dropped = events_dropped();
  s.trigger_ratio = trigger_ratio();
  s.light_level_permille[0] = light_[0];
  s.light_level_permille[1] = light_[1];
  s.leak_mask = leak_stable_;
  uint8_t st = 0;
  if (calibrating_) st |= kStateCalibrating;
  if (seen_pulse_ && now_us < last_pulse_us_ + cfg_.imu_alive_timeout_us) st |= kStateImuAlive;
  if (leak_stable_ != 0) st |= kStateLeak;
  if (trigger_ratio() > 0) st |= kStateTriggerEnabled;
  s.state_flags = st;
  send(MsgType::Status, s);
}

void SyncBoard::send_leak(uint64_t now_us) {
  LeakAlarmMsg m{now_us, leak_stable_, static_cast<uint8_t>(leak_stable_ != 0 ? 1 : 0)};
  send(MsgType::LeakAlarm, m);
}

void SyncBoard::send_ack(uint32_t seq, uint8_t type, AckResult r) {
  AckMsg m{seq, type, static_cast<uint8_t>(r)};
  send(MsgType::Ack, m);
}

template <typename Msg>
void SyncBoard::send(MsgType type, const Msg& m) {
  send_frame(encode_message(type, tx_seq_, m, tx_buf_, sizeof tx_buf_));
}

void SyncBoard::send_frame(size_t n) {
  if (n == 0) {
    ++counters_.tx_failures;
    return;
  }
  if (!link_.send(tx_buf_, n)) ++counters_.tx_failures;
  ++tx_seq_;  // a frame the link refused is a gap the host can see
}

}  // namespace syncboard
