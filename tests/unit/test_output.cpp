// CAN output stage: CRC-8 SAE J1850 and the E2E header, the codec's rounding and safety rule,
// the receiver's detection of each EN 50159 threat, and the candump -L log.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <new>
#include <numbers>
#include <optional>
#include <string>
#include <vector>

#include "output/can_codec.hpp"
#include "output/candump_log.hpp"
#include "output/e2e.hpp"

// Counts heap allocations, to prove that encode() and check() never allocate. The replacement
// allocates with malloc, so free() is the matching release; GCC cannot see that and warns.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
namespace {
std::atomic<std::size_t> g_allocations{0};
}
void* operator new(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n == 0 ? 1 : n)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept {
  std::free(p);
}
void operator delete(void* p, std::size_t) noexcept {
  std::free(p);
}

namespace trainmouse {
namespace {

constexpr std::int64_t kPeriodNs = 16'666'667;
constexpr double kKph = 3.6;

std::uint8_t crcOf(std::initializer_list<std::uint8_t> bytes) {
  const std::vector<std::uint8_t> v(bytes);
  return crc8J1850(v);
}

// ---- CRC ----------------------------------------------------------------------------------

static_assert(crc8J1850(std::array<std::uint8_t, 9>{'1', '2', '3', '4', '5', '6', '7', '8', '9'}) ==
              0x4B);

TEST(Crc8J1850, CheckValue) {
  const std::string check = "123456789";
  EXPECT_EQ(crc8J1850(std::span(reinterpret_cast<const std::uint8_t*>(check.data()), check.size())),
            0x4B);
}

TEST(Crc8J1850, AutosarExamples) {
  // AUTOSAR SWS CRC Library, CRC8 (SAE J1850) example values.
  EXPECT_EQ(crcOf({0x00, 0x00, 0x00, 0x00}), 0x59);
  EXPECT_EQ(crcOf({0xF2, 0x01, 0x83}), 0x37);
  EXPECT_EQ(crcOf({0x0F, 0xAA, 0x00, 0x55}), 0x79);
  EXPECT_EQ(crcOf({0x00, 0xFF, 0x55, 0x11}), 0xB8);
  EXPECT_EQ(crcOf({0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF}), 0xCB);
  EXPECT_EQ(crcOf({0x92, 0x6B, 0x55}), 0x8C);
  EXPECT_EQ(crcOf({0xFF, 0xFF, 0xFF, 0xFF}), 0x74);
}

TEST(Crc8J1850, ContinuesOverPieces) {
  const std::array<std::uint8_t, 9> all{0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF};
  const auto head = std::span(all).first(4);
  const auto tail = std::span(all).subspan(4);
  EXPECT_EQ(crc8J1850(tail, crc8J1850(head)), crc8J1850(all));
}

TEST(E2e, CrcCoversDataIdLowThenHighAndBytesOneToSeven) {
  const std::array<std::uint8_t, 8> payload{0xEE, 0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE};
  EXPECT_EQ(e2eCrc(0x5401, payload), crcOf({0x01, 0x54, 0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE}));
}

TEST(E2e, AliveCounterWrapsFrom14To0) {
  EXPECT_EQ(nextAliveCounter(13), 14);
  EXPECT_EQ(nextAliveCounter(14), 0);
  CanEncoder encoder;
  const NavigationReport report;
  for (int cycle = 0; cycle < 32; ++cycle) {
    const CanFrames frames = encoder.encode(report);
    for (const CanFrame& f : frames) {
      ASSERT_EQ(aliveCounterOf(f), cycle % 15) << "cycle " << cycle << " id " << f.id;
      EXPECT_NE(aliveCounterOf(f), 15);
    }
  }
}

// ---- codec --------------------------------------------------------------------------------

NavigationReport cruising() {
  NavigationReport r;
  r.t_ns = 12'345'678'901'234;
  r.s_m = 15234.567;
  r.v_mps = 33.3333;
  r.a_mps2 = 0.35;
  r.heading_rad = 0.7;
  r.yaw_rate_rps = 0.002;
  r.s_lower_m = r.s_m - 2.5004;
  r.s_upper_m = r.s_m + 3.1;
  r.v_lower_mps = r.v_mps - 0.4;
  r.v_upper_mps = r.v_mps + 0.45;
  r.sigma_s_m = 0.8;
  r.sigma_v_mps = 0.05;
  r.sigma_heading_rad = 0.01;
  r.rho_sv = 0.3;
  r.valid = true;
  r.direction = TravelDirection::forward;
  r.state = HealthState::running;
  r.degraded_reasons = degraded_no_absolute_fix;
  r.tag_fix_age_ns = 12'345'600'001;
  r.frame_drops = 3;
  r.deadline_misses = 1;
  r.gate_rejections = 17;
  r.can_tx_drops = 2;
  r.latency_ns = 4'321'001;
  return r;
}

NavigationReport topOfRange() {
  NavigationReport r = cruising();
  r.s_m = 21474836.47;
  r.v_mps = r.v_upper_mps = 91.0;  // 327.6 km/h
  r.a_mps2 = 32.767;
  r.s_lower_m = r.s_m - 16777.0;
  r.s_upper_m = r.s_m;
  r.sigma_s_m = 655.35;
  r.sigma_v_mps = 6.5535;
  r.rho_sv = 1.0;
  r.heading_rad = std::numbers::pi;
  r.yaw_rate_rps = 0.32767;
  r.sigma_heading_rad = 0.65535;
  return r;
}

NavigationReport bottomOfRange() {
  NavigationReport r = cruising();
  r.s_m = r.s_lower_m = r.s_upper_m = -21474836.48;
  r.v_mps = r.v_lower_mps = -91.02;
  r.v_upper_mps = -91.0;
  r.a_mps2 = -32.768;
  r.sigma_s_m = r.sigma_v_mps = r.sigma_heading_rad = 0;
  r.rho_sv = -1.0;
  r.heading_rad = -std::numbers::pi;
  r.yaw_rate_rps = -0.32768;
  r.direction = TravelDirection::reverse;
  return r;
}

DecodedNavigation roundTrip(const NavigationReport& r) {
  CanEncoder encoder;
  const CanFrames frames = encoder.encode(r);
  auto decoder = CanDecoder::create(0);
  EXPECT_TRUE(decoder.has_value());
  auto decoded = decoder->decode(frames, 0);
  EXPECT_TRUE(decoded.has_value()) << decoded.error().message;
  return decoded.value_or(DecodedNavigation{});
}

// Nearest: within half a step. Outward: never narrower, at most one step wider.
void expectRoundTrip(const NavigationReport& r) {
  const DecodedNavigation d = roundTrip(r);
  const NavigationReport& o = d.report;
  constexpr double kEps = 1e-9;
  EXPECT_NEAR(o.s_m, r.s_m, 0.005 + kEps);
  EXPECT_NEAR(o.v_mps, r.v_mps, 0.005 / kKph + kEps);
  EXPECT_NEAR(o.a_mps2, r.a_mps2, 0.0005 + kEps);
  const double under = r.s_m - r.s_lower_m, over = r.s_upper_m - r.s_m;
  EXPECT_GE(o.s_m - o.s_lower_m, under - kEps);
  EXPECT_LE(o.s_m - o.s_lower_m, under + 0.001 + kEps);
  EXPECT_GE(o.s_upper_m - o.s_m, over - kEps);
  EXPECT_LE(o.s_upper_m - o.s_m, over + 0.001 + kEps);
  EXPECT_LE(o.v_lower_mps, r.v_lower_mps + kEps);
  EXPECT_GE(o.v_lower_mps, r.v_lower_mps - 0.01 / kKph - kEps);
  EXPECT_GE(o.v_upper_mps, r.v_upper_mps - kEps);
  EXPECT_LE(o.v_upper_mps, r.v_upper_mps + 0.01 / kKph + kEps);
  for (auto [got, want, step] : {std::array{o.sigma_s_m, r.sigma_s_m, 0.01},
                                 std::array{o.sigma_v_mps, r.sigma_v_mps, 0.0001},
                                 std::array{o.sigma_heading_rad, r.sigma_heading_rad, 1e-5}}) {
    EXPECT_GE(got, want - kEps);
    EXPECT_LE(got, want + step + kEps);
  }
  EXPECT_NEAR(o.rho_sv, r.rho_sv, 0.00005 + kEps);
  EXPECT_NEAR(o.heading_rad, std::remainder(r.heading_rad, 2 * std::numbers::pi), 0.00005 + kEps);
  EXPECT_NEAR(o.yaw_rate_rps, r.yaw_rate_rps, 0.000005 + kEps);
  EXPECT_TRUE(d.position_valid && d.bounds_valid && d.dynamics_valid && d.covariance_valid &&
              d.heading_valid);
  EXPECT_EQ(o.valid, r.valid);
  EXPECT_EQ(o.standstill, r.standstill);
  EXPECT_EQ(o.motion_start, r.motion_start);
  EXPECT_EQ(o.chainage_absolute, r.chainage_absolute);
  EXPECT_EQ(o.direction, r.direction);
  EXPECT_EQ(o.state, r.state);
  EXPECT_EQ(o.degraded_reasons, r.degraded_reasons);
  EXPECT_EQ(o.t_ns, (r.t_ns / 1'000'000 % (std::int64_t{1} << 32)) * 1'000'000);
  EXPECT_GE(o.tag_fix_age_ns, r.tag_fix_age_ns);
  EXPECT_LT(o.tag_fix_age_ns, r.tag_fix_age_ns + 10'000'000);
  EXPECT_GE(o.latency_ns, r.latency_ns);
  EXPECT_LT(o.latency_ns, r.latency_ns + 10'000);
  EXPECT_EQ(o.frame_drops, r.frame_drops % 256);
  EXPECT_EQ(o.deadline_misses, r.deadline_misses % 256);
  EXPECT_EQ(o.gate_rejections, r.gate_rejections % 65536);
  EXPECT_EQ(o.can_tx_drops, r.can_tx_drops % 65536);
}

TEST(CanCodec, RoundTripRepresentative) {
  expectRoundTrip(cruising());
}
TEST(CanCodec, RoundTripTopOfEveryRangeStaysValid) {
  expectRoundTrip(topOfRange());
}
TEST(CanCodec, RoundTripBottomOfEveryRangeStaysValid) {
  expectRoundTrip(bottomOfRange());
}
TEST(CanCodec, RoundTripReversingStandstillAbsolute) {
  NavigationReport r = cruising();
  r.v_mps = -2.5;
  r.v_lower_mps = -2.611;
  r.v_upper_mps = -2.39;
  r.heading_rad = -3.0;
  r.rho_sv = -0.8;
  r.direction = TravelDirection::reverse;
  r.standstill = true;
  r.motion_start = true;
  r.chainage_absolute = true;
  r.frame_drops = 300;
  r.deadline_misses = 1000;
  r.gate_rejections = 70000;
  r.can_tx_drops = 65541;
  r.t_ns = 4'294'967'296'123'456'789;  // beyond the 2^32 ms wrap
  expectRoundTrip(r);
}

TEST(CanCodec, ConfidenceQuantitiesRoundOutward) {
  NavigationReport r = cruising();
  r.s_lower_m = r.s_m - 0.0001;  // 0.1 mm -> one 1 mm step, not 0
  r.s_upper_m = r.s_m + 0.0015;
  r.v_lower_mps = -2.611 / kKph;  // -2.611 km/h -> -2.62, not -2.61
  r.sigma_s_m = 0.001;            // -> 0.01, not 0
  const auto d = roundTrip(r).report;
  EXPECT_NEAR(d.s_m - d.s_lower_m, 0.001, 1e-9);
  EXPECT_NEAR(d.s_upper_m - d.s_m, 0.002, 1e-9);
  EXPECT_NEAR(d.v_lower_mps * kKph, -2.62, 1e-9);
  EXPECT_NEAR(d.sigma_s_m, 0.01, 1e-12);
}

TEST(CanCodec, HeadingIsNormalisedNotOutOfRange) {
  NavigationReport r = cruising();
  r.heading_rad = 7.0;
  const auto d = roundTrip(r);
  EXPECT_TRUE(d.heading_valid);
  EXPECT_NEAR(d.report.heading_rad, 7.0 - 2 * std::numbers::pi, 0.00005);
  EXPECT_EQ(d.report.degraded_reasons & degraded_value_out_of_range, 0);
}

TEST(CanCodec, TimeSentinels) {
  NavigationReport r = cruising();
  r.tag_fix_age_ns = -1;  // no fix yet
  EXPECT_EQ(roundTrip(r).report.tag_fix_age_ns, -1);
  r.tag_fix_age_ns = 1'000'000'000'000;  // older than the signal can show: not an error
  r.latency_ns = 700'000'000;
  const auto d = roundTrip(r);
  EXPECT_EQ(d.report.tag_fix_age_ns, -1);
  EXPECT_EQ(d.report.latency_ns, -1);
  EXPECT_EQ(d.report.degraded_reasons & degraded_value_out_of_range, 0);
  EXPECT_EQ(d.report.state, HealthState::running);
}

TEST(CanCodec, NotValidReportSendsEveryFrameNotValid) {
  NavigationReport r = cruising();
  r.valid = false;
  const auto d = roundTrip(r);
  EXPECT_FALSE(d.position_valid || d.bounds_valid || d.dynamics_valid || d.covariance_valid ||
               d.heading_valid);
  EXPECT_EQ(d.report.degraded_reasons & degraded_value_out_of_range, 0);
}

// One bad value: its frame goes not valid, the others stay valid, the reason bit is set, the
// state goes from running to degraded, and the value sent is saturated, not wrapped.
struct BadValueCase {
  const char* name;
  void (*spoil)(NavigationReport&);
  bool DecodedNavigation::*frame_valid;
  double (*sent)(const NavigationReport&);
  double expected_sent;
};

void PrintTo(const BadValueCase& c, std::ostream* out) {
  *out << c.name;
}

class CanCodecBadValue : public testing::TestWithParam<BadValueCase> {};

TEST_P(CanCodecBadValue, FrameNotValidAndReasonSet) {
  const BadValueCase& c = GetParam();
  NavigationReport r = cruising();
  c.spoil(r);
  const DecodedNavigation d = roundTrip(r);
  EXPECT_FALSE(d.*(c.frame_valid));
  int valid_frames = 0;
  for (bool DecodedNavigation::*v :
       {&DecodedNavigation::position_valid, &DecodedNavigation::bounds_valid,
        &DecodedNavigation::dynamics_valid, &DecodedNavigation::covariance_valid,
        &DecodedNavigation::heading_valid})
    valid_frames += d.*v;
  EXPECT_GE(valid_frames, 3) << "only the frames carrying the bad value go not valid";
  EXPECT_NE(d.report.degraded_reasons & degraded_value_out_of_range, 0);
  EXPECT_NE(d.report.degraded_reasons & degraded_no_absolute_fix, 0) << "reasons are kept";
  EXPECT_EQ(d.report.state, HealthState::degraded);
  EXPECT_NEAR(c.sent(d.report), c.expected_sent, 1e-6);
}

using D = DecodedNavigation;
using N = NavigationReport;
constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();
INSTANTIATE_TEST_SUITE_P(
    Saturation, CanCodecBadValue,
    testing::Values(
        BadValueCase{"position_nan", [](N& r) { r.s_m = kNan; }, &D::position_valid,
                     [](const N& r) { return r.s_m; }, 0.0},
        BadValueCase{"position_beyond_21474_km", [](N& r) { r.s_m = 3e7; }, &D::position_valid,
                     [](const N& r) { return r.s_m; }, 21474836.47},
        BadValueCase{"speed_inf", [](N& r) { r.v_mps = kInf; }, &D::position_valid,
                     [](const N& r) { return r.v_mps * kKph; }, 327.67},
        BadValueCase{"speed_just_above_327_67", [](N& r) { r.v_mps = 327.674 / kKph; },
                     &D::position_valid, [](const N& r) { return r.v_mps * kKph; }, 327.67},
        BadValueCase{
            "direction_garbage", [](N& r) { r.direction = static_cast<TravelDirection>(3); },
            &D::position_valid, [](const N& r) { return static_cast<double>(r.direction); }, 0.0},
        BadValueCase{"bounds_inverted", [](N& r) { r.s_lower_m = r.s_m + 1; }, &D::bounds_valid,
                     [](const N& r) { return r.s_m - r.s_lower_m; }, 0.0},
        BadValueCase{"bounds_too_wide", [](N& r) { r.s_upper_m = r.s_m + 20000; }, &D::bounds_valid,
                     [](const N& r) { return r.s_upper_m - r.s_m; }, 16777.215},
        BadValueCase{"speed_lower_nan_goes_low", [](N& r) { r.v_lower_mps = kNan; },
                     &D::dynamics_valid, [](const N& r) { return r.v_lower_mps * kKph; }, -327.68},
        BadValueCase{"acceleration_minus_inf", [](N& r) { r.a_mps2 = -kInf; }, &D::dynamics_valid,
                     [](const N& r) { return r.a_mps2; }, -32.768},
        BadValueCase{"sigma_negative", [](N& r) { r.sigma_s_m = -0.1; }, &D::covariance_valid,
                     [](const N& r) { return r.sigma_s_m; }, 0.0},
        BadValueCase{"sigma_nan_goes_high", [](N& r) { r.sigma_v_mps = kNan; },
                     &D::covariance_valid, [](const N& r) { return r.sigma_v_mps; }, 6.5535},
        BadValueCase{"correlation_above_one", [](N& r) { r.rho_sv = 1.5; }, &D::covariance_valid,
                     [](const N& r) { return r.rho_sv; }, 1.0},
        BadValueCase{"heading_nan", [](N& r) { r.heading_rad = kNan; }, &D::heading_valid,
                     [](const N& r) { return r.heading_rad; }, 0.0},
        BadValueCase{"yaw_rate_too_fast", [](N& r) { r.yaw_rate_rps = 0.5; }, &D::heading_valid,
                     [](const N& r) { return r.yaw_rate_rps; }, 0.32767}),
    [](const testing::TestParamInfo<BadValueCase>& param) { return param.param.name; });

TEST(CanCodec, GarbageStateIsSentAsFailed) {
  NavigationReport r = cruising();
  r.state = static_cast<HealthState>(7);
  const auto d = roundTrip(r);
  EXPECT_EQ(d.report.state, HealthState::failed);
  EXPECT_NE(d.report.degraded_reasons & degraded_value_out_of_range, 0);
}

TEST(CanCodec, NegativeLatencyIsUnknownAndFlagged) {
  NavigationReport r = cruising();
  r.latency_ns = -5;
  const auto d = roundTrip(r);
  EXPECT_EQ(d.report.latency_ns, -1);
  EXPECT_NE(d.report.degraded_reasons & degraded_value_out_of_range, 0);
}

TEST(CanCodec, EncodeIsDeterministicAndSpareBitsAreZero) {
  CanEncoder a, b;
  const CanFrames fa = a.encode(cruising());
  EXPECT_EQ(fa, b.encode(cruising()));
  for (std::size_t m = 0; m < kCanMessageCount; ++m) {
    std::uint64_t used = 0;
    for (const SignalSpec& s : kCanMessages[m].signals)
      used |= ((std::uint64_t{1} << s.bit_length) - 1) << s.start_bit;
    std::uint64_t word = 0;
    for (int i = 0; i < 8; ++i) word |= std::uint64_t{fa[m].data[i]} << (8 * i);
    EXPECT_EQ(word & ~used, 0u) << kCanMessages[m].name;
    EXPECT_EQ(fa[m].id, kCanMessages[m].id);
    EXPECT_EQ(fa[m].length, 8);
    EXPECT_FALSE(fa[m].extended || fa[m].fd);
  }
}

TEST(CanCodec, KnownFrameBytes) {
  // Pins the wire format: Position 15234.567 m -> raw 1523457 = 0x00173F01, Speed 120.0 km/h
  // -> raw 12000 = 0x2EE0; Valid (bit 12), Direction forward (bit 14), counter 0.
  NavigationReport r = cruising();
  r.v_mps = 120.0 / kKph;
  CanEncoder encoder;
  const CanFrame f = encoder.encode(r)[0];
  const std::array<std::uint8_t, 7> tail{0x50, 0x01, 0x3F, 0x17, 0x00, 0xE0, 0x2E};
  for (std::size_t i = 0; i < tail.size(); ++i)
    EXPECT_EQ(f.data[i + 1], tail[i]) << "byte " << i + 1;
  EXPECT_EQ(f.data[0], e2eCrc(0x5401, std::span(f.data.data(), 8)));
}

TEST(CanCodec, DecodeSignalsInTableOrder) {
  CanEncoder encoder;
  const CanFrames frames = encoder.encode(cruising());
  for (std::size_t m = 0; m < kCanMessageCount; ++m) {
    auto values = decodeSignals(frames[m]);
    ASSERT_TRUE(values.has_value()) << values.error().message;
    ASSERT_EQ(values->size(), kCanMessages[m].signals.size());
    for (std::size_t k = 0; k < values->size(); ++k)
      EXPECT_EQ((*values)[k].name, kCanMessages[m].signals[k].name);
  }
  auto position = decodeSignals(frames[0]);
  EXPECT_NEAR((*position)[5].value, 15234.57, 1e-9);  // Position
  CanFrame corrupt = frames[0];
  corrupt.data[3] ^= 0x10;
  auto bad = decodeSignals(corrupt);
  ASSERT_FALSE(bad.has_value());
  EXPECT_NE(bad.error().message.find("TM_Position"), std::string::npos) << bad.error().message;
  EXPECT_NE(bad.error().message.find("CRC"), std::string::npos) << bad.error().message;
}

TEST(CanCodec, DecoderRejectsIncompleteOrBrokenCycles) {
  CanEncoder encoder;
  auto decoder = CanDecoder::create(0);
  ASSERT_TRUE(decoder.has_value());
  CanFrames frames = encoder.encode(cruising());
  auto missing = decoder->decode(std::span(frames).first(7), 0);
  ASSERT_FALSE(missing.has_value());
  EXPECT_NE(missing.error().message.find("no TM_Diagnostics"), std::string::npos);
  std::array<CanFrame, 9> twice{};
  std::copy(frames.begin(), frames.end(), twice.begin());
  twice[8] = frames[0];
  EXPECT_FALSE(decoder->decode(twice, 0).has_value());
  frames = encoder.encode(cruising());
  frames[3].data[5] ^= 0x01;
  auto corrupt = decoder->decode(frames, kPeriodNs);
  ASSERT_FALSE(corrupt.has_value());
  EXPECT_NE(corrupt.error().message.find("TM_Covariance"), std::string::npos);
  EXPECT_NE(corrupt.error().message.find("crc_error"), std::string::npos);
}

TEST(CanCodec, EncodeAndCheckNeverAllocate) {
  CanEncoder encoder;
  auto receiver = E2eReceiver::create(canE2eTable(), 0);
  ASSERT_TRUE(receiver.has_value());
  NavigationReport r = cruising();
  const std::size_t before = g_allocations.load();
  std::size_t usable = 0;
  for (int i = 0; i < 100; ++i) {
    r.s_m += 0.5;
    r.heading_rad = i % 3 == 0 ? kNan : 0.1 * i;
    const CanFrames frames = encoder.encode(r);
    for (const CanFrame& f : frames) usable += receiver->check(f, i * kPeriodNs).usable();
    usable += receiver->checkTimeouts(i * kPeriodNs).none();
  }
  EXPECT_EQ(g_allocations.load() - before, 0u);
  EXPECT_EQ(usable, 100u * 9u);
}

// ---- receiver: EN 50159 threats ------------------------------------------------------------

class E2eThreats : public testing::Test {
 protected:
  void SetUp() override {
    auto rx = E2eReceiver::create(canE2eTable(), 0);
    ASSERT_TRUE(rx.has_value()) << rx.error().message;
    receiver_.emplace(std::move(*rx));
    for (int i = 0; i < 40; ++i) {
      NavigationReport r = cruising();
      r.s_m += i;
      cycles_.push_back(encoder_.encode(r));
    }
  }
  E2eCheck rx(int cycle, CanMessage m = CanMessage::position) {
    return rx(cycles_[cycle][static_cast<std::size_t>(m)], cycle * kPeriodNs);
  }
  E2eCheck rx(const CanFrame& f, std::int64_t t) { return receiver_->check(f, t); }

  CanEncoder encoder_;
  std::optional<E2eReceiver> receiver_;
  std::vector<CanFrames> cycles_;
};

TEST_F(E2eThreats, InSequence) {
  EXPECT_EQ(rx(0).status, E2eStatus::initial);
  for (int i = 1; i < 40; ++i) ASSERT_EQ(rx(i).status, E2eStatus::ok) << i;  // across the wrap
}

TEST_F(E2eThreats, CorruptionOfAnyBitIsACrcError) {
  for (std::size_t m = 0; m < kCanMessageCount; ++m) {
    for (int bit = 0; bit < 64; ++bit) {
      CanFrame f = cycles_[0][m];
      f.data[bit / 8] ^= static_cast<std::uint8_t>(1u << (bit % 8));
      EXPECT_EQ(rx(f, 0).status, E2eStatus::crc_error) << kCanMessages[m].name << " bit " << bit;
    }
  }
  EXPECT_EQ(rx(0).status, E2eStatus::initial) << "corrupt frames leave no trace";
}

TEST_F(E2eThreats, RepetitionIsDetectedAndDoesNotRefreshTheTimeout) {
  EXPECT_EQ(rx(0).status, E2eStatus::initial);
  EXPECT_EQ(rx(1).status, E2eStatus::ok);
  const CanFrame& again = cycles_[1][0];
  EXPECT_EQ(rx(again, 2 * kPeriodNs).status, E2eStatus::repeated);
  EXPECT_EQ(rx(again, 3 * kPeriodNs).status, E2eStatus::repeated);
  // A stuck sender repeating its last frame still times out.
  EXPECT_TRUE(receiver_->checkTimeouts(kPeriodNs + 100'000'001)[0]);
  EXPECT_EQ(rx(2).status, E2eStatus::ok);
}

TEST_F(E2eThreats, WrongOrderIsWrongSequence) {
  EXPECT_EQ(rx(0).status, E2eStatus::initial);
  EXPECT_EQ(rx(2).status, E2eStatus::ok_with_lost);  // 1 overtaken by 2
  EXPECT_EQ(rx(cycles_[1][0], 2 * kPeriodNs).status, E2eStatus::wrong_sequence);
  EXPECT_EQ(rx(3).status, E2eStatus::ok) << "a late old frame does not become the reference";
}

TEST_F(E2eThreats, DeletionIsLostThenWrongSequence) {
  EXPECT_EQ(rx(0).status, E2eStatus::initial);
  const E2eCheck one_lost = rx(2);
  EXPECT_EQ(one_lost.status, E2eStatus::ok_with_lost);
  EXPECT_EQ(one_lost.lost, 1);
  const E2eCheck two_lost = rx(5);
  EXPECT_EQ(two_lost.status, E2eStatus::ok_with_lost);
  EXPECT_EQ(two_lost.lost, 2);
  EXPECT_EQ(rx(9).status, E2eStatus::wrong_sequence) << "3 lost: more than max_delta_counter";
}

TEST_F(E2eThreats, DelayAndDeletionTimeOut) {
  EXPECT_TRUE(receiver_->checkTimeouts(100'000'000).none()) << "within the start-up grace";
  EXPECT_EQ(receiver_->checkTimeouts(100'000'001).count(), kCanMessageCount) << "never received";
  for (std::size_t m = 0; m < kCanMessageCount; ++m) rx(0, static_cast<CanMessage>(m));
  EXPECT_TRUE(receiver_->checkTimeouts(100'000'000).none());
  EXPECT_EQ(rx(1, CanMessage::status).status, E2eStatus::ok);
  const E2eTimeouts late = receiver_->checkTimeouts(100'000'001);
  EXPECT_EQ(late.count(), kCanMessageCount - 1);
  EXPECT_FALSE(late[static_cast<std::size_t>(CanMessage::status)]);
  // The delayed frame arrives after the timeout: reported, and the sequence restarts from it.
  EXPECT_EQ(rx(cycles_[1][0], 120'000'000).status, E2eStatus::timeout);
  EXPECT_EQ(rx(cycles_[2][0], 120'000'000 + kPeriodNs).status, E2eStatus::ok);
}

TEST_F(E2eThreats, MasqueradeWithAnotherMessagesDataIdIsACrcError) {
  // The CRC is affine in the data: the difference two data IDs make does not depend on the
  // payload, so one payload per pair proves it for all payloads.
  for (std::size_t a = 0; a < kCanMessageCount; ++a) {
    for (std::size_t b = 0; b < kCanMessageCount; ++b) {
      if (a == b) continue;
      CanFrame f = cycles_[0][a];
      e2eProtect(f, kCanMessages[b].data_id, aliveCounterOf(f));
      EXPECT_EQ(rx(f, 0).status, E2eStatus::crc_error)
          << kCanMessages[a].name << " protected as " << kCanMessages[b].name;
    }
  }
}

TEST_F(E2eThreats, WrongLengthUnknownIdAndCounter15) {
  CanFrame f = cycles_[0][0];
  f.length = 7;
  EXPECT_EQ(rx(f, 0).status, E2eStatus::wrong_length);
  f = cycles_[0][0];
  f.extended = true;
  EXPECT_EQ(rx(f, 0).status, E2eStatus::unknown_id);
  f = cycles_[0][0];
  f.fd = true;
  EXPECT_EQ(rx(f, 0).status, E2eStatus::unknown_id);
  f = cycles_[0][0];
  e2eProtect(f, kCanMessages[0].data_id, 15);  // a right CRC over an illegal counter
  EXPECT_EQ(rx(f, 0).status, E2eStatus::wrong_sequence);
  // Sweep every 11-bit identifier: only our eight are known (the others are unknown_id).
  int known = 0;
  for (std::uint32_t id = 0; id <= 0x7FF; ++id) {
    CanFrame g = cycles_[0][0];
    g.id = id;
    const E2eCheck c = rx(g, 0);
    if (c.status != E2eStatus::unknown_id) {
      ++known;
      EXPECT_GE(id, 0x180u);
      EXPECT_LE(id, 0x187u);
    }
  }
  EXPECT_EQ(known, 8);
}

TEST(E2eReceiverTable, InvalidTablesAreRejected) {
  EXPECT_FALSE(E2eReceiver::create({}, 0).has_value());
  auto table = canE2eTable();
  table[1].can_id = table[0].can_id;
  EXPECT_FALSE(E2eReceiver::create(table, 0).has_value());
  table = canE2eTable();
  table[2].data_id = table[5].data_id;
  EXPECT_FALSE(E2eReceiver::create(table, 0).has_value());
  table = canE2eTable();
  table[0].max_delta_counter = 15;
  EXPECT_FALSE(E2eReceiver::create(table, 0).has_value());
  table = canE2eTable();
  table[0].timeout_ns = 0;
  EXPECT_FALSE(E2eReceiver::create(table, 0).has_value());
}

// ---- candump -L log ------------------------------------------------------------------------

CanFrame classic(std::uint32_t id, std::initializer_list<std::uint8_t> bytes) {
  CanFrame f;
  f.id = id;
  f.length = static_cast<std::uint8_t>(bytes.size());
  std::copy(bytes.begin(), bytes.end(), f.data.begin());
  return f;
}

TEST(CandumpLog, FormatsLikeCandump) {
  const CanFrame f = classic(0x044, {0x2A, 0x36, 0x6C, 0x2B, 0xBA});
  EXPECT_EQ(formatCandumpLine(f, 1'436'509'052'249'713'000, "vcan0").value(),
            "(1436509052.249713) vcan0 044#2A366C2BBA");
  EXPECT_EQ(formatCandumpLine(classic(0x7FF, {}), 1'500'000'999, "can0").value(),
            "(0000000001.500000) can0 7FF#");
  CanFrame ext = classic(0x12345678, {0x2A});
  ext.extended = true;
  EXPECT_EQ(formatCandumpLine(ext, 0, "can1").value(), "(0000000000.000000) can1 12345678#2A");
  CanFrame fd = classic(0x123, {0x11, 0x22, 0x33});
  fd.fd = true;
  EXPECT_EQ(formatCandumpLine(fd, 0, "can0").value(), "(0000000000.000000) can0 123##0112233");
}

TEST(CandumpLog, FormatRejectsWhatCandumpCannotPrint) {
  const CanFrame f = classic(0x180, {1});
  EXPECT_FALSE(formatCandumpLine(f, -1, "can0").has_value());
  EXPECT_FALSE(formatCandumpLine(f, 0, "").has_value());
  EXPECT_FALSE(formatCandumpLine(f, 0, "can 0").has_value());
  // A NUL or control character would be cut or mangled in the line (found by fuzz_candump).
  EXPECT_FALSE(formatCandumpLine(f, 0,
                                 std::string_view("vcan\0"
                                                  "0",
                                                  6))
                   .has_value());
  EXPECT_FALSE(formatCandumpLine(f, 0,
                                 "can\x15"
                                 "0")
                   .has_value());
  EXPECT_FALSE(
      parseCandumpLine(std::string_view("(0000000001.000000) vc\0n0 123#", 30), "x:1").has_value());
  EXPECT_FALSE(formatCandumpLine(classic(0x800, {}), 0, "can0").has_value());
  CanFrame long_classic = f;
  long_classic.length = 9;
  EXPECT_FALSE(formatCandumpLine(long_classic, 0, "can0").has_value());
  CanFrame fd = f;
  fd.fd = true;
  fd.length = 9;
  EXPECT_FALSE(formatCandumpLine(fd, 0, "can0").has_value());
}

TEST(CandumpLog, ParsesClassicExtendedAndFd) {
  auto a = parseCandumpLine("(1436509052.249713) vcan0 044#2A366C2BBA", "x:1");
  ASSERT_TRUE(a.has_value()) << a.error().message;
  EXPECT_EQ(a->t_ns, 1'436'509'052'249'713'000);
  EXPECT_EQ(a->interface, "vcan0");
  EXPECT_EQ(a->frame, classic(0x044, {0x2A, 0x36, 0x6C, 0x2B, 0xBA}));
  auto b = parseCandumpLine("(0000000001.000001) can0 1FFFFFFF#\r", "x:2");
  ASSERT_TRUE(b.has_value()) << b.error().message;
  EXPECT_TRUE(b->frame.extended);
  EXPECT_EQ(b->frame.id, 0x1FFFFFFFu);
  EXPECT_EQ(b->frame.length, 0);
  auto c = parseCandumpLine("(0000000001.000001) can0 123##1aabbccddeeff001122334455", "x:3");
  ASSERT_TRUE(c.has_value()) << c.error().message;
  EXPECT_TRUE(c->frame.fd);
  EXPECT_EQ(c->frame.length, 12);
  EXPECT_EQ(c->frame.data[0], 0xAA);
}

TEST(CandumpLog, BadLinesNameTheLineAndTheProblem) {
  const std::vector<std::pair<std::string, std::string>> cases{
      {"1436509052.249713 can0 044#2A", "expected '('"},
      {"(1436509052.24971) can0 044#2A", "6 digits"},
      {"(1436509052.249713 can0 044#2A", "without ')'"},
      {"(14365a9052.249713) can0 044#2A", "SECONDS.MICROSECONDS"},
      {"(1436509052.249713)can0 044#2A", "INTERFACE FRAME"},
      {"(1436509052.249713) can0", "FRAME"},
      {"(1436509052.249713) can0 0444#2A", "3- or 8-digit"},
      {"(1436509052.249713) can0 04G#2A", "not hex"},
      {"(1436509052.249713) can0 800#2A", "too large"},
      {"(1436509052.249713) can0 044#2A3", "odd number"},
      {"(1436509052.249713) can0 044#2AZZ", "not hex"},
      {"(1436509052.249713) can0 044#000102030405060708", "9 data bytes"},
      {"(1436509052.249713) can0 044#R", "remote"},
      {"(1436509052.249713) can0 20000080#0000000000000000", "error frames"},
      {"(1436509052.249713) can0 123##0000102030405060708", "9 data bytes"},
      {"(1436509052.249713) can0 123##", "flags nibble"},
      {"(1436509052.249713) can0 123###00", "CAN XL"},
      {"(1436509052.249713) can0 044#2A T", "after the frame"},
      {"(1436509052.249713) can0 044#1122_9", "DLC above 8"},
      {"(99999999999999999999.000000) can0 044#2A", "out of range"},
  };
  for (const auto& [line, what] : cases) {
    auto r = parseCandumpLine(line, "bench.log:7");
    ASSERT_FALSE(r.has_value()) << line;
    EXPECT_EQ(r.error().message.rfind("bench.log:7: ", 0), 0u) << r.error().message;
    EXPECT_NE(r.error().message.find(what), std::string::npos)
        << line << " -> " << r.error().message;
  }
}

TEST(CandumpLog, WriteReadRoundTripOfEncodedFrames) {
  const auto path = std::filesystem::path(testing::TempDir()) / "trainmouse_test_output.log";
  CanEncoder encoder;
  std::vector<std::pair<std::int64_t, CanFrame>> written;
  {
    auto writer = CandumpWriter::open(path, "can0");
    ASSERT_TRUE(writer.has_value()) << writer.error().message;
    for (int i = 0; i < 20; ++i) {
      NavigationReport r = cruising();
      r.t_ns += i * kPeriodNs;
      for (const CanFrame& f : encoder.encode(r)) {
        ASSERT_TRUE(writer->write(f, r.t_ns).has_value());
        written.emplace_back(r.t_ns, f);
      }
    }
    ASSERT_TRUE(writer->close().has_value());
  }
  auto records = readCandumpLog(path);
  ASSERT_TRUE(records.has_value()) << records.error().message;
  ASSERT_EQ(records->size(), written.size());
  for (std::size_t i = 0; i < written.size(); ++i) {
    EXPECT_EQ((*records)[i].t_ns, written[i].first / 1000 * 1000);  // microseconds
    EXPECT_EQ((*records)[i].interface, "can0");
    EXPECT_EQ((*records)[i].frame, written[i].second);
  }
  // A bad line in a file: named as file:line.
  {
    std::ofstream out(path, std::ios::app);
    out << "\n(0000012345.000000) can0 180#ZZ\n";
  }
  auto bad = readCandumpLog(path);
  ASSERT_FALSE(bad.has_value());
  EXPECT_NE(bad.error().message.find(path.string() + ":" + std::to_string(written.size() + 2)),
            std::string::npos)
      << bad.error().message;
  std::filesystem::remove(path);
  EXPECT_FALSE(readCandumpLog(path).has_value());
}

}  // namespace
}  // namespace trainmouse
