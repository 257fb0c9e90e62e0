// The recorder against the disk, and the replay's timing against the wall clock:
//  1. real time: 2 cameras x 1280x1024 at 60 Hz into the RecordingWriter for --seconds, per
//     storage (mono16 = 315 MB/s, mono12p, mono10p): frames offered, written, dropped;
//  2. as fast as it goes: both cameras submit back to back (mono16), bytes on disk over the time
//     including the final fdatasync, against `dd if=/dev/zero bs=4M conv=fdatasync` of the same
//     size into the same directory (the disk's own limit): the ratio;
//  3. drift: a recording of --drift-seconds at 60 Hz replayed by RecordingSource at rate 1: the
//     release time of each frame against its recorded time.
// Usage: bench_recording [--dir DIR] [--seconds S] [--drift-seconds S]
#include <fmt/format.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "camera/replay/recording_source.hpp"
#include "core/config.hpp"
#include "core/monotonic_clock.hpp"
#include "recording/recording_writer.hpp"

namespace fs = std::filesystem;
using namespace trainmouse;
using namespace trainmouse::recording;

namespace {

void sleepUntil(std::int64_t t_ns) {
  timespec ts{};
  ts.tv_sec = t_ns / 1'000'000'000;
  ts.tv_nsec = t_ns % 1'000'000'000;
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

cv::Mat noiseImage(int w, int h, int bits, std::uint32_t seed) {
  cv::Mat m(h, w, CV_16UC1);
  std::mt19937 rng(seed);
  const auto mask = static_cast<std::uint16_t>((1u << bits) - 1);
  for (int y = 0; y < h; ++y) {
    auto* row = m.ptr<std::uint16_t>(y);
    for (int x = 0; x < w; ++x) row[x] = static_cast<std::uint16_t>(rng() & mask);
  }
  return m;
}

SequenceInfo calibrationOf(int w, int h, int bits) {
  SequenceInfo info;
  info.track.width = w;
  info.track.height = h;
  info.track.bit_depth = bits;
  info.track.K = {1400, 0, w / 2.0, 0, 1400, h / 2.0, 0, 0, 1};
  info.tags = info.track;
  return info;
}

struct WriteResult {
  std::uint64_t offered = 0, written = 0, dropped = 0, bytes = 0;
  double seconds = 0.0;
};

// Two camera threads submitting for `seconds`: paced at `rate_hz`, or back to back (rate 0).
WriteResult record(const fs::path& dir, int bits, std::optional<PixelFormat> storage,
                   double rate_hz, double seconds, std::size_t slots) {
  const int w = 1280, h = 1024;
  RecorderSetup setup;
  setup.calibration = calibrationOf(w, h, bits);
  setup.config_name = "bench";
  setup.cameras = {{RecordCamera::track, w, h, bits, storage, slots},
                   {RecordCamera::tags, w, h, bits, storage, slots}};
  fs::remove_all(dir);
  auto writer = RecordingWriter::create(dir, setup);
  if (!writer) {
    std::fprintf(stderr, "%s\n", writer.error().message.c_str());
    std::exit(1);
  }
  const std::int64_t start = monotonicNs();
  const auto end = start + static_cast<std::int64_t>(seconds * 1e9);
  auto camera = [&](RecordCamera cam, std::uint32_t seed) {
    CameraFrame f;
    f.image = noiseImage(w, h, bits, seed);
    f.meta.format = PixelFormat::mono16;
    const auto period = rate_hz > 0 ? static_cast<std::int64_t>(1e9 / rate_hz) : 0;
    for (std::int64_t n = 0;; ++n) {
      const std::int64_t due = start + n * period;
      if (due >= end || monotonicNs() >= end) break;
      if (period > 0) sleepUntil(due);
      f.meta.sequence = n;
      f.meta.capture_ns = rate_hz > 0 ? due : monotonicNs();
      f.meta.host_ns = monotonicNs();
      if (!(*writer)->submit(cam, f, FrameStatus::ok) && period == 0)
        std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
  };
  std::thread a(camera, RecordCamera::track, 1), b(camera, RecordCamera::tags, 2);
  a.join();
  b.join();
  if (auto r = (*writer)->finish(); !r) {
    std::fprintf(stderr, "%s\n", r.error().message.c_str());
    std::exit(1);
  }
  WriteResult out;
  out.seconds = static_cast<double>(monotonicNs() - start) * 1e-9;
  for (auto cam : {RecordCamera::track, RecordCamera::tags}) {
    const auto c = (*writer)->counters(cam);
    out.offered += c.submitted;
    out.written += c.written;
    out.dropped += c.dropped;
  }
  out.bytes = (*writer)->bytesWritten();
  return out;
}

// Seconds for dd to write `bytes` (rounded up to 4 MiB blocks) with fdatasync at the end.
double ddSeconds(const fs::path& file, std::uint64_t bytes) {
  const std::uint64_t blocks = (bytes + (4u << 20) - 1) / (4u << 20);
  const std::string cmd = fmt::format(
      "dd if=/dev/zero of='{}' bs=4M count={} conv=fdatasync status=none", file.string(), blocks);
  const std::int64_t t0 = monotonicNs();
  const int rc = std::system(cmd.c_str());
  const double s = static_cast<double>(monotonicNs() - t0) * 1e-9;
  fs::remove(file);
  if (rc != 0) {
    std::fprintf(stderr, "dd failed (%d)\n", rc);
    std::exit(1);
  }
  return s * static_cast<double>(bytes) / static_cast<double>(blocks * (4u << 20));
}

void drift(const fs::path& dir, double seconds) {
  const int w = 64, h = 16;
  RecorderSetup setup;
  setup.calibration = calibrationOf(w, h, 10);
  setup.cameras = {{RecordCamera::track, w, h, 10, std::nullopt, 64}};
  fs::remove_all(dir);
  auto writer = RecordingWriter::create(dir, setup);
  CameraFrame f;
  f.image = noiseImage(w, h, 10, 3);
  const auto n_frames = static_cast<std::int64_t>(seconds * 60.0);
  for (std::int64_t n = 0; n < n_frames; ++n) {
    f.meta.sequence = n;
    f.meta.capture_ns = 10'000'000'000 + n * 16'666'667 + (n % 3 == 0 ? 1 : 0);
    while (!(*writer)->submit(RecordCamera::track, f, FrameStatus::ok))
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  (void)(*writer)->finish();
  CameraConfig cc;
  cc.model = setup.calibration.track;
  auto src = replay::RecordingSource::open(dir, RecordCamera::track, cc, 1.0, "bench");
  if (!src) {
    std::fprintf(stderr, "%s\n", src.error().message.c_str());
    std::exit(1);
  }
  CameraFrame into;
  into.image.create(h, w, CV_16UC1);
  (void)(*src)->start();
  std::int64_t t0 = 0, h0 = 0, worst = 0, last = 0;
  std::vector<std::int64_t> errs;
  while (true) {
    const GrabResult g = (*src)->grab(into, 50'000'000);
    if (g == GrabResult::end_of_stream) break;
    if (g != GrabResult::frame) continue;
    if (t0 == 0) {
      t0 = into.meta.capture_ns;
      h0 = into.meta.host_ns;
    }
    last = (into.meta.host_ns - h0) - (into.meta.capture_ns - t0);
    errs.push_back(last);
    worst = std::max(worst, std::abs(last));
  }
  std::sort(errs.begin(), errs.end());
  auto ms = [](std::int64_t ns) { return static_cast<double>(ns) * 1e-6; };
  std::printf(
      "\nreplay timing, rate 1, %lld frames at 60 Hz over %.0f s (release time - recorded time,"
      " from the first frame):\n"
      "  median %.3f ms, p99 %.3f ms, max |.| %.3f ms, last frame %.3f ms => drift %.3f ms/min\n",
      static_cast<long long>(n_frames), seconds, ms(errs[errs.size() / 2]),
      ms(errs[errs.size() * 99 / 100]), ms(worst), ms(last), ms(last) * 60.0 / seconds);
  fs::remove_all(dir);
}

}  // namespace

int main(int argc, char** argv) {
  fs::path dir = fs::temp_directory_path() / "trainmouse-bench-recording";
  double seconds = 10.0, drift_seconds = 60.0;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--dir")
      dir = argv[i + 1];
    else if (a == "--seconds")
      seconds = std::atof(argv[i + 1]);
    else if (a == "--drift-seconds")
      drift_seconds = std::atof(argv[i + 1]);
  }
  fs::create_directories(dir);
  std::printf("directory %s, %.0f s per row\n\n", dir.c_str(), seconds);
  std::printf("%-34s %8s %8s %8s %10s %9s\n", "2 cameras 1280x1024 at 60 Hz", "offered", "written",
              "dropped", "MB/s", "needed");
  struct Row {
    const char* name;
    int bits;
    PixelFormat storage;
  };
  for (const Row r : {Row{"16-bit, mono16", 16, PixelFormat::mono16},
                      Row{"12-bit, mono12p", 12, PixelFormat::mono12p},
                      Row{"10-bit, mono10p", 10, PixelFormat::mono10p}}) {
    const WriteResult w = record(dir / "rt", r.bits, r.storage, 60.0, seconds, 32);
    const double need =
        2 * 60.0 * static_cast<double>(framePayloadBytes(r.storage, 1280, 1024)) * 1e-6;
    std::printf("%-34s %8llu %8llu %8llu %10.1f %9.1f\n", r.name,
                static_cast<unsigned long long>(w.offered),
                static_cast<unsigned long long>(w.written),
                static_cast<unsigned long long>(w.dropped),
                static_cast<double>(w.bytes) / w.seconds * 1e-6, need);
    fs::remove_all(dir / "rt");
  }
  // dd before and after the recorder: a virtual disk's host cache favours whoever goes first.
  const std::uint64_t probe = static_cast<std::uint64_t>(seconds * 4e8);
  const double dd_before = static_cast<double>(probe) / ddSeconds(dir / "dd.bin", probe) * 1e-6;
  const WriteResult fast = record(dir / "fast", 16, PixelFormat::mono16, 0.0, seconds, 64);
  fs::remove_all(dir / "fast");
  const double rec_mbps = static_cast<double>(fast.bytes) / fast.seconds * 1e-6;
  const double dd_s = ddSeconds(dir / "dd.bin", fast.bytes);
  const double dd_after = static_cast<double>(fast.bytes) / dd_s * 1e-6;
  const double dd_mbps = 0.5 * (dd_before + dd_after);
  std::printf("\nsustained, back to back, mono16: %llu bytes\n",
              static_cast<unsigned long long>(fast.bytes));
  std::printf("  %-34s %10.1f MB/s (%.2f s incl. fdatasync; %llu dropped while full)\n", "recorder",
              rec_mbps, fast.seconds, static_cast<unsigned long long>(fast.dropped));
  std::printf("  %-34s %10.1f MB/s (%llu bytes)\n", "dd bs=4M conv=fdatasync, before", dd_before,
              static_cast<unsigned long long>(probe));
  std::printf("  %-34s %10.1f MB/s (same size, %.2f s)\n", "dd bs=4M conv=fdatasync, after",
              dd_after, dd_s);
  std::printf("  %-34s %10.2f\n", "ratio recorder / mean of dd", rec_mbps / dd_mbps);
  if (drift_seconds > 0) drift(dir / "drift", drift_seconds);
  fs::remove_all(dir);
  return 0;
}
