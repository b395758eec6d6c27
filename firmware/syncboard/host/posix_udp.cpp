#include "posix_udp.hpp"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

namespace syncboard {
namespace host {

namespace {
bool parse_ipv4(const std::string& s, in_addr* out) { return inet_pton(AF_INET, s.c_str(), out) == 1; }
}  // namespace

PosixUdpLink::~PosixUdpLink() {
  if (fd_ >= 0) ::close(fd_);
}

bool PosixUdpLink::open(const std::string& bind_addr, uint16_t bind_port,
                        const std::string& peer_addr, uint16_t peer_port) {
  sockaddr_in local{};
  local.sin_family = AF_INET;
  local.sin_port = htons(bind_port);
  if (!parse_ipv4(bind_addr, &local.sin_addr)) {
    error_ = "bad bind address '" + bind_addr + "'";
    return false;
  }
  peer_ = sockaddr_in{};
  peer_.sin_family = AF_INET;
  peer_.sin_port = htons(peer_port);
  if (!parse_ipv4(peer_addr, &peer_.sin_addr)) {
    error_ = "bad host address '" + peer_addr + "'";
    return false;
  }
  fd_ = ::socket(AF_INET, SOCK_DGRAM, 0);
  if (fd_ < 0) {
    error_ = std::string("socket: ") + strerror(errno);
    return false;
  }
  const int flags = fcntl(fd_, F_GETFL, 0);
  fcntl(fd_, F_SETFL, flags | O_NONBLOCK);
  if (::bind(fd_, reinterpret_cast<sockaddr*>(&local), sizeof local) != 0) {
    error_ = std::string("bind ") + bind_addr + ":" + std::to_string(bind_port) + ": " +
             strerror(errno);
    return false;
  }
  socklen_t len = sizeof local;
  getsockname(fd_, reinterpret_cast<sockaddr*>(&local), &len);
  local_port_ = ntohs(local.sin_port);
  return true;
}

bool PosixUdpLink::send(const uint8_t* data, size_t len) {
  const ssize_t n = ::sendto(fd_, data, len, 0, reinterpret_cast<const sockaddr*>(&peer_),
                             sizeof peer_);
  // ECONNREFUSED (no host listening yet) is a lost datagram, as on a real network.
  return n == static_cast<ssize_t>(len);
}

size_t PosixUdpLink::receive(uint8_t* buf, size_t cap) {
  for (;;) {
    const ssize_t n = ::recv(fd_, buf, cap, MSG_TRUNC);
    if (n >= 0) return static_cast<size_t>(n) < cap ? static_cast<size_t>(n) : cap;
    if (errno == EINTR) continue;
    if (errno == ECONNREFUSED) continue;  // an ICMP error for an earlier send; not a datagram
    return 0;
  }
}

}  // namespace host
}  // namespace syncboard
