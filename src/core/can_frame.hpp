#pragma once
// A CAN frame as the product sees it, and the interface through which the output stage hands
// frames to a CAN driver (drivers/can implements it; src/ never includes a driver).
#include <array>
#include <cstdint>
#include <span>
#include <string>

namespace trainmouse {

struct CanFrame {
  std::uint32_t id = 0;  // 11-bit standard identifier, or 29-bit when extended
  bool extended = false;
  bool fd = false;          // CAN FD frame (length up to 64)
  std::uint8_t length = 0;  // payload bytes: 0..8 classic, a valid FD length for FD
  std::array<std::uint8_t, 64> data{};

  friend bool operator==(const CanFrame&, const CanFrame&) = default;
};

// Counters and link state of a CAN interface, shown in the status frame and the logs.
struct CanBusStatus {
  enum class Link : std::uint8_t { up, down, error_passive, bus_off };
  Link link = Link::down;
  std::uint64_t frames_sent = 0;
  std::uint64_t frames_dropped = 0;  // could not be sent within the bounded retry: lost
  std::uint64_t tx_queue_full = 0;   // ENOBUFS / EAGAIN seen (retried in the next cycle)
  std::uint64_t error_frames = 0;    // error frames received from the controller
  std::uint64_t bus_off_events = 0;
  std::uint64_t reconnects = 0;  // link recovered after being down
  std::uint32_t pending = 0;     // frames queued for the next cycle
  std::string last_error;        // empty when none
};

// Never blocks: a frame that cannot be written now is queued (bounded) and retried in the next
// cycle, or dropped and counted when the queue is full. Called from the 60 Hz loop only.
class CanTransmitter {
 public:
  virtual ~CanTransmitter() = default;
  // Queues the frames of one cycle and writes as many as the interface takes now. Called once
  // per cycle (with an empty span when there is nothing to send): the bounded retry counts
  // cycles by these calls.
  virtual void send(std::span<const CanFrame> frames, std::int64_t now_ns) = 0;
  // Retries what is pending, reads error frames, checks and recovers the link.
  virtual void service(std::int64_t now_ns) = 0;
  virtual const CanBusStatus& status() const = 0;
};

}  // namespace trainmouse
