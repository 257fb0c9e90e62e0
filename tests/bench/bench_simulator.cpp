// Render speed of the simulator: frames per second of the track camera at full size, per
// thread count and per track construction (flush: the planar path; ballasted and slab: the 3-D
// bed), and the cost of the parts (ballast texture, track bed set-up, radiance, sensor, PNG
// writing).
#include <benchmark/benchmark.h>

#include <opencv2/imgcodecs.hpp>

#include "camera/sim/simulator.hpp"
#include "core/config.hpp"

namespace {

using namespace trainmouse;

Config benchConfig(int threads) {
  auto cfg = loadConfig(std::string(TRAINMOUSE_SOURCE_DIR) + "/config/trainmouse.yaml");
  if (!cfg) throw std::runtime_error(cfg.error().message);
  cfg->simulator.threads = threads;
  return *cfg;
}

void BM_ProceduralBallast(benchmark::State& state) {
  for (auto _ : state) {
    cv::Mat t = sim::makeProceduralBallast(1, 1024, 0.002);
    benchmark::DoNotOptimize(t.data);
  }
}
BENCHMARK(BM_ProceduralBallast)->Unit(benchmark::kMillisecond);

void BM_RenderTrackFrame(benchmark::State& state) {
  const Config cfg = benchConfig(static_cast<int>(state.range(0)));
  auto scenario = sim::builtinScenario("cruise-80");
  auto sim = sim::TrackSimulation::create(cfg, *scenario, {});
  cv::Mat image;
  std::int64_t k = 0;
  for (auto _ : state) {
    (*sim)->render(k++, image);
    benchmark::DoNotOptimize(image.data);
  }
  state.counters["frames_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.counters["threads"] = static_cast<double>(state.range(0));
}
BENCHMARK(BM_RenderTrackFrame)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

// cruise-80 from 2 s (past its level crossing) on two threads, the whole run of one construction.
void BM_RenderTrackBed(benchmark::State& state) {
  const Config cfg = benchConfig(2);
  auto scenario = sim::builtinScenario("cruise-80");
  sim::ScenarioOverrides o;
  o.construction = static_cast<sim::Construction>(state.range(0));
  if (!sim::applyOverrides(*scenario, o, cfg.track.rate_hz)) throw std::runtime_error("override");
  auto sim = sim::TrackSimulation::create(cfg, *scenario, {});
  cv::Mat image;
  std::int64_t k = 120;
  for (auto _ : state) {
    (*sim)->render(k++, image);
    benchmark::DoNotOptimize(image.data);
  }
  state.counters["frames_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.SetLabel(sim::constructionName(o.construction.value()));
}
BENCHMARK(BM_RenderTrackBed)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

// What a ballasted bed costs to set up: the relief-shaded texture and the relief's levels.
void BM_TrackBedSetUp(benchmark::State& state) {
  cv::Mat relief;
  const cv::Mat texture = sim::makeProceduralBallast(1, 1024, 0.002, &relief);
  sim::TrackBedParams p;
  p.design.construction = static_cast<sim::Construction>(state.range(0));
  for (auto _ : state) {
    const sim::TrackBed bed(texture, 1, p, relief);
    benchmark::DoNotOptimize(&bed);
  }
}
BENCHMARK(BM_TrackBedSetUp)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

void BM_SensorModel(benchmark::State& state) {
  const Config cfg = benchConfig(1);
  auto scenario = sim::builtinScenario("cruise-80");
  auto sim = sim::TrackSimulation::create(cfg, *scenario, {});
  cv::Mat radiance(cfg.track.model.height, cfg.track.model.width, CV_32FC1, cv::Scalar(0.5));
  cv::Mat image;
  for (auto _ : state) {
    (*sim)->sensor(0, radiance, image);
    benchmark::DoNotOptimize(image.data);
  }
}
BENCHMARK(BM_SensorModel)->Unit(benchmark::kMillisecond);

void BM_WritePng16(benchmark::State& state) {
  const Config cfg = benchConfig(0);
  auto scenario = sim::builtinScenario("cruise-80");
  auto sim = sim::TrackSimulation::create(cfg, *scenario, {});
  cv::Mat image;
  (*sim)->render(0, image);
  std::vector<std::uint8_t> buf;
  for (auto _ : state) {
    cv::imencode(".png", image, buf, {cv::IMWRITE_PNG_COMPRESSION, 1});
    benchmark::DoNotOptimize(buf.data());
  }
  state.counters["bytes"] = static_cast<double>(buf.size());
}
BENCHMARK(BM_WritePng16)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
