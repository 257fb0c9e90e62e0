#include "camera/sim/simulated_camera.hpp"

#include <fmt/format.h>

#include <cmath>
#include <ctime>
#include <utility>

#include "core/monotonic_clock.hpp"

namespace trainmouse::sim {

PacedSimulation::PacedSimulation(std::string name, double rate, double exposure_us)
    : name_(std::move(name)), rate_(rate), exposure_us_(exposure_us) {}

Expected<void> PacedSimulation::start() {
  if (!started_) {
    started_ = true;
    next_ = firstFrame();
    start_host_ns_ = monotonicNs();
    first_t_ns_ = captureTimeNs(next_);
  }
  return {};
}

GrabResult PacedSimulation::grab(CameraFrame& into, std::int64_t timeout_ns) {
  while (next_ < frameSlots() && dropped(next_)) {
    ++next_;
    ++counters_.dropped;
  }
  if (next_ >= frameSlots()) return GrabResult::end_of_stream;
  const std::int64_t t_ns = captureTimeNs(next_);
  if (rate_ > 0.0) {
    const auto due =
        start_host_ns_ +
        static_cast<std::int64_t>(std::llround(static_cast<double>(t_ns - first_t_ns_) / rate_));
    if (due - monotonicNs() > timeout_ns) {
      timespec ts{timeout_ns / 1'000'000'000, timeout_ns % 1'000'000'000};
      nanosleep(&ts, nullptr);
      ++counters_.timeouts;
      return GrabResult::timeout;
    }
  }
  render(next_, into.image);
  into.meta.sequence = next_;
  into.meta.capture_ns = t_ns;
  into.meta.host_ns = monotonicNs();
  into.meta.exposure_us = exposure_us_;
  into.meta.gain_db = 0.0;
  into.meta.format = into.image.depth() == CV_8U ? PixelFormat::mono8 : PixelFormat::mono16;
  into.meta.capture_clock_monotonic = false;
  ++next_;
  ++counters_.frames;
  return GrabResult::frame;
}

Expected<std::unique_ptr<SimulatedCamera>> SimulatedCamera::create(const Config& config,
                                                                   const std::string& scenario,
                                                                   double rate,
                                                                   std::uint64_t seed) {
  auto s = builtinScenario(scenario.empty() ? "cruise-80" : scenario);
  if (!s) return fail(fmt::format("cameras.track (sim): device: {}", s.error().message));
  TrackSimulationOptions options;
  options.seed = seed;
  auto sim = TrackSimulation::create(config, *s, options);
  if (!sim) return fail(fmt::format("cameras.track (sim): {}", sim.error().message));
  if (!(rate >= 0.0)) return fail(fmt::format("cameras.track (sim): rate must be >= 0"));
  return std::unique_ptr<SimulatedCamera>(
      new SimulatedCamera(std::move(*sim), rate, config.track.exposure_us));
}

SimulatedCamera::SimulatedCamera(std::unique_ptr<TrackSimulation> sim, double rate,
                                 double exposure_us)
    : PacedSimulation(fmt::format("sim {}", sim->scenario().name), rate, exposure_us),
      sim_(std::move(sim)) {}

Expected<std::unique_ptr<SimulatedTagCamera>> SimulatedTagCamera::create(
    const Config& config, const std::string& scenario, double rate, std::uint64_t seed) {
  const std::string name = scenario.empty() ? "cruise-80" : scenario;
  auto s = builtinScenario(name);
  if (!s) return fail(fmt::format("cameras.tags (sim): device: {}", s.error().message));
  if (!(rate >= 0.0)) return fail("cameras.tags (sim): rate must be >= 0");
  TagCameraOptions options;
  options.seed = seed;
  auto sim = TagCameraSimulation::create(config, *s, options);
  if (!sim) return fail(fmt::format("cameras.tags (sim): {}", sim.error().message));
  return std::unique_ptr<SimulatedTagCamera>(
      new SimulatedTagCamera(std::move(*sim), name, rate, config.tags.exposure_us));
}

SimulatedTagCamera::SimulatedTagCamera(std::unique_ptr<TagCameraSimulation> sim,
                                       const std::string& scenario, double rate, double exposure_us)
    : PacedSimulation(fmt::format("sim {} (tag camera)", scenario), rate, exposure_us),
      sim_(std::move(sim)) {}

}  // namespace trainmouse::sim
