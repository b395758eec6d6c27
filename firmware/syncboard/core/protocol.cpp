#include "protocol.hpp"

#include "byte_order.hpp"
#include "crc32.hpp"

namespace syncboard {

bool is_known_type(uint8_t type) {
  switch (static_cast<MsgType>(type)) {
    case MsgType::TimeSyncRequest:
    case MsgType::SetTriggerRatio:
    case MsgType::SetLight:
    case MsgType::StartOffsetCalibration:
    case MsgType::StopOffsetCalibration:
    case MsgType::GetStatus:
    case MsgType::Boot:
    case MsgType::ImuDatagram:
    case MsgType::Trigger:
    case MsgType::TimeSyncReply:
    case MsgType::LeakAlarm:
    case MsgType::Status:
    case MsgType::Ack:
      return true;
  }
  return false;
}

size_t payload_min_size(MsgType type) {
  switch (type) {
    case MsgType::TimeSyncRequest: return 12;
    case MsgType::SetTriggerRatio: return 2;
    case MsgType::SetLight: return 4;
    case MsgType::StartOffsetCalibration: return 8;
    case MsgType::StopOffsetCalibration: return 0;
    case MsgType::GetStatus: return 0;
    case MsgType::Boot: return 20;
    case MsgType::ImuDatagram: return 16;
    case MsgType::Trigger: return 20;
    case MsgType::TimeSyncReply: return 28;
    case MsgType::LeakAlarm: return 12;
    case MsgType::Status: return 48;
    case MsgType::Ack: return 8;
  }
  return 0;
}

const char* decode_status_name(DecodeStatus s) {
  switch (s) {
    case DecodeStatus::Ok: return "ok";
    case DecodeStatus::Short: return "short frame";
    case DecodeStatus::BadMagic: return "bad magic";
    case DecodeStatus::BadLength: return "bad length";
    case DecodeStatus::BadCrc: return "CRC mismatch";
    case DecodeStatus::BadVersion: return "wrong version";
    case DecodeStatus::UnknownType: return "unknown type";
    case DecodeStatus::BadPayload: return "bad payload";
  }
  return "?";
}

DecodeStatus decode_frame(const uint8_t* data, size_t n, FrameView& out) {
  if (n < 2) return DecodeStatus::Short;
  if (data[0] != kMagic0 || data[1] != kMagic1) return DecodeStatus::BadMagic;
  if (n < kFrameOverhead) return DecodeStatus::Short;
  const uint16_t len = get_u16le(data + 4);
  if (len > kMaxPayload) return DecodeStatus::BadLength;
  const size_t total = kFrameOverhead + len;
  if (n < total) return DecodeStatus::Short;
  if (n > total) return DecodeStatus::BadLength;
  const uint32_t crc = get_u32le(data + kHeaderSize + len);
  if (crc32_iso_hdlc(data, kHeaderSize + len) != crc) return DecodeStatus::BadCrc;
  out.version = data[2];
  out.type = data[3];
  out.length = len;
  out.seq = get_u32le(data + 6);
  out.payload = data + kHeaderSize;
  if (out.version != kProtocolVersion) return DecodeStatus::BadVersion;
  if (!is_known_type(out.type)) return DecodeStatus::UnknownType;
  if (len < payload_min_size(static_cast<MsgType>(out.type))) return DecodeStatus::BadPayload;
  return DecodeStatus::Ok;
}

size_t seal_frame(MsgType type, uint32_t seq, size_t len, uint8_t* out, size_t cap) {
  if (len > kMaxPayload || cap < kFrameOverhead + len) return 0;
  out[0] = kMagic0;
  out[1] = kMagic1;
  out[2] = kProtocolVersion;
  out[3] = static_cast<uint8_t>(type);
  put_u16le(out + 4, static_cast<uint16_t>(len));
  put_u32le(out + 6, seq);
  put_u32le(out + kHeaderSize + len, crc32_iso_hdlc(out, kHeaderSize + len));
  return kFrameOverhead + len;
}

size_t encode_frame(MsgType type, uint32_t seq, const uint8_t* payload, size_t len, uint8_t* out,
                    size_t cap) {
  if (len > kMaxPayload || cap < kFrameOverhead + len) return 0;
  if (payload != out + kHeaderSize) {
    for (size_t i = 0; i < len; ++i) out[kHeaderSize + i] = payload[i];
  }
  return seal_frame(type, seq, len, out, cap);
}

namespace {
size_t done(const ByteWriter& w) { return w.ok() ? w.size() : 0; }
bool fits(const FrameView& f, MsgType t) { return f.length >= payload_min_size(t); }
}  // namespace

size_t encode_payload(const TimeSyncRequestMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u32(m.request_id);
  w.i64(m.t1_host_ns);
  return done(w);
}

size_t encode_payload(const SetTriggerRatioMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u16(m.ratio);
  return done(w);
}

size_t encode_payload(const SetLightMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u8(m.channel);
  w.u8(0);
  w.u16(m.level_permille);
  return done(w);
}

size_t encode_payload(const StartOffsetCalibrationMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u32(m.period_ms);
  w.u16(m.count);
  w.u16(0);
  return done(w);
}

size_t encode_payload(const BootMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u32(m.boot_id);
  w.u8(m.firmware_major);
  w.u8(m.firmware_minor);
  w.u8(m.protocol_minor);
  w.u8(m.reset_cause);
  w.u64(m.t_board_us);
  w.u16(m.trigger_ratio);
  w.u16(m.imu_rate_hz);
  return done(w);
}

size_t encode_payload(const ImuDatagramMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u64(m.t_board_us);
  w.u32(m.pulse_count);
  w.u16(m.tov_low_us);
  w.u16(m.flags);
  w.bytes(m.raw, m.raw_len);
  return done(w);
}

size_t encode_payload(const TriggerMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u32(m.trigger_seq);
  w.u64(m.t_board_us);
  w.u32(m.pulse_count);
  w.u16(m.trigger_ratio);
  w.u8(m.source);
  w.u8(0);
  return done(w);
}

size_t encode_payload(const TimeSyncReplyMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u32(m.request_id);
  w.i64(m.t1_host_ns);
  w.u64(m.t2_board_us);
  w.u64(m.t3_board_us);
  return done(w);
}

size_t encode_payload(const LeakAlarmMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u64(m.t_board_us);
  w.u8(m.leak_mask);
  w.u8(m.active);
  w.u16(0);
  return done(w);
}

size_t encode_payload(const StatusMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u64(m.t_board_us);
  w.u32(m.boot_id);
  w.u32(m.pulse_count);
  w.u32(m.triggers_fired);
  w.u32(m.datagrams_forwarded);
  w.u32(m.datagrams_flagged);
  w.u32(m.host_frames_rejected);
  w.u32(m.uart_bytes_discarded);
  w.u32(m.events_dropped);
  w.u16(m.trigger_ratio);
  w.u16(m.light_level_permille[0]);
  w.u16(m.light_level_permille[1]);
  w.u8(m.leak_mask);
  w.u8(m.state_flags);
  return done(w);
}

size_t encode_payload(const AckMsg& m, uint8_t* out, size_t cap) {
  ByteWriter w(out, cap);
  w.u32(m.acked_seq);
  w.u8(m.acked_type);
  w.u8(m.result);
  w.u16(0);
  return done(w);
}

bool decode_payload(const FrameView& f, TimeSyncRequestMsg& m) {
  if (!fits(f, MsgType::TimeSyncRequest)) return false;
  ByteReader r(f.payload, f.length);
  m.request_id = r.u32();
  m.t1_host_ns = r.i64();
  return r.ok();
}

bool decode_payload(const FrameView& f, SetTriggerRatioMsg& m) {
  if (!fits(f, MsgType::SetTriggerRatio)) return false;
  ByteReader r(f.payload, f.length);
  m.ratio = r.u16();
  return r.ok();
}

bool decode_payload(const FrameView& f, SetLightMsg& m) {
  if (!fits(f, MsgType::SetLight)) return false;
  ByteReader r(f.payload, f.length);
  m.channel = r.u8();
  r.u8();
  m.level_permille = r.u16();
  return r.ok();
}

bool decode_payload(const FrameView& f, StartOffsetCalibrationMsg& m) {
  if (!fits(f, MsgType::StartOffsetCalibration)) return false;
  ByteReader r(f.payload, f.length);
  m.period_ms = r.u32();
  m.count = r.u16();
  return r.ok();
}

bool decode_payload(const FrameView& f, BootMsg& m) {
  if (!fits(f, MsgType::Boot)) return false;
  ByteReader r(f.payload, f.length);
  m.boot_id = r.u32();
  m.firmware_major = r.u8();
  m.firmware_minor = r.u8();
  m.protocol_minor = r.u8();
  m.reset_cause = r.u8();
  m.t_board_us = r.u64();
  m.trigger_ratio = r.u16();
  m.imu_rate_hz = r.u16();
  return r.ok();
}

bool decode_payload(const FrameView& f, ImuDatagramMsg& m) {
  if (!fits(f, MsgType::ImuDatagram)) return false;
  ByteReader r(f.payload, f.length);
  m.t_board_us = r.u64();
  m.pulse_count = r.u32();
  m.tov_low_us = r.u16();
  m.flags = r.u16();
  m.raw = r.rest(&m.raw_len);
  return r.ok();
}

bool decode_payload(const FrameView& f, TriggerMsg& m) {
  if (!fits(f, MsgType::Trigger)) return false;
  ByteReader r(f.payload, f.length);
  m.trigger_seq = r.u32();
  m.t_board_us = r.u64();
  m.pulse_count = r.u32();
  m.trigger_ratio = r.u16();
  m.source = r.u8();
  return r.ok();
}

bool decode_payload(const FrameView& f, TimeSyncReplyMsg& m) {
  if (!fits(f, MsgType::TimeSyncReply)) return false;
  ByteReader r(f.payload, f.length);
  m.request_id = r.u32();
  m.t1_host_ns = r.i64();
  m.t2_board_us = r.u64();
  m.t3_board_us = r.u64();
  return r.ok();
}

bool decode_payload(const FrameView& f, LeakAlarmMsg& m) {
  if (!fits(f, MsgType::LeakAlarm)) return false;
  ByteReader r(f.payload, f.length);
  m.t_board_us = r.u64();
  m.leak_mask = r.u8();
  m.active = r.u8();
  return r.ok();
}

bool decode_payload(const FrameView& f, StatusMsg& m) {
  if (!fits(f, MsgType::Status)) return false;
  ByteReader r(f.payload, f.length);
  m.t_board_us = r.u64();
  m.boot_id = r.u32();
  m.pulse_count = r.u32();
  m.triggers_fired = r.u32();
  m.datagrams_forwarded = r.u32();
  m.datagrams_flagged = r.u32();
  m.host_frames_rejected = r.u32();
  m.uart_bytes_discarded = r.u32();
  m.events_dropped = r.u32();
  m.trigger_ratio = r.u16();
  m.light_level_permille[0] = r.u16();
  m.light_level_permille[1] = r.u16();
  m.leak_mask = r.u8();
  m.state_flags = r.u8();
  return r.ok();
}

bool decode_payload(const FrameView& f, AckMsg& m) {
  if (!fits(f, MsgType::Ack)) return false;
  ByteReader r(f.payload, f.length);
  m.acked_seq = r.u32();
  m.acked_type = r.u8();
  m.result = r.u8();
  return r.ok();
}

}  // namespace syncboard
