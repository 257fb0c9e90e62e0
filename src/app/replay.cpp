#include "app/replay.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <fstream>
#include <limits>
#include <mutex>
#include <opencv2/core/utility.hpp>
#include <span>
#include <stop_token>
#include <thread>
#include <utility>

#include "app/camera_sources.hpp"
#include "app/debug_video.hpp"
#include "app/tag_fixes.hpp"
#include "core/logging.hpp"
#include "core/text.hpp"
#include "fusion/scale_calibration.hpp"
#include "output/candump_log.hpp"

namespace trainmouse::app {

namespace {

constexpr int kExitOk = 0;
constexpr int kExitFailed = 1;
constexpr int kExitBadInput = 2;

constexpr double kRelativeTolerance = 1e-9;
constexpr double kErrorRatioOffsetM = 20.0;  // max |e| / (d + 20 m)

bool sameReal(double a, double b) {
  return a == b || std::abs(a - b) <= kRelativeTolerance * std::max(std::abs(a), std::abs(b));
}

std::string formatArray(std::span<const double> v) {
  std::string out = "[";
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (i) out += ", ";
    out += formatNumber(v[i]);
  }
  return out + "]";
}

// ---------------------------------------------------------------------------------------------
// PNG decoding ahead of the processing loop (--threads > 1): one producer, bounded queue. The
// frames still come out strictly in order, so the output does not depend on it.
class FramePrefetcher {
 public:
  FramePrefetcher(const SequenceReader& reader, std::size_t depth)
      : reader_(reader), depth_(depth), thread_([this](const std::stop_token& st) { run(st); }) {}
  FramePrefetcher(const FramePrefetcher&) = delete;
  FramePrefetcher& operator=(const FramePrefetcher&) = delete;

  // The next frame in order (or the error that stopped the producer). Call at most once per
  // frame, and not again after an error.
  Expected<cv::Mat> next() {
    std::unique_lock lock(mutex_);
    ready_.wait(lock, [&] { return !queue_.empty(); });
    Expected<cv::Mat> item = std::move(queue_.front());
    queue_.pop_front();
    lock.unlock();
    space_.notify_one();
    return item;
  }

 private:
  void run(const std::stop_token& stop) {
    const std::size_t n = reader_.frames(SequenceCamera::Track).size();
    for (std::size_t i = 0; i < n; ++i) {
      Expected<cv::Mat> image = reader_.readFrame(SequenceCamera::Track, i);
      const bool ok = image.has_value();
      {
        std::unique_lock lock(mutex_);
        if (!space_.wait(lock, stop, [&] { return queue_.size() < depth_; })) return;
        queue_.push_back(std::move(image));
      }
      ready_.notify_one();
      if (!ok) return;
    }
  }

  const SequenceReader& reader_;
  const std::size_t depth_;
  std::mutex mutex_;
  std::condition_variable_any space_;  // waits with the jthread's stop token
  std::condition_variable ready_;
  std::deque<Expected<cv::Mat>> queue_;
  std::jthread thread_;  // last: starts after, and is joined before, everything above
};

// ---------------------------------------------------------------------------------------------
// Buffered CSV output with every write checked (a full disk is an error, not a short file).
class CsvFile {
 public:
  CsvFile() = default;
  CsvFile(const CsvFile&) = delete;
  CsvFile& operator=(const CsvFile&) = delete;
  ~CsvFile() {
    if (file_) std::fclose(file_);
  }

  Expected<void> open(const std::filesystem::path& path) {
    path_ = path.string();
    file_ = std::fopen(path_.c_str(), "wb");
    if (!file_)
      return fail(fmt::format("{}: cannot be created: {}", path_, systemErrorText(errno)));
    buffer_.resize(1 << 20);
    std::setvbuf(file_, buffer_.data(), _IOFBF, buffer_.size());
    return {};
  }

  Expected<void> writeLine(const std::string& line) {
    if (std::fwrite(line.data(), 1, line.size(), file_) != line.size() ||
        std::fputc('\n', file_) == EOF)
      return writeError();
    return {};
  }

  Expected<void> close() {
    std::FILE* f = std::exchange(file_, nullptr);
    const bool flushed = std::fflush(f) == 0 && !std::ferror(f);
    const int err = errno;
    const bool closed = std::fclose(f) == 0;
    if (!flushed || !closed)
      return fail(
          fmt::format("{}: write failed: {}", path_, systemErrorText(flushed ? errno : err)));
    return {};
  }

 private:
  Expected<void> writeError() const {
    return fail(fmt::format("{}: write failed: {}", path_, systemErrorText(errno)));
  }

  std::string path_;
  std::FILE* file_ = nullptr;
  std::vector<char> buffer_;
};

// A status text as one CSV field (the formats never quote).
std::string csvField(std::string_view text) {
  std::string out(text);
  for (char& c : out)
    if (c == ',' || c == '\n' || c == '\r' || c == '"') c = ';';
  return out;
}

double medianOf(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

// Nearest-rank percentile of a sorted vector, p in (0, 100].
double percentileOfSorted(const std::vector<double>& sorted, double p) {
  if (sorted.empty()) return 0.0;
  const auto rank =
      static_cast<std::size_t>(std::ceil(p / 100.0 * static_cast<double>(sorted.size())));
  return sorted[std::clamp<std::size_t>(rank, 1, sorted.size()) - 1];
}

std::string signedNumber(double v, int decimals) {
  if (std::isnan(v)) return "n/a";
  return fmt::format("{:+.{}f}", v, decimals);
}

}  // namespace

// ---------------------------------------------------------------------------------------------

std::vector<std::string> calibrationMismatches(const SequenceInfo& sequence,
                                               const std::string& sequence_file,
                                               const Config& config) {
  std::vector<std::string> out;
  auto report = [&](std::string_view key, const std::string& seq_value,
                    const std::string& cfg_value) {
    out.push_back(fmt::format(
        "{}: {} = {} does not match {} {} = {} (the replay needs the calibration the sequence was "
        "recorded with)",
        sequence_file, key, seq_value, config.source_file, key, cfg_value));
  };
  auto integer = [&](std::string_view key, int s, int c) {
    if (s != c) report(key, std::to_string(s), std::to_string(c));
  };
  auto real = [&](std::string_view key, double s, double c) {
    if (!sameReal(s, c)) report(key, formatNumber(s), formatNumber(c));
  };
  auto array = [&](std::string_view key, std::span<const double> s, std::span<const double> c) {
    bool same = s.size() == c.size();
    for (std::size_t i = 0; same && i < s.size(); ++i) same = sameReal(s[i], c[i]);
    if (!same) report(key, formatArray(s), formatArray(c));
  };

  real("track_gauge_m", sequence.track_gauge_m, config.track_gauge_m);
  const CameraModel& s = sequence.track;
  const CameraModel& c = config.track.model;
  integer("cameras.track.width", s.width, c.width);
  integer("cameras.track.height", s.height, c.height);
  integer("cameras.track.bit_depth", s.bit_depth, c.bit_depth);
  array("cameras.track.K", s.K, c.K);
  array("cameras.track.distortion", s.distortion, c.distortion);
  real("cameras.track.mount.x_m", s.mount.x_m, c.mount.x_m);
  real("cameras.track.mount.y_m", s.mount.y_m, c.mount.y_m);
  real("cameras.track.mount.height_m", s.mount.height_m, c.mount.height_m);
  real("cameras.track.mount.pitch_rad", s.mount.pitch_rad, c.mount.pitch_rad);
  real("cameras.track.mount.roll_rad", s.mount.roll_rad, c.mount.roll_rad);
  real("cameras.track.mount.yaw_rad", s.mount.yaw_rad, c.mount.yaw_rad);
  return out;
}

std::string replayCsvHeader() {
  return "t_ns,s_m,v_mps,heading_rad,yaw_rate_rps,var_s,var_v,var_heading,valid,standstill,"
         "mouse_dx_px,mouse_dy_px,sigma_z,frame,status,keyframe,keyframe_switched,gain,match_ratio,"
         "pitch_rad,height_m,lateral_m,curvature_1pm,rail_rms_px,rail_points,"
         "mouse_s_m,mouse_v_mps,mouse_valid,a_mps2,cov_sv,s_lower_m,s_upper_m,v_lower_mps,"
         "v_upper_mps,chainage_absolute,direction,state,degraded_reasons,motion_start,scale_error,"
         "var_yaw_rate,sfm_status,sfm_keyframe,sfm_features,sfm_kept,sfm_rejected,sfm_yaw_rad,"
         "sfm_var_yaw,sfm_yaw_rate_rps,sfm_pitch_rate_rps,sfm_roll_rate_rps,sfm_rms_px,"
         "curvature_rate_1pm2,construction,bed_depth_m,raised_step,var_scale,head_width_m";
}

std::string replayCsvRow(const pipeline::NavigationStep::Output& out) {
  const mouse::OdometryEstimate& e = out.odometry;
  const fusion::FusedEstimate& f = out.fused;
  const NavigationReport& r = out.report;
  std::string row = fmt::format(
      "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}", f.t_ns,
      formatNumber(f.s_m), formatNumber(f.v_mps), formatNumber(f.heading_rad),
      formatNumber(f.yaw_rate_rps), formatNumber(f.var_s), formatNumber(f.var_v),
      formatNumber(f.var_heading), r.valid ? 1 : 0, f.standstill ? 1 : 0, formatNumber(e.dx_px),
      formatNumber(e.dy_px), formatNumber(e.sigma_z), e.frame, csvField(e.status), e.keyframe,
      e.keyframe_switched ? 1 : 0, formatNumber(e.gain), formatNumber(e.match_ratio),
      formatNumber(e.pose.mount.pitch_rad), formatNumber(e.pose.mount.height_m),
      formatNumber(e.pose.mount.y_m), formatNumber(e.pose.curvature_1pm),
      formatNumber(e.pose.rms_px), e.pose.edge_points);
  row += fmt::format(",{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}", formatNumber(e.s_m),
                     formatNumber(e.v_mps), e.valid ? 1 : 0, formatNumber(f.a_mps2),
                     formatNumber(f.cov_sv), formatNumber(f.s_lower_m), formatNumber(f.s_upper_m),
                     formatNumber(f.v_lower_mps), formatNumber(f.v_upper_mps),
                     f.chainage_absolute ? 1 : 0, static_cast<int>(r.direction),
                     static_cast<int>(r.state), r.degraded_reasons, f.motion_start ? 1 : 0,
                     formatNumber(f.scale_error), formatNumber(f.var_yaw_rate));
  // The SfM module alone: its rotation since its keyframe and the mean rates over that time
  // (NaN when it gave none this frame).
  const sfm::SfmResult& m = out.sfm;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  auto value = [&m, nan](double v) { return formatNumber(m.valid ? v : nan); };
  row +=
      fmt::format(",{},{},{},{},{},{},{},{},{},{},{}", csvField(m.status), m.keyframe, m.features,
                  m.kept, m.rejected, value(m.yaw_rad), value(m.var_yaw), value(m.yaw_rate_rps),
                  value(m.pitch_rate_rps), value(m.roll_rate_rps), value(m.rms_px));
  row += fmt::format(",{},{},{},{},{},{}", formatNumber(e.pose.curvature_rate_1pm2),
                     constructionName(e.construction), formatNumber(e.bed_depth_m),
                     formatNumber(e.pose.raised_step), formatNumber(f.var_scale),
                     formatNumber(e.pose.head_width_m));
  return row;
}

ReplayFrame replayFrame(const pipeline::NavigationStep::Output& out) {
  const mouse::OdometryEstimate& e = out.odometry;
  const fusion::FusedEstimate& fu = out.fused;
  ReplayFrame f;
  f.frame = e.frame;
  f.t_ns = e.t_ns;
  f.s_m = fu.s_m;
  f.v_mps = fu.v_mps;
  f.valid = out.report.valid;
  f.var_s = fu.var_s;
  f.var_v = fu.var_v;
  f.cov_sv = fu.cov_sv;
  f.s_lower_m = fu.s_lower_m;
  f.s_upper_m = fu.s_upper_m;
  f.v_lower_mps = fu.v_lower_mps;
  f.v_upper_mps = fu.v_upper_mps;
  f.chainage_absolute = fu.chainage_absolute;
  f.heading_rad = fu.heading_rad;
  f.var_heading = fu.var_heading;
  f.mouse_s_m = e.s_m;
  f.mouse_valid = e.valid;
  f.standstill = fu.standstill;
  f.pose_valid = e.pose.valid;
  f.pitch_rad = e.pose.mount.pitch_rad;
  f.height_m = e.pose.mount.height_m;
  f.time_total_ns = e.time_total_ns;
  f.time_pose_ns = e.time_pose_ns;
  f.time_rectify_ns = e.time_rectify_ns;
  f.time_match_ns = e.time_match_ns;
  return f;
}

Expected<std::vector<fusion::PositionFix>> readFixes(const std::filesystem::path& path) {
  const std::string name = path.string();
  std::ifstream in(path);
  if (!in) return fail(fmt::format("{}: cannot be opened: {}", name, systemErrorText(errno)));
  std::string line;
  std::vector<fusion::PositionFix> fixes;
  int number = 0;
  bool with_id = false;
  while (std::getline(in, line)) {
    ++number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto split = splitCsvLine(line);
    const std::vector<std::string> cells(split.begin(), split.end());
    if (number == 1) {
      with_id = line == "t_ns,s_m,sigma_m,tag_id";
      if (!with_id && line != "t_ns,s_m,sigma_m")
        return fail(
            fmt::format("{}:1: header must be t_ns,s_m,sigma_m[,tag_id], got '{}'", name, line));
      continue;
    }
    if (line.empty()) continue;
    const std::size_t want = with_id ? 4 : 3;
    if (cells.size() != want)
      return fail(
          fmt::format("{}:{}: expected {} columns, got {}", name, number, want, cells.size()));
    fusion::PositionFix fix;
    char* end = nullptr;
    errno = 0;
    const long long t = std::strtoll(cells[0].c_str(), &end, 10);
    if (cells[0].empty() || *end != '\0' || errno != 0 || t < 0)
      return fail(fmt::format("{}:{}: t_ns: expected a non-negative integer, got '{}'", name,
                              number, cells[0]));
    fix.t_ns = t;
    const auto s_m = parseDouble(cells[1]);
    if (!s_m || !std::isfinite(*s_m))
      return fail(
          fmt::format("{}:{}: s_m: expected a finite number, got '{}'", name, number, cells[1]));
    const auto sigma = parseDouble(cells[2]);
    if (!sigma || !(*sigma > 0.0) || !std::isfinite(*sigma))
      return fail(
          fmt::format("{}:{}: sigma_m: expected a number > 0, got '{}'", name, number, cells[2]));
    fix.s_m = *s_m;
    fix.var_s = *sigma * *sigma;
    if (with_id) {
      errno = 0;
      const long id = std::strtol(cells[3].c_str(), &end, 10);
      if (cells[3].empty() || *end != '\0' || errno != 0 || id < 0 || id > 2147483647)
        return fail(fmt::format("{}:{}: tag_id: expected a non-negative integer, got '{}'", name,
                                number, cells[3]));
      fix.tag_id = static_cast<std::int32_t>(id);
    }
    if (!fixes.empty() && fix.t_ns <= fixes.back().t_ns)
      return fail(fmt::format("{}:{}: t_ns: must increase, {} follows {}", name, number, fix.t_ns,
                              fixes.back().t_ns));
    fixes.push_back(fix);
  }
  if (number == 0) return fail(fmt::format("{}: empty (no header)", name));
  return fixes;
}

ReplaySummary summarizeReplay(const std::string& sequence, std::size_t frames_in_sequence,
                              const std::vector<ReplayFrame>& frames,
                              const mouse::OdometryCounters& counters,
                              const fusion::FusionCounters& fusion_counters,
                              const std::optional<GroundTruth>& truth, const Mount& config_mount) {
  ReplaySummary s;
  s.fusion_counters = fusion_counters;
  s.sequence = sequence;
  s.frames_in_sequence = frames_in_sequence;
  s.frames_processed = frames.size();
  s.complete = frames.size() == frames_in_sequence;
  s.counters = counters;
  for (const auto& f : frames) {
    s.valid_frames += f.valid ? 1 : 0;
    s.standstill_frames += f.standstill ? 1 : 0;
  }
  s.valid_percent = frames.empty() ? 0.0
                                   : 100.0 * static_cast<double>(s.valid_frames) /
                                         static_cast<double>(frames.size());

  // Frame times.
  if (!frames.empty()) {
    std::vector<double> total, pose, rectify, match;
    for (const auto& f : frames) {
      total.push_back(static_cast<double>(f.time_total_ns) * 1e-6);
      pose.push_back(static_cast<double>(f.time_pose_ns) * 1e-6);
      rectify.push_back(static_cast<double>(f.time_rectify_ns) * 1e-6);
      match.push_back(static_cast<double>(f.time_match_ns) * 1e-6);
    }
    std::sort(total.begin(), total.end());
    s.time_median_ms = total[total.size() / 2];
    s.time_p99_ms = percentileOfSorted(total, 99.0);
    s.time_max_ms = total.back();
    s.pose_median_ms = medianOf(std::move(pose));
    s.rectify_median_ms = medianOf(std::move(rectify));
    s.match_median_ms = medianOf(std::move(match));
  }

  if (!truth || truth->rows.empty() || frames.empty()) return s;
  const auto& rows = truth->rows;
  auto rowAt = [&](std::int64_t t_ns) -> const GroundTruthRow* {
    const auto it =
        std::lower_bound(rows.begin(), rows.end(), t_ns,
                         [](const GroundTruthRow& r, std::int64_t t) { return r.t_ns < t; });
    return it != rows.end() && it->t_ns == t_ns ? &*it : nullptr;
  };
  const GroundTruthRow* first = rowAt(frames.front().t_ns);
  if (!first) return s;  // the distance is defined from the first processed frame
  s.has_truth = true;

  auto column = [&](std::string_view name) -> std::optional<std::size_t> {
    const auto& cols = truth->extra_columns;
    const auto it = std::find(cols.begin(), cols.end(), name);
    if (it == cols.end()) return std::nullopt;
    return static_cast<std::size_t>(it - cols.begin());
  };
  const auto pitch_col = column("body_pitch_rad");
  const auto bounce_col = column("bounce_m");
  s.has_suspension_truth = pitch_col && bounce_col;

  double speed_sq = 0.0, pitch_sq = 0.0, height_sq = 0.0, heading_sq = 0.0;
  std::size_t heading_frames = 0;
  const boost::math::chi_squared chi1(1.0), chi2(2.0);
  const double lo1 = boost::math::quantile(chi1, 0.025), hi1 = boost::math::quantile(chi1, 0.975);
  const double lo2 = boost::math::quantile(chi2, 0.025), hi2 = boost::math::quantile(chi2, 0.975);
  std::size_t in_s = 0, in_v = 0, in_sv = 0, cover_s = 0, cover_v = 0;
  double sum_s = 0.0, sum_v = 0.0, sum_sv = 0.0;
  const GroundTruthRow* previous_row = nullptr;
  const ReplayFrame* previous_frame = nullptr;
  for (const auto& f : frames) {
    const GroundTruthRow* row = rowAt(f.t_ns);
    if (!row) {
      previous_row = nullptr;
      continue;
    }
    ++s.truth_frames;
    const double d = row->s_m - first->s_m;
    const double e = f.s_m - (f.chainage_absolute ? row->s_m : d);
    s.mouse_final_error_m = f.mouse_s_m - d;
    s.distance_m = d;
    s.final_error_m = e;
    const double ratio = 100.0 * std::abs(e) / (std::abs(d) + kErrorRatioOffsetM);
    if (ratio > s.max_error_ratio_percent) {
      s.max_error_ratio_percent = ratio;
      s.max_error_ratio_at_m = d;
    }
    if (f.valid) {  // an invalid frame has no speed to compare (e.g. the first frame)
      ++s.speed_frames;
      const double dv = f.v_mps - row->v_mps;
      const double dv_kmh = dv * 3.6;
      speed_sq += dv_kmh * dv_kmh;
      s.speed_max_error_kmh = std::max(s.speed_max_error_kmh, std::abs(dv_kmh));
      // Honesty: the covariance against the actual error.
      const double det = f.var_s * f.var_v - f.cov_sv * f.cov_sv;
      if (f.var_s > 0.0 && f.var_v > 0.0 && det > 0.0) {
        ++s.nees_frames;
        const double ns = e * e / f.var_s, nv = dv * dv / f.var_v;
        const double nsv = (f.var_v * e * e - 2.0 * f.cov_sv * e * dv + f.var_s * dv * dv) / det;
        sum_s += ns;
        sum_v += nv;
        sum_sv += nsv;
        in_s += ns >= lo1 && ns <= hi1;
        in_v += nv >= lo1 && nv <= hi1;
        in_sv += nsv >= lo2 && nsv <= hi2;
      }
      const double s_true = f.chainage_absolute ? row->s_m : d;
      cover_s += s_true >= f.s_lower_m && s_true <= f.s_upper_m;
      cover_v += row->v_mps >= f.v_lower_mps && row->v_mps <= f.v_upper_mps;
      const double envelope = 5.0 + 0.05 * std::abs(d);
      s.max_bound_envelope_ratio =
          std::max(s.max_bound_envelope_ratio, 0.5 * (f.s_upper_m - f.s_lower_m) / envelope);
      const double dh = f.heading_rad - (row->heading_rad - first->heading_rad);
      heading_sq += dh * dh;
      ++heading_frames;
    }
    if (s.has_suspension_truth && f.pose_valid) {
      ++s.pose_frames;
      const double dp = f.pitch_rad - (config_mount.pitch_rad + row->extra[*pitch_col]);
      const double dh = f.height_m - (config_mount.height_m + row->extra[*bounce_col]);
      pitch_sq += dp * dp;
      height_sq += dh * dh;
    }
    if (row->v_mps == 0.0) {
      ++s.truth_rest_frames;
      if (previous_row && previous_row->v_mps == 0.0)
        s.rest_distance_m += std::abs(f.s_m - previous_frame->s_m);
    }
    previous_row = row;
    previous_frame = &f;
  }
  s.final_error_percent = s.distance_m != 0.0 ? 100.0 * s.final_error_m / s.distance_m
                                              : std::numeric_limits<double>::quiet_NaN();
  if (s.speed_frames > 0) {
    s.speed_rms_error_kmh = std::sqrt(speed_sq / static_cast<double>(s.speed_frames));
    s.s_bounds_cover = static_cast<double>(cover_s) / static_cast<double>(s.speed_frames);
    s.v_bounds_cover = static_cast<double>(cover_v) / static_cast<double>(s.speed_frames);
  }
  if (heading_frames > 0)
    s.heading_rms_error_mrad = 1e3 * std::sqrt(heading_sq / static_cast<double>(heading_frames));
  if (s.nees_frames > 0) {
    const double n = static_cast<double>(s.nees_frames);
    s.nees_s_inside = static_cast<double>(in_s) / n;
    s.nees_v_inside = static_cast<double>(in_v) / n;
    s.nees_sv_inside = static_cast<double>(in_sv) / n;
    s.nees_s_mean = sum_s / n;
    s.nees_v_mean = sum_v / n;
    s.nees_sv_mean = sum_sv / n;
  }
  if (s.pose_frames > 0) {
    s.pitch_rms_error_mrad = 1e3 * std::sqrt(pitch_sq / static_cast<double>(s.pose_frames));
    s.height_rms_error_mm = 1e3 * std::sqrt(height_sq / static_cast<double>(s.pose_frames));
  }
  return s;
}

std::string formatReplaySummary(const ReplaySummary& s) {
  std::string out;
  out += fmt::format("sequence: {}\n", s.sequence);
  out += fmt::format("frames processed: {} of {}{}\n", s.frames_processed, s.frames_in_sequence,
                     s.complete ? "" : " (stopped at an error)");
  out += fmt::format("valid frames: {} ({:.1f} %)\n", s.valid_frames, s.valid_percent);
  out += fmt::format("standstill frames: {}\n", s.standstill_frames);
  out += fmt::format(
      "keyframe switches: {}\nwide searches: {}\nambiguous matches: {}\nrail-pose failures: {}\n"
      "frame gaps: {}\n",
      s.counters.keyframe_switches, s.counters.wide_searches, s.counters.ambiguous,
      s.counters.pose_failures, s.counters.gaps);
  const auto& fc = s.fusion_counters;
  out += fmt::format(
      "fusion: shifts accepted {}, rejected {}, missing {} (manoeuvres {}); standstill updates {} "
      "(rejected {}); "
      "curvature updates {} (rejected {}); fixes accepted {}, rejected {}, late {}, dropped {}; "
      "correlator variance scaled by {:.2f} at the end\n",
      fc.shifts_accepted, fc.shifts_rejected, fc.shifts_missing, fc.manoeuvres,
      fc.standstill_accepted, fc.standstill_rejected, fc.curvature_accepted, fc.curvature_rejected,
      fc.fixes_accepted, fc.fixes_rejected, fc.fixes_late, fc.fixes_dropped, fc.shift_noise_scale);
  if (!s.has_truth) {
    out += "ground truth: none\n";
  } else {
    out += fmt::format("ground truth: {} frames\n", s.truth_frames);
    out += fmt::format("  distance travelled: {:.3f} m\n", s.distance_m);
    out += fmt::format("  final distance error: {} m ({} % of distance)\n",
                       signedNumber(s.final_error_m, 4), signedNumber(s.final_error_percent, 4));
    out += fmt::format("  max |error| / (distance + 20 m): {:.4f} % (at {:.1f} m)\n",
                       s.max_error_ratio_percent, s.max_error_ratio_at_m);
    out += fmt::format("  correlator alone: final distance error {} m\n",
                       signedNumber(s.mouse_final_error_m, 4));
    if (s.speed_frames > 0) {
      out += fmt::format("  speed error: rms {:.3f} km/h, max {:.3f} km/h ({} valid frames)\n",
                         s.speed_rms_error_kmh, s.speed_max_error_kmh, s.speed_frames);
      out += fmt::format(
          "  NEES inside 95 % chi-square: s {:.1f} %, v {:.1f} %, (s,v) {:.1f} % ({} frames); "
          "means {:.2f}, {:.2f}, {:.2f} (honest: 1, 1, 2)\n",
          100.0 * s.nees_s_inside, 100.0 * s.nees_v_inside, 100.0 * s.nees_sv_inside, s.nees_frames,
          s.nees_s_mean, s.nees_v_mean, s.nees_sv_mean);
      out += fmt::format(
          "  bounds contain the truth: s {:.2f} %, v {:.2f} %; widest s bound {:.4f} of the "
          "ETCS envelope (5 m + 5 %)\n",
          100.0 * s.s_bounds_cover, 100.0 * s.v_bounds_cover, s.max_bound_envelope_ratio);
      out += fmt::format("  heading error: rms {:.3f} mrad\n", s.heading_rms_error_mrad);
    } else {
      out += "  speed error: no valid frame\n";
    }
    if (s.has_suspension_truth) {
      if (s.pose_frames > 0)
        out += fmt::format(
            "  rail pose vs mount + suspension: pitch rms {:.3f} mrad, height rms {:.2f} mm "
            "({} frames)\n",
            s.pitch_rms_error_mrad, s.height_rms_error_mm, s.pose_frames);
      else
        out += "  rail pose vs mount + suspension: no frame with a valid rail pose\n";
    }
    if (s.truth_rest_frames > 0)
      out += fmt::format("  at rest in the truth: {} frames, reported distance change {:.4f} m\n",
                         s.truth_rest_frames, s.rest_distance_m);
  }
  out += fmt::format("frame time: median {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms\n",
                     s.time_median_ms, s.time_p99_ms, s.time_max_ms);
  out += fmt::format("stage medians: pose {:.2f} ms, rectify {:.2f} ms, match {:.2f} ms\n",
                     s.pose_median_ms, s.rectify_median_ms, s.match_median_ms);
  if (s.wall_seconds > 0.0)
    out += fmt::format("replay time: {:.2f} s ({:.1f} frames/s)\n", s.wall_seconds,
                       static_cast<double>(s.frames_processed) / s.wall_seconds);
  return out;
}

// ---------------------------------------------------------------------------------------------

Expected<std::string> writeLearnedScale(const Config& config, const pipeline::NavigationStep& step,
                                        const std::filesystem::path& file, double distance_m) {
  const auto& counters = step.fusion().counters();
  // The first fix starts the chainage offset; only the ones after it (counted as accepted) can
  // tell the scale.
  if (counters.fixes_accepted < 1)
    return fail(
        fmt::format("scale calibration not written to {}: {} fix(es) updated the filter "
                    "after the first; two or more fixes are needed to learn the scale",
                    file.string(), counters.fixes_accepted));
  const fusion::ScaleState learned = step.fusion().scaleState();
  fusion::ScaleCalibration cal;
  cal.scale_error = learned.mean;
  cal.covariance = learned.covariance;
  cal.software_version = PROJECT_VERSION_TEXT;
  cal.written_unix_s = std::chrono::duration_cast<std::chrono::seconds>(
                           std::chrono::system_clock::now().time_since_epoch())
                           .count();
  cal.camera_fingerprint = fusion::cameraFingerprint(config.track.model);
  cal.distance_m = distance_m;
  cal.fixes = static_cast<int>(counters.fixes_accepted) + 1;
  if (auto w = fusion::writeScaleCalibration(file, cal); !w) return std::unexpected(w.error());
  return fmt::format(
      "scale calibration written to {}: flush {:+.6f} +- {:.6f}, ballasted "
      "{:+.6f} +- {:.6f}, slab {:+.6f} +- {:.6f} ({} fixes over {:.1f} m)",
      file.string(), cal.scale_error[0], std::sqrt(cal.covariance(0, 0)), cal.scale_error[1],
      std::sqrt(cal.covariance(1, 1)), cal.scale_error[2], std::sqrt(cal.covariance(2, 2)),
      cal.fixes, distance_m);
}

int runReplay(const Config& config, const ReplayOptions& o) {
  auto log = logger("app");
  if (isRecordingDirectory(o.sequence)) {
    // The frame-by-frame views (CSV of every stage, debug video) read sequences; the daemon
    // replays recordings through the same step.
    std::fprintf(stderr,
                 "trainmouse replay: %s is a recording, not a sequence directory: replay it with "
                 "`trainmouse run --replay %s --rate 0 --output RUN.csv`, or make a sequence of "
                 "it with `trainmouse convert`\n",
                 o.sequence.string().c_str(), o.sequence.string().c_str());
    return kExitBadInput;
  }
  auto reader = SequenceReader::open(o.sequence);
  if (!reader) {
    std::fprintf(stderr, "trainmouse replay: %s\n", reader.error().message.c_str());
    return kExitBadInput;
  }
  const auto mismatches =
      calibrationMismatches(reader->info(), (o.sequence / "sequence.yaml").string(), config);
  if (!mismatches.empty()) {
    for (const auto& m : mismatches) std::fprintf(stderr, "trainmouse replay: %s\n", m.c_str());
    return kExitBadInput;
  }
  auto step = pipeline::NavigationStep::create(config);
  if (!step) {
    std::fprintf(stderr, "trainmouse replay: %s\n", step.error().message.c_str());
    return kExitBadInput;
  }
  std::vector<fusion::PositionFix> fixes;
  if (!o.fixes.empty()) {
    auto f = readFixes(o.fixes);
    if (!f) {
      std::fprintf(stderr, "trainmouse replay: %s\n", f.error().message.c_str());
      return kExitBadInput;
    }
    fixes = std::move(*f);
  }
  // The sequence's tag frames, through the same localiser as the daemon's tag thread.
  std::optional<tags::TagLocaliserCounters> tag_counters;
  std::vector<TagFrameDetections> tag_views;  // for the debug video only
  if (config.tags.enabled && config.tag_detector.enabled &&
      !reader->frames(SequenceCamera::Tags).empty()) {
    const std::filesystem::path seq_map = o.sequence / "tagmap.csv";
    auto localiser = makeTagLocaliser(
        config, std::filesystem::exists(seq_map) ? seq_map : std::filesystem::path());
    if (!localiser) {
      std::fprintf(stderr, "trainmouse replay: %s\n", localiser.error().message.c_str());
      return kExitBadInput;
    }
    if ((*localiser)->map().empty())
      log->warn("tags: no tag map (tags.map_file or the sequence's tagmap.csv): no tag fixes");
    tags::TagLocaliserCounters counters;
    auto tag_fixes = tagFixesOfSequence(*reader, **localiser, &counters,
                                        o.debug_video.empty() ? nullptr : &tag_views);
    if (!tag_fixes) {
      std::fprintf(stderr, "trainmouse replay: %s\n", tag_fixes.error().message.c_str());
      return kExitBadInput;
    }
    tag_counters = counters;
    fixes.insert(fixes.end(), tag_fixes->begin(), tag_fixes->end());
    std::stable_sort(
        fixes.begin(), fixes.end(),
        [](const fusion::PositionFix& a, const fusion::PositionFix& b) { return a.t_ns < b.t_ns; });
  }
  std::optional<CandumpWriter> can_log;
  if (!o.can_log.empty()) {
    auto w = CandumpWriter::open(o.can_log, config.can.interface);
    if (!w) {
      std::fprintf(stderr, "trainmouse replay: %s\n", w.error().message.c_str());
      return kExitBadInput;
    }
    can_log.emplace(std::move(*w));
  }
  CsvFile csv;
  if (auto r = csv.open(o.output); !r) {
    std::fprintf(stderr, "trainmouse replay: %s\n", r.error().message.c_str());
    return kExitBadInput;
  }
  // Bench-rig views (debug_video.hpp) and stage times: neither enters the CSV or the CAN log.
  std::unique_ptr<DebugVideo> video;
  if (!o.debug_video.empty()) {
    auto v = DebugVideo::open(o.debug_video, config.track.rate_hz, config.track.model.bit_depth);
    if (!v) {
      std::fprintf(stderr, "trainmouse replay: --debug-video: %s\n", v.error().message.c_str());
      return kExitBadInput;
    }
    video = std::move(*v);
  }
  CsvFile timings;
  if (!o.timings.empty()) {
    if (auto r = timings.open(o.timings); !r) {
      std::fprintf(stderr, "trainmouse replay: %s\n", r.error().message.c_str());
      return kExitBadInput;
    }
    if (auto r = timings.writeLine("frame,pose_ms,rectify_ms,match_ms,total_ms"); !r) {
      std::fprintf(stderr, "trainmouse replay: %s\n", r.error().message.c_str());
      return kExitBadInput;
    }
  }

  const auto& entries = reader->frames(SequenceCamera::Track);
  const std::size_t n = entries.size();
  log->info("replaying {} track frames of {} into {} ({} thread{})", n, o.sequence.string(),
            o.output.string(), o.threads, o.threads == 1 ? "" : "s");
  cv::setNumThreads(o.threads);
  std::optional<FramePrefetcher> prefetch;
  if (o.threads > 1) prefetch.emplace(*reader, 3);

  const bool progress = !o.quiet && isatty(fileno(stderr));
  using Clock = std::chrono::steady_clock;
  const auto start = Clock::now();
  auto last_progress = start;
  auto seconds = [](Clock::duration d) { return std::chrono::duration<double>(d).count(); };

  std::vector<ReplayFrame> frames;
  frames.reserve(n);
  std::size_t next_fix = 0;
  std::size_t next_tag_view = 0;
  TagDebug tag_shown;
  std::optional<Error> failure;
  auto r = csv.writeLine(replayCsvHeader());
  if (!r) failure = r.error();
  for (std::size_t i = 0; i < n && !failure; ++i) {
    Expected<cv::Mat> image =
        prefetch ? prefetch->next() : reader->readFrame(SequenceCamera::Track, i);
    if (!image) {
      failure = image.error();
      break;
    }
    // A fix reaches the fusion with the first track frame captured after it, as a tag thread
    // that keeps up would deliver it; the fusion applies it at its capture time after the lag.
    std::string fix_note;
    while (next_fix < fixes.size() && fixes[next_fix].t_ns <= entries[i].t_ns) {
      if (video)
        fix_note =
            fmt::format("tag {} at s {:.3f} m +- {:.3f} m (t {:.3f} s)", fixes[next_fix].tag_id,
                        fixes[next_fix].s_m, std::sqrt(fixes[next_fix].var_s),
                        static_cast<double>(fixes[next_fix].t_ns) * 1e-9);
      step->addFix(fixes[next_fix++]);
    }
    const auto& out = step->process(entries[i].frame, entries[i].t_ns, *image);
    const mouse::OdometryEstimate& e = out.odometry;
    if (auto w = csv.writeLine(replayCsvRow(out)); !w) {
      failure = w.error();
      break;
    }
    if (can_log) {
      // Stamped with the capture time: the log is as deterministic as the CSV.
      for (const CanFrame& frame : out.frames) {
        if (auto w = can_log->write(frame, out.report.t_ns); !w) {
          failure = w.error();
          break;
        }
      }
      if (failure) break;
    }
    if (video) {
      // The SfM's kept flow lines (keyframe corner -> refined end point) and its epipole.
      SfmDebug sfm_view;
      const SfmDebug* sfm_shown = nullptr;
      if (const sfm::SfmTracker* tracker = step->sfm(); tracker && out.sfm.valid) {
        const auto& kf = tracker->matchedKeyframeFeatures().points;
        // The SfM works on the binned image: its pixels back to the frame's.
        const int b = config.sfm.binning;
        auto framePx = [b](double x, double y) {
          const Eigen::Vector2d q = sfm::unbinnedPixel(Eigen::Vector2d(x, y), b);
          return cv::Point2f(static_cast<float>(q.x()), static_cast<float>(q.y()));
        };
        for (const auto& m : tracker->estimator().matches()) {
          if (m.kf < 0 || static_cast<std::size_t>(m.kf) >= kf.size()) continue;
          const auto& a = kf[static_cast<std::size_t>(m.kf)];
          sfm_view.flow.emplace_back(framePx(a.x, a.y), framePx(m.end_px.x(), m.end_px.y()));
        }
        const auto& K = config.track.model.K;  // the epipole is given from the principal point
        sfm_view.epipole = cv::Point2f(static_cast<float>(b * out.sfm.epipole_px.x() + K[2]),
                                       static_cast<float>(b * out.sfm.epipole_px.y() + K[5]));
        sfm_shown = &sfm_view;
      }
      // The last tag frame with detections captured up to this track frame.
      std::optional<std::size_t> newest;
      while (next_tag_view < tag_views.size() && tag_views[next_tag_view].t_ns <= entries[i].t_ns)
        newest = next_tag_view++;
      if (newest) {
        const TagFrameDetections& seen = tag_views[*newest];
        auto tag_image = reader->readFrame(SequenceCamera::Tags, seen.frame_index);
        if (!tag_image) {
          failure = tag_image.error();
          break;
        }
        toDetectorImage(*tag_image, reader->info().tags ? reader->info().tags->bit_depth : 8,
                        tag_shown.image);
        tag_shown.seen = &seen;
      }
      if (auto w = video->add(*image, *step, out, fix_note, sfm_shown,
                              tag_shown.seen ? &tag_shown : nullptr);
          !w) {
        failure = w.error();
        break;
      }
    }
    if (!o.timings.empty()) {
      auto ms = [](std::int64_t ns) { return static_cast<double>(ns) * 1e-6; };
      if (auto w = timings.writeLine(fmt::format("{},{:.4f},{:.4f},{:.4f},{:.4f}", e.frame,
                                                 ms(e.time_pose_ns), ms(e.time_rectify_ns),
                                                 ms(e.time_match_ns), ms(e.time_total_ns)));
          !w) {
        failure = w.error();
        break;
      }
    }
    frames.push_back(replayFrame(out));
    if (progress) {
      const auto now = Clock::now();
      if (seconds(now - last_progress) >= 0.5 || i + 1 == n) {
        last_progress = now;
        const double elapsed = seconds(now - start);
        std::fprintf(stderr, "\rframe %zu/%zu  %.1f frames/s  s %.2f m  v %.2f km/h    ", i + 1, n,
                     elapsed > 0 ? static_cast<double>(i + 1) / elapsed : 0.0, e.s_m,
                     e.v_mps * 3.6);
        std::fflush(stderr);
      }
    }
  }
  if (progress) std::fputc('\n', stderr);
  prefetch.reset();
  const double wall = seconds(Clock::now() - start);

  // Close even after a failed frame: the rows written so far stay a valid CSV.
  if (auto c = csv.close(); !c && !failure) failure = c.error();
  if (can_log)
    if (auto c = can_log->close(); !c && !failure) failure = c.error();

  ReplaySummary summary =
      summarizeReplay(o.sequence.string(), n, frames, step->odometer().counters(),
                      step->fusion().counters(), reader->groundTruth(), config.track.model.mount);
  summary.wall_seconds = wall;
  std::fputs(formatReplaySummary(summary).c_str(), stdout);
  if (tag_counters)
    std::printf(
        "tag frames: %llu, detections %llu, fixes %llu, not in the map %llu, rejected "
        "%llu\n",
        static_cast<unsigned long long>(tag_counters->frames),
        static_cast<unsigned long long>(tag_counters->detections),
        static_cast<unsigned long long>(tag_counters->fixes),
        static_cast<unsigned long long>(tag_counters->unknown_tags),
        static_cast<unsigned long long>(tag_counters->rejected));
  std::fflush(stdout);
  if (failure) {
    std::fprintf(stderr, "trainmouse replay: %s\n", failure->message.c_str());
    return kExitFailed;
  }
  if (!o.calibration_out.empty()) {
    // The correlator's own distance: the fused s_m turns into route chainage at the first fix.
    const double distance =
        frames.empty() ? 0.0 : std::abs(frames.back().mouse_s_m - frames.front().mouse_s_m);
    auto w = writeLearnedScale(config, *step, o.calibration_out, distance);
    if (!w) {
      std::fprintf(stderr, "trainmouse calibrate: %s\n", w.error().message.c_str());
      return kExitFailed;
    }
    std::printf("%s\n", w->c_str());
  }
  return kExitOk;
}

}  // namespace trainmouse::app
