// SocketCAN transmitter (drivers/can/socketcan). This host's kernel has no AF_CAN, so open() is
// checked for its message, and everything else runs on adoptSocket() with one end of an AF_UNIX
// datagram socketpair: a real kernel socket with real back-pressure (EAGAIN when the send buffer
// is full because the peer does not read), whose peer reads struct can_frame bytes and writes
// error frames back. The link down / up / re-create path runs through a scripted LinkControl.
// What needs vcan or a real controller is listed at the top of socketcan_transmitter.hpp.
#include <errno.h>
#include <gtest/gtest.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/socket.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <new>
#include <string>
#include <vector>

#include "can/socketcan/socketcan_transmitter.hpp"
#include "core/config.hpp"

// Counting allocator for the no-allocation test: every operator new of this executable counts.
namespace {
std::atomic<std::uint64_t> g_new_calls{0};
void* countedNew(std::size_t n) {
  g_new_calls.fetch_add(1, std::memory_order_relaxed);
  return std::malloc(n == 0 ? 1 : n);
}
}  // namespace

// These replacements allocate with malloc, so free() is the matching release; GCC cannot see
// that through the replacement and warns.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t n) {
  if (void* p = countedNew(n)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) {
  if (void* p = countedNew(n)) return p;
  throw std::bad_alloc();
}
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  return countedNew(n);
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  return countedNew(n);
}
void operator delete(void* p) noexcept {
  std::free(p);
}
void operator delete[](void* p) noexcept {
  std::free(p);
}
void operator delete(void* p, std::size_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::size_t) noexcept {
  std::free(p);
}
void operator delete(void* p, const std::nothrow_t&) noexcept {
  std::free(p);
}
void operator delete[](void* p, const std::nothrow_t&) noexcept {
  std::free(p);
}

namespace trainmouse {
namespace {

using Link = CanBusStatus::Link;
using Clock = std::chrono::steady_clock;
constexpr std::int64_t kMs = 1'000'000;

struct Pair {
  UniqueFd ours;
  UniqueFd peer;
};

Pair makePair(int type = SOCK_DGRAM) {
  int sv[2] = {-1, -1};
  if (::socketpair(AF_UNIX, type | SOCK_CLOEXEC, 0, sv) != 0) std::abort();
  return {UniqueFd(sv[0]), UniqueFd(sv[1])};
}

// The smallest send buffer the kernel allows: back-pressure after a handful of frames.
void shrinkSendBuffer(int fd) {
  const int size = 1;
  ASSERT_EQ(::setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &size, sizeof size), 0);
}

std::unique_ptr<SocketCanTransmitter> adopt(UniqueFd fd, const SocketCanOptions& options = {},
                                            std::unique_ptr<LinkControl> link = nullptr) {
  auto tx = SocketCanTransmitter::adoptSocket(std::move(fd), options, std::move(link), "test0");
  if (!tx) ADD_FAILURE() << tx.error().message;
  return tx ? std::move(*tx) : nullptr;
}

// A classic frame carrying a sequence number in its first four bytes.
CanFrame seqFrame(std::uint32_t seq) {
  CanFrame f;
  f.id = 0x100 + (seq % 16);
  f.length = 8;
  std::memcpy(f.data.data(), &seq, sizeof seq);
  f.data[4] = 0xA5;
  return f;
}

struct Received {
  std::vector<std::array<std::uint8_t, CANFD_MTU>> bytes;
  std::vector<std::size_t> sizes;
  std::vector<std::uint32_t> seqs;  // of classic frames, from seqFrame()
};

// Reads everything the peer has, without blocking.
Received drain(int peer) {
  Received r;
  for (;;) {
    std::array<std::uint8_t, CANFD_MTU> buf{};
    const ssize_t n = ::recv(peer, buf.data(), buf.size(), MSG_DONTWAIT);
    if (n <= 0) break;
    r.bytes.push_back(buf);
    r.sizes.push_back(static_cast<std::size_t>(n));
    can_frame f{};
    std::memcpy(&f, buf.data(), sizeof f);
    std::uint32_t seq = 0;
    std::memcpy(&seq, f.data, sizeof seq);
    r.seqs.push_back(seq);
  }
  return r;
}

void writeErrorFrame(int peer, std::uint32_t classes, std::uint8_t ctrl = 0) {
  can_frame f{};
  f.can_id = CAN_ERR_FLAG | classes;
  f.len = CAN_ERR_DLC;
  f.data[1] = ctrl;
  ASSERT_EQ(::send(peer, &f, sizeof f, MSG_DONTWAIT), static_cast<ssize_t>(sizeof f));
}

std::uint64_t dropCauses(const SocketCanDetail& d) {
  return d.dropped_invalid + d.dropped_overflow + d.dropped_expired + d.dropped_link +
         d.dropped_write_error;
}

std::vector<std::uint32_t> iota(std::uint32_t from, std::uint32_t to) {
  std::vector<std::uint32_t> v;
  for (std::uint32_t i = from; i < to; ++i) v.push_back(i);
  return v;
}

// ---------------------------------------------------------------------------------------------
// open() and validation

TEST(SocketCanOpen, ClearErrorWithoutSocketCanOrInterface) {
  // What this kernel says about AF_CAN decides which message is right.
  const int probe = ::socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
  const int probe_errno = errno;
  if (probe >= 0) ::close(probe);

  auto tx = SocketCanTransmitter::open("tmcan7");
  ASSERT_FALSE(tx);
  const std::string& m = tx.error().message;
  if (probe < 0 && (probe_errno == EAFNOSUPPORT || probe_errno == EPROTONOSUPPORT)) {
    EXPECT_NE(m.find("kernel has no SocketCAN support (modprobe can can-raw)"), std::string::npos)
        << m;
    EXPECT_NE(m.find("'tmcan7'"), std::string::npos) << m;
    EXPECT_NE(m.find("NOSUPPORT"), std::string::npos) << m;
  } else {
    EXPECT_NE(m.find("no such CAN interface 'tmcan7'"), std::string::npos) << m;
    auto lo = SocketCanTransmitter::open("lo");
    ASSERT_FALSE(lo);
    EXPECT_NE(lo.error().message.find("'lo' is not a CAN interface"), std::string::npos)
        << lo.error().message;
  }
}

TEST(SocketCanOpen, BadInterfaceNamesRejected) {
  for (const char* bad : {"", "abcdefghijklmnop", "a-very-long-interface-name", "can/0", "can 0",
                          "can:0", ".", ".."}) {
    auto tx = SocketCanTransmitter::open(bad);
    ASSERT_FALSE(tx) << bad;
    EXPECT_NE(tx.error().message.find("CAN interface name"), std::string::npos)
        << bad << ": " << tx.error().message;
    EXPECT_EQ(tx.error().message.find("SocketCAN support"), std::string::npos)
        << "names are checked before the kernel is asked: " << tx.error().message;
  }
  EXPECT_NE(SocketCanTransmitter::open("").error().message.find("empty"), std::string::npos);
  EXPECT_NE(SocketCanTransmitter::open("abcdefghijklmnop").error().message.find("16 characters"),
            std::string::npos);
  EXPECT_TRUE(validateInterfaceName("abcdefghijklmno"));  // 15: the longest allowed
  EXPECT_TRUE(validateInterfaceName("can0"));
  EXPECT_TRUE(validateInterfaceName("vcan-tm_1.2"));
}

TEST(SocketCanOpen, BadOptionsAndSocketsRejected) {
  SocketCanOptions o;
  o.tx_queue_limit = 0;
  auto r = SocketCanTransmitter::adoptSocket(makePair().ours, o);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("tx_queue_limit"), std::string::npos) << r.error().message;

  o = {};
  o.link_check_period_ns = 0;
  r = SocketCanTransmitter::adoptSocket(makePair().ours, o);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("link_check_period_ns"), std::string::npos);

  r = SocketCanTransmitter::adoptSocket(UniqueFd(), {});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("no socket"), std::string::npos) << r.error().message;

  int closed = -1;
  {
    Pair p = makePair();
    closed = p.ours.get();
  }  // both closed here
  r = SocketCanTransmitter::adoptSocket(UniqueFd(closed), {});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("not open"), std::string::npos) << r.error().message;
}

TEST(SocketCanOpen, OptionsFromConfig) {
  CanConfig c;
  EXPECT_EQ(socketCanOptions(c).tx_queue_limit, 64u);
  c.tx_queue_limit = 17;
  const SocketCanOptions o = socketCanOptions(c);
  EXPECT_EQ(o.tx_queue_limit, 17u);
  EXPECT_EQ(o.max_pending_cycles, 2u);
  EXPECT_EQ(o.link_check_period_ns, 100 * kMs);
}

// ---------------------------------------------------------------------------------------------
// Frames on the wire

TEST(SocketCanSend, FramesArriveByteExact) {
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours));
  ASSERT_TRUE(tx);
  EXPECT_EQ(tx->status().link, Link::up);

  std::array<CanFrame, 4> frames{};
  frames[0].id = 0x123;
  frames[0].length = 3;
  frames[0].data = {0x01, 0x02, 0x03, 0, 0, 0xEE, 0xEE};  // bytes past length must not leak
  frames[1].id = 0x1ABCDEF;
  frames[1].extended = true;
  frames[1].length = 8;
  frames[1].data = {0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0xFF, 0x7F, 0x80};
  frames[2].id = 0x7FF;  // largest standard identifier, no payload
  frames[2].length = 0;
  frames[3].id = 0x1FFFFFFF;  // largest extended identifier
  frames[3].extended = true;
  frames[3].length = 1;
  frames[3].data[0] = 0x42;
  tx->send(frames, 0);

  std::array<can_frame, 4> expected{};
  expected[0].can_id = 0x123;
  expected[0].len = 3;
  expected[0].data[0] = 0x01;
  expected[0].data[1] = 0x02;
  expected[0].data[2] = 0x03;
  expected[1].can_id = 0x1ABCDEF | CAN_EFF_FLAG;
  expected[1].len = 8;
  const std::uint8_t d1[8] = {0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0xFF, 0x7F, 0x80};
  std::memcpy(expected[1].data, d1, 8);
  expected[2].can_id = 0x7FF;
  expected[3].can_id = 0x1FFFFFFF | CAN_EFF_FLAG;
  expected[3].len = 1;
  expected[3].data[0] = 0x42;

  const Received r = drain(p.peer.get());
  ASSERT_EQ(r.bytes.size(), 4u);
  for (std::size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(r.sizes[i], CAN_MTU) << i;
    EXPECT_EQ(std::memcmp(r.bytes[i].data(), &expected[i], CAN_MTU), 0) << "frame " << i;
  }
  EXPECT_EQ(tx->status().frames_sent, 4u);
  EXPECT_EQ(tx->status().frames_dropped, 0u);
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_TRUE(tx->status().last_error.empty()) << tx->status().last_error;
}

TEST(SocketCanSend, FdFramesArriveByteExact) {
  Pair p = makePair();
  SocketCanOptions o;
  o.fd = true;
  auto tx = adopt(std::move(p.ours), o);
  ASSERT_TRUE(tx);

  std::array<CanFrame, 3> frames{};
  frames[0].id = 0x321;
  frames[0].fd = true;
  frames[0].length = 64;
  for (int i = 0; i < 64; ++i) frames[0].data[i] = static_cast<std::uint8_t>(i * 3 + 1);
  frames[1].id = 0x10;
  frames[1].fd = true;
  frames[1].length = 12;
  frames[1].data[11] = 0x99;
  frames[2].id = 0x11;  // a classic frame on an FD socket stays a classic frame
  frames[2].length = 2;
  frames[2].data = {0xAB, 0xCD};
  tx->send(frames, 0);

  const Received r = drain(p.peer.get());
  ASSERT_EQ(r.bytes.size(), 3u);
  ASSERT_EQ(r.sizes[0], CANFD_MTU);
  ASSERT_EQ(r.sizes[1], CANFD_MTU);
  ASSERT_EQ(r.sizes[2], CAN_MTU);
  canfd_frame e0{};
  e0.can_id = 0x321;
  e0.len = 64;
  e0.flags = CANFD_BRS | CANFD_FDF;
  std::memcpy(e0.data, frames[0].data.data(), 64);
  EXPECT_EQ(std::memcmp(r.bytes[0].data(), &e0, CANFD_MTU), 0);
  canfd_frame e1{};
  e1.can_id = 0x10;
  e1.len = 12;
  e1.flags = CANFD_BRS | CANFD_FDF;
  e1.data[11] = 0x99;
  EXPECT_EQ(std::memcmp(r.bytes[1].data(), &e1, CANFD_MTU), 0);
  can_frame e2{};
  e2.can_id = 0x11;
  e2.len = 2;
  e2.data[0] = 0xAB;
  e2.data[1] = 0xCD;
  EXPECT_EQ(std::memcmp(r.bytes[2].data(), &e2, CAN_MTU), 0);
}

TEST(SocketCanSend, InvalidFramesRefusedCountedNeverSent) {
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours));  // classic only
  ASSERT_TRUE(tx);

  std::vector<CanFrame> bad(5);
  bad[0].id = 0x100;
  bad[0].length = 9;       // classic > 8
  bad[1].id = 0x800;       // 12 bits, not extended
  bad[2].id = 0x20000000;  // 30 bits
  bad[2].extended = true;
  bad[3].id = 0x100;  // FD on a classic transmitter
  bad[3].fd = true;
  bad[3].length = 12;
  bad[4].id = 0x100;
  bad[4].length = 255;
  tx->send(bad, 0);
  EXPECT_EQ(tx->status().frames_dropped, 5u);
  EXPECT_EQ(tx->detail().dropped_invalid, 5u);
  EXPECT_EQ(tx->status().frames_sent, 0u);
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_NE(tx->status().last_error.find("refused"), std::string::npos) << tx->status().last_error;
  EXPECT_NE(tx->status().last_error.find("test0"), std::string::npos);
  EXPECT_TRUE(drain(p.peer.get()).bytes.empty());

  // On an FD transmitter, a length that is not an FD length is refused too; a good frame in the
  // same cycle still goes out.
  Pair q = makePair();
  SocketCanOptions o;
  o.fd = true;
  auto fd_tx = adopt(std::move(q.ours), o);
  std::array<CanFrame, 2> mixed{};
  mixed[0].id = 0x200;
  mixed[0].fd = true;
  mixed[0].length = 13;
  mixed[1] = seqFrame(7);
  fd_tx->send(mixed, 0);
  EXPECT_EQ(fd_tx->detail().dropped_invalid, 1u);
  EXPECT_NE(fd_tx->status().last_error.find("CAN FD length"), std::string::npos)
      << fd_tx->status().last_error;
  const Received r = drain(q.peer.get());
  ASSERT_EQ(r.seqs.size(), 1u);
  EXPECT_EQ(r.seqs[0], 7u);
}

// ---------------------------------------------------------------------------------------------
// Back-pressure, bounded retry, overflow

TEST(SocketCanBackPressure, NeverBlocksQueuesAndDeliversInOrderAfterDrain) {
  Pair p = makePair();
  shrinkSendBuffer(p.ours.get());
  auto tx = adopt(std::move(p.ours));
  ASSERT_TRUE(tx);

  std::uint32_t seq = 0;
  std::int64_t now = 0;
  Clock::duration slowest{};
  // Bursts of 8 per cycle with the peer not reading, until the socket pushes back.
  for (int cycle = 0; cycle < 200 && tx->status().tx_queue_full == 0; ++cycle) {
    std::array<CanFrame, 8> burst;
    for (auto& f : burst) f = seqFrame(seq++);
    const auto t0 = Clock::now();
    tx->send(burst, now);
    slowest = std::max(slowest, Clock::now() - t0);
    now += 16 * kMs;
  }
  ASSERT_EQ(tx->status().tx_queue_full, 1u) << "the socket never pushed back";
  const std::uint32_t first_pending = tx->status().pending;
  EXPECT_GT(first_pending, 0u);
  EXPECT_NE(tx->status().last_error.find("EAGAIN"), std::string::npos) << tx->status().last_error;

  // One more cycle, still not read: the frames queue behind, the write fails once more.
  std::array<CanFrame, 8> burst;
  for (auto& f : burst) f = seqFrame(seq++);
  const auto t0 = Clock::now();
  tx->send(burst, now);
  slowest = std::max(slowest, Clock::now() - t0);
  EXPECT_EQ(tx->status().tx_queue_full, 2u);
  EXPECT_EQ(tx->status().pending, first_pending + 8);
  EXPECT_EQ(tx->status().frames_dropped, 0u);
  EXPECT_LT(slowest, std::chrono::milliseconds(50)) << "send() must return at once";

  // The reader drains; service() delivers the rest, within the same cycle (no send() between).
  Received all;
  for (int i = 0; i < 100 && tx->status().pending > 0; ++i) {
    Received r = drain(p.peer.get());
    all.seqs.insert(all.seqs.end(), r.seqs.begin(), r.seqs.end());
    tx->service(now);
  }
  Received r = drain(p.peer.get());
  all.seqs.insert(all.seqs.end(), r.seqs.begin(), r.seqs.end());
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_EQ(all.seqs, iota(0, seq)) << "every frame, once, in order";
  EXPECT_EQ(tx->status().frames_sent, seq);
  EXPECT_EQ(tx->status().frames_dropped, 0u);
}

TEST(SocketCanBackPressure, PendingLongerThanMaxPendingCyclesDroppedAndCounted) {
  Pair p = makePair();
  shrinkSendBuffer(p.ours.get());
  SocketCanOptions o;
  o.max_pending_cycles = 2;
  auto tx = adopt(std::move(p.ours), o);
  ASSERT_TRUE(tx);

  std::vector<CanFrame> burst;
  for (std::uint32_t i = 0; i < 60; ++i) burst.push_back(seqFrame(i));
  tx->send(burst, 0);  // cycle 1
  const std::uint64_t sent = tx->status().frames_sent;
  ASSERT_LT(sent, 60u) << "the send buffer should have filled";
  ASSERT_EQ(tx->status().pending, 60 - sent);

  tx->send({}, 16 * kMs);  // cycle 2: retried, still full
  tx->service(17 * kMs);
  tx->send({}, 33 * kMs);  // cycle 3: the last retry
  EXPECT_EQ(tx->status().pending, 60 - sent);
  EXPECT_EQ(tx->status().frames_dropped, 0u);
  EXPECT_EQ(tx->status().tx_queue_full, 4u);  // cycles 1, 2, service, 3

  tx->send({}, 50 * kMs);  // cycle 4: pending since cycle 1 for more than 2 cycles
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_EQ(tx->status().frames_dropped, 60 - sent);
  EXPECT_EQ(tx->detail().dropped_expired, 60 - sent);
  EXPECT_NE(tx->status().last_error.find("within 2 cycle"), std::string::npos)
      << tx->status().last_error;

  const Received r = drain(p.peer.get());
  EXPECT_EQ(r.seqs, iota(0, static_cast<std::uint32_t>(sent))) << "the expired never arrive";
  tx->service(60 * kMs);
  EXPECT_TRUE(drain(p.peer.get()).seqs.empty());
  EXPECT_EQ(tx->status().frames_sent + tx->status().frames_dropped, 60u);
}

TEST(SocketCanBackPressure, FullQueueDropsTheOldest) {
  Pair p = makePair();
  shrinkSendBuffer(p.ours.get());
  SocketCanOptions o;
  o.tx_queue_limit = 4;
  auto tx = adopt(std::move(p.ours), o);
  ASSERT_TRUE(tx);

  std::vector<CanFrame> burst;
  for (std::uint32_t i = 0; i < 60; ++i) burst.push_back(seqFrame(i));
  tx->send(burst, 0);
  const auto sent = static_cast<std::uint32_t>(tx->status().frames_sent);
  ASSERT_LT(sent + 4, 60u);
  EXPECT_EQ(tx->status().pending, 4u);
  EXPECT_EQ(tx->detail().dropped_overflow, 60u - sent - 4u);
  EXPECT_EQ(tx->status().frames_dropped, 60u - sent - 4u);
  EXPECT_NE(tx->status().last_error.find("oldest"), std::string::npos) << tx->status().last_error;

  std::vector<std::uint32_t> seqs;
  for (int i = 0; i < 10; ++i) {
    const Received r = drain(p.peer.get());
    seqs.insert(seqs.end(), r.seqs.begin(), r.seqs.end());
    tx->service(kMs);
  }
  std::vector<std::uint32_t> expected = iota(0, sent);
  for (std::uint32_t s = 56; s < 60; ++s) expected.push_back(s);  // the four freshest
  EXPECT_EQ(seqs, expected);
  EXPECT_EQ(tx->status().pending, 0u);
}

// ---------------------------------------------------------------------------------------------
// Error frames

TEST(SocketCanErrorFrames, BusOffDecodedFramesDroppedUntilRestart) {
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours));
  ASSERT_TRUE(tx);

  writeErrorFrame(p.peer.get(), CAN_ERR_ACK);  // counted, link unchanged
  tx->service(0);
  EXPECT_EQ(tx->status().error_frames, 1u);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_NE(tx->status().last_error.find("no ACK"), std::string::npos) << tx->status().last_error;

  writeErrorFrame(p.peer.get(), CAN_ERR_BUSOFF);
  tx->service(16 * kMs);
  EXPECT_EQ(tx->status().error_frames, 2u);
  EXPECT_EQ(tx->status().bus_off_events, 1u);
  EXPECT_EQ(tx->status().link, Link::bus_off);
  EXPECT_NE(tx->status().last_error.find("bus-off"), std::string::npos) << tx->status().last_error;

  std::array<CanFrame, 2> frames{seqFrame(1), seqFrame(2)};
  tx->send(frames, 20 * kMs);  // bus-off: dropped and counted, not queued
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_EQ(tx->detail().dropped_link, 2u);
  EXPECT_EQ(tx->status().frames_dropped, 2u);
  EXPECT_TRUE(drain(p.peer.get()).seqs.empty());

  writeErrorFrame(p.peer.get(), CAN_ERR_RESTARTED);
  tx->service(33 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  tx->send(frames, 40 * kMs);
  EXPECT_EQ(drain(p.peer.get()).seqs, (std::vector<std::uint32_t>{1, 2}));
}

TEST(SocketCanErrorFrames, ErrorPassiveAndBackToActive) {
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours));
  ASSERT_TRUE(tx);

  writeErrorFrame(p.peer.get(), CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE);
  tx->service(0);
  EXPECT_EQ(tx->status().link, Link::error_passive);
  std::array<CanFrame, 1> f{seqFrame(5)};
  tx->send(f, kMs);  // error passive still transmits
  EXPECT_EQ(drain(p.peer.get()).seqs, std::vector<std::uint32_t>{5});

  writeErrorFrame(p.peer.get(), CAN_ERR_CRTL, CAN_ERR_CRTL_TX_WARNING);  // passive -> warning
  tx->service(2 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  writeErrorFrame(p.peer.get(), CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE);
  writeErrorFrame(p.peer.get(), CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE);
  tx->service(3 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_EQ(tx->status().error_frames, 4u);
  EXPECT_EQ(tx->status().bus_off_events, 0u);
}

TEST(SocketCanErrorFrames, OtherTrafficIgnoredAndReadingBounded) {
  Pair p = makePair();
  SocketCanOptions o;
  o.max_rx_per_service = 4;
  auto tx = adopt(std::move(p.ours), o);
  ASSERT_TRUE(tx);

  can_frame data_frame{};  // not an error frame: never expected (CAN_RAW_FILTER), ignored
  data_frame.can_id = 0x55;
  data_frame.len = 1;
  ASSERT_EQ(::send(p.peer.get(), &data_frame, sizeof data_frame, 0),
            static_cast<ssize_t>(sizeof data_frame));
  const std::uint8_t junk[5] = {1, 2, 3, 4, 5};  // malformed size
  ASSERT_EQ(::send(p.peer.get(), junk, sizeof junk, 0), 5);
  for (int i = 0; i < 6; ++i) writeErrorFrame(p.peer.get(), CAN_ERR_PROT | CAN_ERR_BUSERROR);

  tx->service(0);  // at most 4 read: a flooding bus cannot hold the loop
  EXPECT_EQ(tx->detail().rx_ignored, 2u);
  EXPECT_EQ(tx->status().error_frames, 2u);
  tx->service(kMs);
  EXPECT_EQ(tx->status().error_frames, 6u);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_NE(tx->status().last_error.find("protocol violation, bus error"), std::string::npos)
      << tx->status().last_error;
}

// ---------------------------------------------------------------------------------------------
// Peer gone, link down / up

TEST(SocketCanLink, PeerClosedReportedCountedNoCrash) {
  for (const int type : {SOCK_DGRAM, SOCK_SEQPACKET}) {
    SCOPED_TRACE(type == SOCK_DGRAM ? "SOCK_DGRAM" : "SOCK_SEQPACKET");
    Pair p = makePair(type);
    auto tx = adopt(std::move(p.ours));
    ASSERT_TRUE(tx);
    p.peer.reset();

    std::array<CanFrame, 3> frames{seqFrame(1), seqFrame(2), seqFrame(3)};
    tx->send(frames, 0);  // SEQPACKET: EPIPE without SIGPIPE (MSG_NOSIGNAL), or we would be dead
    const std::string& e = tx->status().last_error;
    EXPECT_TRUE(e.find("ECONNREFUSED") != std::string::npos ||
                e.find("ENOTCONN") != std::string::npos || e.find("EPIPE") != std::string::npos ||
                e.find("ECONNRESET") != std::string::npos)
        << e;
    EXPECT_NE(e.find("link down"), std::string::npos) << e;
    EXPECT_EQ(tx->status().link, Link::down);
    EXPECT_EQ(tx->status().frames_dropped, 3u);
    EXPECT_EQ(tx->status().frames_sent, 0u);

    for (int i = 1; i <= 5; ++i) {  // stays down (no interface to recover), keeps counting
      tx->service(i * 16 * kMs);
      tx->send(frames, i * 16 * kMs);
    }
    EXPECT_EQ(tx->status().frames_dropped, 18u);
    EXPECT_EQ(tx->status().pending, 0u);
    EXPECT_EQ(tx->status().reconnects, 0u);
    EXPECT_EQ(dropCauses(tx->detail()), tx->status().frames_dropped);
  }
}

// The link answers of a fake interface; reopen() hands out new socketpair ends.
struct LinkScript {
  unsigned flags = IFF_UP | IFF_RUNNING;
  int query_errno = 0;
  bool reopen_fails = false;
  int queries = 0;
  int reopens = 0;
  std::vector<UniqueFd> peers;  // peer ends of the re-created sockets
};

class ScriptedLink final : public LinkControl {
 public:
  explicit ScriptedLink(std::shared_ptr<LinkScript> script) : s_(std::move(script)) {}
  std::expected<unsigned, int> flags(int fd) override {
    EXPECT_GE(fd, 0);
    ++s_->queries;
    if (s_->query_errno != 0) return std::unexpected(s_->query_errno);
    return s_->flags;
  }
  Expected<UniqueFd> reopen() override {
    ++s_->reopens;
    if (s_->reopen_fails) return fail("test0: bind failed: ENODEV (scripted)");
    Pair p = makePair();
    s_->peers.push_back(std::move(p.peer));
    return std::move(p.ours);
  }

 private:
  std::shared_ptr<LinkScript> s_;
};

TEST(SocketCanLink, DownDroppedThenRecoveredWithANewSocket) {
  auto script = std::make_shared<LinkScript>();
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours), {}, std::make_unique<ScriptedLink>(script));
  ASSERT_TRUE(tx);
  EXPECT_EQ(script->queries, 1);  // initial state
  EXPECT_EQ(tx->status().link, Link::up);

  tx->service(0);
  EXPECT_EQ(script->queries, 2);
  std::array<CanFrame, 1> one{seqFrame(1)};
  tx->send(one, kMs);
  EXPECT_EQ(drain(p.peer.get()).seqs, std::vector<std::uint32_t>{1});

  script->flags = 0;  // `ip link set can0 down`
  tx->service(50 * kMs);
  EXPECT_EQ(script->queries, 2) << "at most one query per link_check_period_ns";
  EXPECT_EQ(tx->status().link, Link::up);
  tx->service(100 * kMs);
  EXPECT_EQ(script->queries, 3);
  EXPECT_EQ(tx->status().link, Link::down);
  EXPECT_NE(tx->status().last_error.find("interface is down"), std::string::npos)
      << tx->status().last_error;

  std::array<CanFrame, 2> two{seqFrame(2), seqFrame(3)};
  tx->send(two, 110 * kMs);  // down: dropped and counted, not queued forever
  EXPECT_EQ(tx->status().pending, 0u);
  EXPECT_EQ(tx->detail().dropped_link, 2u);

  script->flags = IFF_UP | IFF_RUNNING;  // up again, but binding fails once
  script->reopen_fails = true;
  tx->service(150 * kMs);
  EXPECT_EQ(script->reopens, 0);
  tx->service(200 * kMs);
  EXPECT_EQ(script->reopens, 1);
  EXPECT_EQ(tx->status().link, Link::down);
  EXPECT_NE(tx->status().last_error.find("scripted"), std::string::npos);

  script->reopen_fails = false;
  tx->service(300 * kMs);
  EXPECT_EQ(script->reopens, 2);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_EQ(tx->status().reconnects, 1u);
  ASSERT_EQ(script->peers.size(), 1u);
  std::array<CanFrame, 1> four{seqFrame(4)};
  tx->send(four, 310 * kMs);
  EXPECT_EQ(drain(script->peers[0].get()).seqs, std::vector<std::uint32_t>{4})
      << "frames go to the re-created socket";
  EXPECT_TRUE(drain(p.peer.get()).seqs.empty());

  script->query_errno = ENODEV;  // `ip link del can0`
  tx->service(400 * kMs);
  EXPECT_EQ(tx->status().link, Link::down);
  EXPECT_NE(tx->status().last_error.find("ENODEV"), std::string::npos) << tx->status().last_error;
  script->query_errno = 0;  // re-created (a new ifindex: reopen() binds by name again)
  tx->service(500 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_EQ(tx->status().reconnects, 2u);

  // A write that finds the socket gone (ENETDOWN on CAN; here the peer closed) takes the link
  // down at once; the next due check brings it back.
  script->peers.back().reset();
  tx->send(four, 510 * kMs);
  EXPECT_EQ(tx->status().link, Link::down);
  tx->service(600 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_EQ(tx->status().reconnects, 3u);
  tx->send(four, 610 * kMs);
  EXPECT_EQ(drain(script->peers.back().get()).seqs, std::vector<std::uint32_t>{4});
  EXPECT_EQ(dropCauses(tx->detail()), tx->status().frames_dropped);
}

TEST(SocketCanLink, StartsDownWhenTheInterfaceIsDown) {
  auto script = std::make_shared<LinkScript>();
  script->flags = IFF_UP;  // no carrier
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours), {}, std::make_unique<ScriptedLink>(script));
  ASSERT_TRUE(tx);
  EXPECT_EQ(tx->status().link, Link::down);
  EXPECT_NE(tx->status().last_error.find("without carrier"), std::string::npos);
  tx->service(0);
  EXPECT_EQ(tx->status().link, Link::down);
  script->flags = IFF_UP | IFF_RUNNING;
  tx->service(100 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_EQ(tx->status().reconnects, 1u);
}

TEST(SocketCanLink, BusOffRecoveredByCarrierWhenRestartFrameIsLost) {
  auto script = std::make_shared<LinkScript>();
  Pair p = makePair();
  auto tx = adopt(std::move(p.ours), {}, std::make_unique<ScriptedLink>(script));
  ASSERT_TRUE(tx);

  writeErrorFrame(p.peer.get(), CAN_ERR_BUSOFF);
  tx->service(0);
  EXPECT_EQ(tx->status().link, Link::bus_off);
  tx->service(100 * kMs);  // carrier still reported: stays bus-off
  EXPECT_EQ(tx->status().link, Link::bus_off);
  script->flags = IFF_UP;  // the controller is off the bus
  tx->service(200 * kMs);
  EXPECT_EQ(tx->status().link, Link::bus_off);
  script->flags = IFF_UP | IFF_RUNNING;  // restarted; its error frame never arrived
  tx->service(300 * kMs);
  EXPECT_EQ(tx->status().link, Link::up);
  EXPECT_EQ(tx->status().reconnects, 0u);  // the socket was never lost
  EXPECT_EQ(tx->status().bus_off_events, 1u);
}

// ---------------------------------------------------------------------------------------------
// Determinism and real-time behaviour

struct Outcome {
  CanBusStatus status;
  SocketCanDetail detail;
  std::vector<std::array<std::uint8_t, CANFD_MTU>> wire;
};

Outcome scenario() {
  Pair p = makePair();
  shrinkSendBuffer(p.ours.get());
  SocketCanOptions o;
  o.tx_queue_limit = 8;
  auto tx = adopt(std::move(p.ours), o);
  Outcome out;
  std::uint32_t seq = 0;
  for (int cycle = 0; cycle < 40; ++cycle) {
    const std::int64_t now = cycle * 16'666'667LL;
    std::array<CanFrame, 5> frames;
    for (auto& f : frames) f = seqFrame(seq++);
    if (cycle % 7 == 3) frames[2].length = 11;  // invalid
    tx->send(frames, now);
    if (cycle % 4 == 3) {  // the reader falls behind, then catches up
      Received r = drain(p.peer.get());
      out.wire.insert(out.wire.end(), r.bytes.begin(), r.bytes.end());
    }
    if (cycle == 10) writeErrorFrame(p.peer.get(), CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE);
    if (cycle == 20) writeErrorFrame(p.peer.get(), CAN_ERR_BUSOFF);
    if (cycle == 23) writeErrorFrame(p.peer.get(), CAN_ERR_RESTARTED);
    tx->service(now + 1'000'000);
  }
  Received r = drain(p.peer.get());
  out.wire.insert(out.wire.end(), r.bytes.begin(), r.bytes.end());
  out.status = tx->status();
  out.detail = tx->detail();
  return out;
}

TEST(SocketCanDeterminism, SameInputsSameCountersAndBytes) {
  const Outcome a = scenario();
  const Outcome b = scenario();
  EXPECT_GT(a.status.tx_queue_full, 0u);
  EXPECT_GT(a.detail.dropped_invalid, 0u);
  EXPECT_GT(a.detail.dropped_link, 0u);
  EXPECT_EQ(a.status.bus_off_events, 1u);
  EXPECT_EQ(a.status.error_frames, 3u);
  EXPECT_EQ(a.status.link, Link::up);
  EXPECT_EQ(dropCauses(a.detail), a.status.frames_dropped);
  EXPECT_EQ(a.status.frames_sent, a.wire.size());
  EXPECT_EQ(a.status.frames_sent + a.status.frames_dropped + a.status.pending, 40u * 5u)
      << "every frame handed over is sent, dropped (counted) or pending";

  EXPECT_EQ(a.status.link, b.status.link);
  EXPECT_EQ(a.status.frames_sent, b.status.frames_sent);
  EXPECT_EQ(a.status.frames_dropped, b.status.frames_dropped);
  EXPECT_EQ(a.status.tx_queue_full, b.status.tx_queue_full);
  EXPECT_EQ(a.status.error_frames, b.status.error_frames);
  EXPECT_EQ(a.status.bus_off_events, b.status.bus_off_events);
  EXPECT_EQ(a.status.reconnects, b.status.reconnects);
  EXPECT_EQ(a.status.pending, b.status.pending);
  EXPECT_EQ(a.status.last_error, b.status.last_error);
  EXPECT_EQ(a.detail, b.detail);
  EXPECT_EQ(a.wire, b.wire);
}

TEST(SocketCanRealtime, NoHeapAllocationInSendAndService) {
  Pair p = makePair();
  shrinkSendBuffer(p.ours.get());
  SocketCanOptions o;
  o.tx_queue_limit = 16;
  auto tx = adopt(std::move(p.ours), o);
  ASSERT_TRUE(tx);
  std::array<CanFrame, 6> frames;
  for (std::uint32_t i = 0; i < frames.size(); ++i) frames[i] = seqFrame(i);
  frames[5].length = 9;  // invalid every cycle: the refusal path formats last_error
  std::array<std::uint8_t, CANFD_MTU> buf{};

  auto cycle = [&](int i) {
    const std::int64_t now = i * 16'666'667LL;
    tx->send(frames, now);
    if (i % 3 == 0)
      while (::recv(p.peer.get(), buf.data(), buf.size(), MSG_DONTWAIT) > 0) {
      }
    if (i % 5 == 0) {
      can_frame e{};
      e.can_id = CAN_ERR_FLAG | CAN_ERR_ACK | CAN_ERR_PROT;
      e.len = CAN_ERR_DLC;
      (void)::send(p.peer.get(), &e, sizeof e, MSG_DONTWAIT);
    }
    tx->service(now + 1000);
  };
  for (int i = 0; i < 20; ++i) cycle(i);  // warm-up
  const std::uint64_t before = g_new_calls.load();
  for (int i = 20; i < 320; ++i) cycle(i);
  const std::uint64_t after = g_new_calls.load();
  EXPECT_EQ(after - before, 0u);
  {  // the counter does count
    std::string probe(200, 'x');
    asm volatile("" : : "r"(probe.data()) : "memory");
  }
  EXPECT_GT(g_new_calls.load(), after);
  EXPECT_GT(tx->status().tx_queue_full, 0u) << "the back-pressure path was exercised";
  EXPECT_GT(tx->detail().dropped_expired + tx->detail().dropped_overflow, 0u);
  EXPECT_GT(tx->status().error_frames, 0u);
  EXPECT_GT(tx->detail().dropped_invalid, 0u);
}

}  // namespace
}  // namespace trainmouse
