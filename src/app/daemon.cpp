#include "app/daemon.hpp"

#include <fmt/format.h>
#include <sys/resource.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <memory>
#include <sstream>
#include <thread>

#include "app/camera_sources.hpp"
#include "app/replay.hpp"
#include "app/tag_fixes.hpp"
#include "camera/replay/sequence_source.hpp"
#include "camera/sim/simulated_camera.hpp"
#include "can/socketcan/socketcan_transmitter.hpp"
#include "core/image_buffer_recycler.hpp"
#include "core/logging.hpp"
#include "core/monotonic_clock.hpp"
#include "output/candump_log.hpp"
#include "pipeline/camera_acquisition.hpp"
#include "pipeline/navigation_loop.hpp"
#include "pipeline/realtime.hpp"
#include "pipeline/trigger_generator.hpp"
#include "recording/recording_reader.hpp"
#include "recording/recording_tap.hpp"

namespace trainmouse::app {

namespace {

constexpr int kExitOk = 0;
constexpr int kExitFailed = 1;
constexpr int kExitBadInput = 2;

const char* stateName(HealthState s) {
  switch (s) {
    case HealthState::starting:
      return "starting";
    case HealthState::running:
      return "running";
    case HealthState::degraded:
      return "degraded";
    case HealthState::failed:
      return "failed";
  }
  return "unknown";
}

std::string reasonsText(std::uint16_t reasons) {
  static constexpr std::pair<std::uint16_t, const char*> kNames[] = {
      {degraded_correlator_missing, "correlator missing"},
      {degraded_correlator_rejected, "correlator rejected"},
      {degraded_sfm_missing, "sfm missing"},
      {degraded_sfm_rejected, "sfm rejected"},
      {degraded_tag_fix_rejected, "tag fix rejected"},
      {degraded_no_absolute_fix, "no absolute fix"},
      {degraded_bounds_too_wide, "bounds too wide"},
      {degraded_camera_drops, "camera drops"},
      {degraded_deadline_miss, "deadline miss"},
      {degraded_can_tx, "CAN tx"},
      {degraded_value_out_of_range, "value out of range"},
      {degraded_camera_stalled, "camera stalled"},
      {degraded_no_realtime, "no real-time"},
      {degraded_tag_camera, "tag camera"}};
  std::string out;
  for (const auto& [bit, name] : kNames)
    if (reasons & bit) out += out.empty() ? name : fmt::format(", {}", name);
  return out;
}

// The CSV rows and CAN log of a run, written off the loop's thread.
class RecordWriter {
 public:
  RecordWriter(pipeline::OutputQueue& queue, std::FILE* csv, std::optional<CandumpWriter> can)
      : queue_(queue), csv_(csv), can_(std::move(can)) {
    thread_ = std::jthread([this](const std::stop_token& st) { run(st); });
  }
  // Drains what is queued, then stops.
  std::optional<std::string> finish() {
    thread_.request_stop();
    thread_.join();
    if (csv_ && std::fclose(csv_) != 0 && !error_) error_ = "CSV output: close failed";
    csv_ = nullptr;
    if (can_)
      if (auto r = can_->close(); !r && !error_) error_ = r.error().message;
    return error_;
  }
  ~RecordWriter() {
    if (thread_.joinable()) finish();
  }

 private:
  void run(const std::stop_token& stop) {
    while (true) {
      const auto* out = queue_.front();
      if (!out) {
        if (stop.stop_requested()) return;
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
        continue;
      }
      if (csv_ && !error_) {
        const std::string row = replayCsvRow(*out) + "\n";
        if (std::fwrite(row.data(), 1, row.size(), csv_) != row.size())
          error_ = "CSV output: write failed";
      }
      if (can_ && !error_)
        for (const CanFrame& f : out->frames)
          if (auto r = can_->write(f, out->report.t_ns); !r) error_ = r.error().message;
      queue_.release();
    }
  }

  pipeline::OutputQueue& queue_;
  std::FILE* csv_;
  std::optional<CandumpWriter> can_;
  std::optional<std::string> error_;
  std::jthread thread_;
};

// The recorder of --record: the calibration and config in force, a lane per camera that runs.
Expected<std::shared_ptr<recording::RecordingWriter>> makeRecorder(const Config& config,
                                                                   const RunOptions& o) {
  recording::RecorderSetup setup;
  setup.calibration.track_gauge_m = config.track_gauge_m;
  setup.calibration.track = config.track.model;
  std::optional<PixelFormat> storage;
  if (!o.record_storage.empty()) {
    storage = parsePixelFormat(o.record_storage);
    if (!storage || !recording::isStorageFormat(*storage))
      return fail(
          fmt::format("storage '{}' is not mono8, mono16, mono10p or mono12p", o.record_storage));
  }
  setup.cameras.push_back({recording::RecordCamera::track, config.track.model.width,
                           config.track.model.height, config.track.model.bit_depth, storage,
                           o.record_slots});
  if (config.tags.enabled && config.tag_detector.enabled) {
    setup.calibration.tags = config.tags.model;
    setup.cameras.push_back({recording::RecordCamera::tags, config.tags.model.width,
                             config.tags.model.height, config.tags.model.bit_depth, storage,
                             o.record_slots});
  }
  setup.config_name = o.config_file.string();
  std::ifstream in(o.config_file, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  if (!in) return fail(fmt::format("{}: cannot read the config to record it", setup.config_name));
  setup.config_text = text.str();
  auto w = recording::RecordingWriter::create(o.record, setup);
  if (!w) return std::unexpected(w.error());
  return std::shared_ptr<recording::RecordingWriter>(std::move(*w));
}

// The tag map a recording carries (tagmap.csv attachment), if any.
Expected<std::vector<TagMapEntry>> recordedTagMap(const recording::RecordingReader& r) {
  for (const auto& a : r.attachments()) {
    if (a.name != "tagmap.csv") continue;
    // readTagMap() reads files: give it the attachment as one.
    char tmpl[] = "/tmp/trainmouse-tagmap-XXXXXX";
    const int fd = mkstemp(tmpl);
    if (fd < 0) return fail(fmt::format("{}: tagmap.csv: no temporary file", r.name()));
    const bool ok =
        ::write(fd, a.bytes.data(), a.bytes.size()) == static_cast<ssize_t>(a.bytes.size());
    ::close(fd);
    auto map = ok ? readTagMap(tmpl) : fail("write failed");
    std::filesystem::remove(tmpl);
    if (!map)
      return fail(fmt::format("{}: byte {}: tagmap.csv attachment: {}", r.name(), a.offset,
                              map.error().message));
    return std::move(*map);
  }
  return std::vector<TagMapEntry>{};
}

void notify(const std::string& message) {
  // Returns 0 without NOTIFY_SOCKET: not run by systemd.
  if (const int r = sd_notify(0, message.c_str()); r < 0)
    logger("app")->warn("sd_notify({}): {}", message, systemErrorText(-r));
}

}  // namespace

int runDaemon(Config config, const RunOptions& o) {
  auto log = logger("app");
  // Signals go to the main thread only: block them before any thread starts.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  if (!o.replay.empty()) {
    config.track.driver = "replay";
    config.track.device = o.replay.string();
    config.tags.driver = "replay";
    config.tags.device = o.replay.string();
  }
  if (o.rate) {
    config.track.replay_rate = *o.rate;
    config.tags.replay_rate = *o.rate;
  }
  const bool deterministic = (config.track.driver == "replay" || config.track.driver == "sim") &&
                             config.track.replay_rate == 0.0;

  if (config.track.driver == "replay") {
    if (auto r = checkReplayDirectory(config.track.device, "cameras.track"); !r) {
      std::fprintf(stderr, "trainmouse run: %s\n", r.error().message.c_str());
      return kExitBadInput;
    }
  }
  std::optional<recording::RecordingReader> recorded;  // replaying a recording
  if (config.track.driver == "replay" && isRecordingDirectory(config.track.device)) {
    auto reader = recording::RecordingReader::open(config.track.device);
    if (!reader) {
      std::fprintf(stderr, "trainmouse run: cameras.track.device: %s\n",
                   reader.error().message.c_str());
      return kExitBadInput;
    }
    if (!reader->calibration()) {
      std::fprintf(stderr, "trainmouse run: %s: no calibration record\n", reader->name().c_str());
      return kExitBadInput;
    }
    const auto mismatches =
        calibrationMismatches(*reader->calibration(), reader->name() + " (calibration)", config);
    if (!mismatches.empty()) {
      for (const auto& m : mismatches) std::fprintf(stderr, "trainmouse run: %s\n", m.c_str());
      return kExitBadInput;
    }
    recorded.emplace(std::move(*reader));
  } else if (config.track.driver == "replay") {
    auto reader = SequenceReader::open(config.track.device);
    if (!reader) {
      std::fprintf(stderr, "trainmouse run: cameras.track.device: %s\n",
                   reader.error().message.c_str());
      return kExitBadInput;
    }
    const auto mismatches = calibrationMismatches(
        reader->info(), (std::filesystem::path(config.track.device) / "sequence.yaml").string(),
        config);
    if (!mismatches.empty()) {
      for (const auto& m : mismatches) std::fprintf(stderr, "trainmouse run: %s\n", m.c_str());
      return kExitBadInput;
    }
  }

  // The loop's OpenCV calls run on the loop's own thread (worker threads would not have its
  // priority), and reuse their temporaries instead of allocating per frame.
  cv::setNumThreads(1);
  ImageBufferRecycler::installAsDefault();

  std::vector<std::string> realtime_problems;
  if (config.realtime.lock_memory)
    if (auto p = pipeline::lockProcessMemory(); !p.empty()) realtime_problems.push_back(p);

  auto track_source = makeCameraSource(config, config.track, "cameras.track");
  if (!track_source) {
    std::fprintf(stderr, "trainmouse run: %s\n", track_source.error().message.c_str());
    return kExitBadInput;
  }
  auto step = pipeline::NavigationStep::create(config);
  if (!step) {
    std::fprintf(stderr, "trainmouse run: %s\n", step.error().message.c_str());
    return kExitBadInput;
  }

  std::unique_ptr<SocketCanTransmitter> can;
  if (config.can.enabled) {
    auto c = SocketCanTransmitter::open(config.can.interface, socketCanOptions(config.can));
    if (!c) {
      std::fprintf(stderr, "trainmouse run: can.interface: %s\n", c.error().message.c_str());
      return kExitBadInput;
    }
    can = std::move(*c);
  }
  auto io = makeDigitalIo(config);
  if (!io) {
    std::fprintf(stderr, "trainmouse run: %s\n", io.error().message.c_str());
    return kExitBadInput;
  }

  // --record: created before the CAN log, which goes into its directory.
  std::shared_ptr<recording::RecordingWriter> recorder;
  recording::RecordingTap* track_tap = nullptr;  // observers: the acquisitions own the taps
  std::filesystem::path can_log_path = o.can_log;
  if (!o.record.empty()) {
    auto r = makeRecorder(config, o);
    if (!r) {
      std::fprintf(stderr, "trainmouse run: --record: %s\n", r.error().message.c_str());
      return kExitBadInput;
    }
    recorder = std::move(*r);
    auto tap = std::make_unique<recording::RecordingTap>(std::move(*track_source), recorder,
                                                         recording::RecordCamera::track);
    track_tap = tap.get();
    *track_source = std::move(tap);
    if (can_log_path.empty()) can_log_path = o.record / recording::kCanLogFile;
  }

  std::FILE* csv = nullptr;
  if (!o.output.empty()) {
    csv = std::fopen(o.output.c_str(), "wb");
    if (!csv) {
      std::fprintf(stderr, "trainmouse run: %s: cannot be created: %s\n", o.output.c_str(),
                   systemErrorText(errno).c_str());
      return kExitBadInput;
    }
    const std::string header = replayCsvHeader() + "\n";
    std::fwrite(header.data(), 1, header.size(), csv);
  }
  std::optional<CandumpWriter> can_log;
  if (!can_log_path.empty()) {
    auto w = CandumpWriter::open(can_log_path, config.can.interface);
    if (!w) {
      if (csv) std::fclose(csv);
      std::fprintf(stderr, "trainmouse run: %s\n", w.error().message.c_str());
      return kExitBadInput;
    }
    can_log.emplace(std::move(*w));
  }
  std::optional<pipeline::OutputQueue> records;
  std::optional<RecordWriter> writer;
  if (csv || can_log) {
    records.emplace(256);
    writer.emplace(*records, csv, std::move(can_log));
  }

  const auto& rt = config.realtime;
  pipeline::CameraAcquisition track(
      "cameras.track", std::move(*track_source), config.track,
      pipeline::ThreadSettings{"tm-cam-track", rt.acquisition_priority, rt.acquisition_cpu},
      deterministic);
  if (track_tap) track_tap->setDropTarget(&track.channel().scratch());

  const double period_s = 1.0 / config.track.rate_hz;
  pipeline::LoopOptions lo;
  lo.frame_period_ns = static_cast<std::int64_t>(std::llround(period_s * 1e9));
  lo.stall_timeout_ns =
      static_cast<std::int64_t>(std::llround(config.track.stall_timeout_ms * 1e6));
  lo.deadline_ns =
      rt.deadline_ms > 0.0 ? static_cast<std::int64_t>(rt.deadline_ms * 1e6) : lo.frame_period_ns;
  lo.deterministic = deterministic;
  lo.realtime_degraded = !realtime_problems.empty();
  lo.max_frames = o.max_frames;
  lo.bit_depth = config.track.model.bit_depth;
  lo.illuminator_on_below = config.gpio.illuminator_on_below;
  lo.illuminator_off_above = config.gpio.illuminator_off_above;
  if (deterministic) {
    // A replay as fast as it goes never meets a wall-clock deadline; do not pretend to check.
    lo.stall_timeout_ns = 3'600'000'000'000;
  }

  pipeline::LoopOutputs outputs;
  outputs.can = can.get();
  outputs.io = io->get();
  outputs.records = records ? &*records : nullptr;

  // The tag camera, its acquisition thread and the tag thread (fixes back to the loop).
  std::unique_ptr<TagFixSource> tag_fixes;
  std::optional<pipeline::CameraAcquisition> tag_camera;
  std::optional<pipeline::TagWorker> tag_worker;
  if (config.tags.enabled && config.tag_detector.enabled) {
    // A broken map is refused at start-up, whether or not the tag camera comes up.
    if (!config.tag_detector.map_file.empty())
      if (auto m = tags::TagMap::load(config.tag_detector.map_file); !m) {
        std::fprintf(stderr, "trainmouse run: tags.map_file: %s\n", m.error().message.c_str());
        return kExitBadInput;
      }
    std::filesystem::path sequence_map;
    bool sequence_has_tags = true;
    std::vector<TagMapEntry> recorded_map;
    if (config.tags.driver == "replay" && recorded) {
      sequence_has_tags = !recorded->frames(recording::RecordCamera::tags).empty();
      auto m = recordedTagMap(*recorded);
      if (!m) {
        std::fprintf(stderr, "trainmouse run: %s\n", m.error().message.c_str());
        return kExitBadInput;
      }
      recorded_map = std::move(*m);
    } else if (config.tags.driver == "replay") {
      const std::filesystem::path dir = config.tags.device;
      if (std::filesystem::exists(dir / "tagmap.csv")) sequence_map = dir / "tagmap.csv";
      sequence_has_tags = std::filesystem::exists(dir / "tags" / "frames.csv");
    }
    if (!sequence_has_tags) {
      log->info("tag camera not started: the sequence {} has no tag frames", config.tags.device);
    } else if (auto source = makeCameraSource(config, config.tags, "cameras.tags"); !source) {
      log->warn("tag camera not started: {}", source.error().message);
    } else {
      // The simulated tag camera knows where its tags are: that is the map unless one is set.
      std::vector<TagMapEntry> sim_map;
      if (const auto* simulated = dynamic_cast<const sim::SimulatedTagCamera*>(source->get()))
        sim_map = simulated->tagMap();
      if (!recorded_map.empty()) sim_map = std::move(recorded_map);
      recording::RecordingTap* tag_tap = nullptr;
      if (recorder) {
        auto tap = std::make_unique<recording::RecordingTap>(std::move(*source), recorder,
                                                             recording::RecordCamera::tags);
        tag_tap = tap.get();
        *source = std::move(tap);
      }
      auto localiser = makeTagLocaliser(config, sequence_map, sim_map);
      if (!localiser) {
        std::fprintf(stderr, "trainmouse run: %s\n", localiser.error().message.c_str());
        return kExitBadInput;
      }
      if ((*localiser)->map().empty())
        log->warn("tags: no tag map (tags.map_file): tags are detected but give no fix");
      tag_fixes =
          std::make_unique<TagFixSource>(std::move(*localiser), config.tags.model.bit_depth);
      tag_camera.emplace(
          "cameras.tags", std::move(*source), config.tags,
          pipeline::ThreadSettings{"tm-cam-tags", rt.acquisition_priority, rt.acquisition_cpu},
          deterministic);
      if (tag_tap) tag_tap->setDropTarget(&tag_camera->channel().scratch());
      tag_worker.emplace(tag_camera->channel(), *tag_fixes,
                         pipeline::ThreadSettings{"tm-tags", rt.tag_priority, rt.tag_cpu});
      outputs.tag_camera = &*tag_camera;
      outputs.tags = &*tag_worker;
    }
  }

  std::optional<pipeline::TriggerGenerator> trigger;
  if (config.track.trigger == "hardware") {
    if (!*io || !(*io)->hasTrigger()) {
      std::fprintf(stderr,
                   "trainmouse run: cameras.track.trigger: hardware needs gpio.enabled and "
                   "gpio.trigger_line\n");
      return kExitBadInput;
    }
    trigger.emplace(
        **io, lo.frame_period_ns, static_cast<std::int64_t>(config.gpio.trigger_pulse_us * 1e3),
        pipeline::ThreadSettings{"tm-trigger", rt.acquisition_priority, rt.acquisition_cpu});
  }

  std::atomic<bool> stop{false};
  std::atomic<bool> loop_done{false};
  std::atomic<bool> loop_realtime_ok{true};
  std::optional<pipeline::NavigationLoop> loop;
  loop.emplace(*step, track, outputs, lo);
  if (tag_camera && tag_worker) {
    tag_camera->start();
    tag_worker->start();
  }
  track.start();
  if (trigger) trigger->start();
  std::jthread loop_thread([&] {
    const std::string p = pipeline::applyToCurrentThread(
        pipeline::ThreadSettings{"tm-loop", rt.loop_priority, rt.loop_cpu});
    if (!p.empty()) {
      loop_realtime_ok.store(false);
      loop->setRealtimeDegraded();
      log->warn("loop: running without the configured real-time settings: {}", p);
    }
    loop->run(stop);
    loop_done.store(true);
  });

  for (const auto& p : realtime_problems) log->warn("{}", p);
  log->info("running: track camera {}{}{}", track.sourceName(),
            can ? fmt::format(", CAN on {}", config.can.interface) : std::string(),
            deterministic ? ", deterministic replay (as fast as the loop goes)" : "");
  notify("READY=1");

  std::uint64_t watchdog_usec = 0;
  const bool watchdog = sd_watchdog_enabled(0, &watchdog_usec) > 0 && watchdog_usec > 0;
  const std::int64_t watchdog_ping_ns =
      watchdog ? static_cast<std::int64_t>(watchdog_usec) * 1000 / 2 : 0;
  std::int64_t last_ping_ns = monotonicNs();
  std::uint64_t last_heartbeat = 0;
  std::int64_t last_status_ns = 0;
  HealthState last_state = HealthState::starting;
  std::uint16_t last_reasons = 0;
  bool last_valid = false;
  const std::int64_t start_ns = monotonicNs();
  int exit_code = kExitOk;
  bool realtime_noted = false;

  while (!loop_done.load()) {
    timespec wait{0, 20'000'000};
    siginfo_t info{};
    const int sig = sigtimedwait(&signals, &info, &wait);
    if (sig == SIGTERM || sig == SIGINT) {
      log->info("{}: stopping", sig == SIGTERM ? "SIGTERM" : "SIGINT");
      break;
    }
    if (sig == SIGHUP) {
      auto fresh = loadConfig(o.config_file);
      if (!fresh) {
        log->error("SIGHUP: config not reloaded: {}", fresh.error().message);
      } else if (auto r = configureLogging(fresh->logging, o.log_level); !r) {
        log->error("SIGHUP: logging: {}", r.error().message);
      } else {
        log->info(
            "SIGHUP: {} re-read; logging levels applied, every other setting takes effect "
            "at the next start",
            o.config_file.string());
      }
    }
    const std::int64_t now = monotonicNs();
    const pipeline::LoopSnapshot snap = loop->snapshot();
    if (!realtime_noted && snap.iterations > 0) {
      realtime_noted = true;
      if (!loop_realtime_ok.load() || !track.realtimeApplied() || !realtime_problems.empty()) {
        loop->setRealtimeDegraded();
        log->warn("degraded: no real-time (see the warnings above)");
      }
    }
    if (watchdog && snap.iterations != last_heartbeat && now - last_ping_ns >= watchdog_ping_ns) {
      // Only a loop that moves keeps the watchdog quiet: a stuck loop gets the daemon restarted.
      notify("WATCHDOG=1");
      last_ping_ns = now;
      last_heartbeat = snap.iterations;
    }
    if (snap.state != last_state || snap.reasons != last_reasons || snap.valid != last_valid) {
      const std::string reasons = reasonsText(snap.reasons);
      log->info("state {}{}{}, output {}", stateName(snap.state), reasons.empty() ? "" : ": ",
                reasons, snap.valid ? "valid" : "not valid");
      last_state = snap.state;
      last_reasons = snap.reasons;
      last_valid = snap.valid;
    }
    if (now - last_status_ns >= 1'000'000'000) {
      last_status_ns = now;
      const auto c = track.counters();
      notify(fmt::format(
          "STATUS={} {}: s {:.1f} m, v {:.1f} km/h, frames {}, drops {}, "
          "incomplete {}, misses {}, camera {}",
          stateName(snap.state), snap.valid ? "valid" : "not valid", snap.s_m, snap.v_mps * 3.6,
          snap.frames, c.camera.dropped + c.pool_drops, c.camera.incomplete, snap.deadline_misses,
          pipeline::cameraLinkName(track.link())));
    }
    if (o.duration_s > 0.0 && static_cast<double>(now - start_ns) * 1e-9 >= o.duration_s) break;
  }
  notify("STOPPING=1");
  stop.store(true);
  if (trigger) {
    trigger->stop();
    log->info("trigger: {} pulses on gpio line {}, {} overruns", trigger->pulses(),
              config.gpio.trigger.describe(), trigger->overruns());
  }
  track.stop();
  if (tag_camera) tag_camera->stop();
  if (tag_worker) tag_worker->stop();
  loop_thread.join();
  if (io && *io) (*io)->releaseSafe();
  if (recorder) {
    if (auto r = recorder->finish(); !r) {
      log->error("--record: {}", r.error().message);
      exit_code = kExitFailed;
    }
    for (const auto cam : {recording::RecordCamera::track, recording::RecordCamera::tags}) {
      const auto c = recorder->counters(cam);
      if (c.submitted > 0 || cam == recording::RecordCamera::track)
        log->info("recorded {} camera: {} frames offered, {} written, {} dropped (disk behind)",
                  recording::cameraName(cam), c.submitted, c.written, c.dropped);
    }
  }
  if (writer)
    if (auto e = writer->finish()) {
      log->error("{}", *e);
      exit_code = kExitFailed;
    }
  const double wall = static_cast<double>(monotonicNs() - start_ns) * 1e-9;
  if (!config.fusion.calibration_file.empty()) {
    // What this run learned of the scale, for the next run (docs/calibration-file.md).
    auto w = writeLearnedScale(config, *step, config.fusion.calibration_file,
                               std::abs(step->fusion().filter().x()(fusion::kS)));
    if (w)
      log->info("{}", *w);
    else
      log->info("{}", w.error().message);
  }

  if (o.summary) {
    const pipeline::LoopSnapshot snap = loop->snapshot();
    const auto c = track.counters();
    rusage ru{};
    getrusage(RUSAGE_SELF, &ru);
    const double cpu = static_cast<double>(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) +
                       static_cast<double>(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec) * 1e-6;
    const auto& lat = loop->latency();
    const auto& proc = loop->processTime();
    std::printf(
        "frames processed: %llu\nstall reports: %llu\ncamera frames: %llu, dropped %llu, "
        "incomplete %llu, pool drops %llu, reconnects %llu\ndeadline misses: %llu\n"
        "latency frame -> CAN (ms): median %.3f, p99 %.3f, max %.3f\n"
        "process time (ms): median %.3f, p99 %.3f, max %.3f\n"
        "cpu: %.2f s in %.2f s wall (%.0f %%)\nmax rss: %ld MiB\nfinal state: %s, output %s\n",
        static_cast<unsigned long long>(snap.frames),
        static_cast<unsigned long long>(snap.stall_reports),
        static_cast<unsigned long long>(c.camera.frames),
        static_cast<unsigned long long>(c.camera.dropped),
        static_cast<unsigned long long>(c.camera.incomplete),
        static_cast<unsigned long long>(c.pool_drops),
        static_cast<unsigned long long>(c.camera.reconnects),
        static_cast<unsigned long long>(snap.deadline_misses),
        static_cast<double>(lat.quantileNs(0.5)) * 1e-6,
        static_cast<double>(lat.quantileNs(0.99)) * 1e-6, static_cast<double>(lat.maxNs()) * 1e-6,
        static_cast<double>(proc.quantileNs(0.5)) * 1e-6,
        static_cast<double>(proc.quantileNs(0.99)) * 1e-6, static_cast<double>(proc.maxNs()) * 1e-6,
        cpu, wall, wall > 0 ? 100.0 * cpu / wall : 0.0, ru.ru_maxrss / 1024, stateName(snap.state),
        snap.valid ? "valid" : "not valid");
    if (tag_fixes) {
      const auto tc = tag_fixes->counters();
      std::printf(
          "tag frames: %llu, detections %llu, fixes %llu, not in the map %llu, "
          "rejected %llu\n",
          static_cast<unsigned long long>(tc.frames),
          static_cast<unsigned long long>(tc.detections), static_cast<unsigned long long>(tc.fixes),
          static_cast<unsigned long long>(tc.unknown_tags),
          static_cast<unsigned long long>(tc.rejected));
    }
    std::fflush(stdout);
  }
  return exit_code;
}

}  // namespace trainmouse::app
