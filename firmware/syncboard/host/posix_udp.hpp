// POSIX UDP socket implementing the core's PacketLink (host build: emulator and tests).
#pragma once

#include <netinet/in.h>
#include <stddef.h>
#include <stdint.h>

#include <string>

#include "interfaces.hpp"

namespace syncboard {
namespace host {

class PosixUdpLink final : public PacketLink {
 public:
  PosixUdpLink() = default;
  ~PosixUdpLink();
  PosixUdpLink(const PosixUdpLink&) = delete;
  PosixUdpLink& operator=(const PosixUdpLink&) = delete;

  // Binds a non-blocking IPv4 socket to addr:port (port 0 = any free port) and sets the peer
  // that send() writes to. On failure returns false and sets error().
  bool open(const std::string& bind_addr, uint16_t bind_port, const std::string& peer_addr,
            uint16_t peer_port);
  uint16_t local_port() const { return local_port_; }
  int fd() const { return fd_; }
  const std::string& error() const { return error_; }

  bool send(const uint8_t* data, size_t len) override;
  size_t receive(uint8_t* buf, size_t cap) override;

 private:
  int fd_ = -1;
  uint16_t local_port_ = 0;
  sockaddr_in peer_{};
  std::string error_;
};

}  // namespace host
}  // namespace syncboard
