// Sync-board wire protocol, version 1 (docs/syncboard-protocol.md). Portable C++17.
//
// Frame (all integers little-endian):
//   magic "SB" (0x53 0x42) | version u8 | type u8 | length u16 | sequence u32 | payload | crc u32
// The CRC is CRC-32/ISO-HDLC (zlib) over magic..payload. One frame per UDP datagram.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace syncboard {

constexpr uint8_t kMagic0 = 0x53;  // 'S'
constexpr uint8_t kMagic1 = 0x42;  // 'B'
constexpr uint8_t kProtocolVersion = 1;
constexpr uint8_t kProtocolMinor = 0;
constexpr size_t kHeaderSize = 10;
constexpr size_t kCrcSize = 4;
constexpr size_t kFrameOverhead = kHeaderSize + kCrcSize;
constexpr size_t kMaxPayload = 512;
constexpr size_t kMaxFrame = kFrameOverhead + kMaxPayload;

enum class MsgType : uint8_t {
  // host -> board
  TimeSyncRequest = 0x01,
  SetTriggerRatio = 0x02,
  SetLight = 0x03,
  StartOffsetCalibration = 0x04,
  StopOffsetCalibration = 0x05,
  GetStatus = 0x06,
  // board -> host
  Boot = 0x80,
  ImuDatagram = 0x81,
  Trigger = 0x82,
  TimeSyncReply = 0x83,
  LeakAlarm = 0x84,
  Status = 0x85,
  Ack = 0x86,
};

bool is_known_type(uint8_t type);
// Fixed payload size of a type (for ImuDatagram: the size of the fixed part before the raw bytes).
size_t payload_min_size(MsgType type);

enum class DecodeStatus : uint8_t {
  Ok = 0,
  Short,        // fewer bytes than the header/declared length needs
  BadMagic,
  BadLength,    // declared length above kMaxPayload, or bytes after the frame
  BadCrc,
  BadVersion,
  UnknownType,
  BadPayload,   // payload shorter than the type needs
};

const char* decode_status_name(DecodeStatus s);

enum class AckResult : uint8_t {
  Ok = 0,
  BadValue = 1,
  BadLength = 2,
  UnknownType = 3,
  BadVersion = 4,
};

enum class TriggerSource : uint8_t { Imu = 0, OffsetCalibration = 1 };

enum class ResetCause : uint8_t {
  Unknown = 0,
  PowerOn = 1,
  ResetPin = 2,
  Watchdog = 3,
  Software = 4,
  Lockup = 5,
  Emulator = 6,
};

// IMU datagram flags.
constexpr uint16_t kImuTriggered = 1u << 0;     // cameras were triggered on this pulse
constexpr uint16_t kImuRiseMissing = 1u << 1;   // closed by timeout / next pulse, no TOV rise
constexpr uint16_t kImuOverflow = 1u << 2;      // more bytes than the buffer; raw is truncated
constexpr uint16_t kImuEmpty = 1u << 3;         // no byte arrived during the pulse
constexpr uint16_t kImuStimValid = 1u << 4;     // raw is one STIM300 datagram with a good CRC
constexpr uint16_t kImuEventsLost = 1u << 5;    // the edge queue overflowed before this pulse

// STATUS state flags.
constexpr uint8_t kStateCalibrating = 1u << 0;
constexpr uint8_t kStateImuAlive = 1u << 1;
constexpr uint8_t kStateLeak = 1u << 2;
constexpr uint8_t kStateTriggerEnabled = 1u << 3;

constexpr size_t kImuRawMax = 128;

struct TimeSyncRequestMsg {
  uint32_t request_id;
  int64_t t1_host_ns;
};
struct SetTriggerRatioMsg {
  uint16_t ratio;
};
struct SetLightMsg {
  uint8_t channel;
  uint16_t level_permille;
};
struct StartOffsetCalibrationMsg {
  uint32_t period_ms;
  uint16_t count;
};
struct BootMsg {
  uint32_t boot_id;
  uint8_t firmware_major;
  uint8_t firmware_minor;
  uint8_t protocol_minor;
  uint8_t reset_cause;
  uint64_t t_board_us;
  uint16_t trigger_ratio;
  uint16_t imu_rate_hz;
};
struct ImuDatagramMsg {
  uint64_t t_board_us;
  uint32_t pulse_count;
  uint16_t tov_low_us;
  uint16_t flags;
  const uint8_t* raw;  // points into the frame / caller buffer
  size_t raw_len;
};
struct TriggerMsg {
  uint32_t trigger_seq;
  uint64_t t_board_us;
  uint32_t pulse_count;
  uint16_t trigger_ratio;
  uint8_t source;
};
struct TimeSyncReplyMsg {
  uint32_t request_id;
  int64_t t1_host_ns;
  uint64_t t2_board_us;
  uint64_t t3_board_us;
};
struct LeakAlarmMsg {
  uint64_t t_board_us;
  uint8_t leak_mask;
  uint8_t active;
};
struct StatusMsg {
  uint64_t t_board_us;
  uint32_t boot_id;
  uint32_t pulse_count;
  uint32_t triggers_fired;
  uint32_t datagrams_forwarded;
  uint32_t datagrams_flagged;
  uint32_t host_frames_rejected;
  uint32_t uart_bytes_discarded;
  uint32_t events_dropped;
  uint16_t trigger_ratio;
  uint16_t light_level_permille[2];
  uint8_t leak_mask;
  uint8_t state_flags;
};
struct AckMsg {
  uint32_t acked_seq;
  uint8_t acked_type;
  uint8_t result;
};

// A validated frame inside a caller's buffer.
struct FrameView {
  uint8_t version;
  uint8_t type;
  uint32_t seq;
  const uint8_t* payload;
  uint16_t length;
};

// Checks magic, length, CRC, version and type (in that order). Exactly one frame must fill
// [data, data + n). On BadVersion/UnknownType the header fields of `out` are still filled.
DecodeStatus decode_frame(const uint8_t* data, size_t n, FrameView& out);

// Writes header + payload + CRC. Returns the frame size, 0 if it does not fit.
size_t encode_frame(MsgType type, uint32_t seq, const uint8_t* payload, size_t len, uint8_t* out,
                    size_t cap);

// Payload encoders: return the payload size written, 0 if `cap` is too small.
size_t encode_payload(const TimeSyncRequestMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const SetTriggerRatioMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const SetLightMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const StartOffsetCalibrationMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const BootMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const ImuDatagramMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const TriggerMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const TimeSyncReplyMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const LeakAlarmMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const StatusMsg& m, uint8_t* out, size_t cap);
size_t encode_payload(const AckMsg& m, uint8_t* out, size_t cap);

// Payload decoders: false when the payload is shorter than the type needs. Trailing bytes
// beyond the version-1 layout are ignored (fields may be appended in later minor versions),
// except for ImuDatagram whose raw bytes are the whole remainder.
bool decode_payload(const FrameView& f, TimeSyncRequestMsg& m);
bool decode_payload(const FrameView& f, SetTriggerRatioMsg& m);
bool decode_payload(const FrameView& f, SetLightMsg& m);
bool decode_payload(const FrameView& f, StartOffsetCalibrationMsg& m);
bool decode_payload(const FrameView& f, BootMsg& m);
bool decode_payload(const FrameView& f, ImuDatagramMsg& m);
bool decode_payload(const FrameView& f, TriggerMsg& m);
bool decode_payload(const FrameView& f, TimeSyncReplyMsg& m);
bool decode_payload(const FrameView& f, LeakAlarmMsg& m);
bool decode_payload(const FrameView& f, StatusMsg& m);
bool decode_payload(const FrameView& f, AckMsg& m);

// Completes a frame whose payload (len bytes) already sits at out + kHeaderSize: writes the
// header and the CRC. Returns the frame size, 0 if it does not fit.
size_t seal_frame(MsgType type, uint32_t seq, size_t len, uint8_t* out, size_t cap);

// Encodes message `m` as a whole frame of type `type`, in place (no intermediate buffer).
template <typename Msg>
size_t encode_message(MsgType type, uint32_t seq, const Msg& m, uint8_t* out, size_t cap) {
  if (cap < kFrameOverhead) return 0;
  size_t room = cap - kFrameOverhead;
  if (room > kMaxPayload) room = kMaxPayload;
  const size_t n = encode_payload(m, out + kHeaderSize, room);
  if (n == 0) return 0;
  return seal_frame(type, seq, n, out, cap);
}

}  // namespace syncboard
