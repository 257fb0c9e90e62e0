#pragma once
// The CAN frames of config/trainmouse.dbc: the signal table below is the C++ copy of the DBC, and
// the integration test can_codec_dbc checks the two against each other in both directions (and
// decodes the encoder's frames with an independent DBC decoder), so they cannot drift apart.
//
// Encoding rule for safety: a non-finite value, or one outside its signal's [min, max], is
// saturated to the range, the frame that carries it is sent with its validity bit cleared, and
// TM_Status gets degraded_value_out_of_range (and State running -> degraded). A wrapped or
// saturated value is never sent as valid. Confidence quantities are rounded outwards (bounds and
// standard deviations never narrower than computed); everything else to the nearest step.
#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>
#include <utility>
#include <vector>

#include "core/can_frame.hpp"
#include "core/error.hpp"
#include "output/e2e.hpp"
#include "output/navigation_report.hpp"

namespace trainmouse {

// How a physical value becomes a raw step.
enum class Rounding : std::uint8_t {
  nearest,  // half away from zero
  up,       // towards +inf: never less than the value (upper bounds, spreads, ages)
  down,     // towards -inf: never more than the value (lower bounds, elapsed times)
  exact,    // an integer set directly: flags, enumerations, counters, CRC
};
std::string_view toString(Rounding rounding);

// One signal as in the DBC: physical = raw * factor + offset, Intel byte order, start bit = LSB.
struct SignalSpec {
  std::string_view name;
  std::uint8_t start_bit = 0;
  std::uint8_t bit_length = 0;
  bool little_endian = true;
  bool is_signed = false;
  double factor = 1;
  double offset = 0;
  double min = 0;
  double max = 0;
  std::string_view unit;
  Rounding rounding = Rounding::exact;
};

struct MessageSpec {
  std::uint32_t id = 0;  // 11-bit standard identifier
  std::string_view name;
  std::uint8_t length = 8;
  std::uint16_t data_id = 0;         // E2E data ID (DBC attribute E2EDataID)
  std::uint16_t cycle_time_ms = 17;  // DBC GenMsgCycleTime: 60 Hz, see the DBC's comment
  std::span<const SignalSpec> signals;
};

namespace can_layout {
using R = Rounding;
// Every frame starts with the E2E header (e2e.hpp).
inline constexpr SignalSpec kCrc{"CRC", 0, 8, true, false, 1, 0, 0, 255, "", R::exact};
inline constexpr SignalSpec kAlive{"AliveCounter", 8, 4, true, false, 1, 0, 0, 14, "", R::exact};
constexpr SignalSpec flag(std::string_view name, std::uint8_t bit) {
  return {name, bit, 1, true, false, 1, 0, 0, 1, "", R::exact};
}

inline constexpr std::array<SignalSpec, 7> kPosition{{
    kCrc,
    kAlive,
    flag("Valid", 12),
    flag("Standstill", 13),
    {"Direction", 14, 2, true, false, 1, 0, 0, 2, "", R::exact},
    {"Position", 16, 32, true, true, 0.01, 0, -21474836.48, 21474836.47, "m", R::nearest},
    {"Speed", 48, 16, true, true, 0.01, 0, -327.68, 327.67, "km/h", R::nearest},
}};
inline constexpr std::array<SignalSpec, 6> kBounds{{
    kCrc,
    kAlive,
    flag("BoundsValid", 12),
    flag("ChainageAbsolute", 13),
    {"UnderReading", 16, 24, true, false, 0.001, 0, 0, 16777.215, "m", R::up},
    {"OverReading", 40, 24, true, false, 0.001, 0, 0, 16777.215, "m", R::up},
}};
inline constexpr std::array<SignalSpec, 6> kDynamics{{
    kCrc,
    kAlive,
    flag("DynamicsValid", 12),
    {"SpeedLower", 16, 16, true, true, 0.01, 0, -327.68, 327.67, "km/h", R::down},
    {"SpeedUpper", 32, 16, true, true, 0.01, 0, -327.68, 327.67, "km/h", R::up},
    {"Acceleration", 48, 16, true, true, 0.001, 0, -32.768, 32.767, "m/s^2", R::nearest},
}};
inline constexpr std::array<SignalSpec, 6> kCovariance{{
    kCrc,
    kAlive,
    flag("CovarianceValid", 12),
    {"SigmaPosition", 16, 16, true, false, 0.01, 0, 0, 655.35, "m", R::up},
    {"SigmaSpeed", 32, 16, true, false, 0.0001, 0, 0, 6.5535, "m/s", R::up},
    {"CorrPositionSpeed", 48, 16, true, true, 0.0001, 0, -1, 1, "", R::nearest},
}};
inline constexpr std::array<SignalSpec, 6> kHeading{{
    kCrc,
    kAlive,
    flag("HeadingValid", 12),
    {"Heading", 16, 16, true, true, 0.0001, 0, -3.1416, 3.1416, "rad", R::nearest},
    {"YawRate", 32, 16, true, true, 0.00001, 0, -0.32768, 0.32767, "rad/s", R::nearest},
    {"SigmaHeading", 48, 16, true, false, 0.00001, 0, 0, 0.65535, "rad", R::up},
}};
inline constexpr std::array<SignalSpec, 9> kStatus{{
    kCrc,
    kAlive,
    {"State", 12, 2, true, false, 1, 0, 0, 3, "", R::exact},
    flag("MotionStart", 14),
    flag("ChainageAbsolute", 15),
    {"DegradedReasons", 16, 16, true, false, 1, 0, 0, 65535, "", R::exact},
    {"TagFixAge", 32, 16, true, false, 0.01, 0, 0, 655.35, "s", R::up},  // 65535: none / older
    {"FrameDrops", 48, 8, true, false, 1, 0, 0, 255, "", R::exact},      // wraps
    {"DeadlineMisses", 56, 8, true, false, 1, 0, 0, 255, "", R::exact},  // wraps
}};
inline constexpr std::array<SignalSpec, 4> kTime{{
    kCrc,
    kAlive,
    {"CaptureTime", 16, 32, true, false, 1, 0, 0, 4294967295.0, "ms", R::down},  // wraps
    {"Latency", 48, 16, true, false, 0.01, 0, 0, 655.35, "ms", R::up},  // 65535: unknown / longer
}};
inline constexpr std::array<SignalSpec, 4> kDiagnostics{{
    kCrc,
    kAlive,
    {"GateRejections", 16, 16, true, false, 1, 0, 0, 65535, "", R::exact},  // wraps
    {"CanTxDrops", 32, 16, true, false, 1, 0, 0, 65535, "", R::exact},      // wraps
}};
}  // namespace can_layout

// Order of the frames encode() returns, and of kCanMessages.
enum class CanMessage : std::uint8_t {
  position,
  bounds,
  dynamics,
  covariance,
  heading,
  status,
  time,
  diagnostics,
};
inline constexpr std::size_t kCanMessageCount = 8;

inline constexpr std::array<MessageSpec, kCanMessageCount> kCanMessages{{
    {0x180, "TM_Position", 8, 0x5401, 17, can_layout::kPosition},
    {0x181, "TM_Bounds", 8, 0x5402, 17, can_layout::kBounds},
    {0x182, "TM_Dynamics", 8, 0x5403, 17, can_layout::kDynamics},
    {0x183, "TM_Covariance", 8, 0x5404, 17, can_layout::kCovariance},
    {0x184, "TM_Heading", 8, 0x5405, 17, can_layout::kHeading},
    {0x185, "TM_Status", 8, 0x5406, 17, can_layout::kStatus},
    {0x186, "TM_Time", 8, 0x5407, 17, can_layout::kTime},
    {0x187, "TM_Diagnostics", 8, 0x5408, 17, can_layout::kDiagnostics},
}};

constexpr const MessageSpec& messageSpec(CanMessage m) {
  return kCanMessages[static_cast<std::size_t>(m)];
}
// nullptr when the identifier is not one of ours (classic 11-bit frames only).
const MessageSpec* findMessage(const CanFrame& frame);

// The receiver's E2E table for our messages (period 1/60 s). The default timeout (100 ms, six
// cycles) is longer than the loss a max_delta_counter of 3 (two frames lost) can explain.
std::array<E2eExpectation, kCanMessageCount> canE2eTable(std::int64_t timeout_ns = 100'000'000,
                                                         std::uint8_t max_delta_counter = 3);

using CanFrames = std::array<CanFrame, kCanMessageCount>;

// Sender side. Keeps one alive counter per message; all frames of one cycle carry the same
// counter value since every message is sent once per cycle. Never allocates.
class CanEncoder {
 public:
  CanFrames encode(const NavigationReport& report);
  // The counter the next encode() puts into the frames.
  std::uint8_t nextAliveCounter() const { return alive_[0]; }

 private:
  std::array<std::uint8_t, kCanMessageCount> alive_{};
};

// Receiver side, for tests, the bench and tools (allocates).
struct SignalValue {
  std::string_view name;
  double value = 0;  // physical
};
// Checks the frame statelessly (one of our ids, classic, right length, E2E CRC, counter != 15)
// and decodes every signal of the table in table order.
Expected<std::vector<SignalValue>> decodeSignals(const CanFrame& frame);

struct DecodedNavigation {
  NavigationReport report;  // report.valid is TM_Position.Valid
  bool position_valid = false;
  bool bounds_valid = false;
  bool dynamics_valid = false;
  bool covariance_valid = false;
  bool heading_valid = false;
  std::array<E2eCheck, kCanMessageCount> e2e{};  // per message, in CanMessage order
};

class CanDecoder {
 public:
  static Expected<CanDecoder> create(std::int64_t start_ns,
                                     std::span<const E2eExpectation> table = {});
  // One cycle: exactly one frame of each message, any order. Every frame passes the E2E check
  // first (usable(): ok, ok_with_lost, initial, timeout); anything else is an Error naming the
  // message and the status. Times: tag_fix_age_ns / latency_ns are -1 for the 65535 sentinel;
  // t_ns is CaptureTime in ms * 1e6 (modulo 2^32 ms).
  Expected<DecodedNavigation> decode(std::span<const CanFrame> frames, std::int64_t rx_time_ns);

 private:
  explicit CanDecoder(E2eReceiver receiver) : receiver_(std::move(receiver)) {}
  E2eReceiver receiver_;
};

}  // namespace trainmouse
