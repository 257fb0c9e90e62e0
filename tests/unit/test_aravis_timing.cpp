// Frame id unwrapping and device clock mapping of the Aravis driver (drivers/camera/aravis).
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <iostream>
#include <random>
#include <vector>

#include "camera/aravis/aravis_camera.hpp"
#include "camera/aravis/frame_timing.hpp"

namespace trainmouse {
namespace {

TEST(FrameIdUnwrapper, GigEVision1BlockIdsWrapPast65535SkippingZero) {
  FrameIdUnwrapper u;
  EXPECT_EQ(u.next(65533).sequence, 65533);  // the first frame keeps the camera's number
  EXPECT_EQ(u.next(65534).sequence, 65534);
  const auto at_max = u.next(65535);
  EXPECT_EQ(at_max.sequence, 65535);
  const auto after_wrap = u.next(1);  // 0 is never sent
  EXPECT_EQ(after_wrap.sequence, 65536);
  EXPECT_EQ(after_wrap.missed, 0);
  EXPECT_FALSE(after_wrap.stale);
  EXPECT_EQ(u.next(2).sequence, 65537);
}

TEST(FrameIdUnwrapper, GapsAcrossTheWrapCountOnlyRealFrames) {
  FrameIdUnwrapper u;
  u.next(65534);
  const auto s = u.next(2);  // 65535 and 1 missing
  EXPECT_EQ(s.missed, 2);
  EXPECT_EQ(s.sequence, 65534 + 3);
  const auto t = u.next(10);
  EXPECT_EQ(t.missed, 7);
}

TEST(FrameIdUnwrapper, ManyWrapsKeepCounting) {
  FrameIdUnwrapper u;
  std::uint64_t id = 60000;
  std::int64_t expected = 60000;
  u.next(id);
  for (int i = 0; i < 300000; ++i) {
    id = id == 65535 ? 1 : id + 1;
    ++expected;
    const auto s = u.next(id);
    ASSERT_EQ(s.sequence, expected) << "after " << i;
    ASSERT_EQ(s.missed, 0);
  }
}

TEST(FrameIdUnwrapper, RepeatedAndOlderIdsAreStale) {
  FrameIdUnwrapper u;
  u.next(100);
  u.next(101);
  EXPECT_TRUE(u.next(101).stale);
  EXPECT_TRUE(u.next(99).stale);
  EXPECT_TRUE(u.next(101 + 65536 - 30000).stale);  // 30000 back, not 35536 ahead
  const auto s = u.next(102);
  EXPECT_FALSE(s.stale);
  EXPECT_EQ(s.sequence, 102);
  EXPECT_EQ(s.missed, 0);
}

TEST(FrameIdUnwrapper, SixtyFourBitIdsDoNotWrapAt16Bits) {
  FrameIdUnwrapper u;
  u.next(65535);
  const auto s = u.next(65536);  // an extended-id camera: 65536 follows 65535
  EXPECT_EQ(s.sequence, 65536);
  EXPECT_EQ(s.missed, 0);
  EXPECT_EQ(u.next(1'000'000).missed, 1'000'000 - 65536 - 1);
  EXPECT_TRUE(u.next(999'999).stale);
}

TEST(FrameIdUnwrapper, ARestartContinuesTheSequenceWhateverTheCameraCounts) {
  FrameIdUnwrapper u;
  u.next(500);
  u.next(501);
  u.restart();
  const auto first = u.next(7);  // the camera started over
  EXPECT_EQ(first.sequence, 502);
  EXPECT_EQ(first.missed, 0);
  EXPECT_EQ(u.next(9).missed, 1);
  EXPECT_EQ(u.lastSequence(), 504);
}

TEST(FrameIdUnwrapper, ZeroFromARunning16BitCameraMeansItsCounterRestarted) {
  FrameIdUnwrapper u;
  u.next(40);
  const auto s = u.next(0);
  EXPECT_FALSE(s.stale);
  EXPECT_EQ(s.sequence, 41);
  EXPECT_EQ(u.next(1).sequence, 42);
}

// A device clock with offset and drift, frames every period, delays of `base` plus a random
// extra now and then (as a network and a scheduler give them).
struct Simulation {
  double drift_ppm = 0.0;
  std::int64_t device_offset_ns = -5'000'000'000'000;
  std::int64_t base_delay_ns = 300'000;
  std::int64_t period_ns = 16'666'667;
};

// The largest error of the mapped time against the host time of the device event, after the
// first `settle` frames.
std::int64_t worstError(const Simulation& sim, int frames, int settle, std::uint32_t seed) {
  DeviceClockMapper mapper;
  std::mt19937 rng(seed);
  std::exponential_distribution<double> jitter(1.0 / 2'000'000.0);  // mean 2 ms extra
  std::bernoulli_distribution quiet(0.3);                           // 30% get the base delay
  std::int64_t worst = 0;
  for (int i = 0; i < frames; ++i) {
    const std::int64_t host_event = 1'000'000'000 + static_cast<std::int64_t>(i) * sim.period_ns;
    const auto device =
        static_cast<std::int64_t>(static_cast<double>(host_event) * (1.0 + sim.drift_ppm * 1e-6) +
                                  static_cast<double>(sim.device_offset_ns));
    const std::int64_t delay =
        sim.base_delay_ns + (quiet(rng) ? 0 : static_cast<std::int64_t>(jitter(rng)));
    const std::int64_t mapped = mapper.map(device, host_event + delay);
    if (i >= settle) worst = std::max(worst, std::abs(mapped - host_event - sim.base_delay_ns));
  }
  std::cout << "[ mapper   ] " << sim.drift_ppm << " ppm: worst error " << worst / 1000 << " us\n";
  return worst;
}

TEST(DeviceClockMapper, FollowsTheShortestDelayNotTheAverage) {
  const Simulation sim;
  // Late frames (mean 2 ms extra) do not pull the mapping: the error stays far below them.
  EXPECT_LT(worstError(sim, 2000, 20, 1), 500'000);
}

TEST(DeviceClockMapper, FollowsDriftBothWays) {
  for (const double ppm : {-300.0, -50.0, 50.0, 300.0}) {
    Simulation sim;
    sim.drift_ppm = ppm;
    EXPECT_LT(worstError(sim, 5000, 50, 2), 500'000) << ppm << " ppm";
  }
}

TEST(DeviceClockMapper, ADeviceClockSteppingBackStartsAnew) {
  DeviceClockMapper m;
  m.map(1'000'000, 2'000'000);
  m.map(2'000'000, 3'000'000);
  EXPECT_EQ(m.offsetNs(), 1'000'000);
  // The device clock was set back by 10 s: the next frame maps from its own sample.
  EXPECT_EQ(m.map(500'000, 10'003'000'000), 10'003'000'000);
}

TEST(DeviceClockMapper, AClockStepForwardOnTheHostSideIsTakenAfterSomeFrames) {
  DeviceClockMapper m;
  std::int64_t device = 0;
  std::int64_t host = 1'000'000'000;
  for (int i = 0; i < 10; ++i) m.map(device += 10'000'000, host += 10'000'000);
  const std::int64_t before = m.offsetNs();
  // Every later frame arrives 1 s "later": a stepped device clock. One late frame is ignored...
  m.map(device += 10'000'000, (host += 10'000'000) + 1'000'000'000);
  EXPECT_LT(m.offsetNs() - before, 1'000'000);
  // ...a run of them is believed.
  for (int i = 0; i < DeviceClockMapper::kStepFrames; ++i)
    m.map(device += 10'000'000, (host += 10'000'000) + 1'000'000'000);
  EXPECT_NEAR(static_cast<double>(m.offsetNs() - before), 1e9, 1e6);
}

TEST(AravisPixelFormats, GenICamNamesAndNoneForY10p) {
  EXPECT_EQ(genicamPixelFormatName(PixelFormat::mono8), "Mono8");
  EXPECT_EQ(genicamPixelFormatName(PixelFormat::mono10), "Mono10");
  EXPECT_EQ(genicamPixelFormatName(PixelFormat::mono12), "Mono12");
  EXPECT_EQ(genicamPixelFormatName(PixelFormat::mono16), "Mono16");
  EXPECT_EQ(genicamPixelFormatName(PixelFormat::mono10p), "Mono10p");
  EXPECT_EQ(genicamPixelFormatName(PixelFormat::mono12p), "Mono12p");
  EXPECT_TRUE(genicamPixelFormatName(PixelFormat::y10p).empty());
}

TEST(AravisCameraCreate, RefusesWhatNoGenICamCameraCanDoBeforeOpeningAnything) {
  CameraConfig c;
  c.driver = "aravis";
  c.device = "192.0.2.77";  // never contacted: create() opens nothing
  c.model.width = 640;
  c.model.height = 480;
  c.model.bit_depth = 10;
  c.pixel_format = "y10p";
  auto r = AravisCamera::create(c, "cameras.track");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("cameras.track (aravis 192.0.2.77): pixel_format y10p"),
            std::string::npos)
      << r.error().message;

  c.pixel_format = "mono10p";
  c.model.width = 642;  // mono10p packs 4 pixels in 5 bytes
  r = AravisCamera::create(c, "cameras.track");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("width 642"), std::string::npos) << r.error().message;

  c.model.width = 640;
  c.trigger = "external";
  r = AravisCamera::create(c, "cameras.tags");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("cameras.tags"), std::string::npos);
  EXPECT_NE(r.error().message.find("trigger 'external'"), std::string::npos);

  c.trigger = "free_run";
  c.pixel_format.clear();
  c.model.bit_depth = 14;
  r = AravisCamera::create(c, "cameras.track");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("bit_depth 14"), std::string::npos);

  c.model.bit_depth = 12;  // empty pixel_format: Mono12
  r = AravisCamera::create(c, "cameras.track");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ((*r)->pixelFormat(), PixelFormat::mono12);
  EXPECT_EQ((*r)->name(), "aravis 192.0.2.77");
  CameraFrame frame;
  EXPECT_EQ((*r)->grab(frame, 1000), GrabResult::lost);  // not started
  EXPECT_NE((*r)->lastError().find("before a successful start()"), std::string::npos);
}

}  // namespace
}  // namespace trainmouse
