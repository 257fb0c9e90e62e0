#include "can/socketcan/socketcan_transmitter.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cerrno>
#include <cstring>
#include <utility>

#include "core/config.hpp"

namespace trainmouse {

struct SocketCanTransmitter::Slot {
  canfd_frame wire;     // a struct can_frame in its first CAN_MTU bytes for a classic frame
  std::uint8_t size;    // bytes to write: CAN_MTU or CANFD_MTU
  std::uint64_t cycle;  // the send() cycle that queued it
};

namespace {

constexpr std::size_t kErrorCapacity = 256;  // last_error is reserved to this, messages cut to it

// A message formatted into a fixed buffer: no allocation in the error paths of the loop.
struct Message {
  std::array<char, kErrorCapacity> text;
  std::size_t size = 0;
  std::string_view view() const { return {text.data(), size}; }
};

template <class... Args>
Message format(fmt::format_string<Args...> f, Args&&... args) {
  Message m;
  const auto r = fmt::format_to_n(m.text.data(), m.text.size(), f, std::forward<Args>(args)...);
  m.size = std::min(r.size, m.text.size());
  return m;
}

const char* errnoName(int e) {
  const char* s = ::strerrorname_np(e);
  return s != nullptr ? s : "unknown errno";
}
const char* errnoText(int e) {
  const char* s = ::strerrordesc_np(e);
  return s != nullptr ? s : "unknown error";
}

bool isBackPressure(int e) {
  return e == EAGAIN || e == EWOULDBLOCK || e == ENOBUFS;
}

// The socket or the interface behind it is gone: the link is down until it comes back.
bool isLinkGone(int e) {
  switch (e) {
    case ENETDOWN:
    case ENODEV:
    case ENXIO:
    case ENETUNREACH:
    case EPIPE:
    case ECONNREFUSED:
    case ECONNRESET:
    case ENOTCONN:
    case EBADF:
      return true;
    default:
      return false;
  }
}

bool validFdLength(std::uint8_t n) {
  switch (n) {
    case 12:
    case 16:
    case 20:
    case 24:
    case 32:
    case 48:
    case 64:
      return true;
    default:
      return n <= CAN_MAX_DLEN;
  }
}

// Fills `out` with the wire form of `f`; nullptr on success, else why it is refused.
const char* toWire(const CanFrame& f, const SocketCanOptions& options, canfd_frame& out,
                   std::uint8_t& size) {
  if (f.extended ? f.id > CAN_EFF_MASK : f.id > CAN_SFF_MASK)
    return f.extended ? "identifier does not fit in 29 bits"
                      : "identifier does not fit in 11 bits (a 29-bit one needs extended)";
  if (f.fd) {
    if (!options.fd) return "CAN FD frame, but CAN FD is not enabled on this interface";
    if (!validFdLength(f.length))
      return "length is not a CAN FD length (0..8, 12, 16, 20, 24, 32, 48, 64)";
  } else if (f.length > CAN_MAX_DLEN) {
    return "length above 8 for a classic CAN frame";
  }
  std::memset(&out, 0, sizeof out);
  out.can_id = f.id | (f.extended ? CAN_EFF_FLAG : 0U);
  out.len = f.length;
  if (f.fd) {
    std::uint8_t flags = options.fd_bitrate_switch ? CANFD_BRS : 0;
#ifdef CANFD_FDF
    flags |= CANFD_FDF;
#endif
    out.flags = flags;
    size = CANFD_MTU;
  } else {
    size = CAN_MTU;
  }
  std::memcpy(out.data, f.data.data(), f.length);
  return nullptr;
}

Expected<void> validateOptions(const SocketCanOptions& o, std::string_view name) {
  if (o.tx_queue_limit < 1 || o.tx_queue_limit > 4096)
    return fail(fmt::format("CAN interface '{}': tx_queue_limit must be in 1..4096, got {}", name,
                            o.tx_queue_limit));
  if (o.max_pending_cycles > 600)
    return fail(fmt::format("CAN interface '{}': max_pending_cycles must be in 0..600, got {}",
                            name, o.max_pending_cycles));
  if (o.link_check_period_ns <= 0)
    return fail(fmt::format("CAN interface '{}': link_check_period_ns must be positive, got {}",
                            name, o.link_check_period_ns));
  if (o.max_rx_per_service < 1)
    return fail(fmt::format("CAN interface '{}': max_rx_per_service must be at least 1", name));
  return {};
}

std::string osError(int e) {
  return fmt::format("{} ({})", errnoName(e), errnoText(e));
}

Expected<void> setOption(int fd, std::string_view name, int option, const char* option_name,
                         const void* value, socklen_t size, const char* hint = "") {
  if (::setsockopt(fd, SOL_CAN_RAW, option, value, size) == 0) return {};
  const int e = errno;
  return fail(fmt::format("CAN interface '{}': setsockopt({}) failed: {}{}", name, option_name,
                          osError(e), hint));
}

// socket + options + bind: the whole set-up of a raw CAN socket on `name`.
Expected<UniqueFd> openCanSocket(const std::string& name, const SocketCanOptions& options) {
  UniqueFd fd(::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW));
  if (!fd) {
    const int e = errno;
    if (e == EAFNOSUPPORT || e == EPROTONOSUPPORT)
      return fail(
          fmt::format("CAN interface '{}': kernel has no SocketCAN support (modprobe can "
                      "can-raw): socket(PF_CAN, SOCK_RAW, CAN_RAW) failed: {}",
                      name, osError(e)));
    return fail(fmt::format("CAN interface '{}': socket(PF_CAN, SOCK_RAW, CAN_RAW) failed: {}",
                            name, osError(e)));
  }

  const unsigned index = ::if_nametoindex(name.c_str());
  if (index == 0) {
    const int e = errno;
    if (e == ENODEV || e == ENXIO)
      return fail(
          fmt::format("no such CAN interface '{}' (see `ip link show`; a virtual one: `ip "
                      "link add {} type vcan`)",
                      name, name));
    return fail(
        fmt::format("CAN interface '{}': looking up its index failed: {}", name, osError(e)));
  }

  if (options.fd) {
    ifreq ifr{};
    std::memcpy(ifr.ifr_name, name.data(), name.size());
    if (::ioctl(fd.get(), SIOCGIFMTU, &ifr) < 0) {
      const int e = errno;
      return fail(fmt::format("CAN interface '{}': reading its MTU failed: {}", name, osError(e)));
    }
    if (ifr.ifr_mtu != static_cast<int>(CANFD_MTU))
      return fail(
          fmt::format("CAN interface '{}' is not in CAN FD mode (MTU {}, needs {}): set it "
                      "up with `fd on` (vcan: `ip link set {} mtu 72`), or turn CAN FD off",
                      name, ifr.ifr_mtu, CANFD_MTU, name));
  }

  // We only transmit: no data frames from others (an empty filter list), only error frames.
  if (auto r = setOption(fd.get(), name, CAN_RAW_FILTER, "CAN_RAW_FILTER", nullptr, 0); !r)
    return std::unexpected(r.error());
  const can_err_mask_t err_mask = CAN_ERR_TX_TIMEOUT | CAN_ERR_CRTL | CAN_ERR_PROT | CAN_ERR_ACK |
                                  CAN_ERR_BUSOFF | CAN_ERR_BUSERROR | CAN_ERR_RESTARTED;
  if (auto r = setOption(fd.get(), name, CAN_RAW_ERR_FILTER, "CAN_RAW_ERR_FILTER", &err_mask,
                         sizeof err_mask);
      !r)
    return std::unexpected(r.error());
  const int loopback = options.loopback ? 1 : 0;
  if (auto r = setOption(fd.get(), name, CAN_RAW_LOOPBACK, "CAN_RAW_LOOPBACK", &loopback,
                         sizeof loopback);
      !r)
    return std::unexpected(r.error());
  if (options.fd) {
    const int on = 1;
    if (auto r = setOption(fd.get(), name, CAN_RAW_FD_FRAMES, "CAN_RAW_FD_FRAMES", &on, sizeof on,
                           " (kernel without CAN FD?)");
        !r)
      return std::unexpected(r.error());
  }

  sockaddr_can addr{};
  addr.can_family = AF_CAN;
  addr.can_ifindex = static_cast<int>(index);
  if (::bind(fd.get(), reinterpret_cast<const sockaddr*>(&addr), sizeof addr) < 0) {
    const int e = errno;
    if (e == ENODEV)
      return fail(
          fmt::format("'{}' is not a CAN interface (or it vanished while binding): bind "
                      "failed: {}",
                      name, osError(e)));
    return fail(fmt::format("CAN interface '{}': bind failed: {}", name, osError(e)));
  }
  return fd;
}

// The real link control of an opened interface.
class InterfaceLink final : public LinkControl {
 public:
  InterfaceLink(std::string name, const SocketCanOptions& options)
      : name_(std::move(name)), options_(options) {}

  std::expected<unsigned, int> flags(int fd) override {
    ifreq ifr{};
    std::memcpy(ifr.ifr_name, name_.data(), name_.size());  // validated: < IFNAMSIZ
    if (::ioctl(fd, SIOCGIFFLAGS, &ifr) < 0) return std::unexpected(errno);
    return static_cast<unsigned>(static_cast<unsigned short>(ifr.ifr_flags));
  }

  Expected<UniqueFd> reopen() override { return openCanSocket(name_, options_); }

 private:
  std::string name_;
  SocketCanOptions options_;
};

// Appends the names of the set error classes to `out`: "bus-off, no ACK, ...".
Message describeErrorFrame(std::string_view name, std::uint32_t can_id,
                           std::span<const std::uint8_t, 8> data) {
  const std::uint32_t cls = can_id & CAN_ERR_MASK;
  struct Name {
    std::uint32_t bit;
    const char* text;
  };
  static constexpr std::array<Name, 10> kNames{{
      {CAN_ERR_TX_TIMEOUT, "TX timeout"},
      {CAN_ERR_LOSTARB, "lost arbitration"},
      {CAN_ERR_CRTL, "controller problem"},
      {CAN_ERR_PROT, "protocol violation"},
      {CAN_ERR_TRX, "transceiver problem"},
      {CAN_ERR_ACK, "no ACK on transmission"},
      {CAN_ERR_BUSOFF, "bus-off"},
      {CAN_ERR_BUSERROR, "bus error"},
      {CAN_ERR_RESTARTED, "controller restarted"},
      {CAN_ERR_CNT, "error counters"},
  }};
  Message m = format("{}: error frame 0x{:08X}:", name, can_id);
  bool first = true;
  for (const Name& n : kNames) {
    if ((cls & n.bit) == 0) continue;
    const auto r = fmt::format_to_n(m.text.data() + m.size, m.text.size() - m.size, "{} {}",
                                    first ? "" : ",", n.text);
    m.size += std::min(r.size, m.text.size() - m.size);
    first = false;
  }
  if ((cls & CAN_ERR_CRTL) != 0) {
    const auto r = fmt::format_to_n(m.text.data() + m.size, m.text.size() - m.size,
                                    " (controller status 0x{:02X})", data[1]);
    m.size += std::min(r.size, m.text.size() - m.size);
  }
  if ((cls & CAN_ERR_CNT) != 0 || (cls & CAN_ERR_CRTL) != 0) {
    const auto r = fmt::format_to_n(m.text.data() + m.size, m.text.size() - m.size,
                                    " (tx errors {}, rx errors {})", data[6], data[7]);
    m.size += std::min(r.size, m.text.size() - m.size);
  }
  return m;
}

}  // namespace

SocketCanOptions socketCanOptions(const CanConfig& config) {
  SocketCanOptions o;
  o.tx_queue_limit = static_cast<std::uint32_t>(std::max(config.tx_queue_limit, 1));
  return o;
}

Expected<void> validateInterfaceName(std::string_view name) {
  if (name.empty()) return fail("CAN interface name is empty (e.g. can0)");
  if (name.size() >= IFNAMSIZ)
    return fail(fmt::format("CAN interface name '{}' has {} characters, at most {} (IFNAMSIZ - 1)",
                            name, name.size(), IFNAMSIZ - 1));
  if (name == "." || name == "..")
    return fail(fmt::format("CAN interface name '{}' is not a valid interface name", name));
  for (const char c : name) {
    if (c == '/' || c == ':' || std::isspace(static_cast<unsigned char>(c)) != 0 ||
        std::iscntrl(static_cast<unsigned char>(c)) != 0)
      return fail(
          fmt::format("CAN interface name '{}' contains '/', ':', a space or a control "
                      "character, which interface names cannot",
                      name));
  }
  return {};
}

Expected<std::unique_ptr<SocketCanTransmitter>> SocketCanTransmitter::open(
    const std::string& interface, const Options& options) {
  if (auto r = validateInterfaceName(interface); !r) return std::unexpected(r.error());
  if (auto r = validateOptions(options, interface); !r) return std::unexpected(r.error());
  auto fd = openCanSocket(interface, options);
  if (!fd) return std::unexpected(fd.error());
  return std::unique_ptr<SocketCanTransmitter>(new SocketCanTransmitter(
      std::move(*fd), options, std::make_unique<InterfaceLink>(interface, options), interface));
}

Expected<std::unique_ptr<SocketCanTransmitter>> SocketCanTransmitter::adoptSocket(
    UniqueFd fd, const Options& options, std::unique_ptr<LinkControl> link, std::string_view name) {
  if (!fd) return fail(fmt::format("CAN transmitter '{}': no socket to adopt", name));
  if (::fcntl(fd.get(), F_GETFD) < 0)
    return fail(fmt::format("CAN transmitter '{}': descriptor {} is not open: {}", name, fd.get(),
                            osError(errno)));
  if (auto r = validateOptions(options, name); !r) return std::unexpected(r.error());
  return std::unique_ptr<SocketCanTransmitter>(
      new SocketCanTransmitter(std::move(fd), options, std::move(link), name));
}

SocketCanTransmitter::SocketCanTransmitter(UniqueFd fd, const Options& options,
                                           std::unique_ptr<LinkControl> link, std::string_view name)
    : fd_(std::move(fd)),
      options_(options),
      link_(std::move(link)),
      name_(name),
      ring_(std::make_unique<Slot[]>(options.tx_queue_limit)) {
  status_.last_error.reserve(kErrorCapacity);
  initialLinkState();
}

SocketCanTransmitter::~SocketCanTransmitter() = default;

void SocketCanTransmitter::initialLinkState() {
  status_.link = CanBusStatus::Link::up;
  if (!link_) return;
  ++detail_.link_checks;
  const auto flags = link_->flags(fd_.get());
  if (!flags) {
    status_.link = CanBusStatus::Link::down;
    setError(format("{}: querying the interface failed: {}; waiting for it", name_,
                    errnoName(flags.error()))
                 .view());
  } else if ((*flags & IFF_UP) == 0 || (*flags & IFF_RUNNING) == 0) {
    status_.link = CanBusStatus::Link::down;
    setError(format("{}: interface is {}; frames are dropped until it is up", name_,
                    (*flags & IFF_UP) == 0 ? "down" : "up without carrier")
                 .view());
  }
}

bool SocketCanTransmitter::transmitting() const {
  return status_.link == CanBusStatus::Link::up ||
         status_.link == CanBusStatus::Link::error_passive;
}

void SocketCanTransmitter::setError(std::string_view text) {
  status_.last_error.assign(text.substr(0, kErrorCapacity));
}

void SocketCanTransmitter::popFront() {
  head_ = head_ + 1 == options_.tx_queue_limit ? 0 : head_ + 1;
  --count_;
}

void SocketCanTransmitter::dropAllPending() {
  detail_.dropped_link += count_;
  status_.frames_dropped += count_;
  head_ = 0;
  count_ = 0;
}

void SocketCanTransmitter::enterDown() {
  status_.link = CanBusStatus::Link::down;
  carrier_lost_in_bus_off_ = false;
  dropAllPending();
}

void SocketCanTransmitter::expirePending() {
  std::uint32_t expired = 0;
  while (count_ > 0 && cycle_ - ring_[head_].cycle > options_.max_pending_cycles) {
    popFront();
    ++expired;
  }
  if (expired == 0) return;
  detail_.dropped_expired += expired;
  status_.frames_dropped += expired;
  setError(format("{}: {} frame(s) dropped: not taken by the interface within {} cycle(s) "
                  "(transmit queue full)",
                  name_, expired, options_.max_pending_cycles)
               .view());
}

bool SocketCanTransmitter::flush() {
  while (count_ > 0 && transmitting()) {
    const Slot& slot = ring_[head_];
    ssize_t n = -1;
    int e = 0;
    for (int attempt = 0; attempt < 3; ++attempt) {
      n = ::send(fd_.get(), &slot.wire, slot.size, MSG_DONTWAIT | MSG_NOSIGNAL);
      e = n < 0 ? errno : 0;
      if (e != EINTR) break;
    }
    if (n == static_cast<ssize_t>(slot.size)) {
      popFront();
      ++status_.frames_sent;
      continue;
    }
    if (n >= 0) {  // a datagram is written whole or not at all; anything else is a lost frame
      popFront();
      ++detail_.dropped_write_error;
      ++status_.frames_dropped;
      setError(
          format("{}: short write ({} of {} bytes); frame dropped", name_, n, slot.size).view());
      continue;
    }
    if (isBackPressure(e)) {
      ++status_.tx_queue_full;
      setError(format("{}: transmit queue full ({}): {} frame(s) pending for the next cycle", name_,
                      errnoName(e), count_)
                   .view());
      return false;
    }
    if (isLinkGone(e)) {
      setError(format("{}: link down: write failed: {} ({}); {} pending frame(s) dropped", name_,
                      errnoName(e), errnoText(e), count_)
                   .view());
      enterDown();
      return false;
    }
    popFront();
    ++detail_.dropped_write_error;
    ++status_.frames_dropped;
    setError(format("{}: write failed: {} ({}); frame 0x{:X} dropped", name_, errnoName(e),
                    errnoText(e), slot.wire.can_id)
                 .view());
  }
  return count_ == 0;
}

void SocketCanTransmitter::send(std::span<const CanFrame> frames, std::int64_t /*now_ns*/) {
  ++cycle_;
  expirePending();
  bool blocked = count_ > 0 && !flush();  // what is pending goes first: the order is kept
  for (const CanFrame& frame : frames) {
    Slot slot;
    if (const char* why = toWire(frame, options_, slot.wire, slot.size); why != nullptr) {
      ++detail_.dropped_invalid;
      ++status_.frames_dropped;
      setError(format("{}: frame 0x{:X} (length {}{}{}) refused: {}", name_, frame.id, frame.length,
                      frame.extended ? ", extended" : "", frame.fd ? ", FD" : "", why)
                   .view());
      continue;
    }
    if (!transmitting()) {
      ++detail_.dropped_link;
      ++status_.frames_dropped;
      continue;
    }
    slot.cycle = cycle_;
    if (count_ == options_.tx_queue_limit) {  // full: the oldest pending frame makes room
      popFront();
      ++detail_.dropped_overflow;
      ++status_.frames_dropped;
      setError(format("{}: transmit FIFO full ({} frames): oldest pending frame dropped", name_,
                      options_.tx_queue_limit)
                   .view());
    }
    std::uint32_t tail = head_ + count_;
    if (tail >= options_.tx_queue_limit) tail -= options_.tx_queue_limit;
    ring_[tail] = slot;
    ++count_;
    if (!blocked) blocked = !flush();
  }
  status_.pending = count_;
}

void SocketCanTransmitter::readErrorFrames() {
  for (std::uint32_t i = 0; i < options_.max_rx_per_service; ++i) {
    canfd_frame frame{};
    iovec iov{&frame, sizeof frame};
    msghdr msg{};
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    const ssize_t n = ::recvmsg(fd_.get(), &msg, MSG_DONTWAIT);
    if (n < 0) {
      const int e = errno;
      if (e == EINTR) continue;
      if (isBackPressure(e)) return;  // EAGAIN: nothing more to read
      if (isLinkGone(e)) {
        if (status_.link != CanBusStatus::Link::down) {
          setError(format("{}: link down: read failed: {} ({}); {} pending frame(s) dropped", name_,
                          errnoName(e), errnoText(e), count_)
                       .view());
          enterDown();
        }
        return;
      }
      setError(format("{}: reading error frames failed: {} ({})", name_, errnoName(e), errnoText(e))
                   .view());
      return;
    }
    if (n == 0) return;  // only on adopted stream-like sockets whose peer closed; writes tell
    if ((msg.msg_flags & MSG_TRUNC) != 0 ||
        (n != static_cast<ssize_t>(CAN_MTU) && n != static_cast<ssize_t>(CANFD_MTU)) ||
        (frame.can_id & CAN_ERR_FLAG) == 0) {
      ++detail_.rx_ignored;
      continue;
    }
    ++status_.error_frames;
    std::span<const std::uint8_t, 8> data(frame.data, 8);
    decodeErrorFrame(frame.can_id, data);
  }
}

void SocketCanTransmitter::decodeErrorFrame(std::uint32_t can_id,
                                            std::span<const std::uint8_t, 8> data) {
  using Link = CanBusStatus::Link;
  const std::uint32_t cls = can_id & CAN_ERR_MASK;
  setError(describeErrorFrame(name_, can_id, data).view());
  if ((cls & CAN_ERR_BUSOFF) != 0) ++status_.bus_off_events;
  if (status_.link == Link::down) return;  // only a re-opened socket brings a down link back

  if ((cls & CAN_ERR_RESTARTED) != 0) {
    status_.link = Link::up;
    carrier_lost_in_bus_off_ = false;
  }
  if ((cls & CAN_ERR_CRTL) != 0 && status_.link != Link::bus_off) {
    const std::uint8_t ctrl = data[1];
    if ((ctrl & (CAN_ERR_CRTL_TX_PASSIVE | CAN_ERR_CRTL_RX_PASSIVE)) != 0) {
      status_.link = Link::error_passive;
    } else if ((ctrl & (CAN_ERR_CRTL_ACTIVE | CAN_ERR_CRTL_TX_WARNING | CAN_ERR_CRTL_RX_WARNING)) !=
               0) {
      status_.link = Link::up;  // back to error active, or down from passive to warning
    }
  }
  if ((cls & CAN_ERR_BUSOFF) != 0) {
    status_.link = Link::bus_off;
    carrier_lost_in_bus_off_ = false;
    dropAllPending();  // would only be sent stale after the restart
  }
}

void SocketCanTransmitter::checkLink(std::int64_t now_ns) {
  using Link = CanBusStatus::Link;
  if (!link_) return;
  if (link_checked_ && now_ns >= last_link_check_ns_ &&
      now_ns - last_link_check_ns_ < options_.link_check_period_ns)
    return;
  link_checked_ = true;
  last_link_check_ns_ = now_ns;
  ++detail_.link_checks;

  const auto flags = link_->flags(fd_.get());
  if (!flags) {
    if (status_.link != Link::down) {
      setError(format("{}: link down: interface query failed: {} ({}); {} pending frame(s) "
                      "dropped",
                      name_, errnoName(flags.error()), errnoText(flags.error()), count_)
                   .view());
      enterDown();
    }
    return;
  }
  const bool up = (*flags & IFF_UP) != 0;
  const bool running = (*flags & IFF_RUNNING) != 0;
  switch (status_.link) {
    case Link::up:
    case Link::error_passive:
      if (!up || !running) {
        setError(format("{}: link down: interface is {}; {} pending frame(s) dropped", name_,
                        up ? "up without carrier" : "down", count_)
                     .view());
        enterDown();
      }
      break;
    case Link::bus_off:
      if (!up) {
        setError(format("{}: link down: interface set down while bus-off", name_).view());
        enterDown();
      } else if (!running) {
        carrier_lost_in_bus_off_ = true;  // the controller is off the bus, as expected
      } else if (carrier_lost_in_bus_off_) {
        // Carrier came back: the controller was restarted (its "restarted" error frame may have
        // been lost in a flood of bus errors).
        status_.link = Link::up;
        carrier_lost_in_bus_off_ = false;
      }
      break;
    case Link::down:
      if (up && running) {
        auto fd = link_->reopen();
        if (!fd) {
          setError(fd.error().message);
          break;
        }
        fd_ = std::move(*fd);
        status_.link = Link::up;
        ++status_.reconnects;  // last_error keeps the cause of the outage
      }
      break;
  }
}

void SocketCanTransmitter::service(std::int64_t now_ns) {
  readErrorFrames();
  checkLink(now_ns);
  flush();
  status_.pending = count_;
}

}  // namespace trainmouse
