#include "app/recording_tools.hpp"

#include <fmt/format.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <optional>
#include <sstream>
#include <vector>

#include "app/camera_sources.hpp"
#include "core/logging.hpp"
#include "core/monotonic_clock.hpp"
#include "core/sequence.hpp"
#include "pipeline/camera_acquisition.hpp"
#include "recording/recording_reader.hpp"
#include "recording/recording_tap.hpp"
#include "recording/recording_writer.hpp"

#ifndef TRAINMOUSE_SCRIPTS_DIR
#define TRAINMOUSE_SCRIPTS_DIR "scripts"
#endif

namespace trainmouse::app {

namespace fs = std::filesystem;
using recording::RecordCamera;

namespace {

constexpr int kExitOk = 0;
constexpr int kExitFailed = 1;
constexpr int kExitBadInput = 2;

Expected<std::string> readText(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  if (!in) return fail(fmt::format("{}: cannot open: {}", p.string(), systemErrorText(errno)));
  std::stringstream s;
  s << in.rdbuf();
  if (in.bad()) return fail(fmt::format("{}: read error", p.string()));
  return s.str();
}

Expected<void> writeText(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(text.data(), static_cast<std::streamsize>(text.size()));
  out.close();
  if (!out) return fail(fmt::format("{}: write failed", p.string()));
  return {};
}

Expected<std::optional<PixelFormat>> parseStorage(const std::string& s) {
  if (s.empty()) return std::optional<PixelFormat>{};
  const auto f = parsePixelFormat(s);
  if (!f || !recording::isStorageFormat(*f))
    return fail(fmt::format("--storage: '{}' is not mono8, mono16, mono10p or mono12p", s));
  return f;
}

// recording -> sequence directory.
int recordingToSequence(const ConvertOptions& o) {
  auto reader = recording::RecordingReader::open(o.in);
  if (!reader) {
    std::fprintf(stderr, "trainmouse convert: %s\n", reader.error().message.c_str());
    return kExitBadInput;
  }
  for (const auto& p : reader->problems())
    std::fprintf(stderr, "trainmouse convert: %s: byte %llu: %s\n", reader->name().c_str(),
                 static_cast<unsigned long long>(p.offset), p.what.c_str());
  if (!reader->endNote().empty())
    std::fprintf(stderr, "trainmouse convert: %s: %s\n", reader->name().c_str(),
                 reader->endNote().c_str());
  const std::optional<SequenceInfo>& calibration = reader->calibration();
  if (!calibration) {
    std::fprintf(stderr, "trainmouse convert: %s: no calibration record\n", reader->name().c_str());
    return kExitBadInput;
  }
  const SequenceInfo& info = *calibration;
  auto writer = SequenceWriter::create(o.out, info);
  if (!writer) {
    std::fprintf(stderr, "trainmouse convert: %s\n", writer.error().message.c_str());
    return kExitBadInput;
  }
  std::size_t written = 0, damaged = 0, skipped = 0;
  cv::Mat image;
  for (const auto cam : {RecordCamera::track, RecordCamera::tags}) {
    for (const auto& f : reader->frames(cam)) {
      if (f.header.status == recording::FrameStatus::loop_dropped && !o.keep_loop_dropped) {
        ++skipped;
        continue;
      }
      if (auto r = reader->readFrame(f, image); !r) {
        std::fprintf(stderr, "trainmouse convert: %s: skipped\n", r.error().message.c_str());
        ++damaged;
        continue;
      }
      FrameEntry e;
      e.frame = f.header.sequence;
      e.t_ns = f.header.capture_ns;
      e.exposure_us = f.header.exposure_us;
      e.gain_db = f.header.gain_db;
      const auto sc = cam == RecordCamera::track ? SequenceCamera::Track : SequenceCamera::Tags;
      if (auto r = writer->writeFrame(sc, e, image); !r) {
        std::fprintf(stderr, "trainmouse convert: %s\n", r.error().message.c_str());
        return kExitFailed;
      }
      ++written;
    }
  }
  if (auto r = writer->close(); !r) {
    std::fprintf(stderr, "trainmouse convert: %s\n", r.error().message.c_str());
    return kExitFailed;
  }
  // Files carried along, the config in force and the CAN log, next to the sequence's own.
  for (const auto& a : reader->attachments())
    if (auto r = writeText(o.out / a.name, a.bytes); !r) {
      std::fprintf(stderr, "trainmouse convert: %s\n", r.error().message.c_str());
      return kExitFailed;
    }
  if (!reader->configText().empty())
    if (auto r = writeText(o.out / "recorded-config.yaml", reader->configText()); !r) {
      std::fprintf(stderr, "trainmouse convert: %s\n", r.error().message.c_str());
      return kExitFailed;
    }
  std::error_code ec;
  if (fs::is_directory(o.in, ec) && fs::exists(o.in / recording::kCanLogFile, ec))
    fs::copy_file(o.in / recording::kCanLogFile, o.out / recording::kCanLogFile, ec);
  std::printf(
      "%s -> %s: %zu frames written, %zu damaged (skipped), %zu dropped by the live "
      "loop (%s)\n",
      reader->name().c_str(), o.out.c_str(), written, damaged, skipped,
      o.keep_loop_dropped ? "kept" : "left out");
  // Damage or a cut (frames lost) is a finding, though every good frame was converted.
  return damaged > 0 || !reader->problems().empty() || !reader->endNote().empty() ? kExitFailed
                                                                                  : kExitOk;
}

// sequence directory -> recording.
int sequenceToRecording(const Config& config, const ConvertOptions& o) {
  auto reader = SequenceReader::open(o.in);
  if (!reader) {
    std::fprintf(stderr, "trainmouse convert: %s\n", reader.error().message.c_str());
    return kExitBadInput;
  }
  auto storage = parseStorage(o.storage);
  if (!storage) {
    std::fprintf(stderr, "trainmouse convert: %s\n", storage.error().message.c_str());
    return kExitBadInput;
  }
  const SequenceInfo& info = reader->info();
  auto stream = recording::StreamWriter::create(o.out);
  if (!stream) {
    std::fprintf(stderr, "trainmouse convert: %s\n", stream.error().message.c_str());
    return kExitBadInput;
  }
  auto config_text = readText(o.config_file);
  if (!config_text) {
    std::fprintf(stderr, "trainmouse convert: %s\n", config_text.error().message.c_str());
    return kExitBadInput;
  }
  auto check = [](const Expected<void>& r) {
    if (!r) std::fprintf(stderr, "trainmouse convert: %s\n", r.error().message.c_str());
    return r.has_value();
  };
  if (!check(stream->writeConfig(o.config_file.string(), *config_text)) ||
      !check(stream->writeCalibration(info)))
    return kExitFailed;
  for (const char* name : {"groundtruth.csv", "tagmap.csv"}) {
    std::error_code ec;
    if (!fs::exists(o.in / name, ec)) continue;
    auto text = readText(o.in / name);
    if (!text) {
      std::fprintf(stderr, "trainmouse convert: %s\n", text.error().message.c_str());
      return kExitFailed;
    }
    if (!check(stream->writeAttachment(name, *text))) return kExitFailed;
  }
  // Both cameras' frames merged in capture order, as a live recording has them.
  struct Item {
    std::int64_t t_ns;
    SequenceCamera cam;
    std::size_t index;
  };
  std::vector<Item> items;
  for (const auto cam : {SequenceCamera::Track, SequenceCamera::Tags}) {
    if (cam == SequenceCamera::Tags && !info.tags) continue;
    const auto& frames = reader->frames(cam);
    for (std::size_t i = 0; i < frames.size(); ++i) items.push_back({frames[i].t_ns, cam, i});
  }
  std::stable_sort(items.begin(), items.end(), [](const Item& a, const Item& b) {
    return a.t_ns < b.t_ns || (a.t_ns == b.t_ns && a.cam < b.cam);
  });
  std::vector<std::uint8_t> packed;
  std::size_t counts[2] = {0, 0};
  // Tags items exist only when the sequence has the tags camera (above).
  const CameraModel* tags_model = info.tags ? &*info.tags : nullptr;
  for (const Item& it : items) {
    const CameraModel& model = it.cam == SequenceCamera::Track ? info.track : *tags_model;
    const CameraConfig& cc = it.cam == SequenceCamera::Track ? config.track : config.tags;
    const FrameEntry& e = reader->frames(it.cam)[it.index];
    auto image = reader->readFrame(it.cam, it.index);
    if (!image) {
      std::fprintf(stderr, "trainmouse convert: %s\n", image.error().message.c_str());
      return kExitFailed;
    }
    recording::RecordHeader h;
    h.type = recording::RecordType::frame;
    h.camera = static_cast<std::uint8_t>(it.cam == SequenceCamera::Track ? RecordCamera::track
                                                                         : RecordCamera::tags);
    h.sequence = e.frame;
    h.capture_ns = e.t_ns;
    h.exposure_us = e.exposure_us.value_or(cc.exposure_us);
    h.gain_db = e.gain_db.value_or(cc.gain_db);
    h.storage = storage->value_or(recording::packedStorageFor(model.bit_depth, model.width));
    h.wire = unpackedFormatFor(model.bit_depth).value_or(PixelFormat::mono16);
    h.bit_depth = static_cast<std::uint8_t>(model.bit_depth);
    h.width = static_cast<std::uint16_t>(model.width);
    h.height = static_cast<std::uint16_t>(model.height);
    const std::size_t line = minimumLineBytes(h.storage, model.width);
    if (line == 0 || pixelFormatBits(h.storage) < model.bit_depth ||
        (model.bit_depth > 8 && h.storage == PixelFormat::mono8)) {
      std::fprintf(stderr,
                   "trainmouse convert: --storage %s cannot hold %d-bit frames of %d "
                   "pixels a line losslessly\n",
                   std::string(pixelFormatName(h.storage)).c_str(), model.bit_depth, model.width);
      return kExitBadInput;
    }
    packed.resize(line * static_cast<std::size_t>(model.height));
    h.payload_bytes = static_cast<std::uint32_t>(packed.size());
    if (const auto p = packImage(h.storage, *image, line, packed); p != UnpackResult::ok) {
      std::fprintf(stderr, "trainmouse convert: %s: frame %lld: %s\n", o.in.c_str(),
                   static_cast<long long>(e.frame), std::string(unpackResultName(p)).c_str());
      return kExitFailed;
    }
    if (!check(stream->writeFrame(h, packed))) return kExitFailed;
    ++counts[h.camera];
  }
  const std::string end = fmt::format(
      "converted_from: {}\ncounters:\n  track: {{written: {}}}\n  tags: {{written: {}}}\n",
      o.in.string(), counts[0], counts[1]);
  if (!check(stream->close(end))) return kExitFailed;
  std::printf("%s -> %s: %zu track frames, %zu tag frames, %llu bytes\n", o.in.c_str(),
              o.out.c_str(), counts[0], counts[1],
              static_cast<unsigned long long>(stream->bytesWritten()));
  return kExitOk;
}

}  // namespace

int runConvert(const Config& config, const ConvertOptions& o) {
  std::error_code ec;
  const bool recording =
      isRecordingDirectory(o.in) || (fs::is_regular_file(o.in, ec) && o.in.extension() == ".tmrec");
  if (recording) return recordingToSequence(o);
  if (fs::exists(o.in / "sequence.yaml", ec)) return sequenceToRecording(config, o);
  std::fprintf(stderr,
               "trainmouse convert: %s: neither a recording (%s) nor a sequence directory "
               "(sequence.yaml)\n",
               o.in.c_str(), std::string(recording::kStreamFile).c_str());
  return kExitBadInput;
}

int runRecord(const Config& config, const RecordOptions& o) {
  auto log = logger("app");
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  auto storage = parseStorage(o.storage);
  if (!storage) {
    std::fprintf(stderr, "trainmouse record: %s\n", storage.error().message.c_str());
    return kExitBadInput;
  }
  const bool with_tags = config.tags.enabled;
  recording::RecorderSetup setup;
  setup.calibration.track_gauge_m = config.track_gauge_m;
  setup.calibration.track = config.track.model;
  setup.cameras.push_back({RecordCamera::track, config.track.model.width, config.track.model.height,
                           config.track.model.bit_depth, *storage, o.slots});
  if (with_tags) {
    setup.calibration.tags = config.tags.model;
    setup.cameras.push_back({RecordCamera::tags, config.tags.model.width, config.tags.model.height,
                             config.tags.model.bit_depth, *storage, o.slots});
  }
  auto text = readText(o.config_file);
  if (!text) {
    std::fprintf(stderr, "trainmouse record: %s\n", text.error().message.c_str());
    return kExitBadInput;
  }
  setup.config_name = o.config_file.string();
  setup.config_text = std::move(*text);

  auto track_source = makeCameraSource(config, config.track, "cameras.track");
  if (!track_source) {
    std::fprintf(stderr, "trainmouse record: %s\n", track_source.error().message.c_str());
    return kExitBadInput;
  }
  std::optional<Expected<std::unique_ptr<CameraSource>>> tag_source;
  if (with_tags) {
    tag_source.emplace(makeCameraSource(config, config.tags, "cameras.tags"));
    if (!*tag_source) {
      log->warn("tag camera not recorded: {}", (*tag_source).error().message);
      tag_source.reset();
    }
  }
  auto created = recording::RecordingWriter::create(o.out, setup);
  if (!created) {
    std::fprintf(stderr, "trainmouse record: %s\n", created.error().message.c_str());
    return kExitBadInput;
  }
  std::shared_ptr<recording::RecordingWriter> writer = std::move(*created);

  // A replay source at rate 0 is recorded losslessly; live cameras never wait.
  const auto lossless = [](const CameraConfig& c) {
    return (c.driver == "replay" || c.driver == "sim") && c.replay_rate == 0.0;
  };
  const auto& rt = config.realtime;
  auto make = [&](std::unique_ptr<CameraSource> src, const CameraConfig& cc, const char* role,
                  RecordCamera cam) {
    auto tap = std::make_unique<recording::RecordingTap>(std::move(src), writer, cam);
    auto* observer = tap.get();
    auto acq = std::make_unique<pipeline::CameraAcquisition>(
        role, std::move(tap), cc,
        pipeline::ThreadSettings{cam == RecordCamera::track ? "tm-cam-track" : "tm-cam-tags",
                                 rt.acquisition_priority, rt.acquisition_cpu},
        lossless(cc));
    observer->setDropTarget(&acq->channel().scratch());
    return acq;
  };
  std::vector<std::unique_ptr<pipeline::CameraAcquisition>> cams;
  cams.push_back(
      make(std::move(*track_source), config.track, "cameras.track", RecordCamera::track));
  if (tag_source)
    cams.push_back(make(std::move(**tag_source), config.tags, "cameras.tags", RecordCamera::tags));
  for (auto& c : cams) c->start();
  log->info("recording into {}", o.out.string());

  // Nothing processes the frames here: take each one at once so that the pool never fills.
  const std::int64_t start = monotonicNs();
  std::uint64_t track_frames = 0;
  bool stop = false;
  while (!stop) {
    bool any = false;
    for (std::size_t i = 0; i < cams.size(); ++i)
      while (CameraFrame* f = cams[i]->channel().tryPop()) {
        cams[i]->channel().release(f);
        any = true;
        if (i == 0) ++track_frames;
      }
    if (o.max_frames > 0 && track_frames >= o.max_frames) break;
    if (cams[0]->link() == pipeline::CameraLink::ended && cams[0]->channel().closed()) break;
    if (o.duration_s > 0.0 && static_cast<double>(monotonicNs() - start) * 1e-9 >= o.duration_s)
      break;
    if (!any) {
      timespec wait{0, 2'000'000};
      siginfo_t info{};
      const int sig = sigtimedwait(&signals, &info, &wait);
      if (sig == SIGTERM || sig == SIGINT) stop = true;
    }
  }
  for (auto& c : cams) c->stop();
  int exit_code = kExitOk;
  if (auto r = writer->finish(); !r) {
    std::fprintf(stderr, "trainmouse record: %s\n", r.error().message.c_str());
    exit_code = kExitFailed;
  }
  const double wall = static_cast<double>(monotonicNs() - start) * 1e-9;
  for (std::size_t i = 0; i < cams.size(); ++i) {
    const auto cam = i == 0 ? RecordCamera::track : RecordCamera::tags;
    const auto c = writer->counters(cam);
    const auto a = cams[i]->counters();
    std::printf(
        "%s camera: %llu frames offered, %llu written, %llu dropped by the recorder; "
        "camera dropped %llu, incomplete %llu\n",
        std::string(recording::cameraName(cam)).c_str(),
        static_cast<unsigned long long>(c.submitted), static_cast<unsigned long long>(c.written),
        static_cast<unsigned long long>(c.dropped),
        static_cast<unsigned long long>(a.camera.dropped),
        static_cast<unsigned long long>(a.camera.incomplete));
  }
  std::printf("%llu bytes in %.2f s (%.1f MB/s)\n",
              static_cast<unsigned long long>(writer->bytesWritten()), wall,
              wall > 0 ? static_cast<double>(writer->bytesWritten()) / wall * 1e-6 : 0.0);
  return exit_code;
}

int runReport(const ReportOptions& o) {
  // NOLINTNEXTLINE(concurrency-mt-unsafe): a command of its own, no other thread runs
  const char* env = std::getenv("TRAINMOUSE_SCRIPTS");
  const fs::path script = fs::path(env ? env : TRAINMOUSE_SCRIPTS_DIR) / "report.py";
  std::error_code ec;
  if (!fs::exists(script, ec)) {
    std::fprintf(stderr, "trainmouse report: %s: not found (set TRAINMOUSE_SCRIPTS)\n",
                 script.c_str());
    return kExitBadInput;
  }
  std::vector<std::string> args{"/usr/bin/python3", script.string(), o.csv.string(), "--out",
                                o.out.string()};
  if (!o.truth.empty()) {
    args.emplace_back("--truth");
    args.push_back(o.truth.string());
  }
  for (const auto& [flag, path] : {std::pair{"--fixes", o.fixes}, {"--timings", o.timings}})
    if (!path.empty()) {
      args.emplace_back(flag);
      args.push_back(path.string());
    }
  if (!o.title.empty()) {
    args.emplace_back("--title");
    args.push_back(o.title);
  }
  std::vector<char*> argv;
  argv.reserve(args.size() + 1);
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  std::fflush(stdout);
  const pid_t pid = fork();
  if (pid < 0) {
    std::fprintf(stderr, "trainmouse report: fork: %s\n", systemErrorText(errno).c_str());
    return kExitFailed;
  }
  if (pid == 0) {
    execv(argv[0], argv.data());
    std::fprintf(stderr, "trainmouse report: %s: %s\n", argv[0], systemErrorText(errno).c_str());
    _exit(127);
  }
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (WIFEXITED(status)) return WEXITSTATUS(status) == 127 ? kExitFailed : WEXITSTATUS(status);
  return kExitFailed;
}

}  // namespace trainmouse::app
