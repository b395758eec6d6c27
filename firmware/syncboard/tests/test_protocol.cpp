// Protocol codec, CRCs and STIM300 framing of the portable core.
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "byte_order.hpp"
#include "crc32.hpp"
#include "harness.hpp"
#include "protocol.hpp"
#include "stim300.hpp"

using namespace syncboard;

namespace {

std::vector<uint8_t> from_hex(const std::string& h) {
  std::vector<uint8_t> v;
  for (size_t i = 0; i + 1 < h.size(); i += 2) v.push_back(static_cast<uint8_t>(std::stoul(h.substr(i, 2), nullptr, 16)));
  return v;
}

const char* kVec93 = "93006000fff00019000000001893ffba5e07fbe70000bfb1fdcfab3fe76d001001f4d2a0cffa";
const char* kVecAfReal =
    "af000124fffad600035b00ffe7a6ffdd36081c5200ff7e70feba0c3ffa1d0023a023c023a0002319230a231c00"
    "239523b6239500ffef0200e101fac64942c60d0a";
const char* kVecConfig = "bc470c1e21704440704440704440000000000000000063f9ec05";
const char* kVecTruncated = "93006000fff00019000000001893ffba5e07fbe70000bfb1fdcfab3fe76d";
const char* kVecGarbageAf =
    "0055af1234ff0daf000400ffe00000800000000000fffdf408000000000831ffec573ff14100190019401980001880"
    "18c019000018001840188000428f5c006007cfb408e1bb";

template <typename Msg>
std::vector<uint8_t> frame_of(MsgType t, uint32_t seq, const Msg& m) {
  std::vector<uint8_t> out(kMaxFrame);
  out.resize(encode_message(t, seq, m, out.data(), out.size()));
  return out;
}

}  // namespace

TEST(crc_check_values) {
  const uint8_t s[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  CHECK_EQ(crc32_iso_hdlc(s, 9), 0xCBF43926u);
  CHECK_EQ(crc32_mpeg2(s, 9), 0x0376E6E7u);
  // chaining gives the same result as one pass
  CHECK_EQ(crc32_iso_hdlc(s + 4, 5, crc32_iso_hdlc(s, 4)), 0xCBF43926u);
}

TEST(stim300_reference_vectors_are_valid) {
  const auto v93 = from_hex(kVec93);
  CHECK_EQ(v93.size(), 38u);
  CHECK(stim300::is_valid_datagram(v93.data(), v93.size()));
  CHECK_EQ(stim300::datagram_crc(v93.data(), 34), 0xD2A0CFFAu);
  const auto vaf = from_hex(kVecAfReal);  // real unit, with CR/LF
  CHECK_EQ(vaf.size(), 65u);
  CHECK(stim300::is_valid_datagram(vaf.data(), vaf.size()));
  CHECK_EQ(stim300::datagram_crc(vaf.data(), 59), 0xC64942C6u);
  const auto cfg = from_hex(kVecConfig);
  CHECK(stim300::is_valid_datagram(cfg.data(), cfg.size()));
  auto bad = v93;
  bad[3] ^= 0x01;
  CHECK(!stim300::is_valid_datagram(bad.data(), bad.size()));
  CHECK(!stim300::is_valid_datagram(v93.data(), 37));
}

TEST(stim300_length_table) {
  CHECK_EQ(stim300::datagram_length(0x90), 18u);
  CHECK_EQ(stim300::datagram_length(0x93), 38u);
  CHECK_EQ(stim300::datagram_length(0xA7), 59u);
  CHECK_EQ(stim300::datagram_length(0xAF), 63u);
  CHECK_EQ(stim300::datagram_length(0xF7), 63u);
  CHECK_EQ(stim300::datagram_length(0xBC), 26u);
  CHECK_EQ(stim300::datagram_length(0x00), 0u);
}

TEST(stim300_builder_reproduces_vector) {
  const int32_t gyro[3] = {24576, -4096, 1638400};
  const int32_t acc[3] = {6291, -17826, 523239};
  const int32_t incl[3] = {49073, -143445, 4188013};
  uint8_t out[64];
  const size_t n = stim300::build_rate_acc_incl(gyro, acc, incl, 0x00, 0x10, 500, out, sizeof out);
  CHECK_EQ(n, 38u);
  const auto ref = from_hex(kVec93);
  CHECK(std::memcmp(out, ref.data(), 38) == 0);
  CHECK_EQ(get_s24be(out + 4), -4096);
  CHECK_EQ(stim300::build_rate_acc_incl(gyro, acc, incl, 0, 0, 0, out, 37), 0u);
}

TEST(stim300_scanner_resynchronises) {
  auto stream = from_hex(kVecTruncated);
  const auto good = from_hex(kVec93);
  stream.insert(stream.end(), good.begin(), good.end());
  stim300::Scanner sc;
  CHECK_EQ(sc.feed(stream.data(), stream.size()), stream.size());
  uint8_t d[stim300::kMaxDatagram];
  CHECK_EQ(sc.next(d, sizeof d), 38u);
  CHECK(std::memcmp(d, good.data(), 38) == 0);
  CHECK_EQ(sc.next(d, sizeof d), 0u);
  CHECK_EQ(sc.bytes_discarded(), 30u);

  const auto g = from_hex(kVecGarbageAf);
  stim300::Scanner sc2;
  sc2.feed(g.data(), g.size());
  CHECK_EQ(sc2.next(d, sizeof d), 63u);
  CHECK_EQ(d[0], 0xAF);
  CHECK_EQ(sc2.bytes_discarded(), 7u);

  // a real capture with CR/LF: trailer consumed, not counted as discarded
  const auto real = from_hex(kVecAfReal);
  stim300::Scanner sc3;
  sc3.feed(real.data(), real.size());
  sc3.feed(real.data(), real.size());
  CHECK_EQ(sc3.next(d, sizeof d), 63u);
  CHECK_EQ(sc3.next(d, sizeof d), 63u);
  CHECK_EQ(sc3.bytes_discarded(), 0u);
}

TEST(frame_layout_is_as_documented) {
  const auto f = frame_of(MsgType::SetTriggerRatio, 0x01020304u, SetTriggerRatioMsg{6});
  CHECK_EQ(f.size(), kFrameOverhead + 2);
  CHECK_EQ(f[0], 0x53);
  CHECK_EQ(f[1], 0x42);
  CHECK_EQ(f[2], 1);
  CHECK_EQ(f[3], 0x02);
  CHECK_EQ(get_u16le(&f[4]), 2);
  CHECK_EQ(get_u32le(&f[6]), 0x01020304u);
  CHECK_EQ(get_u16le(&f[10]), 6);
  CHECK_EQ(get_u32le(&f[12]), crc32_iso_hdlc(f.data(), 12));
}

TEST(round_trip_every_message) {
  FrameView v{};
  {
    const auto f = frame_of(MsgType::TimeSyncRequest, 1, TimeSyncRequestMsg{7, -1234567890123LL});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    TimeSyncRequestMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.request_id, 7u);
    CHECK_EQ(m.t1_host_ns, -1234567890123LL);
  }
  {
    const auto f = frame_of(MsgType::SetLight, 2, SetLightMsg{1, 750});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    SetLightMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.channel, 1);
    CHECK_EQ(m.level_permille, 750);
  }
  {
    const auto f = frame_of(MsgType::StartOffsetCalibration, 3, StartOffsetCalibrationMsg{2000, 12});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    StartOffsetCalibrationMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.period_ms, 2000u);
    CHECK_EQ(m.count, 12);
  }
  {
    uint8_t buf[kMaxFrame];
    const size_t n = encode_frame(MsgType::GetStatus, 4, nullptr, 0, buf, sizeof buf);
    CHECK_EQ(n, kFrameOverhead);
    CHECK(decode_frame(buf, n, v) == DecodeStatus::Ok);
    CHECK_EQ(v.type, static_cast<uint8_t>(MsgType::GetStatus));
    CHECK_EQ(v.length, 0);
  }
  {
    const BootMsg b{0xDEADBEEFu, 1, 0, 0, 6, 123456789ULL, 6, 125};
    const auto f = frame_of(MsgType::Boot, 0, b);
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    BootMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.boot_id, 0xDEADBEEFu);
    CHECK_EQ(m.reset_cause, 6);
    CHECK_EQ(m.t_board_us, 123456789ULL);
    CHECK_EQ(m.imu_rate_hz, 125);
  }
  {
    const auto raw = from_hex(kVec93);
    const ImuDatagramMsg im{0x0102030405060708ULL, 42, 430, kImuStimValid, raw.data(), raw.size()};
    const auto f = frame_of(MsgType::ImuDatagram, 9, im);
    CHECK_EQ(f.size(), kFrameOverhead + 16 + 38);
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    ImuDatagramMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.t_board_us, 0x0102030405060708ULL);
    CHECK_EQ(m.pulse_count, 42u);
    CHECK_EQ(m.tov_low_us, 430);
    CHECK_EQ(m.raw_len, 38u);
    CHECK(std::memcmp(m.raw, raw.data(), 38) == 0);
  }
  {
    const auto f = frame_of(MsgType::Trigger, 10, TriggerMsg{5, 99, 36, 6, 1});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    TriggerMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.trigger_seq, 5u);
    CHECK_EQ(m.pulse_count, 36u);
    CHECK_EQ(m.source, 1);
  }
  {
    const auto f = frame_of(MsgType::TimeSyncReply, 11, TimeSyncReplyMsg{3, 1700000000000000000LL, 10, 12});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    TimeSyncReplyMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.t1_host_ns, 1700000000000000000LL);
    CHECK_EQ(m.t3_board_us, 12u);
  }
  {
    const auto f = frame_of(MsgType::LeakAlarm, 12, LeakAlarmMsg{77, 3, 1});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    LeakAlarmMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.leak_mask, 3);
    CHECK_EQ(m.active, 1);
  }
  {
    StatusMsg s{};
    s.t_board_us = 5;
    s.boot_id = 6;
    s.events_dropped = 7;
    s.light_level_permille[1] = 1000;
    s.state_flags = kStateImuAlive | kStateLeak;
    const auto f = frame_of(MsgType::Status, 13, s);
    CHECK_EQ(f.size(), kFrameOverhead + 48);
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    StatusMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.events_dropped, 7u);
    CHECK_EQ(m.light_level_permille[1], 1000);
    CHECK_EQ(m.state_flags, kStateImuAlive | kStateLeak);
  }
  {
    const auto f = frame_of(MsgType::Ack, 14, AckMsg{99, 2, 1});
    CHECK(decode_frame(f.data(), f.size(), v) == DecodeStatus::Ok);
    AckMsg m{};
    CHECK(decode_payload(v, m));
    CHECK_EQ(m.acked_seq, 99u);
    CHECK_EQ(m.result, 1);
  }
}

TEST(decode_rejections) {
  FrameView v{};
  auto f = frame_of(MsgType::SetTriggerRatio, 1, SetTriggerRatioMsg{6});
  CHECK(decode_frame(f.data(), 1, v) == DecodeStatus::Short);
  CHECK(decode_frame(f.data(), 9, v) == DecodeStatus::Short);
  CHECK(decode_frame(f.data(), f.size() - 1, v) == DecodeStatus::Short);
  auto longer = f;
  longer.push_back(0);
  CHECK(decode_frame(longer.data(), longer.size(), v) == DecodeStatus::BadLength);
  auto m = f;
  m[0] = 0x00;
  CHECK(decode_frame(m.data(), m.size(), v) == DecodeStatus::BadMagic);
  m = f;
  m[11] ^= 0x80;
  CHECK(decode_frame(m.data(), m.size(), v) == DecodeStatus::BadCrc);
  m = f;
  put_u16le(&m[4], 600);
  CHECK(decode_frame(m.data(), m.size(), v) == DecodeStatus::BadLength);
  // re-sealed frames with a wrong version / unknown type / short payload
  m = f;
  m[2] = 2;
  put_u32le(&m[12], crc32_iso_hdlc(m.data(), 12));
  CHECK(decode_frame(m.data(), m.size(), v) == DecodeStatus::BadVersion);
  m = f;
  m[3] = 0x7F;
  put_u32le(&m[12], crc32_iso_hdlc(m.data(), 12));
  CHECK(decode_frame(m.data(), m.size(), v) == DecodeStatus::UnknownType);
  uint8_t one = 1;
  uint8_t buf[64];
  const size_t n = encode_frame(MsgType::TimeSyncRequest, 1, &one, 1, buf, sizeof buf);
  CHECK(decode_frame(buf, n, v) == DecodeStatus::BadPayload);
  // every single-bit error is detected
  int undetected = 0;
  for (size_t i = 0; i < f.size(); ++i) {
    for (int b = 0; b < 8; ++b) {
      m = f;
      m[i] ^= static_cast<uint8_t>(1u << b);
      if (decode_frame(m.data(), m.size(), v) == DecodeStatus::Ok) ++undetected;
    }
  }
  CHECK_EQ(undetected, 0);
}

TEST(decoder_survives_random_bytes) {
  std::mt19937 rng(1234);
  std::vector<uint8_t> buf(kMaxFrame + 16);
  int ok = 0;
  for (int i = 0; i < 100000; ++i) {
    const size_t n = rng() % buf.size();
    for (size_t k = 0; k < n; ++k) buf[k] = static_cast<uint8_t>(rng());
    if (rng() % 4 == 0 && n >= 2) {
      buf[0] = kMagic0;
      buf[1] = kMagic1;
    }
    FrameView v{};
    const DecodeStatus s = decode_frame(buf.data(), n, v);
    if (s == DecodeStatus::Ok) ++ok;
    CHECK(decode_status_name(s)[0] != '?');
  }
  CHECK_EQ(ok, 0);
}
