#include "output/e2e.hpp"

#include <string>
#include <utility>

namespace trainmouse {

std::uint8_t e2eCrc(std::uint16_t data_id, std::span<const std::uint8_t> payload) {
  const std::array<std::uint8_t, 2> id_bytes{static_cast<std::uint8_t>(data_id & 0xFFu),
                                             static_cast<std::uint8_t>(data_id >> 8)};
  const std::uint8_t crc = crc8J1850(id_bytes);
  return payload.size() > 1 ? crc8J1850(payload.subspan(1), crc) : crc;
}

void e2eProtect(CanFrame& frame, std::uint16_t data_id, std::uint8_t alive_counter) {
  frame.data[1] = static_cast<std::uint8_t>((frame.data[1] & 0xF0u) | (alive_counter & 0x0Fu));
  frame.data[0] = e2eCrc(data_id, std::span<const std::uint8_t>(frame.data.data(), frame.length));
}

std::string_view toString(E2eStatus status) {
  switch (status) {
    case E2eStatus::ok:
      return "ok";
    case E2eStatus::ok_with_lost:
      return "ok_with_lost";
    case E2eStatus::initial:
      return "initial";
    case E2eStatus::repeated:
      return "repeated";
    case E2eStatus::wrong_sequence:
      return "wrong_sequence";
    case E2eStatus::crc_error:
      return "crc_error";
    case E2eStatus::wrong_length:
      return "wrong_length";
    case E2eStatus::unknown_id:
      return "unknown_id";
    case E2eStatus::timeout:
      return "timeout";
  }
  return "invalid";
}

Expected<E2eReceiver> E2eReceiver::create(std::span<const E2eExpectation> table,
                                          std::int64_t start_ns) {
  if (table.empty()) return fail("E2E receiver: empty message table");
  if (table.size() > kMaxE2eMessages)
    return fail("E2E receiver: " + std::to_string(table.size()) + " messages, at most " +
                std::to_string(kMaxE2eMessages));
  for (std::size_t i = 0; i < table.size(); ++i) {
    const E2eExpectation& e = table[i];
    const std::string what = "E2E receiver: message " + std::to_string(i) + " (CAN id " +
                             std::to_string(e.can_id) + "): ";
    if (e.can_id > 0x7FFu) return fail(what + "not an 11-bit identifier");
    if (e.length < 2 || e.length > 8) return fail(what + "length must be 2..8");
    if (e.period_ns <= 0 || e.timeout_ns <= 0) return fail(what + "period and timeout must be > 0");
    if (e.max_delta_counter < 1 || e.max_delta_counter >= kAliveCounterModulo)
      return fail(what + "max_delta_counter must be 1..14");
    for (std::size_t j = 0; j < i; ++j) {
      if (table[j].can_id == e.can_id) return fail(what + "CAN id listed twice");
      if (table[j].data_id == e.data_id) return fail(what + "data id shared with another message");
    }
  }
  return E2eReceiver(std::vector<E2eExpectation>(table.begin(), table.end()), start_ns);
}

E2eReceiver::E2eReceiver(std::vector<E2eExpectation> table, std::int64_t start_ns)
    : table_(std::move(table)), state_(table_.size()), start_ns_(start_ns) {}

E2eCheck E2eReceiver::check(const CanFrame& frame, std::int64_t rx_time_ns) {
  E2eCheck result;
  if (frame.extended || frame.fd) return result;  // our messages are classic, 11-bit
  for (std::size_t i = 0; i < table_.size(); ++i) {
    if (table_[i].can_id == frame.id) {
      result.message = static_cast<int>(i);
      break;
    }
  }
  if (result.message < 0) return result;
  const E2eExpectation& expected = table_[static_cast<std::size_t>(result.message)];
  MessageState& state = state_[static_cast<std::size_t>(result.message)];

  if (frame.length != expected.length) {
    result.status = E2eStatus::wrong_length;
    return result;
  }
  const std::span<const std::uint8_t> payload(frame.data.data(), frame.length);
  if (frame.data[0] != e2eCrc(expected.data_id, payload)) {
    result.status = E2eStatus::crc_error;
    return result;
  }
  const std::uint8_t counter = aliveCounterOf(frame);
  if (counter >= kAliveCounterModulo) {  // 15 is never sent
    result.status = E2eStatus::wrong_sequence;
    return result;
  }
  // A repeated or out-of-sequence frame never becomes the reference nor refreshes the timeout:
  // a replayed old frame cannot hide the loss of the real ones.
  auto accept = [&](E2eStatus status) {
    state.seen = true;
    state.counter = counter;
    state.last_rx_ns = rx_time_ns;
    result.status = status;
    return result;
  };
  if (!state.seen) return accept(E2eStatus::initial);
  // After a long gap the counter may have wrapped any number of times: re-synchronise.
  if (rx_time_ns - state.last_rx_ns > expected.timeout_ns) return accept(E2eStatus::timeout);

  const unsigned delta = (counter + kAliveCounterModulo - state.counter) % kAliveCounterModulo;
  if (delta == 0) {
    result.status = E2eStatus::repeated;
    return result;
  }
  if (delta > expected.max_delta_counter) {
    result.status = E2eStatus::wrong_sequence;
    return result;
  }
  if (delta == 1) return accept(E2eStatus::ok);
  result.lost = static_cast<std::uint8_t>(delta - 1);
  return accept(E2eStatus::ok_with_lost);
}

E2eTimeouts E2eReceiver::checkTimeouts(std::int64_t now_ns) const {
  E2eTimeouts timed_out;
  for (std::size_t i = 0; i < table_.size(); ++i) {
    const std::int64_t since = state_[i].seen ? state_[i].last_rx_ns : start_ns_;
    if (now_ns - since > table_[i].timeout_ns) timed_out.set(i);
  }
  return timed_out;
}

}  // namespace trainmouse
