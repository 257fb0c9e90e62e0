#include "app/run_calibration.hpp"

#include <fmt/format.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <optional>

#include "app/replay.hpp"
#include "core/text.hpp"

namespace trainmouse::app {

namespace {

constexpr int kExitOk = 0;
constexpr int kExitFailed = 1;
constexpr int kExitBadInput = 2;
// The chainage offset is unknown before the fixes: a prior that says nothing.
constexpr double kOffsetPriorVar = 1e12;  // m^2
constexpr int kIterations = 4;            // Gauss-Newton: 1 / (1 + k) is nearly linear

std::optional<int> constructionOf(std::string_view name) {
  for (int c = 0; c < kTrackConstructions; ++c)
    if (name == constructionName(static_cast<TrackConstruction>(c))) return c;
  return std::nullopt;
}

// D_c(t): the distance read on each construction up to t, linear between the rows.
std::array<double, kTrackConstructions> readDistanceAt(const std::vector<ReadDistanceSample>& run,
                                                       std::int64_t t_ns) {
  std::array<double, kTrackConstructions> d{};
  for (std::size_t i = 1; i < run.size(); ++i) {
    const ReadDistanceSample& a = run[i - 1];
    const ReadDistanceSample& b = run[i];
    if (a.t_ns >= t_ns) break;
    const double share =
        b.t_ns <= t_ns ? 1.0
                       : static_cast<double>(t_ns - a.t_ns) / static_cast<double>(b.t_ns - a.t_ns);
    d[static_cast<std::size_t>(b.construction)] += share * (b.s_m - a.s_m);
  }
  return d;
}

}  // namespace

Expected<std::vector<ReadDistanceSample>> readRunDistances(const std::filesystem::path& csv) {
  const std::string name = csv.string();
  std::ifstream in(csv);
  if (!in) return fail(fmt::format("{}: cannot be opened: {}", name, systemErrorText(errno)));
  std::string line;
  int number = 0;
  std::optional<std::size_t> col_t, col_s, col_c, col_abs, col_k;
  std::size_t columns = 0;
  std::vector<ReadDistanceSample> run;
  while (std::getline(in, line)) {
    ++number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto cells = splitCsvLine(line);
    if (number == 1) {
      for (std::size_t i = 0; i < cells.size(); ++i) {
        if (cells[i] == "t_ns") col_t = i;
        if (cells[i] == "s_m") col_s = i;
        if (cells[i] == "construction") col_c = i;
        if (cells[i] == "chainage_absolute") col_abs = i;
        if (cells[i] == "scale_error") col_k = i;
      }
      if (!col_t || !col_s || !col_c || !col_abs || !col_k)
        return fail(
            fmt::format("{}:1: the header must name t_ns, s_m, construction, chainage_absolute and "
                        "scale_error (the CSV of trainmouse run --output or replay -o)",
                        name));
      columns = cells.size();
      continue;
    }
    if (line.empty()) continue;
    if (cells.size() != columns)
      return fail(
          fmt::format("{}:{}: expected {} columns, got {}", name, number, columns, cells.size()));
    ReadDistanceSample r;
    const std::string t_text(cells[*col_t]);
    char* end = nullptr;
    errno = 0;
    const long long t = std::strtoll(t_text.c_str(), &end, 10);
    if (t_text.empty() || *end != '\0' || errno != 0 || t < 0)
      return fail(fmt::format("{}:{}: t_ns: expected a non-negative integer, got '{}'", name,
                              number, t_text));
    r.t_ns = t;
    if (!run.empty() && r.t_ns <= run.back().t_ns)
      return fail(fmt::format("{}:{}: t_ns: not increasing ({} after {})", name, number, r.t_ns,
                              run.back().t_ns));
    const auto s = parseDouble(cells[*col_s]);
    if (!s || !std::isfinite(*s))
      return fail(fmt::format("{}:{}: s_m: expected a finite number, got '{}'", name, number,
                              cells[*col_s]));
    r.s_m = *s;
    // Only a run whose fusion applied no scale and no fix has s_m = the distance as read.
    const auto k = parseDouble(cells[*col_k]);
    if (cells[*col_abs] != "0" || !k || *k != 0.0)
      return fail(fmt::format(
          "{}:{}: the run used fixes or a scale calibration (chainage_absolute {}, scale_error "
          "{}): its s_m is not the distance as read; replay its recording without --fixes and "
          "fusion.calibration_file, or calibrate from the sequence",
          name, number, cells[*col_abs], cells[*col_k]));
    const auto c = constructionOf(cells[*col_c]);
    if (!c)
      return fail(fmt::format("{}:{}: construction: expected flush, ballasted or slab, got '{}'",
                              name, number, cells[*col_c]));
    r.construction = *c;
    run.push_back(r);
  }
  if (run.size() < 2) return fail(fmt::format("{}: fewer than two rows", name));
  return run;
}

Expected<fusion::ScaleCalibration> calibrateFromReadDistances(
    const Config& config, const std::vector<ReadDistanceSample>& run,
    const std::vector<fusion::PositionFix>& fixes) {
  std::vector<fusion::PositionFix> used;
  for (const auto& f : fixes) {
    if (f.t_ns < run.front().t_ns || f.t_ns > run.back().t_ns)
      return fail(fmt::format("the fix at t_ns {} lies outside the run ({} .. {})", f.t_ns,
                              run.front().t_ns, run.back().t_ns));
    used.push_back(f);
  }
  if (used.size() < 2)
    return fail(fmt::format(
        "{} fix(es) in the run: two or more fixes are needed to learn the scale", used.size()));
  std::vector<std::array<double, kTrackConstructions>> D;
  D.reserve(used.size());
  for (const auto& f : used) D.push_back(readDistanceAt(run, f.t_ns));

  // Unknowns: the chainage offset c and the three scale errors k (prior: the error budget).
  const fusion::ScaleState prior = fusion::scalePriorFromConfig(config);
  const Eigen::Matrix3d prior_info = prior.covariance.ldlt().solve(Eigen::Matrix3d::Identity());
  if (!prior_info.allFinite())
    return fail("the scale prior of the config (track and fusion sigmas) is singular");
  Eigen::Vector4d theta = Eigen::Vector4d::Zero();
  theta[0] = used.front().s_m - (D.front()[0] + D.front()[1] + D.front()[2]);
  Eigen::Matrix4d A;
  for (int it = 0; it < kIterations; ++it) {
    A.setZero();
    Eigen::Vector4d b = Eigen::Vector4d::Zero();
    A(0, 0) = 1.0 / kOffsetPriorVar;
    A.block<3, 3>(1, 1) = prior_info;
    b.segment<3>(1) = -prior_info * theta.segment<3>(1);  // toward the prior mean 0
    for (std::size_t j = 0; j < used.size(); ++j) {
      Eigen::Vector4d h;
      double model = theta[0];
      h[0] = 1.0;
      for (int c = 0; c < kTrackConstructions; ++c) {
        const double k = theta[1 + c];
        const double dc = D[j][static_cast<std::size_t>(c)];
        model += dc / (1.0 + k);
        h[1 + c] = -dc / ((1.0 + k) * (1.0 + k));
      }
      const double w = 1.0 / used[j].var_s;
      A.noalias() += w * h * h.transpose();
      b.noalias() += w * h * (used[j].s_m - model);
    }
    const Eigen::Vector4d step = A.ldlt().solve(b);
    if (!step.allFinite()) return fail("the fixes do not determine a scale (singular system)");
    theta += step;
  }
  const Eigen::Matrix4d cov = A.ldlt().solve(Eigen::Matrix4d::Identity());
  fusion::ScaleCalibration cal;
  for (int c = 0; c < kTrackConstructions; ++c)
    cal.scale_error[static_cast<std::size_t>(c)] = theta[1 + c];
  cal.covariance = 0.5 * (cov.block<3, 3>(1, 1) + cov.block<3, 3>(1, 1).transpose());
  double distance = 0.0;
  for (int c = 0; c < kTrackConstructions; ++c)
    distance +=
        std::abs(D.back()[static_cast<std::size_t>(c)] - D.front()[static_cast<std::size_t>(c)]);
  cal.distance_m = distance;
  cal.fixes = static_cast<int>(used.size());
  cal.camera_fingerprint = fusion::cameraFingerprint(config.track.model);
  return cal;
}

int runCalibrateFromCsv(const Config& config, const std::filesystem::path& csv,
                        const std::filesystem::path& fixes_file, const std::filesystem::path& out) {
  if (fixes_file.empty()) {
    std::fprintf(stderr,
                 "trainmouse calibrate: %s is a run's CSV: give the surveyed fixes with --fixes\n",
                 csv.string().c_str());
    return kExitBadInput;
  }
  auto run = readRunDistances(csv);
  if (!run) {
    std::fprintf(stderr, "trainmouse calibrate: %s\n", run.error().message.c_str());
    return kExitBadInput;
  }
  auto fixes = readFixes(fixes_file);
  if (!fixes) {
    std::fprintf(stderr, "trainmouse calibrate: %s\n", fixes.error().message.c_str());
    return kExitBadInput;
  }
  auto cal = calibrateFromReadDistances(config, *run, *fixes);
  if (!cal) {
    std::fprintf(stderr, "trainmouse calibrate: %s: %s\n", csv.string().c_str(),
                 cal.error().message.c_str());
    return kExitFailed;
  }
  cal->software_version = PROJECT_VERSION_TEXT;
  cal->written_unix_s = std::chrono::duration_cast<std::chrono::seconds>(
                            std::chrono::system_clock::now().time_since_epoch())
                            .count();
  if (auto w = fusion::writeScaleCalibration(out, *cal); !w) {
    std::fprintf(stderr, "trainmouse calibrate: %s\n", w.error().message.c_str());
    return kExitFailed;
  }
  std::printf(
      "scale calibration written to %s: flush %+.6f +- %.6f, ballasted %+.6f +- %.6f, slab "
      "%+.6f +- %.6f (%d fixes over %.1f m, from the run's CSV)\n",
      out.string().c_str(), cal->scale_error[0], std::sqrt(cal->covariance(0, 0)),
      cal->scale_error[1], std::sqrt(cal->covariance(1, 1)), cal->scale_error[2],
      std::sqrt(cal->covariance(2, 2)), cal->fixes, cal->distance_m);
  return kExitOk;
}

}  // namespace trainmouse::app
