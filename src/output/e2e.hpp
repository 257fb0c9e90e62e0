#pragma once
// End-to-end protection of the CAN frames against the EN 50159 threats (corruption, repetition,
// wrong sequence, deletion, delay, masquerade), as AUTOSAR E2E profile 1/11:
//   byte 0      CRC-8 SAE J1850 over the 16-bit data ID (low byte, then high byte: P01 DataIDMode
//               "both") followed by payload bytes 1..N-1;
//   bits 8..11  alive counter 0..14 (15 is never sent), +1 per message per send.
// A distinct data ID per message turns a frame received under another message's identifier
// (masquerade) into a CRC error. Sender side: e2eProtect(). Receiver side: E2eReceiver.
#include <array>
#include <bitset>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>
#include <vector>

#include "core/can_frame.hpp"
#include "core/error.hpp"

namespace trainmouse {

namespace detail {
constexpr std::array<std::uint8_t, 256> makeCrc8J1850Table() {
  std::array<std::uint8_t, 256> table{};
  for (unsigned i = 0; i < 256; ++i) {
    unsigned crc = i;
    for (int bit = 0; bit < 8; ++bit) crc = (crc & 0x80u) ? ((crc << 1) ^ 0x1Du) : (crc << 1);
    table[i] = static_cast<std::uint8_t>(crc & 0xFFu);
  }
  return table;
}
inline constexpr std::array<std::uint8_t, 256> kCrc8J1850Table = makeCrc8J1850Table();
}  // namespace detail

// CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection.
// To continue over several pieces, pass the previous result as `previous` (as AUTOSAR's
// Crc_CalculateCRC8 with IsFirstCall = false).
constexpr std::uint8_t crc8J1850(std::span<const std::uint8_t> bytes,
                                 std::uint8_t previous = 0x00) {
  std::uint8_t crc = previous ^ 0xFFu;
  for (std::uint8_t b : bytes) crc = detail::kCrc8J1850Table[crc ^ b];
  return crc ^ 0xFFu;
}

inline constexpr std::uint8_t kAliveCounterModulo = 15;  // counter runs 0..14
constexpr std::uint8_t nextAliveCounter(std::uint8_t counter) {
  return static_cast<std::uint8_t>((counter + 1u) % kAliveCounterModulo);
}

// The E2E CRC of a frame payload (byte 0 is the CRC itself and is not covered).
std::uint8_t e2eCrc(std::uint16_t data_id, std::span<const std::uint8_t> payload);
// Writes the counter into the low nibble of byte 1 and then the CRC into byte 0. The frame's
// length must be >= 2 (all frames of the DBC are 8 bytes).
void e2eProtect(CanFrame& frame, std::uint16_t data_id, std::uint8_t alive_counter);
inline std::uint8_t aliveCounterOf(const CanFrame& frame) {
  return frame.data[1] & 0x0Fu;
}

// What the receiver expects of one message; a table of these describes the bus.
struct E2eExpectation {
  std::uint32_t can_id = 0;  // 11-bit standard identifier
  std::uint16_t data_id = 0;
  std::uint8_t length = 8;
  std::int64_t period_ns = 0;
  std::int64_t timeout_ns = 0;         // longest accepted gap between two received frames
  std::uint8_t max_delta_counter = 1;  // 1: no loss tolerated; n: up to n-1 frames lost
};

enum class E2eStatus : std::uint8_t {
  ok,              // in sequence (counter +1)
  ok_with_lost,    // counter advanced by 2..max_delta_counter: E2eCheck::lost frames lost
  initial,         // first frame of this message: CRC checked, sequence not yet
  repeated,        // same counter as the last accepted frame (repetition / stuck sender)
  wrong_sequence,  // counter jumped back or too far, or is 15 (re-ordering, insertion, loss)
  crc_error,       // corruption, or masquerade (a frame protected with another data ID)
  wrong_length,
  unknown_id,  // not in the table (also an extended or FD frame with a known number)
  timeout,     // check(): first frame after a gap longer than the timeout (deletion, delay);
               // the sequence re-starts from this frame
};
std::string_view toString(E2eStatus status);

struct E2eCheck {
  E2eStatus status = E2eStatus::unknown_id;
  std::uint8_t lost = 0;  // frames lost before this one (ok_with_lost)
  int message = -1;       // index in the receiver's table, -1 for unknown_id
  // The frame's data may be used: CRC right, not a repetition, not out of sequence.
  bool usable() const {
    return status == E2eStatus::ok || status == E2eStatus::ok_with_lost ||
           status == E2eStatus::initial || status == E2eStatus::timeout;
  }
};

inline constexpr std::size_t kMaxE2eMessages = 32;
using E2eTimeouts = std::bitset<kMaxE2eMessages>;  // bit i: table entry i timed out

// Receiver-side checker: a table of expected messages and, per message, the last accepted
// counter and receive time. Deterministic; check() and checkTimeouts() never allocate.
class E2eReceiver {
 public:
  // Fails on an empty table, more than kMaxE2eMessages entries, duplicate CAN ids or data ids,
  // a length outside 2..8, a non-positive period or timeout, or max_delta_counter outside 1..14.
  // Messages never received count as timed out once `start_ns` is older than their timeout.
  static Expected<E2eReceiver> create(std::span<const E2eExpectation> table, std::int64_t start_ns);

  E2eCheck check(const CanFrame& frame, std::int64_t rx_time_ns);
  // Messages whose last accepted frame (or the start) is older than their timeout at `now_ns`.
  E2eTimeouts checkTimeouts(std::int64_t now_ns) const;

  std::span<const E2eExpectation> table() const { return table_; }

 private:
  struct MessageState {
    bool seen = false;
    std::uint8_t counter = 0;
    std::int64_t last_rx_ns = 0;
  };
  E2eReceiver(std::vector<E2eExpectation> table, std::int64_t start_ns);

  std::vector<E2eExpectation> table_;
  std::vector<MessageState> state_;
  std::int64_t start_ns_ = 0;
};

}  // namespace trainmouse
