// The small interfaces between the portable core and a hardware layer (Teensy 3.2, or the
// POSIX host build). The core never touches a register, a socket or a system clock itself.
// Destructors are protected and non-virtual: objects are never deleted through these
// interfaces, so no operator delete is needed on the freestanding target.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace syncboard {

// Board microsecond clock, 64-bit, monotonic from boot.
class MicrosClock {
 public:
  virtual uint64_t now_us() = 0;

 protected:
  ~MicrosClock() = default;
};

// A datagram link to the host (UDP over the W5500 on the Teensy, a POSIX socket on the host).
class PacketLink {
 public:
  // Sends one datagram; false if it could not be queued.
  virtual bool send(const uint8_t* data, size_t len) = 0;
  // Copies the next received datagram into buf (truncating at cap); returns its size, 0 if none.
  virtual size_t receive(uint8_t* buf, size_t cap) = 0;

 protected:
  ~PacketLink() = default;
};

// Board outputs. set_camera_trigger may be called from the TOV interrupt.
class BoardOutputs {
 public:
  // Drives both camera trigger lines together (active = trigger asserted).
  virtual void set_camera_trigger(bool active) = 0;
  // Light channel 0..1, level 0..1000 per mille of full brightness.
  virtual void set_light_level(uint8_t channel, uint16_t level_permille) = 0;

 protected:
  ~BoardOutputs() = default;
};

// Byte-wide SPI master with a software chip select (drives the W5500).
class SpiBus {
 public:
  virtual void select(bool selected) = 0;
  virtual uint8_t transfer(uint8_t out) = 0;

 protected:
  ~SpiBus() = default;
};

}  // namespace syncboard
