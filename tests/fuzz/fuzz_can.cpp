// The CAN receiver side (signal decoder, E2E checker, cycle decoder) on arbitrary frames: every
// frame it calls usable has a right CRC and a counter below 15; nothing crashes.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "core/can_frame.hpp"
#include "fuzz_support.hpp"
#include "output/can_codec.hpp"
#include "output/e2e.hpp"

namespace {

// Input: records of [id lo, id hi, flags, length, 8 data bytes, dt ms].
constexpr std::size_t kRecord = 13;

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace trainmouse;
  const auto table = canE2eTable();
  auto receiver = E2eReceiver::create(table, 0);
  auto decoder = CanDecoder::create(0);
  FUZZ_CHECK(receiver.has_value() && decoder.has_value());
  std::vector<CanFrame> cycle;
  std::int64_t t_ns = 0;
  for (std::size_t at = 0; at + kRecord <= size; at += kRecord) {
    const std::uint8_t* r = data + at;
    CanFrame f;
    f.id = static_cast<std::uint32_t>(r[0] | (r[1] << 8)) & 0x7FFu;
    f.extended = (r[2] & 1u) != 0;
    f.fd = (r[2] & 2u) != 0;
    f.length = std::min<std::uint8_t>(r[3], f.fd ? 64 : 8);
    std::memcpy(f.data.data(), r + 4, 8);
    t_ns += static_cast<std::int64_t>(r[12]) * 1'000'000;

    const auto check = receiver->check(f, t_ns);
    if (check.usable()) {
      FUZZ_CHECK(check.message >= 0);
      const auto& expect = table[static_cast<std::size_t>(check.message)];
      FUZZ_CHECK(f.id == expect.can_id && f.length == expect.length);
      FUZZ_CHECK(e2eCrc(expect.data_id, {f.data.data(), f.length}) == f.data[0]);
      FUZZ_CHECK(aliveCounterOf(f) != 15);
    }
    (void)receiver->checkTimeouts(t_ns);

    const auto signals = decodeSignals(f);
    if (signals) FUZZ_CHECK(findMessage(f) != nullptr);

    cycle.push_back(f);
    if (cycle.size() == kCanMessageCount) {
      (void)decoder->decode(cycle, t_ns);
      cycle.clear();
    }
  }
  return 0;
}
