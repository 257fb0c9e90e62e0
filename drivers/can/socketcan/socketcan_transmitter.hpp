#pragma once
// SocketCAN transmitter: the product's CanTransmitter (src/core/can_frame.hpp) on a Linux raw CAN
// socket (PF_CAN, SOCK_RAW, CAN_RAW).
//
// Behaviour, in one place
// - Never blocks: every write is send(MSG_DONTWAIT | MSG_NOSIGNAL) on a SOCK_NONBLOCK socket.
// - A frame is validated when it is handed over (identifier 11/29 bit, length 0..8 classic or a
//   CAN FD length); an invalid one is refused, counted and never written.
// - Accepted frames go to a preallocated FIFO of Options.tx_queue_limit frames and are written
//   from its head. ENOBUFS / EAGAIN stops writing for this call, counts tx_queue_full once, and
//   keeps the rest pending. A full FIFO drops its OLDEST frame (a stale navigation frame is
//   worth less than a fresh one). A frame still pending more than Options.max_pending_cycles
//   cycles after the one that queued it is dropped (bounded retry). A cycle is one send() call:
//   the 60 Hz loop calls send() once per cycle, with an empty span if it has nothing to send.
// - Every lost frame is counted in CanBusStatus::frames_dropped and, by cause, in
//   SocketCanDetail (the causes sum to frames_dropped). last_error holds the latest problem.
// - service() reads the error frames (bounded per call), decodes bus-off / error-passive /
//   restarted, checks the interface flags (SIOCGIFFLAGS) at most every
//   Options.link_check_period_ns of the caller's now_ns (no clock is read inside: the driver is
//   deterministic given the same kernel answers), and re-creates and re-binds the socket when a
//   link that was down is up again (the interface index may have changed).
// - While the link is down or the controller is bus-off, frames are dropped and counted, not
//   queued: nothing stale is sent after recovery.
// - No heap allocation in send() / service() in the steady state, and none in their error paths
//   either (last_error has reserved capacity and is formatted into a fixed buffer); only the
//   re-creation of a socket after a link failure allocates.
//
// What the unit tests (tests/unit/test_socketcan.cpp) cover on a kernel WITHOUT AF_CAN
//   Name and option validation; open() failing with the "no SocketCAN support" message; the
//   whole queue / retry / drop / error-frame / link state machine, through adoptSocket() on an
//   AF_UNIX datagram socketpair carrying struct can_frame / canfd_frame bytes (real kernel
//   back-pressure: EAGAIN from a full send buffer), and through a scripted LinkControl for the
//   link down / up / re-create path.
//
// What can only be tested on a kernel with SocketCAN (vcan / a real controller; the
// integration-VM issue):
//   - open(): socket(PF_CAN), if_nametoindex, bind, and the options CAN_RAW_FILTER (no data
//     frames received), CAN_RAW_ERR_FILTER, CAN_RAW_LOOPBACK, CAN_RAW_FD_FRAMES (+ MTU 72);
//     "no such CAN interface", "not a CAN interface" (e.g. 'lo');
//   - frames on the wire as seen by candump, including CAN FD with BRS;
//   - ENOBUFS from a full interface transmit queue (txqueuelen; the unit tests reach the same
//     code path with EAGAIN);
//   - real error frames: vcan never produces any; bus-off, error-passive and restart need a
//     real controller (e.g. unplugged bus: ACK errors, then bus-off with `restart-ms 100`);
//   - InterfaceLink: link down / up with `ip link set vcan0 down|up`, ENETDOWN on write, and
//     `ip link del vcan0; ip link add vcan0 type vcan` (new ifindex, re-bind).
#include <cstdint>
#include <expected>
#include <memory>
#include <span>
#include <string>
#include <string_view>

#include "can/socketcan/unique_fd.hpp"
#include "core/can_frame.hpp"
#include "core/error.hpp"

namespace trainmouse {

struct CanConfig;

struct SocketCanOptions {
  std::uint32_t tx_queue_limit = 64;     // frames pending at most (config can.tx_queue_limit)
  std::uint32_t max_pending_cycles = 2;  // retried in this many further cycles, then dropped
  std::int64_t link_check_period_ns = 100'000'000;  // SIOCGIFFLAGS at most this often
  std::uint32_t max_rx_per_service = 64;            // error frames read per service() at most
  bool fd = false;                // CAN FD frames allowed (CAN_RAW_FD_FRAMES, MTU 72)
  bool fd_bitrate_switch = true;  // CANFD_BRS on FD frames
  bool loopback = true;           // CAN_RAW_LOOPBACK: local listeners (candump) see our frames
};

// The options from the config's can section (the rest keep their defaults).
SocketCanOptions socketCanOptions(const CanConfig& config);

// frames_dropped of CanBusStatus split by cause (the five dropped_* sum to it), and what else
// the driver saw. For the logs and tests; the status frame carries CanBusStatus.
struct SocketCanDetail {
  std::uint64_t dropped_invalid = 0;      // refused by validation, never written
  std::uint64_t dropped_overflow = 0;     // oldest pending frame pushed out by a newer one
  std::uint64_t dropped_expired = 0;      // pending longer than max_pending_cycles
  std::uint64_t dropped_link = 0;         // link down or bus-off (incl. pending ones flushed)
  std::uint64_t dropped_write_error = 0;  // write failed for another reason (EINVAL, ...)
  std::uint64_t rx_ignored = 0;           // read frames that were not error frames, or malformed
  std::uint64_t link_checks = 0;          // interface flag queries made

  friend bool operator==(const SocketCanDetail&, const SocketCanDetail&) = default;
};

// The link-level operations that need a real CAN interface. open() uses the real one (ioctl
// SIOCGIFFLAGS and re-create + re-bind of the socket); tests inject a scripted one.
class LinkControl {
 public:
  virtual ~LinkControl() = default;
  // IFF_* flags of the interface, queried through `fd`, or the errno of the query (ENODEV when
  // the interface was deleted).
  virtual std::expected<unsigned, int> flags(int fd) = 0;
  // A new socket bound to the interface as it is now (its index may have changed), configured
  // as at open().
  virtual Expected<UniqueFd> reopen() = 0;
};

// The name rules of the kernel (dev_valid_name): 1..15 characters (IFNAMSIZ - 1), not "." or
// "..", no '/', ':' or white space.
Expected<void> validateInterfaceName(std::string_view name);

class SocketCanTransmitter final : public CanTransmitter {
 public:
  using Options = SocketCanOptions;

  // Opens a raw CAN socket on `interface`. Fails with a message naming the interface and the
  // cause (no SocketCAN in the kernel, no such interface, not a CAN interface, no CAN FD, ...).
  // An interface that exists but is down is not an error: the transmitter starts with
  // link = down and comes up by itself when the interface does.
  static Expected<std::unique_ptr<SocketCanTransmitter>> open(const std::string& interface,
                                                              const Options& options = {});

  // FOR TESTS ON KERNELS WITHOUT SocketCAN: takes ownership of any connected datagram socket
  // (e.g. one end of socketpair(AF_UNIX, SOCK_DGRAM or SOCK_SEQPACKET)) that carries
  // struct can_frame (16 bytes) / canfd_frame (72 bytes) both ways: written frames come out at
  // the peer, and error frames (CAN_ERR_FLAG) written by the peer are read as if they came from
  // the controller. Without `link`, no link checks are made (an adopted socket has no interface)
  // and a link lost on a write error stays down; with `link`, its answers drive the link state
  // and its reopen() replaces the socket. `name` stands for the interface in messages.
  static Expected<std::unique_ptr<SocketCanTransmitter>> adoptSocket(
      UniqueFd fd, const Options& options = {}, std::unique_ptr<LinkControl> link = nullptr,
      std::string_view name = "adopted-socket");

  ~SocketCanTransmitter() override;
  SocketCanTransmitter(const SocketCanTransmitter&) = delete;
  SocketCanTransmitter& operator=(const SocketCanTransmitter&) = delete;

  void send(std::span<const CanFrame> frames, std::int64_t now_ns) override;
  void service(std::int64_t now_ns) override;
  const CanBusStatus& status() const override { return status_; }
  const SocketCanDetail& detail() const { return detail_; }
  const std::string& interfaceName() const { return name_; }

 private:
  struct Slot;  // one pending frame in wire format (defined in the .cpp)

  SocketCanTransmitter(UniqueFd fd, const Options& options, std::unique_ptr<LinkControl> link,
                       std::string_view name);
  void initialLinkState();
  bool transmitting() const;
  // Writes from the head of the FIFO; false when the interface stopped taking frames.
  bool flush();
  void expirePending();
  void dropAllPending();
  void enterDown();
  void readErrorFrames();
  void decodeErrorFrame(std::uint32_t can_id, std::span<const std::uint8_t, 8> data);
  void checkLink(std::int64_t now_ns);
  void popFront();
  void setError(std::string_view text);

  UniqueFd fd_;
  Options options_;
  std::unique_ptr<LinkControl> link_;
  std::string name_;
  std::unique_ptr<Slot[]> ring_;
  std::uint32_t head_ = 0;
  std::uint32_t count_ = 0;
  std::uint64_t cycle_ = 0;
  std::int64_t last_link_check_ns_ = 0;
  bool link_checked_ = false;
  bool carrier_lost_in_bus_off_ = false;
  CanBusStatus status_;
  SocketCanDetail detail_;
};

}  // namespace trainmouse
