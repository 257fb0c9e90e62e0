// SocketCanTransmitter (drivers/can/socketcan) on a real kernel CAN interface: the cases its
// header lists under "What can only be tested on a kernel with SocketCAN". Runs in the
// integration VM (tests/vm/guest.sh), as root, on
//   TRAINMOUSE_VCAN      a vcan interface that is up (vcan0); the tests take it down and up,
//                        delete and re-create it, set its MTU, attach a qdisc to it, and
//                        create a second vcan (tmclassic0) of MTU 16
// Without TRAINMOUSE_VCAN (every host without vcan) each test skips, naming the variable.
// Frames are received by an independent raw CAN socket on the same interface, as candump would.
#include <gtest/gtest.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <optional>
#include <string>
#include <vector>

#include "can/socketcan/socketcan_transmitter.hpp"
#include "can/socketcan/unique_fd.hpp"

namespace trainmouse {
namespace {

std::string envOr(const char* name, const char* fallback = "") {
  const char* v = std::getenv(name);
  return v != nullptr && *v != '\0' ? v : fallback;
}

#define REQUIRE_VCAN(var)                                                                  \
  const std::string var = envOr("TRAINMOUSE_VCAN");                                        \
  if (var.empty())                                                                         \
  GTEST_SKIP() << "TRAINMOUSE_VCAN is not set (a vcan interface that is up, e.g. vcan0); " \
                  "the integration VM (scripts/vm/run.sh) sets it"

// iproute2 / tc by full path: busybox's `ip` in the VM knows no vcan.
void sh(const std::string& command) {
  const std::string ip = envOr("TRAINMOUSE_IP", "/usr/sbin/ip");
  const std::string tc = envOr("TRAINMOUSE_TC", "/usr/sbin/tc");
  std::string c = command;
  if (c.starts_with("ip ")) c = ip + c.substr(2);
  if (c.starts_with("tc ")) c = tc + c.substr(2);
  ASSERT_EQ(std::system(c.c_str()), 0) << c;
}

std::int64_t monotonicNs() {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec * 1'000'000'000LL + ts.tv_nsec;
}

// An independent raw CAN socket, the test's candump.
class Listener {
 public:
  explicit Listener(const std::string& interface, bool fd = false) {
    fd_ = UniqueFd(::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK, CAN_RAW));
    EXPECT_TRUE(static_cast<bool>(fd_)) << "socket(PF_CAN): " << std::strerror(errno);
    const int on = 1;
    if (fd) ::setsockopt(fd_.get(), SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof on);
    sockaddr_can addr{};
    addr.can_family = AF_CAN;
    addr.can_ifindex = static_cast<int>(::if_nametoindex(interface.c_str()));
    EXPECT_GT(addr.can_ifindex, 0) << interface;
    EXPECT_EQ(::bind(fd_.get(), reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0)
        << std::strerror(errno);
  }
  // The next frame within `timeout_ms`, or none.
  std::optional<canfd_frame> next(int timeout_ms = 500) {
    pollfd p{fd_.get(), POLLIN, 0};
    if (::poll(&p, 1, timeout_ms) != 1) return std::nullopt;
    canfd_frame f{};
    const ssize_t n = ::read(fd_.get(), &f, sizeof f);
    if (n != CAN_MTU && n != CANFD_MTU) return std::nullopt;
    return f;
  }
  // Writes a classic frame (data or error frame) from this socket.
  void write(canid_t id, std::vector<std::uint8_t> data) {
    can_frame f{};
    f.can_id = id;
    f.len = static_cast<std::uint8_t>(data.size());
    std::memcpy(f.data, data.data(), data.size());
    ASSERT_EQ(::write(fd_.get(), &f, sizeof f), static_cast<ssize_t>(sizeof f))
        << std::strerror(errno);
  }

 private:
  UniqueFd fd_;
};

CanFrame frame(std::uint32_t id, std::vector<std::uint8_t> data, bool extended = false,
               bool fd = false) {
  CanFrame f;
  f.id = id;
  f.extended = extended;
  f.fd = fd;
  f.length = static_cast<std::uint8_t>(data.size());
  std::copy(data.begin(), data.end(), f.data.begin());
  return f;
}

// Runs service() with a clock far enough ahead that the link is checked every call.
void serviceUntil(SocketCanTransmitter& tx, std::int64_t& now, CanBusStatus::Link link) {
  for (int i = 0; i < 50 && tx.status().link != link; ++i) {
    now += 1'000'000'000;
    tx.service(now);
    if (tx.status().link != link) ::usleep(20'000);
  }
}

std::unique_ptr<SocketCanTransmitter> openOrFail(const std::string& interface,
                                                 const SocketCanOptions& options = {}) {
  auto tx = SocketCanTransmitter::open(interface, options);
  EXPECT_TRUE(tx) << tx.error().message;
  return tx ? std::move(*tx) : nullptr;
}

TEST(Vcan, FramesArriveAsSentStandardExtendedAndEmpty) {
  REQUIRE_VCAN(vcan);
  Listener rx(vcan);
  auto tx = openOrFail(vcan);
  ASSERT_TRUE(tx);
  std::int64_t now = monotonicNs();
  tx->service(now);
  EXPECT_EQ(tx->status().link, CanBusStatus::Link::up);
  // The candump of guest.sh looks for these three.
  const std::vector<CanFrame> frames = {frame(0x7E1, {0x11, 0x22, 0x33, 0x44}),
                                        frame(0x1ABCDE01, {1, 2, 3, 4, 5, 6, 7, 8}, true),
                                        frame(0x100, {})};
  tx->send(frames, now);
  for (const CanFrame& want : frames) {
    auto got = rx.next();
    ASSERT_TRUE(got) << "frame 0x" << std::hex << want.id << " not received";
    const canid_t id = want.extended ? (want.id | CAN_EFF_FLAG) : want.id;
    EXPECT_EQ(got->can_id, id);
    ASSERT_EQ(got->len, want.length);
    EXPECT_EQ(std::memcmp(got->data, want.data.data(), want.length), 0);
  }
  EXPECT_EQ(tx->status().frames_sent, 3u);
  EXPECT_EQ(tx->status().frames_dropped, 0u);
  EXPECT_EQ(tx->status().tx_queue_full, 0u);
}

TEST(Vcan, LoopbackOffMeansLocalListenersSeeNothing) {
  REQUIRE_VCAN(vcan);
  Listener rx(vcan);
  SocketCanOptions options;
  options.loopback = false;
  auto tx = openOrFail(vcan, options);
  ASSERT_TRUE(tx);
  const std::vector<CanFrame> frames = {frame(0x321, {9})};
  tx->send(frames, monotonicNs());
  EXPECT_EQ(tx->status().frames_sent, 1u);
  EXPECT_FALSE(rx.next(200)) << "CAN_RAW_LOOPBACK off, yet a local socket received the frame";
}

TEST(Vcan, DataFramesOfOthersAreFilteredOut) {
  REQUIRE_VCAN(vcan);
  auto tx = openOrFail(vcan);
  ASSERT_TRUE(tx);
  Listener other(vcan);
  for (int i = 0; i < 5; ++i) other.write(0x200 + i, {1, 2});
  ::usleep(50'000);
  tx->service(monotonicNs());
  // CAN_RAW_FILTER with no filters: the data frames never reach the transmitter's socket.
  EXPECT_EQ(tx->detail().rx_ignored, 0u);
  EXPECT_EQ(tx->status().error_frames, 0u);
}

TEST(Vcan, NotCanNoSuchInterfaceAndNoFd) {
  REQUIRE_VCAN(vcan);
  auto lo = SocketCanTransmitter::open("lo");
  ASSERT_FALSE(lo);
  EXPECT_NE(lo.error().message.find("'lo' is not a CAN interface"), std::string::npos)
      << lo.error().message;
  auto none = SocketCanTransmitter::open("tmnone0");
  ASSERT_FALSE(none);
  EXPECT_NE(none.error().message.find("no such CAN interface 'tmnone0'"), std::string::npos)
      << none.error().message;
  // vcan starts with MTU 72 (CAN FD); one of MTU 16 takes classic frames only.
  sh("ip link add dev tmclassic0 type vcan");
  sh("ip link set tmclassic0 mtu 16 up");
  SocketCanOptions fd;
  fd.fd = true;
  auto classic = SocketCanTransmitter::open("tmclassic0", fd);
  sh("ip link del tmclassic0");
  ASSERT_FALSE(classic);
  EXPECT_NE(classic.error().message.find("not in CAN FD mode (MTU 16, needs 72)"),
            std::string::npos)
      << classic.error().message;
}

TEST(Vcan, FdFramesWithBitrateSwitch) {
  REQUIRE_VCAN(vcan);
  sh("ip link set " + vcan + " mtu 72");
  const std::string vcan_fd = vcan;
  Listener rx(vcan_fd, true);
  SocketCanOptions options;
  options.fd = true;
  auto tx = openOrFail(vcan_fd, options);
  ASSERT_TRUE(tx);
  std::vector<std::uint8_t> data(64);
  for (std::size_t i = 0; i < data.size(); ++i) data[i] = static_cast<std::uint8_t>(i * 3);
  const std::vector<CanFrame> frames = {frame(0x7E2, data, false, true), frame(0x7E3, {5, 6})};
  tx->send(frames, monotonicNs());
  auto fd_frame = rx.next();
  ASSERT_TRUE(fd_frame);
  EXPECT_EQ(fd_frame->can_id, 0x7E2u);
  ASSERT_EQ(fd_frame->len, 64);
  EXPECT_EQ(std::memcmp(fd_frame->data, data.data(), 64), 0);
  EXPECT_TRUE(fd_frame->flags & CANFD_BRS) << "flags " << int(fd_frame->flags);
  auto classic = rx.next();
  ASSERT_TRUE(classic);
  EXPECT_EQ(classic->can_id, 0x7E3u);
  EXPECT_EQ(classic->len, 2);
}

TEST(Vcan, LinkDownDropsAndUpRecovers) {
  REQUIRE_VCAN(vcan);
  auto tx = openOrFail(vcan);
  ASSERT_TRUE(tx);
  std::int64_t now = monotonicNs();
  tx->service(now);
  ASSERT_EQ(tx->status().link, CanBusStatus::Link::up);

  sh("ip link set " + vcan + " down");
  const std::vector<CanFrame> one = {frame(0x301, {1})};
  // The write fails with ENETDOWN or the flag check sees the link down; either way: down.
  tx->send(one, now);
  serviceUntil(*tx, now, CanBusStatus::Link::down);
  EXPECT_EQ(tx->status().link, CanBusStatus::Link::down) << tx->status().last_error;
  const auto dropped = tx->status().frames_dropped;
  tx->send(one, now);
  EXPECT_EQ(tx->status().frames_dropped, dropped + 1) << "a frame while down is dropped";
  EXPECT_EQ(tx->status().pending, 0u) << "nothing stale is queued while down";

  sh("ip link set " + vcan + " up");
  serviceUntil(*tx, now, CanBusStatus::Link::up);
  ASSERT_EQ(tx->status().link, CanBusStatus::Link::up) << tx->status().last_error;
  EXPECT_GE(tx->status().reconnects, 1u);
  Listener rx(vcan);
  const std::vector<CanFrame> after = {frame(0x302, {2})};
  tx->send(after, now);
  auto got = rx.next();
  ASSERT_TRUE(got) << "no frame after the link came back: " << tx->status().last_error;
  EXPECT_EQ(got->can_id, 0x302u);
}

TEST(Vcan, DeletedAndRecreatedInterfaceIsReboundToItsNewIndex) {
  REQUIRE_VCAN(vcan);
  auto tx = openOrFail(vcan);
  ASSERT_TRUE(tx);
  std::int64_t now = monotonicNs();
  const unsigned old_index = ::if_nametoindex(vcan.c_str());
  sh("ip link del " + vcan);
  serviceUntil(*tx, now, CanBusStatus::Link::down);
  EXPECT_EQ(tx->status().link, CanBusStatus::Link::down);
  sh("ip link add dev " + vcan + " type vcan");
  sh("ip link set " + vcan + " up");
  const unsigned new_index = ::if_nametoindex(vcan.c_str());
  EXPECT_NE(new_index, old_index);
  serviceUntil(*tx, now, CanBusStatus::Link::up);
  ASSERT_EQ(tx->status().link, CanBusStatus::Link::up) << tx->status().last_error;
  Listener rx(vcan);
  const std::vector<CanFrame> f = {frame(0x303, {3})};
  tx->send(f, now);
  auto got = rx.next();
  ASSERT_TRUE(got) << "no frame on the re-created interface: " << tx->status().last_error;
  EXPECT_EQ(got->can_id, 0x303u);
}

// vcan hands frames on at once, so its queue never fills by itself: a netem qdisc of 10 packets
// with a delay stands for a busy bus. The 11th frame of a burst gets ENOBUFS from the kernel.
TEST(Vcan, FullTransmitQueueReportedNotBlockingThenDrained) {
  REQUIRE_VCAN(vcan);
  sh("ip link set " + vcan + " txqueuelen 10");
  sh("tc qdisc replace dev " + vcan + " root netem delay 300ms limit 10");
  Listener rx(vcan);
  SocketCanOptions options;
  options.max_pending_cycles = 20;
  auto tx = openOrFail(vcan, options);
  ASSERT_TRUE(tx);
  std::vector<CanFrame> burst;
  for (std::uint8_t i = 0; i < 30; ++i) burst.push_back(frame(0x400, {i}));
  const std::int64_t t0 = monotonicNs();
  tx->send(burst, t0);
  const std::int64_t took = monotonicNs() - t0;
  EXPECT_LT(took, 150'000'000) << "send() took " << static_cast<double>(took) / 1e6
                               << " ms: it waited for the queue";
  EXPECT_EQ(tx->status().tx_queue_full, 1u) << tx->status().last_error;
  EXPECT_EQ(tx->status().frames_sent, 10u);
  EXPECT_EQ(tx->status().pending, 20u);
  EXPECT_NE(tx->status().last_error.find("transmit queue full (ENOBUFS)"), std::string::npos)
      << tx->status().last_error;
  // One cycle every 50 ms drains it as the qdisc empties.
  std::int64_t now = t0;
  for (int cycle = 0; cycle < 40 && tx->status().pending > 0; ++cycle) {
    ::usleep(50'000);
    now += 50'000'000;
    tx->send({}, now);
  }
  sh("tc qdisc del dev " + vcan + " root");
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_EQ(tx->status().frames_sent + tx->status().frames_dropped, 30u);
  EXPECT_EQ(tx->status().frames_dropped, 0u) << tx->status().last_error;
  // In order, none twice.
  int expected = 0;
  while (auto got = rx.next(1000)) {
    EXPECT_EQ(got->data[0], expected) << "frame out of order";
    ++expected;
    if (expected == 30) break;
  }
  EXPECT_EQ(expected, 30);
}

// vcan never produces error frames; another socket can write one, and the kernel delivers it
// through the transmitter's CAN_RAW_ERR_FILTER like a controller's.
TEST(Vcan, InjectedErrorFramesPassTheErrorFilterAndAreDecoded) {
  REQUIRE_VCAN(vcan);
  auto tx = openOrFail(vcan);
  ASSERT_TRUE(tx);
  Listener other(vcan);
  std::int64_t now = monotonicNs();
  tx->service(now);
  other.write(CAN_ERR_FLAG | CAN_ERR_BUSOFF, {0, 0, 0, 0, 0, 0, 0, 0});
  ::usleep(50'000);
  tx->service(now += 1'000'000);
  EXPECT_EQ(tx->status().error_frames, 1u);
  EXPECT_EQ(tx->status().link, CanBusStatus::Link::bus_off) << tx->status().last_error;
  EXPECT_EQ(tx->status().bus_off_events, 1u);
  const std::vector<CanFrame> f = {frame(0x305, {5})};
  tx->send(f, now);
  EXPECT_EQ(tx->status().frames_sent, 0u) << "sent while bus-off";
  other.write(CAN_ERR_FLAG | CAN_ERR_RESTARTED, {0, 0, 0, 0, 0, 0, 0, 0});
  ::usleep(50'000);
  tx->service(now += 1'000'000);
  EXPECT_EQ(tx->status().error_frames, 2u);
  EXPECT_EQ(tx->status().link, CanBusStatus::Link::up) << tx->status().last_error;
}

}  // namespace
}  // namespace trainmouse
