// Accuracy, speed and heap allocations of the Train Mouse (src/mouse), in one run:
//  sweep      sub-pixel shifts on exact top views rendered straight down: bias, spread and
//             pixel locking of both refinements against cv::phaseCorrelate, and brightness
//             changes between keyframe and frame;
//  scenarios  every built-in scenario, full-size frames rendered on the fly, through the
//             TrackOdometer with either refinement and a frame-to-frame phase-correlation
//             baseline, against the simulator's exact ground truth;
//  timing     time per frame on one core and allocations per frame (Google Benchmark).
//
// bench_mouse [--only=sweep,scenarios,timing] [--full] [--seconds=N] [--scenarios=a,b]
//             [--config=FILE] [--benchmark_...]
// TRAINMOUSE_BENCH_ONLY gives the default of --only. Everything is seeded: the accuracy tables
// are the same on every run of one build (the timing ones are not).
#include <benchmark/benchmark.h>
#include <fmt/format.h>

#include <Eigen/Core>
#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <functional>
#include <limits>
#include <new>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "camera/sim/random.hpp"
#include "camera/sim/renderer.hpp"
#include "camera/sim/scenario.hpp"
#include "camera/sim/simulator.hpp"
#include "camera/sim/track_bed.hpp"
#include "core/config.hpp"
#include "core/geometry.hpp"
#include "core/logging.hpp"
#include "mouse/keyframe_correlator.hpp"
#include "mouse/rectifier.hpp"
#include "mouse/track_odometer.hpp"

// ------------------------------------------------------------------------------------------
// Heap allocation counting. Every C++ allocation goes through the operators below; with glibc
// (and no sanitizer, which has its own allocator) malloc and friends are counted too, since
// cv::Mat buffers come from cv::fastMalloc (posix_memalign), not from operator new.
namespace benchalloc {
std::atomic<std::uint64_t> new_calls{0};
std::atomic<std::uint64_t> malloc_calls{0};
}  // namespace benchalloc

#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
#define TRAINMOUSE_BENCH_COUNT_MALLOC 1
extern "C" {
void* __libc_malloc(std::size_t n);
void* __libc_calloc(std::size_t n, std::size_t size);
void* __libc_realloc(void* p, std::size_t n);
void* __libc_memalign(std::size_t alignment, std::size_t n);
void __libc_free(void* p);

void* malloc(std::size_t n) noexcept {
  benchalloc::malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t size) noexcept {
  benchalloc::malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(n, size);
}
void* realloc(void* p, std::size_t n) noexcept {
  benchalloc::malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(p, n);
}
void* memalign(std::size_t alignment, std::size_t n) noexcept {
  benchalloc::malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(alignment, n);
}
void* aligned_alloc(std::size_t alignment, std::size_t n) noexcept {
  benchalloc::malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(alignment, n);
}
int posix_memalign(void** out, std::size_t alignment, std::size_t n) noexcept {
  benchalloc::malloc_calls.fetch_add(1, std::memory_order_relaxed);
  void* p = __libc_memalign(alignment, n);
  if (p == nullptr) return ENOMEM;
  *out = p;
  return 0;
}
void free(void* p) noexcept {
  __libc_free(p);
}
}
#else
#define TRAINMOUSE_BENCH_COUNT_MALLOC 0
#endif

namespace {
void* countedNew(std::size_t n) {
  benchalloc::new_calls.fetch_add(1, std::memory_order_relaxed);
  return std::malloc(n == 0 ? 1 : n);
}
void* countedNewAligned(std::size_t n, std::align_val_t a) {
  benchalloc::new_calls.fetch_add(1, std::memory_order_relaxed);
  void* p = nullptr;
  const auto align = std::max(static_cast<std::size_t>(a), sizeof(void*));
  if (posix_memalign(&p, align, n == 0 ? 1 : n) != 0) return nullptr;
  return p;
}
}  // namespace

// These replacements allocate with malloc / aligned_alloc, so free() is the matching release;
// GCC cannot see that through the replacement and warns.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t n) {
  if (void* p = countedNew(n)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) {
  if (void* p = countedNew(n)) return p;
  throw std::bad_alloc();
}
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  return countedNew(n);
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  return countedNew(n);
}
void* operator new(std::size_t n, std::align_val_t a) {
  if (void* p = countedNewAligned(n, a)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n, std::align_val_t a) {
  if (void* p = countedNewAligned(n, a)) return p;
  throw std::bad_alloc();
}
void* operator new(std::size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  return countedNewAligned(n, a);
}
void* operator new[](std::size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  return countedNewAligned(n, a);
}
void operator delete(void* p) noexcept {
  std::free(p);
}
void operator delete[](void* p) noexcept {
  std::free(p);
}
void operator delete(void* p, std::size_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::size_t) noexcept {
  std::free(p);
}
void operator delete(void* p, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete(void* p, std::size_t, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete(void* p, const std::nothrow_t&) noexcept {
  std::free(p);
}
void operator delete[](void* p, const std::nothrow_t&) noexcept {
  std::free(p);
}

namespace {

using namespace trainmouse;
using Clock = std::chrono::steady_clock;

struct AllocCount {
  std::uint64_t news = 0, mallocs = 0;
};
AllocCount allocNow() {
  return {benchalloc::new_calls.load(std::memory_order_relaxed),
          benchalloc::malloc_calls.load(std::memory_order_relaxed)};
}

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;

const char* verdict(bool pass) {
  return pass ? "PASS" : "MISS";
}

double seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

// Nearest-rank percentile of `v` (sorted in place), p in (0, 1].
double percentile(std::vector<double>& v, double p) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const auto rank = static_cast<std::size_t>(std::ceil(p * static_cast<double>(v.size())));
  return v[std::clamp<std::size_t>(rank, 1, v.size()) - 1];
}

std::string fmtOr(double v, const char* spec, const char* missing = "-") {
  if (!std::isfinite(v)) return missing;
  return fmt::format(fmt::runtime(spec), v);
}

struct Options {
  bool sweep = true, scenarios = true, timing = true;
  bool full = false;
  std::optional<double> seconds;
  std::vector<std::string> scenario_names;  // empty: all built-in
  std::string config = std::string(TRAINMOUSE_SOURCE_DIR) + "/config/trainmouse.yaml";
};

std::vector<std::string> splitList(std::string_view s) {
  std::vector<std::string> out;
  while (!s.empty()) {
    const auto comma = s.find(',');
    const std::string_view item = s.substr(0, comma);
    if (!item.empty()) out.emplace_back(item);
    if (comma == std::string_view::npos) break;
    s.remove_prefix(comma + 1);
  }
  return out;
}

bool setOnly(Options& o, std::string_view list, std::string& error) {
  o.sweep = o.scenarios = o.timing = false;
  for (const auto& part : splitList(list)) {
    if (part == "sweep")
      o.sweep = true;
    else if (part == "scenarios")
      o.scenarios = true;
    else if (part == "timing")
      o.timing = true;
    else if (part == "all")
      o.sweep = o.scenarios = o.timing = true;
    else {
      error = fmt::format("--only: unknown part '{}' (sweep, scenarios, timing, all)", part);
      return false;
    }
  }
  return true;
}

constexpr const char* kUsage =
    "usage: bench_mouse [--only=sweep,scenarios,timing] [--full] [--seconds=N]\n"
    "                   [--scenarios=NAME,...] [--config=FILE] [--benchmark_...]\n"
    "  --only       parts to run (default all; env TRAINMOUSE_BENCH_ONLY gives the default)\n"
    "  --full       whole scenarios instead of the default cuts\n"
    "  --seconds=N  length of each scenario cut, s\n"
    "  --scenarios  only these built-in scenarios\n";

// ==========================================================================================
// Part 1: sub-pixel shift sweep on exact top views.
namespace sweep {

constexpr int kCols = 300, kRows = 400;
constexpr double kFocal = 260.0, kHeight = 2.6;
constexpr double kGsd = kHeight / kFocal;  // 0.01 m per pixel
constexpr int kPositions = 8;              // texture positions per shift
constexpr int kSteps = 20;                 // shifts k * 0.05 px, k = 0 .. kSteps
constexpr double kStepPx = 0.05;
constexpr int kDense = 200;  // shifts spread uniformly over [0, 1) px, for pixel locking
constexpr double kNoiseDn = 1.0;
constexpr double kSearchPx = 3.0;
constexpr std::uint64_t kSeed = 20240611;

// A camera 2.6 m above the rail plane looking straight down: image rows grow backwards
// (forward travel moves the texture to larger rows), columns to the right, like the top view.
CameraModel downCamera() {
  CameraModel cam;
  cam.width = kCols;
  cam.height = kRows;
  cam.bit_depth = 10;
  cam.K = {kFocal, 0.0, (kCols - 1) / 2.0, 0.0, kFocal, (kRows - 1) / 2.0, 0.0, 0.0, 1.0};
  cam.distortion = {};
  cam.mount = Mount{};
  cam.mount.height_m = kHeight;
  cam.mount.pitch_rad = kPi / 2.0;
  return cam;
}

// The top view that the image is: pixel centres at integers, row 0 the furthest ahead.
mouse::TopViewGeometry downGeometry() {
  mouse::TopViewGeometry g;
  g.cols = kCols;
  g.rows = kRows;
  g.ahead_max_m = 0.5 * kRows * kGsd;
  g.half_width_m = 0.5 * kCols * kGsd;
  g.gsd_m = kGsd;
  return g;
}

// The simulator's ground (ballast, sleepers, rails) on straight track, seen by downCamera()
// from a given chainage and lateral offset, one pose for the whole exposure (no blur).
class DownView {
 public:
  explicit DownView(int threads)
      : cam_(downCamera()),
        bed_(sim::makeProceduralBallast(kSeed, 1024, 0.002), kSeed, sim::TrackBedParams{}),
        alignment_({}, -50.0, 1500.0),
        renderer_(cam_, 4, threads) {}

  // Radiance with the camera above track point (s along, d left).
  void radiance(double s, double d, cv::Mat& out) const {
    sim::CameraPose pose;
    pose.R_wc = cameraToVehicle(cam_.mount);  // straight track along east: world = vehicle
    pose.C_w = Eigen::Vector3d(s, d, kHeight);
    const int nn = renderer_.samplesPerAxis() * renderer_.samplesPerAxis();
    sim::FrameScene scene;
    scene.poses.assign(static_cast<std::size_t>(nn), pose);
    scene.planes.assign(static_cast<std::size_t>(nn), {});
    scene.mid = pose;
    scene.s_guess = s;
    scene.heading = 0.0;
    renderer_.render(scene, bed_, alignment_, out);
  }

 private:
  CameraModel cam_;
  sim::TrackBed bed_;
  sim::Alignment alignment_;
  sim::TrackRenderer renderer_;
};

// Radiance -> ~10-bit DN (100 + 600 * gain * radiance), Gaussian noise, quantised; CV_32F.
void toDn(const cv::Mat& radiance, double gain, std::uint64_t key, cv::Mat& out) {
  out.create(radiance.rows, radiance.cols, CV_32FC1);
  for (int r = 0; r < radiance.rows; ++r) {
    const float* in = radiance.ptr<float>(r);
    float* o = out.ptr<float>(r);
    for (int c = 0; c < radiance.cols; ++c) {
      const double noise = kNoiseDn * sim::gaussian(sim::hashKey(key, static_cast<std::uint64_t>(r),
                                                                 static_cast<std::uint64_t>(c)));
      const double dn = 100.0 + 600.0 * gain * in[c] + noise;
      o[c] = static_cast<float>(std::clamp(std::nearbyint(dn), 0.0, 1023.0));
    }
  }
}

// Alias-free control texture: per position, a periodic random field synthesised in the Fourier
// domain, amplitude ~ 1/f for periods from 40 px down to 3 px (none shorter, so sampling does
// not alias), integrated over each pixel's area (sinc), and moved by a phase ramp: B is then an
// exact sub-pixel translation of A, which separates an estimator's own bias from the aliasing
// of the rendered ballast.
class Fourier {
 public:
  explicit Fourier(std::uint64_t seed) {
    for (int p = 0; p < kPositions; ++p) {
      cv::Mat& sp = spectrum_[p];
      sp.create(kRows, kCols, CV_64FC2);
      for (int r = 0; r < kRows; ++r)
        for (int c = 0; c < kCols; ++c) {
          const double fy = frequency(r, kRows), fx = frequency(c, kCols);
          const double f = std::hypot(fx, fy);
          double amp = 0.0;
          if (f > 0.0 && f <= 1.0 / 3.0)
            amp = sinc(kPi * fx) * sinc(kPi * fy) / std::max(f, 1.0 / 40.0);
          const std::uint64_t key = sim::hashKey(seed, 0x66667466ULL, static_cast<std::uint64_t>(p),
                                                 static_cast<std::uint64_t>(r * kCols + c));
          sp.at<cv::Vec2d>(r, c) = {amp * sim::gaussian(key), amp * sim::gaussian(key + 1)};
        }
      // Scale to an rms of 0.1 around 0.5.
      cv::Mat field;
      render(p, 0.0, 0.0, field);
      cv::Scalar mean, sd;
      cv::meanStdDev(field, mean, sd);
      sp *= 0.1 / sd[0];
    }
  }
  // Radiance around 0.5 with the texture moved by (dx, dy) px.
  void render(int p, double dx, double dy, cv::Mat& out) const {
    cv::Mat shifted(kRows, kCols, CV_64FC2);
    for (int r = 0; r < kRows; ++r)
      for (int c = 0; c < kCols; ++c) {
        const cv::Vec2d s = spectrum_[p].at<cv::Vec2d>(r, c);
        const double ph = -2.0 * kPi * (frequency(c, kCols) * dx + frequency(r, kRows) * dy);
        const double cs = std::cos(ph), sn = std::sin(ph);
        shifted.at<cv::Vec2d>(r, c) = {s[0] * cs - s[1] * sn, s[0] * sn + s[1] * cs};
      }
    cv::Mat field;
    cv::dft(shifted, field, cv::DFT_INVERSE | cv::DFT_COMPLEX_OUTPUT);
    cv::Mat parts[2];
    cv::split(field, parts);
    parts[0].convertTo(out, CV_32F, 1.0, 0.5);
  }

 private:
  static double frequency(int i, int n) {  // cycles per pixel of DFT index i
    return static_cast<double>(i <= n / 2 ? i : i - n) / n;
  }
  static double sinc(double u) { return std::abs(u) < 1e-12 ? 1.0 : std::sin(u) / u; }
  cv::Mat spectrum_[kPositions];
};

// Integer shift of the texture from a to b (brute-force SSD of the central part), for the
// orientation check that needs no estimator.
cv::Point integerShift(const cv::Mat& a, const cv::Mat& b, int range) {
  const cv::Rect inner(range, range, a.cols - 2 * range, a.rows - 2 * range);
  double best = std::numeric_limits<double>::max();
  cv::Point arg(0, 0);
  for (int dy = -range; dy <= range; ++dy)
    for (int dx = -range; dx <= range; ++dx) {
      const double ssd = cv::norm(a(inner), b(inner + cv::Point(dx, dy)), cv::NORM_L2SQR);
      if (ssd < best) {
        best = ssd;
        arg = {dx, dy};
      }
    }
  return arg;
}

enum Est { kGA = 0, kLK = 1, kPC = 2, kEstimators = 3 };
constexpr const char* kEstName[] = {"gradient_average", "lucas_kanade", "phaseCorrelate"};
enum Axis { kAlong = 0, kAcross = 1 };
constexpr const char* kAxisName[] = {"along (dy)", "across (dx)"};

struct Shift {
  bool ok = false;
  double dx = 0.0, dy = 0.0;  // px: columns (texture to the right), rows (forward travel)
  Eigen::Vector2d m{0, 0};    // shift_m of the correlator (vehicle x forward, y left)
  double gain = kNaN, offset = kNaN;
  std::string_view reason;
};

class Estimators {
 public:
  static std::optional<Estimators> create() {
    Estimators e;
    const mouse::TopViewGeometry g = downGeometry();
    for (int i = 0; i < 2; ++i) {
      auto kc = mouse::KeyframeCorrelator::create(
          g, MouseParams{},
          i == kGA ? mouse::Refinement::GradientAverage : mouse::Refinement::LucasKanade);
      if (!kc) {
        fmt::print("sweep: KeyframeCorrelator::create failed: {}\n", kc.error().message);
        return std::nullopt;
      }
      e.kc_[i].emplace(std::move(*kc));
    }
    e.top_to_ground_ = g.pixelToGroundMatrix();
    cv::createHanningWindow(e.hann_, cv::Size(kCols, kRows), CV_32F);
    return e;
  }

  Shift run(int est, const cv::Mat& a, const cv::Mat& b) {
    Shift s;
    if (est == kPC) {
      const cv::Point2d p = cv::phaseCorrelate(a, b, hann_);
      s.ok = true;
      s.dx = p.x;
      s.dy = p.y;
      s.m = Eigen::Vector2d(p.y * kGsd, p.x * kGsd);
      return s;
    }
    mouse::KeyframeCorrelator& kc = *kc_[est];
    if (!kc.setKeyframe(a, top_to_ground_, mouse::TemplatePlace::Middle)) {
      s.reason = "setKeyframe refused the template";
      return s;
    }
    const mouse::ShiftMeasurement m =
        kc.measure(b, top_to_ground_, Eigen::Vector2d::Zero(), kSearchPx);
    s.ok = m.ok;
    s.dx = m.dx_px;
    s.dy = m.dy_px;
    s.m = m.shift_m;
    s.gain = m.gain;
    s.offset = m.offset;
    s.reason = m.reason;
    return s;
  }

 private:
  Estimators() = default;
  std::optional<mouse::KeyframeCorrelator> kc_[2];
  Eigen::Matrix3d top_to_ground_ = Eigen::Matrix3d::Identity();
  cv::Mat hann_;
};

struct ErrorStats {
  double bias = 0.0;  // max over shifts of |mean error|
  double bias_at = 0.0;
  double std = 0.0;  // pooled within-shift spread
  double rms = 0.0;
  double max_abs = 0.0;
  int fails = 0, n = 0;
};

ErrorStats summarise(const std::vector<std::vector<double>>& per_shift, int fails) {
  ErrorStats st;
  st.fails = fails;
  double ss_within = 0.0, ss_all = 0.0;
  int dof = 0;
  for (std::size_t k = 0; k < per_shift.size(); ++k) {
    const auto& e = per_shift[k];
    if (e.empty()) continue;
    double mean = 0.0;
    for (double x : e) mean += x;
    mean /= static_cast<double>(e.size());
    if (std::abs(mean) > st.bias) {
      st.bias = std::abs(mean);
      st.bias_at = static_cast<double>(k) * kStepPx;
    }
    for (double x : e) {
      ss_within += (x - mean) * (x - mean);
      ss_all += x * x;
      st.max_abs = std::max(st.max_abs, std::abs(x));
    }
    dof += static_cast<int>(e.size()) - 1;
    st.n += static_cast<int>(e.size());
  }
  st.std = dof > 0 ? std::sqrt(ss_within / dof) : kNaN;
  st.rms = st.n > 0 ? std::sqrt(ss_all / st.n) : kNaN;
  if (st.n == 0) st.bias = kNaN;
  return st;
}

// A texture source: radiance with the texture moved by (dx, dy) px (columns, rows) from its
// position p in [0, kPositions).
using Source = std::function<void(int p, double dx, double dy, cv::Mat& out)>;

// Shifts of k * 0.05 px along and across at kPositions texture positions: bias, spread and
// the mean error per shift, per estimator and axis.
void shiftSweep(const char* title, const Source& source, Estimators& estimators,
                std::uint64_t& pair, bool sign_check) {
  // Sweep: k * 0.05 px along and across, kPositions texture positions each.
  std::vector<std::vector<double>> err[kEstimators][2];
  std::vector<std::vector<double>> cross[kEstimators][2];  // error on the other axis
  int fails[kEstimators][2] = {};
  std::string_view fail_reason[kEstimators][2];
  double metric_mismatch[2][2] = {};  // max |shift_m / gsd - px| per correlator, axis
  Eigen::Vector2d sign_probe_px[2][2], sign_probe_m[2][2];  // at k = kSteps, position 0
  for (auto& e : err)
    for (auto& x : e) x.assign(kSteps + 1, {});
  for (auto& e : cross)
    for (auto& x : e) x.assign(kSteps + 1, {});
  cv::Mat rad_a, rad_b, a, b;
  for (int p = 0; p < kPositions; ++p) {
    source(p, 0.0, 0.0, rad_a);
    for (int axis = 0; axis < 2; ++axis)
      for (int k = 0; k <= kSteps; ++k) {
        const double delta = k * kStepPx;
        source(p, axis == kAcross ? delta : 0.0, axis == kAlong ? delta : 0.0, rad_b);
        ++pair;
        toDn(rad_a, 1.0, sim::hashKey(kSeed, sim::hashKey(pair), 1), a);
        toDn(rad_b, 1.0, sim::hashKey(kSeed, sim::hashKey(pair), 2), b);
        for (int e = 0; e < kEstimators; ++e) {
          const Shift s = estimators.run(e, a, b);
          if (!s.ok) {
            ++fails[e][axis];
            fail_reason[e][axis] = s.reason;
            continue;
          }
          const double along_err = s.dy - (axis == kAlong ? delta : 0.0);
          const double across_err = s.dx - (axis == kAcross ? delta : 0.0);
          err[e][axis][static_cast<std::size_t>(k)].push_back(axis == kAlong ? along_err
                                                                             : across_err);
          cross[e][axis][static_cast<std::size_t>(k)].push_back(axis == kAlong ? across_err
                                                                               : along_err);
          if (e != kPC) {
            metric_mismatch[e][0] =
                std::max(metric_mismatch[e][0], std::abs(s.m.x() / kGsd - s.dy));
            metric_mismatch[e][1] =
                std::max(metric_mismatch[e][1], std::abs(s.m.y() / kGsd - s.dx));
            if (p == 0 && k == kSteps) {
              sign_probe_px[e][axis] = Eigen::Vector2d(s.dx, s.dy);
              sign_probe_m[e][axis] = s.m;
            }
          }
        }
      }
  }

  fmt::print("\n-- {}\n", title);
  if (sign_check) {
    fmt::print(
        "sign check (true 1.00 px; expected dy = +1 and shift_m.x = +0.01 m forward, dx = "
        "+1 and shift_m.y = +0.01 m left):\n");
    for (int e = 0; e < 2; ++e)
      for (int axis = 0; axis < 2; ++axis)
        fmt::print("  {:<17} camera {:<7}: dx {:+.3f} dy {:+.3f} px, shift_m ({:+.5f}, {:+.5f})\n",
                   kEstName[e], axis == kAlong ? "forward" : "left", sign_probe_px[e][axis].x(),
                   sign_probe_px[e][axis].y(), sign_probe_m[e][axis].x(),
                   sign_probe_m[e][axis].y());
    for (int e = 0; e < 2; ++e)
      fmt::print(
          "  {:<17} max |shift_m.x / gsd - dy| = {:.4f} px, |shift_m.y / gsd - dx| = {:.4f} "
          "px (0 for a pure translation at the nominal pose)\n",
          kEstName[e], metric_mismatch[e][0], metric_mismatch[e][1]);
  }

  fmt::print(
      "shift sweep: {} texture positions x {} shifts of {:.2f} px per axis; errors in px; "
      "targets bias <= 0.010, std <= 0.020\n",
      kPositions, kSteps + 1, kStepPx);
  fmt::print("{:<17} {:<12} {:>8} {:>6} {:>8} {:>8} {:>8} {:>9} {:>6}  {:<5} {:<5}\n", "estimator",
             "axis", "bias", "at px", "std", "rms", "max|e|", "cross rms", "fails", "bias", "std");
  for (int e = 0; e < kEstimators; ++e)
    for (int axis = 0; axis < 2; ++axis) {
      const ErrorStats st = summarise(err[e][axis], fails[e][axis]);
      const ErrorStats cr = summarise(cross[e][axis], 0);
      fmt::print("{:<17} {:<12} {:>8} {:>6.2f} {:>8} {:>8} {:>8} {:>9} {:>6}  {:<5} {:<5}{}\n",
                 kEstName[e], kAxisName[axis], fmtOr(st.bias, "{:.4f}"), st.bias_at,
                 fmtOr(st.std, "{:.4f}"), fmtOr(st.rms, "{:.4f}"), fmtOr(st.max_abs, "{:.4f}"),
                 fmtOr(cr.rms, "{:.4f}"), st.fails, verdict(st.bias <= 0.01),
                 verdict(st.std <= 0.02),
                 fails[e][axis] > 0 ? fmt::format("  (last failure: {})", fail_reason[e][axis])
                                    : std::string());
    }
  fmt::print("\nmean error per true shift, 0.001 px (S-curve of the sub-pixel estimator):\n");
  fmt::print("{:>6}", "shift");
  for (int e = 0; e < kEstimators; ++e)
    for (int axis = 0; axis < 2; ++axis)
      fmt::print(" {:>9}", fmt::format("{}/{}",
                                       e == kGA   ? "GA"
                                       : e == kLK ? "LK"
                                                  : "PC",
                                       axis == kAlong ? "dy" : "dx"));
  fmt::print("\n");
  for (int k = 0; k <= kSteps; ++k) {
    fmt::print("{:>6.2f}", k * kStepPx);
    for (int e = 0; e < kEstimators; ++e)
      for (int axis = 0; axis < 2; ++axis) {
        const auto& v = err[e][axis][static_cast<std::size_t>(k)];
        double mean = kNaN;
        if (!v.empty()) {
          mean = 0.0;
          for (double x : v) mean += x;
          mean /= static_cast<double>(v.size());
        }
        fmt::print(" {:>9}", fmtOr(1000.0 * mean, "{:+.1f}"));
      }
    fmt::print("\n");
  }
}

void run(int threads) {
  const auto t0 = Clock::now();
  fmt::print(
      "\n== Part 1: sub-pixel shift sweep (exact top views, {}x{} px at {:.3f} m/px, "
      "noise {} DN rms, DN = 100 + 600 radiance)\n",
      kCols, kRows, kGsd, kNoiseDn);
  DownView view(threads);
  auto estimators = Estimators::create();
  if (!estimators) return;

  cv::Mat rad_a, rad_b, a, b;
  std::uint64_t pair = 0;
  auto noisy = [&](const cv::Mat& rad, double gain, std::uint64_t which, cv::Mat& out) {
    toDn(rad, gain, sim::hashKey(kSeed, sim::hashKey(pair), which), out);
  };
  auto basePosition = [](int p) { return 40.0 + 13.37 * p; };

  // Orientation check of the rendered views, independent of any estimator.
  {
    view.radiance(basePosition(0), 0.0, rad_a);
    toDn(rad_a, 1.0, 1, a);
    view.radiance(basePosition(0) + 0.10, 0.0, rad_b);
    toDn(rad_b, 1.0, 2, b);
    const cv::Point fwd = integerShift(a, b, 14);
    const cv::Point2d pc_fwd = cv::phaseCorrelate(a, b);
    view.radiance(basePosition(0), 0.10, rad_b);
    toDn(rad_b, 1.0, 3, b);
    const cv::Point left = integerShift(a, b, 14);
    const cv::Point2d pc_left = cv::phaseCorrelate(a, b);
    const bool ok = fwd == cv::Point(0, 10) && left == cv::Point(10, 0);
    fmt::print(
        "orientation: camera 0.10 m forward -> texture moves (dx, dy) = ({:+d}, {:+d}) px "
        "[phaseCorrelate ({:+.2f}, {:+.2f})]; 0.10 m left -> ({:+d}, {:+d}) px "
        "[({:+.2f}, {:+.2f})]: {}\n",
        fwd.x, fwd.y, pc_fwd.x, pc_fwd.y, left.x, left.y, pc_left.x, pc_left.y,
        ok ? "as the top view (forward: larger rows, left: texture to the right)" : "UNEXPECTED");
  }

  const Source ground = [&](int p, double dx, double dy, cv::Mat& out) {
    view.radiance(basePosition(p) + dy * kGsd, dx * kGsd, out);
  };
  shiftSweep("ground (ballast, sleepers, rails)", ground, *estimators, pair, true);
  const Fourier fourier(kSeed);
  const Source control = [&](int p, double dx, double dy, cv::Mat& out) {
    fourier.render(p, dx, dy, out);
  };
  shiftSweep("band-limited control (1/f random field, periods >= 3 px, exact shifts, no aliasing)",
             control, *estimators, pair, false);
  fmt::print(
      "(phaseCorrelate's 5x5 peak centroid assumes a sharp, full-band peak; on this band-limited "
      "field the peak is about 3 px wide, so its control rows say nothing about the ground)\n");
  fmt::print(stderr, "[sweep] shift sweeps done, {:.0f} s\n", seconds(t0));

  // Pixel locking: fractional parts of the estimates over shifts spread uniformly in [0, 1).
  int hist[kEstimators][2][10] = {};
  int dense_fails[kEstimators][2] = {};
  for (int j = 0; j < kDense; ++j) {
    const double s0 = 30.0 + 2.713 * j;
    // A fixed permutation of the strata, so that neighbouring textures get distant shifts.
    const double delta = (static_cast<double>((j * 73) % kDense) + 0.5) / kDense;
    view.radiance(s0, 0.0, rad_a);
    for (int axis = 0; axis < 2; ++axis) {
      view.radiance(s0 + (axis == kAlong ? delta * kGsd : 0.0),
                    axis == kAcross ? delta * kGsd : 0.0, rad_b);
      ++pair;
      noisy(rad_a, 1.0, 1, a);
      noisy(rad_b, 1.0, 2, b);
      for (int e = 0; e < kEstimators; ++e) {
        const Shift s = estimators->run(e, a, b);
        if (!s.ok) {
          ++dense_fails[e][axis];
          continue;
        }
        const double v = axis == kAlong ? s.dy : s.dx;
        const double frac = v - std::floor(v);
        ++hist[e][axis][std::clamp(static_cast<int>(frac * 10.0), 0, 9)];
      }
    }
    if ((j + 1) % 50 == 0)
      fmt::print(stderr, "[sweep] dense {}/{} done, {:.0f} s\n", j + 1, kDense, seconds(t0));
  }
  fmt::print(
      "\npixel locking: fractional part of the estimate over {} true shifts uniform in "
      "[0, 1), 10 bins; chi-square vs uniform (9 dof: 21.7 at p = 0.01)\n",
      kDense);
  fmt::print("{:<17} {:<12} {:>34} {:>8} {:>6}\n", "estimator", "axis", "counts per 0.1 px bin",
             "chi2", "fails");
  for (int e = 0; e < kEstimators; ++e)
    for (int axis = 0; axis < 2; ++axis) {
      int n = 0;
      for (int i = 0; i < 10; ++i) n += hist[e][axis][i];
      const double expect = n / 10.0;
      double chi2 = 0.0;
      std::string counts;
      for (int i = 0; i < 10; ++i) {
        counts += fmt::format("{:>3}", hist[e][axis][i]);
        if (expect > 0) chi2 += (hist[e][axis][i] - expect) * (hist[e][axis][i] - expect) / expect;
      }
      fmt::print("{:<17} {:<12} {:>34} {:>8} {:>6}  {}\n", kEstName[e], kAxisName[axis], counts,
                 n > 0 ? fmt::format("{:.1f}", chi2) : "-", dense_fails[e][axis],
                 n > 0 && chi2 <= 21.7 ? "uniform" : "NOT uniform");
    }

  // Brightness: frame B with the radiance scaled by a gain before the noise.
  constexpr double kGains[] = {0.7, 1.0, 1.3};
  constexpr double kDelta = 0.35;  // px, along and across at once
  fmt::print(
      "\nbrightness: B = gain x radiance, true shift ({:.2f}, {:.2f}) px (dx, dy), {} "
      "positions; mean and max |error| in px; est gain / offset: mean of what the correlator "
      "reports (B = g A + 100 (1 - g) DN, so 'this frame relative to the keyframe' is g, "
      "100 (1 - g))\n",
      kDelta, kDelta, kPositions);
  fmt::print("{:<17} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6}\n", "estimator", "gain",
             "mean e_dy", "max|e_dy|", "mean e_dx", "max|e_dx|", "est gain", "offset", "fails");
  for (double gain : kGains) {
    double sum[kEstimators][2] = {}, mx[kEstimators][2] = {}, gsum[kEstimators] = {},
           osum[kEstimators] = {};
    int n[kEstimators] = {}, nf[kEstimators] = {};
    for (int p = 0; p < kPositions; ++p) {
      const double s0 = basePosition(p);
      view.radiance(s0, 0.0, rad_a);
      view.radiance(s0 + kDelta * kGsd, kDelta * kGsd, rad_b);
      ++pair;
      noisy(rad_a, 1.0, 1, a);
      noisy(rad_b, gain, 2, b);
      for (int e = 0; e < kEstimators; ++e) {
        const Shift s = estimators->run(e, a, b);
        if (!s.ok) {
          ++nf[e];
          continue;
        }
        const double ey = s.dy - kDelta, ex = s.dx - kDelta;
        sum[e][0] += ey;
        sum[e][1] += ex;
        mx[e][0] = std::max(mx[e][0], std::abs(ey));
        mx[e][1] = std::max(mx[e][1], std::abs(ex));
        gsum[e] += s.gain;
        osum[e] += s.offset;
        ++n[e];
      }
    }
    for (int e = 0; e < kEstimators; ++e) {
      const double m = n[e] > 0 ? 1.0 / n[e] : kNaN;
      fmt::print("{:<17} {:>5.2f} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6}\n", kEstName[e], gain,
                 fmtOr(sum[e][0] * m, "{:+.4f}"), fmtOr(n[e] ? mx[e][0] : kNaN, "{:.4f}"),
                 fmtOr(sum[e][1] * m, "{:+.4f}"), fmtOr(n[e] ? mx[e][1] : kNaN, "{:.4f}"),
                 fmtOr(gsum[e] * m, "{:.3f}"), fmtOr(osum[e] * m, "{:+.1f}"), nf[e]);
    }
  }
  fmt::print("(sweep: {:.0f} s)\n", seconds(t0));
}

}  // namespace sweep

// ==========================================================================================
// Part 2: the built-in scenarios through the whole odometer.
namespace scenarios {

struct Cut {
  const char* name;
  double start_s;
  double seconds;
};
// The interesting part of each scenario (see scenario.cpp): the stop, the start, the shadow,
// the clothoid, the passing train, the portal.
constexpr Cut kCuts[] = {
    {"standstill-start", 0.0, 8.0},  // rest 5 s, then 0.5 m/s^2
    {"cruise-80", 12.5, 6.0},        // bridge shadow at s = 310 m (t = 14 s)
    {"accel-0-160", 0.0, 6.0},       // rest 1 s, then 1 m/s^2
    {"brake-140-0", 37.0, 6.0},      // from 4.9 m/s to rest at t = 41.9 s
    {"curve-r800", 3.0, 6.0},        // entry clothoid from s = 120 m (t = 4.3 s)
    {"occlusion-80", 7.0, 6.0},      // the oncoming train passes about t = 9 .. 13 s
    {"tunnel-100", 9.5, 6.0},        // portal at s = 300 m (t = 10.8 s), slab track from 320 m
};

// Targets of the issue, by scenario.
double distanceTarget(const std::string& name) {
  return name == "occlusion-80" || name == "tunnel-100" ? 0.1e-2 : 0.05e-2;
}
constexpr double kSpeedTargetKmh = 0.1;

struct Stats {
  std::string estimator;
  bool odometer = true;
  std::int64_t frames = 0, valid = 0;
  double distance = 0.0;
  double final_err = 0.0;
  double max_inst = 0.0;  // max |err| / (distance so far + 20 m)
  double v_sq = 0.0, v_max = 0.0;
  std::int64_t v_n = 0;
  double pitch_sq = 0.0, height_sq = 0.0;
  std::int64_t pose_n = 0;
  std::int64_t keyframe_switches = 0;
  double cpu_s = 0.0;  // time in the estimator
  // Rest (truth v == 0) before the first motion.
  bool rest_seen = false, rest_over = false;
  double rest_s0 = 0.0, rest_change = 0.0;
  double rest_seconds = 0.0;
  std::int64_t rest_frames = 0, rest_still_frames = 0;
  int false_starts = 0;
  bool reported_still = false;
  double first_still_t = kNaN;
  double start_travel = kNaN, start_delay_s = kNaN;
  // Coming to rest after motion.
  bool moving_seen = false;
  double stop_t = kNaN, still_after_stop_s = kNaN;
  double t0 = 0.0;
  double rest_end_t = 0.0, rest_truth_s = 0.0;
  bool prev_still = false;

  void add(const GroundTruthRow& gt, double truth_s, double t_s, double s, double v, bool ok,
           bool standstill, bool motion_start, bool first) {
    ++frames;
    if (ok) ++valid;
    if (first) t0 = t_s;
    const double err = s - truth_s;
    distance = truth_s;
    final_err = err;
    max_inst = std::max(max_inst, std::abs(err) / (std::abs(truth_s) + 20.0));
    if (!first) {
      const double ev = std::abs(v - gt.v_mps) * 3.6;
      v_sq += ev * ev;
      v_max = std::max(v_max, ev);
      ++v_n;
    }
    if (!odometer) return;
    const bool truth_rest = gt.v_mps == 0.0;
    if (truth_rest && !moving_seen) {  // the rest before the first motion
      if (!rest_seen) rest_s0 = s;
      rest_seen = true;
      rest_change = std::max(rest_change, std::abs(s - rest_s0));
      rest_seconds = t_s - t0;
      rest_end_t = t_s;
      rest_truth_s = truth_s;
      ++rest_frames;
      if (standstill) ++rest_still_frames;
      if (standstill && !reported_still) first_still_t = t_s - t0;
      if (prev_still && !standstill) ++false_starts;
    } else if (!truth_rest && rest_seen && !rest_over) {
      // Truth has begun to move: the first frame the odometer says so (after it said rest).
      if (!reported_still) {
        rest_over = true;
      } else if (motion_start || !standstill) {
        rest_over = true;
        start_travel = truth_s - rest_truth_s;
        start_delay_s = t_s - rest_end_t;
      }
    }
    if (standstill) reported_still = true;
    prev_still = standstill;
    // Coming to rest after motion.
    if (!truth_rest)
      moving_seen = true;
    else if (moving_seen && !std::isfinite(stop_t))
      stop_t = t_s;
    if (std::isfinite(stop_t) && standstill && !std::isfinite(still_after_stop_s))
      still_after_stop_s = t_s - stop_t;
  }

  void addPose(const mouse::TrackPose& pose, double pitch_truth, double height_truth) {
    if (!pose.valid) return;
    const double dp = (pose.mount.pitch_rad - pitch_truth) * 1e3;
    const double dh = (pose.mount.height_m - height_truth) * 1e3;
    pitch_sq += dp * dp;
    height_sq += dh * dh;
    ++pose_n;
  }
};

struct Row {
  std::string scenario;
  double seconds = 0.0;
  std::int64_t dropped = 0;
  double render_s = 0.0;
  std::vector<Stats> stats;
};

std::optional<Row> runScenario(const Config& base, const std::string& name, const Options& opt) {
  auto scenario = sim::builtinScenario(name);
  if (!scenario) {
    fmt::print("{}: {}\n", name, scenario.error().message);
    return std::nullopt;
  }
  if (!opt.full || opt.seconds) {
    Cut cut{name.c_str(), 0.0, 6.0};
    for (const Cut& c : kCuts)
      if (name == c.name) cut = c;
    sim::ScenarioOverrides o;
    if (!opt.full) o.start_s = cut.start_s;
    o.duration_s = opt.seconds ? *opt.seconds : cut.seconds;
    if (opt.full) o.duration_s = std::min(*o.duration_s, scenario->duration_s);
    if (auto r = sim::applyOverrides(*scenario, o, base.track.rate_hz); !r) {
      fmt::print("{}: {}\n", name, r.error().message);
      return std::nullopt;
    }
  }
  auto sim = sim::TrackSimulation::create(base, *scenario, sim::TrackSimulationOptions{});
  if (!sim) {
    fmt::print("{}: {}\n", name, sim.error().message);
    return std::nullopt;
  }
  constexpr const char* kRefinements[] = {"gradient_average", "lucas_kanade"};
  std::vector<mouse::TrackOdometer> odometers;
  Row row;
  row.scenario = name;
  row.seconds = scenario->duration_s - scenario->start_s;
  for (const char* refinement : kRefinements) {
    Config cfg = base;
    cfg.mouse.refinement = refinement;
    auto odo = mouse::TrackOdometer::create(cfg);
    if (!odo) {
      fmt::print("{}: TrackOdometer::create ({}): {}\n", name, refinement, odo.error().message);
      return std::nullopt;
    }
    odometers.push_back(std::move(*odo));
    Stats st;
    st.estimator = refinement;
    row.stats.push_back(st);
  }
  Stats pc_stats;
  pc_stats.estimator = "phaseCorrelate";
  pc_stats.odometer = false;

  const double mount_pitch = base.track.model.mount.pitch_rad;
  const double mount_height = base.track.model.mount.height_m;
  // The baseline's own fixed, nominal rectification of the whole region (the odometer's
  // topView() holds only the part it reads).
  auto rectifier = mouse::Rectifier::create(base.track.model, base.rectified);
  if (!rectifier) {
    fmt::print("{}: Rectifier::create: {}\n", name, rectifier.error().message);
    return std::nullopt;
  }
  const double gsd = rectifier->geometry().gsd_m;
  cv::Mat image, top, prev_top, hann;
  double pc_s = 0.0;
  std::int64_t prev_t_ns = 0;
  bool first = true;
  double truth_s0 = 0.0;
  const auto t0 = Clock::now();
  const std::int64_t first_frame = (*sim)->firstFrame(), slots = (*sim)->frameSlots();
  for (std::int64_t k = first_frame; k < slots; ++k) {
    if ((*sim)->dropped(k)) {
      ++row.dropped;
      continue;
    }
    auto tick = Clock::now();
    (*sim)->render(k, image);
    row.render_s += seconds(tick);
    const GroundTruthRow gt = (*sim)->groundTruth(k);
    if (first) truth_s0 = gt.s_m;
    const double truth = gt.s_m - truth_s0;
    const double t_s = static_cast<double>(gt.t_ns) * 1e-9;
    const double pitch_truth = mount_pitch + gt.extra.at(2);
    const double height_truth = mount_height + gt.extra.at(1);
    for (std::size_t i = 0; i < odometers.size(); ++i) {
      tick = Clock::now();
      const mouse::OdometryEstimate est = odometers[i].process(k, gt.t_ns, image);
      row.stats[i].cpu_s += seconds(tick);
      row.stats[i].add(gt, truth, t_s, est.s_m, est.v_mps, est.valid, est.standstill,
                       est.motion_start, first);
      row.stats[i].addPose(est.pose, pitch_truth, height_truth);
    }
    // Baseline: phase correlation of consecutive (fixed, nominal) top views.
    double pc_v = 0.0;
    tick = Clock::now();
    rectifier->rectify(image, top);
    if (!first && !top.empty() && top.size() == prev_top.size()) {
      if (hann.size() != top.size()) cv::createHanningWindow(hann, top.size(), CV_32F);
      const cv::Point2d p = cv::phaseCorrelate(prev_top, top, hann);
      const double ds = p.y * gsd;  // forward travel moves the texture to larger rows
      pc_s += ds;
      pc_v = ds / (static_cast<double>(gt.t_ns - prev_t_ns) * 1e-9);
    }
    pc_stats.cpu_s += seconds(tick);
    pc_stats.add(gt, truth, t_s, pc_s, pc_v, true, false, false, first);
    top.copyTo(prev_top);
    prev_t_ns = gt.t_ns;
    first = false;
    const std::int64_t done = k + 1 - first_frame;
    if (done % 30 == 0 || k + 1 == slots)
      fmt::print(stderr, "[scenarios] {} {}/{} frames, {:.0f} s\n", name, done, slots - first_frame,
                 seconds(t0));
  }
  for (std::size_t i = 0; i < odometers.size(); ++i)
    row.stats[i].keyframe_switches = odometers[i].counters().keyframe_switches;
  row.stats.push_back(pc_stats);
  return row;
}

void run(const Config& base, const Options& opt) {
  const auto t0 = Clock::now();
  std::vector<std::string> names = opt.scenario_names;
  if (names.empty()) names = sim::scenarioNames();
  fmt::print("\n== Part 2: scenarios ({}, {}x{} px, noise and suspension on, seed 1)\n",
             opt.full ? "whole scenarios" : "cuts: see scenario column", base.track.model.width,
             base.track.model.height);
  std::vector<Row> rows;
  for (const auto& name : names) {
    auto row = runScenario(base, name, opt);
    if (row) rows.push_back(std::move(*row));
  }
  fmt::print(
      "\nerr: estimated - true distance since the first frame; inst: max |err| / (distance + "
      "20 m); v: speed error (first frame left out); pitch/height: rms vs the true camera pose "
      "over frames with a valid rail fit\n");
  fmt::print("{:<18} {:<17} {:>8} {:>9} {:>8} {:>7} {:>7} {:>7} {:>6} {:>5} {:>6} {:>6}  {}\n",
             "scenario", "estimator", "dist m", "err m", "err %", "inst %", "v rms", "v max",
             "valid%", "kf sw", "p mrad", "h mm", "dist / inst / speed");
  for (const Row& row : rows) {
    const double target = distanceTarget(row.scenario);
    for (const Stats& st : row.stats) {
      const double final_pct =
          st.distance != 0.0 ? 100.0 * std::abs(st.final_err) / std::abs(st.distance) : kNaN;
      const double v_rms = st.v_n > 0 ? std::sqrt(st.v_sq / static_cast<double>(st.v_n)) : kNaN;
      const bool final_ok = std::abs(st.final_err) <= target * std::abs(st.distance);
      const bool inst_ok = st.max_inst <= target;
      const bool v_ok = v_rms <= kSpeedTargetKmh;
      fmt::print(
          "{:<18} {:<17} {:>8.3f} {:>+9.4f} {:>8} {:>7.4f} {:>7.3f} {:>7.3f} {:>6} {:>5} {:>6} "
          "{:>6}  {} {} {}\n",
          st.estimator == row.stats.front().estimator
              ? fmt::format("{} {:.3g}s", row.scenario, row.seconds)
              : std::string(),
          st.estimator, st.distance, st.final_err, fmtOr(final_pct, "{:.4f}"), 100.0 * st.max_inst,
          v_rms, st.v_max,
          st.odometer
              ? fmt::format("{:.1f}", 100.0 * static_cast<double>(st.valid) /
                                          static_cast<double>(std::max<std::int64_t>(1, st.frames)))
              : std::string("-"),
          st.odometer ? fmt::format("{}", st.keyframe_switches) : std::string("-"),
          st.pose_n > 0
              ? fmt::format("{:.3f}", std::sqrt(st.pitch_sq / static_cast<double>(st.pose_n)))
              : std::string("-"),
          st.pose_n > 0
              ? fmt::format("{:.2f}", std::sqrt(st.height_sq / static_cast<double>(st.pose_n)))
              : std::string("-"),
          verdict(final_ok), verdict(inst_ok), verdict(v_ok));
    }
    const auto frames = static_cast<double>(std::max<std::int64_t>(1, row.stats.front().frames));
    std::string times;
    for (const Stats& st : row.stats)
      times += fmt::format(", {} {:.1f}", st.estimator, 1e3 * st.cpu_s / frames);
    fmt::print("{:<18} ({} frames, {} dropped; ms per frame: render {:.0f}{})\n", "",
               row.stats.front().frames, row.dropped, 1e3 * row.render_s / frames, times);
  }
  // Standstill and stops.
  bool header = false;
  for (const Row& row : rows)
    for (const Stats& st : row.stats) {
      if (!st.odometer || (!st.rest_seen && !std::isfinite(st.stop_t))) continue;
      if (!header) {
        fmt::print(
            "\nstandstill: rest = frames before the first motion with true v == 0; change = "
            "max |s - s(first rest frame)| (target < 1 mm over 5 s); start = true travel when "
            "the odometer first says moving after rest (target <= 5 mm); stop = delay from the "
            "true stop to the first standstill frame\n");
        fmt::print("{:<18} {:<17} {:>7} {:>10} {:>9} {:>9} {:>7} {:>10} {:>8} {:>9}  {}\n",
                   "scenario", "estimator", "rest s", "change mm", "still%", "still at", "false",
                   "start mm", "start s", "stop s", "change / start");
        header = true;
      }
      const bool has_rest = st.rest_seen && st.rest_seconds > 0.0;
      fmt::print(
          "{:<18} {:<17} {:>7} {:>10} {:>9} {:>9} {:>7} {:>10} {:>8} {:>9}  {}\n", row.scenario,
          st.estimator, has_rest ? fmt::format("{:.2f}", st.rest_seconds) : "-",
          has_rest ? fmt::format("{:.3f}", st.rest_change * 1e3) : "-",
          has_rest ? fmt::format("{:.1f}",
                                 100.0 * static_cast<double>(st.rest_still_frames) /
                                     static_cast<double>(std::max<std::int64_t>(1, st.rest_frames)))
                   : "-",
          fmtOr(st.first_still_t, "{:.2f}s", has_rest ? "never" : "-"),
          has_rest ? fmt::format("{}", st.false_starts) : "-",
          fmtOr(st.start_travel * 1e3, "{:.2f}", st.rest_over || !has_rest ? "-" : "none"),
          fmtOr(st.start_delay_s, "{:.3f}"),
          fmtOr(st.still_after_stop_s, "{:.2f}", std::isfinite(st.stop_t) ? "never" : "-"),
          has_rest ? fmt::format("{} {}", verdict(st.rest_change < 1e-3),
                                 verdict(std::isfinite(st.start_travel) && st.start_travel <= 5e-3))
                   : std::string("-"));
    }
  fmt::print("(scenarios: {:.0f} s)\n", seconds(t0));
}

}  // namespace scenarios

// ==========================================================================================
// Part 3: time and allocations per frame on one core.
namespace timing {

constexpr int kFrames = 40;  // rendered once
constexpr int kWarmup = 10;  // frames processed before timing, after each (re)start

struct Frame {
  std::int64_t frame = 0, t_ns = 0;
  cv::Mat image;
};

struct Result {
  std::string name;
  std::int64_t samples = 0;
  double p50_ms = kNaN, p99_ms = kNaN, max_ms = kNaN, mean_ms = kNaN;
  double cpu_p50_ms = kNaN, cpu_p99_ms = kNaN;  // thread CPU time: robust to a loaded machine
  double news_per_frame = kNaN, mallocs_per_frame = kNaN;
  double pose_ms = kNaN, rectify_ms = kNaN, match_ms = kNaN, total_ms = kNaN;
  double first_ms = kNaN;     // first frame after create (allocations, wide search)
  std::string alloc_pattern;  // how the operator-new count per frame varies
  bool odometer = false;
};
std::vector<Result> g_results;

void store(Result r) {
  for (auto& x : g_results)
    if (x.name == r.name) {
      x = std::move(r);  // the last (longest) run of the benchmark wins
      return;
    }
  g_results.push_back(std::move(r));
}

double threadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) * 1e-6;
}

// Wall-clock and thread-CPU time and allocations of the timed calls.
struct Sampler {
  std::vector<double> wall, cpu;
  std::vector<std::uint32_t> frame_news;  // per timed call
  std::uint64_t news = 0, mallocs = 0;
  Sampler() {
    wall.reserve(1 << 16);
    cpu.reserve(1 << 16);
    frame_news.reserve(1 << 16);
  }
  template <class F>
  void measure(F&& call) {
    const AllocCount a0 = allocNow();
    const double c0 = threadCpuMs();
    const auto t = Clock::now();
    call();
    const double ms = seconds(t) * 1e3;
    const double cpu_ms = threadCpuMs() - c0;
    const AllocCount a1 = allocNow();
    news += a1.news - a0.news;
    mallocs += a1.mallocs - a0.mallocs;
    if (wall.size() < wall.capacity()) {  // never reallocates while timing
      wall.push_back(ms);
      cpu.push_back(cpu_ms);
      frame_news.push_back(static_cast<std::uint32_t>(a1.news - a0.news));
    }
  }
  void finish(benchmark::State& state, Result& r) {
    const auto n = static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
    r.samples = static_cast<std::int64_t>(wall.size());
    double sum = 0;
    for (double x : wall) sum += x;
    r.mean_ms = wall.empty() ? kNaN : sum / static_cast<double>(wall.size());
    r.max_ms = wall.empty() ? kNaN : *std::max_element(wall.begin(), wall.end());
    r.p50_ms = percentile(wall, 0.50);
    r.p99_ms = percentile(wall, 0.99);
    r.cpu_p50_ms = percentile(cpu, 0.50);
    r.cpu_p99_ms = percentile(cpu, 0.99);
    r.news_per_frame = static_cast<double>(news) / n;
    r.mallocs_per_frame = static_cast<double>(mallocs) / n;
    state.counters["p50_ms"] = r.p50_ms;
    state.counters["p99_ms"] = r.p99_ms;
    state.counters["cpu_p50_ms"] = r.cpu_p50_ms;
    state.counters["cpu_p99_ms"] = r.cpu_p99_ms;
    state.counters["new/frame"] = r.news_per_frame;
    if (TRAINMOUSE_BENCH_COUNT_MALLOC) state.counters["malloc/frame"] = r.mallocs_per_frame;
  }
};

void odometerBench(benchmark::State& state, const std::vector<Frame>& frames, const Config& base,
                   const std::string& refinement) {
  cv::setNumThreads(1);
  Config cfg = base;
  cfg.mouse.refinement = refinement;
  std::optional<mouse::TrackOdometer> odo;
  std::size_t next = 0;
  double first_ms = kNaN;
  auto restart = [&] {
    auto r = mouse::TrackOdometer::create(cfg);
    if (!r) {
      state.SkipWithError(r.error().message.c_str());
      return false;
    }
    odo.emplace(std::move(*r));
    for (next = 0; next < static_cast<std::size_t>(kWarmup); ++next) {
      const auto t = Clock::now();
      benchmark::DoNotOptimize(
          odo->process(frames[next].frame, frames[next].t_ns, frames[next].image));
      if (next == 0) first_ms = seconds(t) * 1e3;
    }
    return true;
  };
  if (!restart()) return;
  Sampler sampler;
  double pose = 0, rect = 0, match = 0, total = 0;
  std::int64_t valid = 0;
  std::vector<char> switched;
  switched.reserve(1 << 16);
  for (auto _ : state) {
    if (next == frames.size()) {
      state.PauseTiming();
      const bool ok = restart();
      state.ResumeTiming();
      if (!ok) break;
    }
    const Frame& f = frames[next++];
    mouse::OdometryEstimate e;
    sampler.measure([&] { e = odo->process(f.frame, f.t_ns, f.image); });
    benchmark::DoNotOptimize(e);
    pose += static_cast<double>(e.time_pose_ns) * 1e-6;
    rect += static_cast<double>(e.time_rectify_ns) * 1e-6;
    match += static_cast<double>(e.time_match_ns) * 1e-6;
    total += static_cast<double>(e.time_total_ns) * 1e-6;
    valid += e.valid ? 1 : 0;
    if (switched.size() < switched.capacity()) switched.push_back(e.keyframe_switched ? 1 : 0);
  }
  const auto n = static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
  Result r;
  r.name = "TrackOdometer/" + refinement;
  // Allocations per frame: the usual count, and the frames above it (keyframe switches?).
  if (!sampler.frame_news.empty()) {
    std::vector<std::uint32_t> sorted = sampler.frame_news;
    std::sort(sorted.begin(), sorted.end());
    const std::uint32_t typical = sorted[sorted.size() / 2];
    std::int64_t above = 0, above_switch = 0, switches = 0;
    std::uint32_t most = 0;
    for (std::size_t i = 0; i < sampler.frame_news.size() && i < switched.size(); ++i) {
      switches += switched[i];
      most = std::max(most, sampler.frame_news[i]);
      if (sampler.frame_news[i] > typical) {
        ++above;
        above_switch += switched[i];
      }
    }
    r.alloc_pattern = fmt::format(
        "{}: operator new per frame {} on the median frame, up to {}; {} of {} frames above the "
        "median, {} of them keyframe switches ({} switches in all)",
        r.name, typical, most, above, sampler.frame_news.size(), above_switch, switches);
  }
  r.odometer = true;
  sampler.finish(state, r);
  r.pose_ms = pose / n;
  r.rectify_ms = rect / n;
  r.match_ms = match / n;
  r.total_ms = total / n;
  r.first_ms = first_ms;
  state.counters["pose_ms"] = r.pose_ms;
  state.counters["rectify_ms"] = r.rectify_ms;
  state.counters["match_ms"] = r.match_ms;
  state.counters["total_ms"] = r.total_ms;
  state.counters["valid"] = static_cast<double>(valid) / n;
  store(std::move(r));
}

void phaseBench(benchmark::State& state, const std::vector<cv::Mat>& tops) {
  cv::setNumThreads(1);
  cv::Mat hann;
  cv::createHanningWindow(hann, tops.front().size(), CV_32F);
  std::size_t i = kWarmup;
  Sampler sampler;
  // Warm-up call (OpenCV's DFT plans and buffers).
  benchmark::DoNotOptimize(cv::phaseCorrelate(tops[0], tops[1], hann));
  for (auto _ : state) {
    if (i + 1 >= tops.size()) i = kWarmup;
    cv::Point2d p;
    sampler.measure([&] { p = cv::phaseCorrelate(tops[i], tops[i + 1], hann); });
    benchmark::DoNotOptimize(p);
    ++i;
  }
  Result r;
  r.name = "phaseCorrelate";
  sampler.finish(state, r);
  store(std::move(r));
}

// Allocations per call of OpenCV primitives an estimator may use, outputs preallocated, after
// warm-up calls: what the library does internally.
void probeOpenCv(const std::vector<Frame>& frames, const cv::Mat& top, const Config& config) {
  cv::setNumThreads(1);
  struct Probe {
    const char* what;
    std::function<void()> call;
  };
  const cv::Mat& raw = frames.front().image;
  cv::Mat map_x(top.size(), CV_32FC1), map_y(top.size(), CV_32FC1);
  for (int r = 0; r < top.rows; ++r)
    for (int c = 0; c < top.cols; ++c) {
      map_x.at<float>(r, c) =
          100.0f + 1000.0f * static_cast<float>(c) / static_cast<float>(top.cols) + 0.37f;
      map_y.at<float>(r, c) =
          100.0f + 800.0f * static_cast<float>(r) / static_cast<float>(top.rows) + 0.21f;
    }
  cv::Mat map_xy, map_frac;
  cv::convertMaps(map_x, map_y, map_xy, map_frac, CV_16SC2);
  cv::Mat remapped(top.size(), raw.type()), remapped_f(top.size(), CV_32FC1);
  // The configured template (mouse.template_*_m at rectified.ground_sampling_m) in a band of
  // +-mouse.search_band_px, as the correlator's SSD search.
  const double gsd = config.rectified.ground_sampling_m;
  const int band_px = static_cast<int>(std::ceil(config.mouse.search_band_px));
  const int tw = std::min(static_cast<int>(std::lround(config.mouse.template_width_m / gsd)),
                          top.cols - 2 * band_px - 2);
  const int th = std::min(static_cast<int>(std::lround(config.mouse.template_length_m / gsd)),
                          top.rows - 2 * band_px - 2);
  const cv::Rect tmpl_rect((top.cols - tw) / 2, (top.rows - th) / 2, tw, th);
  const cv::Mat tmpl = top(tmpl_rect).clone();
  const cv::Mat band = top(
      cv::Rect(tmpl_rect.x - band_px, tmpl_rect.y - band_px, tw + 2 * band_px, th + 2 * band_px));
  cv::Mat score(2 * band_px + 1, 2 * band_px + 1, CV_32FC1), gx(top.size(), CV_32FC1),
      blurred(top.size(), CV_32FC1);
  // Half resolution (2 x 2 area averages), as the correlator's coarse search.
  const cv::Rect band_even(0, 0, band.cols & ~1, band.rows & ~1);
  const cv::Rect tmpl_even(0, 0, tmpl.cols & ~1, tmpl.rows & ~1);
  cv::Mat band_half, tmpl_half;
  cv::resize(band(band_even), band_half, cv::Size(band_even.width / 2, band_even.height / 2), 0, 0,
             cv::INTER_AREA);
  cv::resize(tmpl(tmpl_even), tmpl_half, cv::Size(tmpl_even.width / 2, tmpl_even.height / 2), 0, 0,
             cv::INTER_AREA);
  cv::Mat score_half(band_half.rows - tmpl_half.rows + 1, band_half.cols - tmpl_half.cols + 1,
                     CV_32FC1);
  cv::Mat hann;
  cv::createHanningWindow(hann, top.size(), CV_32F);
  double mn = 0, mx = 0;
  cv::Point amin, amax;
  std::vector<Probe> probes = {
      {"remap 16U 1280x1024 -> top (CV_16SC2 + 16UC1 maps)",
       [&] { cv::remap(raw, remapped, map_xy, map_frac, cv::INTER_LINEAR); }},
      {"Mat::convertTo 16U -> 32F (preallocated)", [&] { remapped.convertTo(remapped_f, CV_32F); }},
      {"matchTemplate TM_SQDIFF, template in its band (prealloc.)",
       [&] { cv::matchTemplate(band, tmpl, score, cv::TM_SQDIFF); }},
      {"matchTemplate TM_SQDIFF_NORMED, template in its band",
       [&] { cv::matchTemplate(band, tmpl, score, cv::TM_SQDIFF_NORMED); }},
      {"matchTemplate TM_CCOEFF_NORMED, template in its band",
       [&] { cv::matchTemplate(band, tmpl, score, cv::TM_CCOEFF_NORMED); }},
      {"resize INTER_AREA to half, search band (preallocated)",
       [&] { cv::resize(band(band_even), band_half, band_half.size(), 0, 0, cv::INTER_AREA); }},
      {"matchTemplate TM_CCOEFF_NORMED at half resolution",
       [&] { cv::matchTemplate(band_half, tmpl_half, score_half, cv::TM_CCOEFF_NORMED); }},
      {"minMaxLoc of the score", [&] { cv::minMaxLoc(score, &mn, &mx, &amin, &amax); }},
      {"Sobel 3x3 32F of the top view (preallocated)",
       [&] { cv::Sobel(top, gx, CV_32F, 1, 0, 3); }},
      {"GaussianBlur 5x5 32F of the top view (preallocated)",
       [&] { cv::GaussianBlur(top, blurred, cv::Size(5, 5), 0.0); }},
      {"phaseCorrelate of two top views with a Hanning window",
       [&] { benchmark::DoNotOptimize(cv::phaseCorrelate(top, remapped_f, hann)); }},
  };
  fmt::print(
      "\nOpenCV primitives, one thread, outputs preallocated, after 3 warm-up calls "
      "(top view {}x{}, template {}x{} in +-{} px):\n",
      top.cols, top.rows, tw, th, band_px);
  fmt::print("{:<56} {:>8} {:>10} {:>9}\n", "call", "new", "malloc", "ms");
  for (auto& p : probes) {
    for (int i = 0; i < 3; ++i) p.call();
    constexpr int kCalls = 10;
    const AllocCount a0 = allocNow();
    const auto t = Clock::now();
    for (int i = 0; i < kCalls; ++i) p.call();
    const double ms = seconds(t) * 1e3 / kCalls;
    const AllocCount a1 = allocNow();
    fmt::print("{:<56} {:>8.1f} {:>10} {:>9.3f}\n", p.what,
               static_cast<double>(a1.news - a0.news) / kCalls,
               TRAINMOUSE_BENCH_COUNT_MALLOC
                   ? fmt::format("{:.1f}", static_cast<double>(a1.mallocs - a0.mallocs) / kCalls)
                   : std::string("n/a"),
               ms);
  }
}

struct Data {
  Config config;
  std::vector<Frame> frames;
  std::vector<cv::Mat> tops;  // whole nominal top views of the frames
};

std::optional<Data> prepare(const Config& base) {
  const auto t0 = Clock::now();
  Data d;
  d.config = base;
  auto scenario = sim::builtinScenario("cruise-80");
  if (!scenario) return std::nullopt;
  sim::ScenarioOverrides o;
  o.frames = kFrames;
  o.drop_probability = 0.0;
  if (auto r = sim::applyOverrides(*scenario, o, base.track.rate_hz); !r) {
    fmt::print("timing: {}\n", r.error().message);
    return std::nullopt;
  }
  auto sim = sim::TrackSimulation::create(base, *scenario, sim::TrackSimulationOptions{});
  if (!sim) {
    fmt::print("timing: {}\n", sim.error().message);
    return std::nullopt;
  }
  for (std::int64_t k = (*sim)->firstFrame(); k < (*sim)->frameSlots(); ++k) {
    Frame f;
    f.frame = k;
    f.t_ns = (*sim)->captureTimeNs(k);
    (*sim)->render(k, f.image);
    d.frames.push_back(std::move(f));
    fmt::print(stderr, "\r[timing] rendering {}/{}", d.frames.size(), kFrames);
  }
  fmt::print(stderr, " ({:.0f} s)\n", seconds(t0));
  auto rectifier = mouse::Rectifier::create(base.track.model, base.rectified);
  if (!rectifier) {
    fmt::print("timing: Rectifier::create: {}\n", rectifier.error().message);
    return std::nullopt;
  }
  for (const Frame& f : d.frames) {
    cv::Mat top;
    rectifier->rectify(f.image, top);
    d.tops.push_back(top);
  }
  return d;
}

void registerBenchmarks(const Data& d) {
  for (const char* refinement : {"gradient_average", "lucas_kanade"}) {
    const std::string name = std::string("BM_TrackOdometer/") + refinement;
    benchmark::RegisterBenchmark(name.c_str(),
                                 [&d, r = std::string(refinement)](benchmark::State& st) {
                                   odometerBench(st, d.frames, d.config, r);
                                 })
        ->Unit(benchmark::kMillisecond)
        ->MinTime(2.0);
  }
  benchmark::RegisterBenchmark("BM_PhaseCorrelate/top_view",
                               [&d](benchmark::State& st) { phaseBench(st, d.tops); })
      ->Unit(benchmark::kMillisecond)
      ->MinTime(1.0);
}

void summary() {
  if (g_results.empty()) return;
  fmt::print(
      "\ntime per frame, one core (cruise-80, {} frames, timed after {} warm-up frames of "
      "each pass); targets: median <= 1.5 ms, p99 <= 3 ms, 0 allocations per frame\n",
      kFrames, kWarmup);
  fmt::print("{:<28} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8}  {}\n",
             "estimator", "samples", "p50 ms", "p99 ms", "max ms", "cpu p50", "cpu p99", "pose",
             "rectify", "match", "first", "new/frm", "mal/frm", "p50 / p99 / alloc");
  for (const Result& r : g_results) {
    const double allocs = TRAINMOUSE_BENCH_COUNT_MALLOC ? r.mallocs_per_frame : r.news_per_frame;
    fmt::print(
        "{:<28} {:>7} {:>7.3f} {:>7.3f} {:>7.3f} {:>7.3f} {:>7.3f} {:>7} {:>7} {:>7} {:>7} "
        "{:>8.2f} {:>8}  {} {} {} | cpu {} {}\n",
        r.name, r.samples, r.p50_ms, r.p99_ms, r.max_ms, r.cpu_p50_ms, r.cpu_p99_ms,
        fmtOr(r.pose_ms, "{:.3f}"), fmtOr(r.rectify_ms, "{:.3f}"), fmtOr(r.match_ms, "{:.3f}"),
        fmtOr(r.first_ms, "{:.1f}"), r.news_per_frame,
        TRAINMOUSE_BENCH_COUNT_MALLOC ? fmt::format("{:.2f}", r.mallocs_per_frame) : "n/a",
        verdict(r.p50_ms <= 1.5), verdict(r.p99_ms <= 3.0), verdict(allocs == 0.0),
        verdict(r.cpu_p50_ms <= 1.5), verdict(r.cpu_p99_ms <= 3.0));
  }
  double load[3] = {};
  if (getloadavg(load, 3) > 0)
    fmt::print(
        "(load average {:.2f}: wall-clock times count the time other processes take the "
        "core; cpu: this thread's CPU time)\n",
        load[0]);
  for (const Result& r : g_results)
    if (!r.alloc_pattern.empty()) fmt::print("{}\n", r.alloc_pattern);
  fmt::print(
      "(pose/rectify/match: mean of the estimate's stage times; first: the first frame "
      "after create, ms; mal/frm counts every malloc incl. cv::Mat buffers)\n");
}

}  // namespace timing

}  // namespace

int main(int argc, char** argv) {
  for (int i = 1; i < argc; ++i)  // Initialize() prints its own flags for --help and exits
    if (std::string_view(argv[i]) == "--help" || std::string_view(argv[i]) == "-h")
      fmt::print("{}\nGoogle Benchmark flags (timing part):\n", kUsage);
  std::fflush(stdout);
  benchmark::Initialize(&argc, argv);
  Options opt;
  std::string error;
  if (const char* env = std::getenv("TRAINMOUSE_BENCH_ONLY"); env && *env)
    if (!setOnly(opt, env, error)) {
      fmt::print(stderr, "TRAINMOUSE_BENCH_ONLY: {}\n", error);
      return 2;
    }
  for (int i = 1; i < argc; ++i) {
    const std::string_view a = argv[i];
    if (a.starts_with("--only=")) {
      if (!setOnly(opt, a.substr(7), error)) {
        fmt::print(stderr, "{}\n{}", error, kUsage);
        return 2;
      }
    } else if (a == "--full") {
      opt.full = true;
    } else if (a.starts_with("--seconds=")) {
      char* end = nullptr;
      const std::string v(a.substr(10));
      const double s = std::strtod(v.c_str(), &end);
      if (end == v.c_str() || *end != '\0' || !(s > 0.0)) {
        fmt::print(stderr, "--seconds: must be a number > 0, got '{}'\n", v);
        return 2;
      }
      opt.seconds = s;
    } else if (a.starts_with("--scenarios=")) {
      opt.scenario_names = splitList(a.substr(12));
    } else if (a.starts_with("--config=")) {
      opt.config = std::string(a.substr(9));
    } else if (a == "--help" || a == "-h") {
      fmt::print("{}", kUsage);
      return 0;
    } else {
      fmt::print(stderr, "unknown argument '{}'\n{}", a, kUsage);
      return 2;
    }
  }
  auto config = loadConfig(opt.config);
  if (!config) {
    fmt::print(stderr, "{}\n", config.error().message);
    return 2;
  }
  // Per-frame estimator messages would drown the tables.
  LoggingConfig quiet = config->logging;
  quiet.level = "warn";
  if (auto r = configureLogging(quiet); !r) fmt::print(stderr, "{}\n", r.error().message);

  const auto t0 = Clock::now();
  if (opt.sweep) sweep::run(config->simulator.threads);
  if (opt.scenarios) scenarios::run(*config, opt);
  if (opt.timing) {
    fmt::print("\n== Part 3: time and allocations per frame (one OpenCV thread)\n");
    std::fflush(stdout);
    auto data = timing::prepare(*config);
    if (data) {
      timing::registerBenchmarks(*data);
      benchmark::RunSpecifiedBenchmarks();
      benchmark::Shutdown();
      timing::summary();
      timing::probeOpenCv(data->frames, data->tops.back(), *config);
    }
  }
  fmt::print("\n(bench_mouse: {:.0f} s)\n", seconds(t0));
  return 0;
}
