// The daemon's loop with real parts: frames rendered by the simulator go through a camera
// acquisition thread and the SPSC frame channel into the NavigationLoop; its CAN frames go out
// through the real SocketCAN transmitter on one end of an AF_UNIX socket pair and are decoded
// with the DBC codec at the other. Tests: no allocation in the steady state (malloc counted on
// the loop's thread), stall -> not valid within one period plus the stall timeout and recovery,
// camera lost -> failed and reconnect, bit-identical outputs across runs however slow the tag
// thread is.
#include <gtest/gtest.h>
#include <linux/can.h>
#include <sys/socket.h>
#include <time.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <thread>
#include <vector>

#include "camera/sim/simulator.hpp"
#include "can/socketcan/socketcan_transmitter.hpp"
#include "core/config.hpp"
#include "core/image_buffer_recycler.hpp"
#include "output/can_codec.hpp"
#include "pipeline/camera_acquisition.hpp"
#include "pipeline/navigation_loop.hpp"
#include "pipeline/tag_worker.hpp"

// ---- malloc counted on threads that ask for it -------------------------------------------
// The whole malloc family is replaced (glibc allows it) so that OpenCV's and Eigen's
// allocations are seen too, not only operator new. Sanitizers bring their own allocator.
#if !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
#define TRAINMOUSE_COUNT_MALLOC 1
namespace {
thread_local bool t_counting = false;
thread_local std::uint64_t t_allocations = 0;
}  // namespace
#include <execinfo.h>
#include <unistd.h>
namespace {
void* g_stacks[64][10];
int g_stack_count[64];
int g_nstacks = 0;
void recordStack() {
  static const bool on = std::getenv("ALLOC_STACKS") != nullptr;
  if (!on) return;
  t_counting = false;
  void* frames[10] = {};
  backtrace(frames, 10);
  for (int i = 0; i < g_nstacks; ++i)
    if (std::memcmp(g_stacks[i], frames, sizeof frames) == 0) {
      ++g_stack_count[i];
      t_counting = true;
      return;
    }
  if (g_nstacks < 64) {
    std::memcpy(g_stacks[g_nstacks], frames, sizeof frames);
    g_stack_count[g_nstacks++] = 1;
  }
  t_counting = true;
}
}  // namespace
void dumpStacks() {
  for (int i = 0; i < g_nstacks; ++i) {
    char line[64];
    const int n = snprintf(line, sizeof line, "---- %d allocations\n", g_stack_count[i]);
    write(2, line, static_cast<std::size_t>(n));
    backtrace_symbols_fd(g_stacks[i], 10, 2);
  }
}
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);
void* malloc(std::size_t n) {
  if (t_counting) {
    ++t_allocations;
    recordStack();
  }
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  if (t_counting) ++t_allocations;
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  if (t_counting) ++t_allocations;
  return __libc_realloc(p, n);
}
void* memalign(std::size_t align, std::size_t n) {
  if (t_counting) ++t_allocations;
  return __libc_memalign(align, n);
}
void* aligned_alloc(std::size_t align, std::size_t n) {
  if (t_counting) ++t_allocations;
  return __libc_memalign(align, n);
}
int posix_memalign(void** out, std::size_t align, std::size_t n) {
  if (t_counting) ++t_allocations;
  void* p = __libc_memalign(align, n);
  if (!p) return 12;  // ENOMEM
  *out = p;
  return 0;
}
void free(void* p) {
  __libc_free(p);
}
}
#endif

namespace trainmouse {
namespace {

using pipeline::CameraAcquisition;
using pipeline::CameraLink;
using pipeline::LoopOptions;
using pipeline::LoopOutputs;
using pipeline::NavigationLoop;
using pipeline::NavigationStep;
using pipeline::OutputQueue;

std::int64_t monotonicNs() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return std::int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

Config smallConfig() {
  auto c = loadConfig(std::filesystem::path(TRAINMOUSE_SOURCE_DIR) /
                      "tests/integration/small-camera.yaml");
  if (!c) ADD_FAILURE() << c.error().message;
  return *c;
}

struct RenderedFrame {
  std::int64_t frame;
  std::int64_t t_ns;
  cv::Mat image;
};

// A short cut of a scenario, rendered once per test process.
const std::vector<RenderedFrame>& renderedFrames() {
  static const std::vector<RenderedFrame> frames = [] {
    std::vector<RenderedFrame> out;
    const Config cfg = smallConfig();
    auto scenario = sim::builtinScenario("cruise-80");
    EXPECT_TRUE(scenario.has_value());
    sim::ScenarioOverrides ov;
    ov.frames = 100;
    ov.speed_kmh = 40.0;
    ov.drop_probability = 0.0;
    EXPECT_TRUE(sim::applyOverrides(*scenario, ov, cfg.track.rate_hz).has_value());
    sim::TrackSimulationOptions opt;
    auto simulation = sim::TrackSimulation::create(cfg, *scenario, opt);
    EXPECT_TRUE(simulation.has_value());
    for (std::int64_t f = (*simulation)->firstFrame(); f < (*simulation)->frameSlots(); ++f) {
      RenderedFrame r{f, (*simulation)->captureTimeNs(f), {}};
      (*simulation)->render(f, r.image);
      out.push_back(std::move(r));
    }
    return out;
  }();
  return frames;
}

// Plays the rendered frames forwards and backwards (a train shunting to and fro) with capture
// times moving on at the camera's rate, for as many frames as asked; can stall or vanish on cue.
class RenderedCamera final : public CameraSource {
 public:
  struct Script {
    std::int64_t frames = 150;
    std::int64_t stall_after = -1;  // deliver nothing after this many frames ...
    std::int64_t stall_for_ns = 0;  // ... for this long
    std::int64_t lost_after = -1;   // say lost after this many frames, once
    bool paced = false;             // at the camera rate rather than as fast as taken
  };
  explicit RenderedCamera(Script script) : script_(script) {}

  const std::string& name() const override { return name_; }
  Expected<void> start() override {
    ++starts_;
    return {};
  }
  void stop() noexcept override {}
  GrabResult grab(CameraFrame& into, std::int64_t timeout_ns) override {
    if (delivered_ >= script_.frames) return GrabResult::end_of_stream;
    if (delivered_ == script_.lost_after && !lost_once_) {
      lost_once_ = true;
      error_ = "cable pulled";
      return GrabResult::lost;
    }
    const std::int64_t now = monotonicNs();
    if (delivered_ == script_.stall_after) {
      if (stall_until_ == 0) stall_until_ = now + script_.stall_for_ns;
      if (now < stall_until_) {
        std::this_thread::sleep_for(
            std::chrono::nanoseconds(std::min<std::int64_t>(timeout_ns, stall_until_ - now)));
        ++counters_.timeouts;
        return GrabResult::timeout;
      }
    }
    if (script_.paced) {
      if (next_due_ == 0) next_due_ = now;
      if (next_due_ > now) std::this_thread::sleep_for(std::chrono::nanoseconds(next_due_ - now));
      next_due_ += 16'666'667;
    }
    const auto& frames = renderedFrames();
    const auto n = static_cast<std::int64_t>(frames.size());
    const std::int64_t cycle = delivered_ % (2 * n - 2);
    const std::int64_t index = cycle < n ? cycle : 2 * n - 2 - cycle;
    frames[static_cast<std::size_t>(index)].image.copyTo(into.image);
    into.meta.sequence = delivered_;
    into.meta.capture_ns = frames.front().t_ns + delivered_ * 16'666'667;
    into.meta.host_ns = monotonicNs();
    into.meta.capture_clock_monotonic = false;
    ++delivered_;
    ++counters_.frames;
    return GrabResult::frame;
  }
  const CameraCounters& counters() const override { return counters_; }
  const std::string& lastError() const override { return error_; }
  int starts() const { return starts_; }

 private:
  Script script_;
  std::string name_ = "rendered frames";
  std::int64_t delivered_ = 0;
  std::int64_t stall_until_ = 0;
  std::int64_t next_due_ = 0;
  bool lost_once_ = false;
  int starts_ = 0;
  CameraCounters counters_;
  std::string error_;
};

class AllocationCounter final : public pipeline::IterationObserver {
 public:
  AllocationCounter(std::uint64_t from, std::uint64_t to) : from_(from), to_(to) {}
  void afterIteration(std::uint64_t n) override {
#ifdef TRAINMOUSE_COUNT_MALLOC
    if (n == from_) {
      t_allocations = 0;
      t_counting = true;
    }
    if (n == to_) {
      t_counting = false;
      counted_ = t_allocations;
      done_ = true;
      if (std::getenv("ALLOC_STACKS")) ::dumpStacks();
    }
#else
    (void)n;
#endif
  }
  std::uint64_t counted() const {
    return counted_;
  }
  bool done() const {
    return done_;
  }

 private:
  std::uint64_t from_, to_;
  std::uint64_t counted_ = 0;
  bool done_ = false;
};

// The peer end of the CAN socket pair: every cycle's eight frames with their arrival time.
class CanListener {
 public:
  explicit CanListener(UniqueFd peer) : peer_(std::move(peer)) {
    thread_ = std::jthread([this](std::stop_token st) { run(st); });
  }
  struct Cycle {
    std::int64_t rx_ns;
    std::vector<CanFrame> frames;
  };
  std::vector<Cycle> cycles() {
    std::lock_guard lock(mutex_);
    return cycles_;
  }

 private:
  void run(std::stop_token st) {
    std::vector<CanFrame> cycle;
    while (!st.stop_requested()) {
      can_frame raw{};
      const ssize_t n = ::recv(peer_.get(), &raw, sizeof raw, MSG_DONTWAIT);
      if (n != static_cast<ssize_t>(sizeof raw)) {
        std::this_thread::sleep_for(std::chrono::microseconds(200));
        continue;
      }
      CanFrame f;
      f.id = raw.can_id & CAN_SFF_MASK;
      f.length = raw.len;
      std::copy(raw.data, raw.data + 8, f.data.begin());
      cycle.push_back(f);
      if (cycle.size() == kCanMessageCount) {
        std::lock_guard lock(mutex_);
        cycles_.push_back({monotonicNs(), cycle});
        cycle.clear();
      }
    }
  }
  UniqueFd peer_;
  std::mutex mutex_;
  std::vector<Cycle> cycles_;
  std::jthread thread_;
};

struct Harness {
  Config config = smallConfig();
  std::optional<NavigationStep> step;
  std::unique_ptr<CameraAcquisition> camera;
  RenderedCamera* source = nullptr;
  std::unique_ptr<SocketCanTransmitter> can;
  std::unique_ptr<CanListener> listener;
  OutputQueue records{4096};
  LoopOptions options;

  Harness(RenderedCamera::Script script, bool lossless, bool with_can) {
    ImageBufferRecycler::installAsDefault();
    cv::setNumThreads(1);
    // The live (paced) tests are about stalls and losses against the wall clock; under the
    // sanitizers the SfM alone takes longer than a frame period and the loop would miss frames.
    // The lossless tests (allocations, bit-identical outputs) keep it on.
    if (!lossless) config.sfm.enabled = false;
    auto s = NavigationStep::create(config);
    EXPECT_TRUE(s.has_value());
    step.emplace(std::move(*s));
    auto src = std::make_unique<RenderedCamera>(script);
    source = src.get();
    config.track.reconnect_interval_ms = 50;
    camera =
        std::make_unique<CameraAcquisition>("cameras.track", std::move(src), config.track,
                                            pipeline::ThreadSettings{"test-cam", 0, -1}, lossless);
    if (with_can) {
      int sv[2];
      EXPECT_EQ(::socketpair(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0, sv), 0);
      auto tx = SocketCanTransmitter::adoptSocket(UniqueFd(sv[0]), {}, nullptr, "test0");
      EXPECT_TRUE(tx.has_value());
      can = std::move(*tx);
      listener = std::make_unique<CanListener>(UniqueFd(sv[1]));
    }
    options.frame_period_ns = 16'666'667;
    options.stall_timeout_ns = 100'000'000;
    options.deadline_ns = 1'000'000'000;  // not under test here: this machine is shared
    options.deterministic = lossless;
    options.bit_depth = config.track.model.bit_depth;
  }

  std::vector<NavigationStep::Output> run(pipeline::IterationObserver* observer = nullptr,
                                          pipeline::TagWorker* tags = nullptr) {
    LoopOutputs out;
    out.can = can.get();
    out.records = &records;
    out.tags = tags;
    NavigationLoop loop(*step, *camera, out, options);
    std::atomic<bool> stop{false};
    std::vector<NavigationStep::Output> got;
    std::atomic<bool> loop_done{false};
    std::jthread drain([&] {
      while (true) {
        const bool finished = loop_done.load();
        while (const auto* o = records.front()) {
          got.push_back(*o);
          records.release();
        }
        if (finished) return;
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
      }
    });
    camera->start();
    loop.run(stop, observer);
    loop_done.store(true);
    drain.join();
    camera->stop();
    return got;
  }
};

TEST(NavigationLoop, SteadyStateAllocatesNothingOver1000Iterations) {
#ifndef TRAINMOUSE_COUNT_MALLOC
  GTEST_SKIP() << "malloc counting needs the plain allocator (not a sanitizer's); the release "
                  "build runs this test";
#else
  ASSERT_FALSE(renderedFrames().empty());
  // 300 iterations of warm-up take the odometer and the fusion through every path once,
  // reversals included; then 1000 are counted.
  RenderedCamera::Script script;
  script.frames = 1400;
  Harness h(script, true, true);
  AllocationCounter counter(300, 1300);
  const auto outputs = h.run(&counter);
  ASSERT_TRUE(counter.done());
  EXPECT_EQ(counter.counted(), 0u) << "allocations on the loop thread in 1000 iterations";
  EXPECT_EQ(outputs.size(), 1400u);
  // And it did navigate, and it sent every cycle. Each backward leg of the to-and-fro begins
  // with an instant reversal (1300 m/s^2), which the fusion rightly refuses: the unit goes
  // invalid there, dead-reckons, and takes a while to agree with the correlator again (on the
  // 3-D bed about 45 % of the frames are valid, 66 % of the forward legs').
  std::size_t valid = 0, sfm_valid = 0;
  for (const auto& o : outputs) {
    valid += o.report.valid ? 1 : 0;
    sfm_valid += o.sfm.valid ? 1 : 0;
  }
  EXPECT_GT(valid, outputs.size() / 3);
  // The SfM module ran on the counted frames too (the default config enables it).
  EXPECT_GT(sfm_valid, outputs.size() / 2);
  // Every cycle handed its frames over; the listener thread of this test may fall behind a
  // loop that runs as fast as it can on a loaded machine, and then frames are dropped and
  // counted (never lost silently).
  const auto& cs = h.can->status();
  EXPECT_EQ(cs.frames_sent + cs.frames_dropped + cs.pending, 1400u * kCanMessageCount);
  EXPECT_GT(cs.frames_sent, 1400u * kCanMessageCount * 9 / 10);
#endif
}

TEST(NavigationLoop, StalledCameraMakesTheOutputInvalidWithinAPeriodPlusTimeoutAndRecovers) {
  ASSERT_FALSE(renderedFrames().empty());
  RenderedCamera::Script script;
  script.frames = 120;
  script.paced = true;
  script.stall_after = 60;
  script.stall_for_ns = 500'000'000;
  Harness h(script, false, true);
  const auto outputs = h.run();
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  const auto cycles = h.listener->cycles();
  // A live camera: under load the loop may miss frames (dropped, counted), never block.
  ASSERT_GE(outputs.size(), 60u);

  auto decoder = CanDecoder::create(0);
  ASSERT_TRUE(decoder.has_value());
  std::int64_t last_valid_rx = 0, first_stalled_rx = 0;
  std::size_t stalled = 0, valid_after = 0;
  for (const auto& c : cycles) {
    auto d = decoder->decode(c.frames, c.rx_ns);
    ASSERT_TRUE(d.has_value()) << d.error().message;
    const bool is_stalled = (d->report.degraded_reasons & degraded_camera_stalled) != 0;
    if (is_stalled) {
      EXPECT_FALSE(d->report.valid);
      EXPECT_FALSE(d->position_valid);
      if (!first_stalled_rx) first_stalled_rx = c.rx_ns;
      ++stalled;
    } else if (!first_stalled_rx && d->report.valid) {
      last_valid_rx = c.rx_ns;
    } else if (first_stalled_rx && d->report.valid) {
      ++valid_after;
    }
  }
  ASSERT_GT(last_valid_rx, 0);
  ASSERT_GT(first_stalled_rx, 0) << "no stall report";
  const double gap_ms = static_cast<double>(first_stalled_rx - last_valid_rx) * 1e-6;
  // One period + the 100 ms timeout after the last frame, not before it, and not much later
  // (the margin is for this shared machine's scheduling, not a performance target).
  EXPECT_GE(gap_ms, 100.0);
  EXPECT_LE(gap_ms, 116.7 + 250.0);
  std::printf("last valid -> first stall report: %.1f ms (period + timeout: 116.7 ms)\n", gap_ms);
  // While stalled the not-valid report goes out once per period: ~ (500 - 117) / 16.7 = 23 on
  // an idle machine; fewer when other processes delay the loop's wake-ups.
  EXPECT_GE(stalled, 5u);
  EXPECT_GT(valid_after, 10u) << "the output did not become valid again after the stall";
}

TEST(NavigationLoop, LostCameraIsFailedThenReconnected) {
  ASSERT_FALSE(renderedFrames().empty());
  RenderedCamera::Script script;
  script.frames = 90;
  script.paced = true;
  script.lost_after = 40;
  Harness h(script, false, false);
  const auto outputs = h.run();
  bool failed_seen = false;
  for (const auto& o : outputs)
    if (o.report.state == HealthState::failed) {
      failed_seen = true;
      EXPECT_FALSE(o.report.valid);
    }
  EXPECT_TRUE(failed_seen) << "no report in state failed while the camera was lost";
  EXPECT_EQ(h.source->starts(), 2);
  EXPECT_EQ(h.camera->counters().camera.reconnects, 1u);
  ASSERT_FALSE(outputs.empty());
  EXPECT_NE(outputs.back().report.state, HealthState::failed);
}

// Fixes from the tag thread, made slow by a seeded random delay per frame: the outputs must
// not depend on it.
class DelayedFixes final : public pipeline::TagFixEstimator {
 public:
  explicit DelayedFixes(std::uint32_t seed) : state_(seed) {}
  std::size_t estimate(const CameraFrame& frame, std::span<fusion::PositionFix> out) override {
    state_ = state_ * 1664525u + 1013904223u;
    std::this_thread::sleep_for(std::chrono::microseconds(state_ % 4000));
    if (frame.meta.sequence % 10 != 0 || out.empty()) return 0;
    // The true position of a 40 km/h run, 1000 m of chainage ahead, 5 cm sigma.
    const double t = static_cast<double>(frame.meta.capture_ns - t0_) * 1e-9;
    out[0] = fusion::PositionFix{frame.meta.capture_ns, 1000.0 + 40.0 / 3.6 * t, 0.05 * 0.05,
                                 static_cast<std::int32_t>(frame.meta.sequence)};
    return 1;
  }
  std::int64_t t0_ = 0;

 private:
  std::uint32_t state_;
};

std::vector<NavigationStep::Output> runWithTags(std::uint32_t seed) {
  RenderedCamera::Script script;
  script.frames = 100;  // forwards only
  Harness h(script, true, false);
  // The tag camera: the same rendered frames at the same capture times.
  RenderedCamera::Script tag_script;
  tag_script.frames = 100;
  CameraAcquisition tag_camera("cameras.tags", std::make_unique<RenderedCamera>(tag_script),
                               h.config.track, pipeline::ThreadSettings{"test-tags", 0, -1}, true);
  DelayedFixes estimator(seed);
  estimator.t0_ = renderedFrames().front().t_ns;
  pipeline::TagWorker tags(tag_camera.channel(), estimator, {"test-tagw", 0, -1});
  tag_camera.start();
  tags.start();
  auto out = h.run(nullptr, &tags);
  tags.stop();
  tag_camera.stop();
  EXPECT_EQ(tags.fixDrops(), 0u);
  return out;
}

TEST(NavigationLoop, OutputsAreBitIdenticalWhateverTheTagThreadsTiming) {
  ASSERT_FALSE(renderedFrames().empty());
  const auto a = runWithTags(1);
  const auto b = runWithTags(2);
  ASSERT_EQ(a.size(), 100u);
  ASSERT_EQ(a.size(), b.size());
  bool absolute = false;
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].frames, b[i].frames) << "CAN frames differ at frame " << i;
    EXPECT_EQ(std::memcmp(&a[i].report, &b[i].report, sizeof a[i].report), 0) << "frame " << i;
    absolute = absolute || a[i].report.chainage_absolute;
  }
  EXPECT_TRUE(absolute) << "the tag fixes never reached the fusion";
  EXPECT_NEAR(a.back().report.s_m, 1000.0 + 40.0 / 3.6 * 99 / 60.0, 0.2);
}

}  // namespace
}  // namespace trainmouse
