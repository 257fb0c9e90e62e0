// The SfM module on rendered scenarios, through the daemon's own navigation step (correlator,
// SfM, fusion), against the ground truth; and, side by side on the same features, the usual
// baseline: nearest-descriptor matches with a ratio test, cv::findEssentialMat (RANSAC) and
// cv::recoverPose. Prints tables:
//   1. per scenario: yaw-rate rms error (fused with SfM, fused without it, SfM alone, baseline),
//      heading error at the end, 3-sigma consistency, kept/rejected matches, time per frame;
//   2. repeatability: stored keyframe pairs estimated ten times each (threads 1 and 2 in turn),
//      how many pairs gave differing results, for the SfM module and for the baseline.
//
//   bench_sfm [--scenarios=curve-r800,passing-train] [--seconds=N] [--config=FILE] [--rate=HZ]
//             [--timing-config=FILE] [--timing-frames=N] [--prior-sigma=RAD]
//             [--start=S] (the accuracy runs begin S seconds into each scenario)
//   bench_sfm --feature-timing=N   (feature extraction alone, N times on one 1280x1024 frame)
// BENCH_SFM_TRACE=1 prints, per frame, the truth-fed SfM's yaw against the truth.
// (defaults: tests/integration/small-camera.yaml at 20 Hz for accuracy; config/trainmouse.yaml,
// 90 frames of curve-r800, for the time per frame)
//
// The baseline lives here only, never in the product (DESIGN.md).
#include <fmt/format.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <map>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>
#include <optional>
#include <string>
#include <vector>

#include "camera/sim/scenario.hpp"
#include "camera/sim/simulator.hpp"
#include "core/config.hpp"
#include "core/geometry.hpp"
#include "core/logging.hpp"
#include "pipeline/navigation_step.hpp"
#include "sfm/features.hpp"
#include "sfm/motion_estimator.hpp"

using namespace trainmouse;

namespace {

using Clock = std::chrono::steady_clock;
double seconds(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// CPU time of this thread: on a machine shared with other work, wall time measures the
// neighbours too.
double threadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) * 1e-6;
}

double median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}
double percentile(std::vector<double> v, double p) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1,
                    static_cast<std::size_t>(p / 100.0 * static_cast<double>(v.size())))];
}

struct Rms {
  double sum2 = 0.0;
  std::size_t n = 0;
  void add(double e) {
    if (!std::isfinite(e)) return;
    sum2 += e * e;
    ++n;
  }
  double value() const { return n ? std::sqrt(sum2 / static_cast<double>(n)) : std::nan(""); }
};

struct Consistency {
  std::size_t inside = 0, n = 0;
  void add(double err, double sigma) {
    if (!std::isfinite(err) || !(sigma > 0.0)) return;
    ++n;
    inside += std::abs(err) <= 3.0 * sigma ? 1 : 0;
  }
  double percent() const {
    return n ? 100.0 * static_cast<double>(inside) / static_cast<double>(n) : std::nan("");
  }
};

// The baseline on one keyframe pair: ratio-test matches, essential matrix by RANSAC, pose.
struct BaselineResult {
  bool ok = false;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  int inliers = 0;
};

BaselineResult baseline(const sfm::FeatureSet& kf, const sfm::FeatureSet& cur,
                        const CameraModel& cam, double window_px) {
  std::vector<cv::Point2f> a, b;
  for (std::size_t i = 0; i < kf.size(); ++i) {
    int best = 257, second = 257, best_j = -1;
    for (std::size_t j = 0; j < cur.size(); ++j) {
      const double dx = cur.points[j].x - kf.points[i].x, dy = cur.points[j].y - kf.points[i].y;
      if (dx * dx + dy * dy > window_px * window_px) continue;
      const int d = sfm::hammingDistance(kf.descriptors[i], cur.descriptors[j]);
      if (d < best) {
        second = best;
        best = d;
        best_j = static_cast<int>(j);
      } else if (d < second) {
        second = d;
      }
    }
    if (best_j < 0 || best > 80 || best >= 0.8 * second) continue;
    // Undistorted pixels: the baseline gets the same calibration as the module.
    const Eigen::Vector2d p = kf.normalised[i],
                          q = cur.normalised[static_cast<std::size_t>(best_j)];
    a.emplace_back(static_cast<float>(cam.fx() * p.x() + cam.cx()),
                   static_cast<float>(cam.fy() * p.y() + cam.cy()));
    b.emplace_back(static_cast<float>(cam.fx() * q.x() + cam.cx()),
                   static_cast<float>(cam.fy() * q.y() + cam.cy()));
  }
  BaselineResult r;
  if (a.size() < 8) return r;
  const cv::Matx33d K(cam.fx(), 0, cam.cx(), 0, cam.fy(), cam.cy(), 0, 0, 1);
  cv::Mat mask;
  const cv::Mat E = cv::findEssentialMat(a, b, K, cv::RANSAC, 0.999, 1.0, mask);
  if (E.rows != 3 || E.cols != 3) return r;
  cv::Mat Rm, t;
  r.inliers = cv::recoverPose(E, a, b, K, Rm, t, mask);
  cv::cv2eigen(Rm, r.R);
  r.ok = r.inliers >= 8;
  return r;
}

double yawOf(const Eigen::Matrix3d& R_cam, const Eigen::Matrix3d& C) {
  const Eigen::Matrix3d B = C * R_cam.transpose() * C.transpose();
  return std::atan2(B(1, 0), B(0, 0));
}

struct StoredPair {
  sfm::FeatureSet kf, cur;
  cv::Mat kf_gray, cur_gray;
  sfm::MotionPrediction prediction;
};

struct Row {
  std::string scenario;
  std::size_t frames = 0;
  double distance_m = 0.0;
  Rms fused_rate, fused_rate_nosfm, sfm_rate, base_rate;
  Rms truth_fed_rate;  // the SfM alone, fed the true travel, yaw rate and body motion
  double heading_err = std::nan(""), heading_err_nosfm = std::nan("");
  double sfm_heading_err = std::nan("");  // SfM alone, chained over its keyframes
  Consistency sfm_3s, fused_3s, base_3s_unused;
  std::vector<double> sfm_z;              // |yaw error| / reported sigma, per valid SfM frame
  std::map<std::string, int> sfm_status;  // why measurable frames gave no estimate
  std::map<int, std::pair<int, int>> sfm_by_100m;  // failed / measurable per 100 m of travel
  std::size_t sfm_valid = 0, sfm_measurable = 0, base_ok = 0, base_tried = 0;
  std::size_t gated_out = 0;
  double kept = 0.0, rejected = 0.0;
  std::vector<double> time_ms, time_feat_ms, base_time_ms;
  std::vector<double> cpu_sfm_ms;  // thread CPU time of the step with SfM minus without
  double render_s = 0.0;
  std::vector<StoredPair> pairs;
  int repeat_differ_sfm = 0, repeat_differ_base = 0, repeat_pairs = 0;
};

std::optional<Row> run(const Config& config, const std::string& name, std::optional<double> secs,
                       std::optional<std::int64_t> frames = std::nullopt,
                       std::optional<double> start = std::nullopt) {
  auto scenario = sim::builtinScenario(name);
  if (!scenario) {
    fmt::print("{}: {}\n", name, scenario.error().message);
    return std::nullopt;
  }
  if (secs || frames || start) {
    sim::ScenarioOverrides o;
    if (secs) o.duration_s = *secs;
    if (start) o.start_s = *start;
    if (frames) o.frames = *frames;
    if (auto r = sim::applyOverrides(*scenario, o, config.track.rate_hz); !r) {
      fmt::print("{}: {}\n", name, r.error().message);
      return std::nullopt;
    }
  }
  auto sim = sim::TrackSimulation::create(config, *scenario, sim::TrackSimulationOptions{});
  if (!sim) {
    fmt::print("{}: {}\n", name, sim.error().message);
    return std::nullopt;
  }
  // The fusion with the SfM's yaw (sfm.fuse_heading, off by default) beside the one without.
  Config with_cfg = config;
  with_cfg.sfm.fuse_heading = true;
  auto with = pipeline::NavigationStep::create(with_cfg);
  Config no_sfm_cfg = config;
  no_sfm_cfg.sfm.enabled = false;
  auto without = pipeline::NavigationStep::create(no_sfm_cfg);
  auto truth_fed = sfm::SfmTracker::create(config);
  if (!with || !without || !truth_fed) {
    fmt::print("{}: NavigationStep::create failed\n", name);
    return std::nullopt;
  }
  const CameraModel& cam = config.track.model;
  const Eigen::Matrix3d C = cameraToVehicle(cam.mount);
  Row row;
  row.scenario = name;
  cv::Mat image;
  std::optional<double> heading0;
  double s0 = 0.0;
  sfm::FeatureSet kf_copy;
  cv::Mat kf_gray_copy;
  bool have_kf = false;
  // The SfM alone, chained: the heading at each of its keyframes plus the rotation since.
  double sfm_chain = 0.0, sfm_chain_at_kf = 0.0;
  double last_truth_heading = 0.0;
  const std::int64_t first = (*sim)->firstFrame(), slots = (*sim)->frameSlots();
  const std::int64_t store_every = std::max<std::int64_t>(1, (slots - first) / 30);
  std::vector<std::pair<std::int64_t, double>> truth_heading_at;  // frame -> truth heading
  auto truthHeadingAt = [&truth_heading_at](std::int64_t frame) {
    for (auto it = truth_heading_at.rbegin(); it != truth_heading_at.rend(); ++it)
      if (it->first == frame) return it->second;
    return std::nan("");
  };
  for (std::int64_t k = first; k < slots; ++k) {
    if ((*sim)->dropped(k)) continue;
    auto tick = Clock::now();
    (*sim)->render(k, image);
    row.render_s += seconds(tick);
    const GroundTruthRow gt = (*sim)->groundTruth(k);
    if (!heading0) {
      heading0 = gt.heading_rad;
      s0 = gt.s_m;
    }
    const double truth_heading = gt.heading_rad - *heading0;
    truth_heading_at.emplace_back(k, truth_heading);
    cv::setNumThreads(1);
    const double cpu0 = threadCpuMs();
    const auto& o = with->process(k, gt.t_ns, image);
    const double cpu1 = threadCpuMs();
    const auto& n = without->process(k, gt.t_ns, image);
    const double cpu2 = threadCpuMs();
    if (o.sfm.measurable) row.cpu_sfm_ms.push_back((cpu1 - cpu0) - (cpu2 - cpu1));
    {
      // The prediction from the ground truth: isolates the SfM from the correlator and fusion.
      sfm::SfmFrame in;
      in.frame = k;
      in.t_ns = gt.t_ns;
      in.motion_valid = true;
      in.s_m = gt.s_m;
      in.yaw_rate_rps = gt.yaw_rate_rps;
      in.mount = cam.mount;
      if (gt.extra.size() >= 3) {
        in.mount.height_m += gt.extra[1];
        in.mount.pitch_rad += gt.extra[2];
      }
      in.sigma_z = 1e-3;
      const sfm::SfmResult& tr = truth_fed->process(in, image);
      const double truth_kf_t = truthHeadingAt(tr.keyframe);
      const double span_t = static_cast<double>(tr.t_ns - tr.keyframe_t_ns) * 1e-9;
      if (tr.valid && span_t > 0.0)
        row.truth_fed_rate.add((tr.yaw_rad - (truth_heading - truth_kf_t)) / span_t);
      if (std::getenv("BENCH_SFM_TRACE") != nullptr && tr.valid)
        fmt::print("trace {} kf {} yaw {:.6f} truth {:.6f} pred {:.6f} kept {} rms {:.3f}\n", k,
                   tr.keyframe, tr.yaw_rad, truth_heading - truth_kf_t, gt.yaw_rate_rps * span_t,
                   tr.kept, tr.rms_px);
      if (std::getenv("BENCH_SFM_TRACE") != nullptr && tr.valid) {
        // The kept matches' epipolar residuals at the true motion (the prediction here).
        const sfm::MotionPrediction& pr = truth_fed->prediction();
        const CameraModel& im = truth_fed->imageModel();
        const Eigen::Matrix3d Rt = pr.R.transpose();
        const Eigen::Vector3d T = pr.T.normalized();
        int bad = 0;
        double sum = 0.0;
        for (const sfm::Match& m : truth_fed->estimator().matches()) {
          const Eigen::Vector3d q0 = Rt * Eigen::Vector3d(m.end.x(), m.end.y(), 1.0);
          const Eigen::Vector3d q = q0 / q0.z();
          const Eigen::Vector3d l = Eigen::Vector3d(m.start.x(), m.start.y(), 1.0).cross(T);
          const double r = im.fx() * l.dot(q) / std::hypot(l.x(), l.y());
          sum += r;
          if (std::abs(r) > 1.0) {
            ++bad;
            if (bad <= 6)
              fmt::print(
                  "   bad start ({:.0f},{:.0f}) end ({:.1f},{:.1f}) r_truth {:.2f} r_est {:.2f}\n",
                  im.fx() * m.start.x() + im.cx(), im.fy() * m.start.y() + im.cy(), m.end_px.x(),
                  m.end_px.y(), r, m.residual_px);
          }
        }
        const sfm::MotionEstimate& le = truth_fed->estimator().last();
        double ep_t = 0.0, ep_e = 0.0;
        const double c_t = truth_fed->estimator().cost(pr.R, pr.T, pr.T.norm(), pr, &ep_t);
        const double c_e = truth_fed->estimator().cost(le.R, le.direction, le.scale_m, pr, &ep_e);
        const Eigen::Vector3d dir_v = C * le.direction, dir_t = C * pr.T.normalized();
        fmt::print(
            "   cost truth {:.2f} (epi {:.2f}) est {:.2f} (epi {:.2f}); ground {}; scale {:.4f} "
            "of {:.4f}; dir lat est {:.5f} truth {:.5f} up est {:.5f} truth {:.5f}; sd yaw "
            "{:.6f}\n",
            c_t, ep_t, c_e, ep_e, le.ground, le.scale_m, pr.T.norm(), dir_v.y(), dir_t.y(),
            dir_v.z(), dir_t.z(), std::sqrt(tr.var_yaw));
        fmt::print("   at truth: {} of {} beyond 1 px, mean residual {:.3f} px\n", bad,
                   truth_fed->estimator().matches().size(),
                   sum / static_cast<double>(
                             std::max<std::size_t>(1, truth_fed->estimator().matches().size())));
      }
      std::fflush(stdout);
    }
    ++row.frames;
    row.distance_m = gt.s_m - s0;
    if (row.frames % 200 == 0) {
      fmt::print("  {} frame {}: {:.0f} m, render {:.0f} s\n", name, row.frames, row.distance_m,
                 row.render_s);
      std::fflush(stdout);
    }
    const sfm::SfmResult& r = o.sfm;
    if (o.fused.valid) {
      row.fused_rate.add(o.fused.yaw_rate_rps - gt.yaw_rate_rps);
      row.fused_3s.add(o.fused.yaw_rate_rps - gt.yaw_rate_rps, std::sqrt(o.fused.var_yaw_rate));
    }
    if (n.fused.valid) row.fused_rate_nosfm.add(n.fused.yaw_rate_rps - gt.yaw_rate_rps);
    if (std::getenv("BENCH_SFM_ROWS") != nullptr)
      fmt::print(
          "fus {} s {:.2f} truth {:.6f} with {:.6f} sd {:.6f} without {:.6f} sd {:.6f} rails {} "
          "{:.6f} sd {:.6f} v {:.3f} accel {:.6f} sd {:.6f} filter {:.6f}\n",
          k, gt.s_m, gt.yaw_rate_rps, o.fused.yaw_rate_rps - gt.yaw_rate_rps,
          std::sqrt(o.fused.var_yaw_rate), n.fused.yaw_rate_rps - gt.yaw_rate_rps,
          std::sqrt(n.fused.var_yaw_rate), n.odometry.pose.valid ? 1 : 0,
          n.odometry.pose.curvature_1pm * gt.v_mps - gt.yaw_rate_rps,
          std::sqrt(n.odometry.pose.curvature_var) * gt.v_mps, gt.v_mps,
          n.odometry.pose.curvature_rate_1pm2 * gt.v_mps * gt.v_mps,
          std::sqrt(n.odometry.pose.curvature_rate_var) * gt.v_mps * gt.v_mps,
          without->fusion().filter().x()(fusion::kYawAccel));
    row.heading_err = o.fused.heading_rad - truth_heading;
    row.heading_err_nosfm = n.fused.heading_rad - truth_heading;
    last_truth_heading = truth_heading;
    // Truth at the keyframe the estimate is measured against.
    const double truth_kf = truthHeadingAt(r.keyframe);
    const double span = static_cast<double>(r.t_ns - r.keyframe_t_ns) * 1e-9;
    if (r.measurable) ++row.sfm_measurable;
    if (r.measurable && !r.valid) ++row.sfm_status[std::string(r.status)];
    if (r.measurable) {
      auto& bin = row.sfm_by_100m[static_cast<int>(row.distance_m / 100.0)];
      bin.first += r.valid ? 0 : 1;
      ++bin.second;
    }
    if (r.valid && span > 0.0) {
      ++row.sfm_valid;
      row.kept += r.kept;
      row.rejected += r.rejected;
      const double err = r.yaw_rad - (truth_heading - truth_kf);
      row.sfm_rate.add(err / span);
      if (std::getenv("BENCH_SFM_ROWS") != nullptr)
        fmt::print("row {} kf {} span {:.3f} yaw {:.6f} err {:.6f} sd {:.6f} kept {} it {}\n", k,
                   r.keyframe, span, r.yaw_rad, err, std::sqrt(r.var_yaw), r.kept,
                   with->sfm()->estimator().last().iterations);
      row.sfm_3s.add(err, std::sqrt(r.var_yaw));
      if (r.var_yaw > 0.0) row.sfm_z.push_back(std::abs(err) / std::sqrt(r.var_yaw));
      sfm_chain = sfm_chain_at_kf + r.yaw_rad;
    }
    if (r.measurable) {
      row.time_ms.push_back(static_cast<double>(r.time_total_ns) * 1e-6);
      row.time_feat_ms.push_back(static_cast<double>(r.time_features_ns) * 1e-6);
    }
    // The baseline on the same pair of feature sets.
    const sfm::SfmTracker* tr = with->sfm();
    const sfm::FeatureSet& cur =
        r.keyframe_switched ? tr->keyframeFeatures() : tr->currentFeatures();
    if (have_kf && r.measurable && span > 0.0) {
      ++row.base_tried;
      tick = Clock::now();
      const BaselineResult b = baseline(kf_copy, cur, tr->imageModel(), config.sfm.max_flow_px);
      row.base_time_ms.push_back(seconds(tick) * 1e3);
      if (b.ok) {
        ++row.base_ok;
        row.base_rate.add((yawOf(b.R, C) - (truth_heading - truth_kf)) / span);
      }
      if (k % store_every == 0 && row.pairs.size() < 30) {
        StoredPair p;
        p.kf = kf_copy;
        p.cur = cur;
        p.kf_gray = kf_gray_copy.clone();
        p.prediction = tr->prediction();
        row.pairs.push_back(std::move(p));
        row.pairs.back().cur_gray = cv::Mat();  // filled below from this frame's gray
      }
    }
    if (r.keyframe_switched) {
      kf_copy = tr->keyframeFeatures();
      have_kf = true;
      sfm_chain_at_kf = sfm_chain;
    }
    // Grey images for the stored pairs: the module's 8-bit conversion of the frame.
    if (!row.pairs.empty() && row.pairs.back().cur_gray.empty())
      row.pairs.back().cur_gray = tr->frameGray().clone();
    if (r.keyframe_switched) kf_gray_copy = tr->frameGray().clone();
  }
  row.sfm_heading_err = sfm_chain - last_truth_heading;
  row.gated_out = static_cast<std::size_t>(with->fusion().counters().sfm_rejected);
  return row;
}

void repeatability(Row& row, const Config& config) {
  const CameraModel image_model = sfm::binnedCamera(config.track.model, config.sfm.binning);
  auto est = sfm::MotionEstimator::create(image_model, config.sfm);
  if (!est) return;
  for (StoredPair& p : row.pairs) {
    if (p.cur_gray.empty() || p.kf_gray.empty()) continue;
    ++row.repeat_pairs;
    std::optional<Eigen::Matrix3d> first_sfm, first_base;
    bool differ_sfm = false, differ_base = false;
    for (int run = 0; run < 10; ++run) {
      cv::setNumThreads(run % 2 == 0 ? 1 : 2);
      const sfm::MotionEstimate& e =
          est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, p.prediction);
      const Eigen::Matrix3d R = e.valid ? e.R : Eigen::Matrix3d::Zero();
      if (!first_sfm) first_sfm = R;
      differ_sfm = differ_sfm || std::memcmp(first_sfm->data(), R.data(), sizeof(double) * 9) != 0;
      const BaselineResult b = baseline(p.kf, p.cur, image_model, config.sfm.max_flow_px);
      const Eigen::Matrix3d Rb = b.ok ? b.R : Eigen::Matrix3d::Zero();
      if (!first_base) first_base = Rb;
      differ_base =
          differ_base || std::memcmp(first_base->data(), Rb.data(), sizeof(double) * 9) != 0;
    }
    row.repeat_differ_sfm += differ_sfm ? 1 : 0;
    row.repeat_differ_base += differ_base ? 1 : 0;
  }
  cv::setNumThreads(1);
}

constexpr double kDeg = 180.0 / M_PI;

// Feature extraction alone on one rendered full-size frame, repeated: its median time and a
// checksum of the features (a faster extractor must give the same ones).
void featureTiming(const Config& config, int repetitions) {
  auto scenario = sim::builtinScenario("curve-r800");
  if (!scenario) return;
  sim::ScenarioOverrides o;
  o.frames = 12;
  if (auto r = sim::applyOverrides(*scenario, o, config.track.rate_hz); !r) return;
  auto sim = sim::TrackSimulation::create(config, *scenario, sim::TrackSimulationOptions{});
  const CameraModel image_model = sfm::binnedCamera(config.track.model, config.sfm.binning);
  // The product's path (AVX2 where the processor has it) against the baseline x86-64 path,
  // alternating frame by frame: the same features, so only the time may differ.
  auto fast = sfm::FeatureExtractor::create(image_model, config.sfm);
  auto base = sfm::FeatureExtractor::create(image_model, config.sfm);
  if (!sim || !fast || !base) return;
  const bool avx2 = fast->usesAvx2();
  base->disableAvx2();
  cv::Mat image, gray(image_model.height, image_model.width, CV_8UC1);
  (*sim)->render((*sim)->firstFrame() + 10, image);
  sfm::FeatureSet set;
  set.reserve(static_cast<std::size_t>(config.sfm.max_features));
  cv::setNumThreads(1);
  struct Path {
    const char* name;
    sfm::FeatureExtractor* fx;
    bool allow_avx2;
    std::vector<double> ms;
    std::uint64_t checksum = 0;
  };
  std::array<Path, 2> paths{Path{avx2 ? "avx2" : "baseline", &*fast, true, {}},
                            Path{"baseline", &*base, false, {}}};
  for (int i = 0; i < 2 * repetitions; ++i) {
    Path& p = paths[static_cast<std::size_t>(i % 2)];
    const double c0 = threadCpuMs();
    if (config.sfm.binning > 1) {
      sfm::binToGray(image, config.sfm.binning, config.track.model.bit_depth, gray, p.allow_avx2);
      p.fx->extract(gray, gray, set);
    } else {
      p.fx->extract(image, gray, set);
    }
    p.ms.push_back(threadCpuMs() - c0);
    std::uint64_t h = 1469598103934665603ull;  // FNV-1a over positions, scores, descriptors
    auto mix = [&h](std::uint64_t v) {
      for (int b = 0; b < 8; ++b) {
        h ^= (v >> (8 * b)) & 0xffu;
        h *= 1099511628211ull;
      }
    };
    for (std::size_t k = 0; k < set.size(); ++k) {
      mix(static_cast<std::uint64_t>(set.points[k].x));
      mix(static_cast<std::uint64_t>(set.points[k].y));
      mix(static_cast<std::uint64_t>(set.points[k].score));
      for (const std::uint64_t w : set.descriptors[k]) mix(w);
    }
    p.checksum = h;
  }
  fmt::print("features {}x{} (binning {}): {} features\n", config.track.model.width,
             config.track.model.height, config.sfm.binning, set.size());
  fmt::print("path        median_ms     min_ms   checksum\n");
  for (const Path& p : paths)
    fmt::print("{:<10} {:10.3f} {:10.3f}   {:016x}\n", p.name, median(p.ms),
               *std::min_element(p.ms.begin(), p.ms.end()), p.checksum);
  fmt::print("ratio of medians {:.3f}; checksums {}\n", median(paths[0].ms) / median(paths[1].ms),
             paths[0].checksum == paths[1].checksum ? "equal" : "DIFFER");
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> names = {"curve-r800", "passing-train"};
  // Defaults that scripts/bench.sh can afford: rendering a full-size frame of a curve costs
  // seconds, so accuracy runs on the half-size camera at 20 Hz (about 20 min for both
  // scenarios); the time per frame is measured on the default 1280x1024 camera.
  std::optional<double> secs, rate = 20.0;
  std::int64_t timing_frames = 90;
  std::optional<double> prior_sigma, start_s;
  int feature_timing = 0;
  std::string timing_path = std::string(TRAINMOUSE_SOURCE_DIR) + "/config/trainmouse.yaml";
  std::string config_path =
      std::string(TRAINMOUSE_SOURCE_DIR) + "/tests/integration/small-camera.yaml";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a.starts_with("--scenarios=")) {
      names.clear();
      std::string list = a.substr(12);
      std::size_t start = 0;
      while (start <= list.size()) {
        const std::size_t comma = list.find(',', start);
        names.push_back(
            list.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
        if (comma == std::string::npos) break;
        start = comma + 1;
      }
    } else if (a.starts_with("--seconds=")) {
      secs = std::stod(a.substr(10));
    } else if (a.starts_with("--config=")) {
      config_path = a.substr(9);
    } else if (a.starts_with("--timing-config=")) {
      timing_path = a.substr(16);
    } else if (a.starts_with("--rate=")) {
      rate = std::stod(a.substr(7));
    } else if (a.starts_with("--feature-timing=")) {
      feature_timing = std::stoi(a.substr(17));
    } else if (a.starts_with("--start=")) {
      start_s = std::stod(a.substr(8));
    } else if (a.starts_with("--prior-sigma=")) {
      prior_sigma = std::stod(a.substr(14));
    } else if (a.starts_with("--timing-frames=")) {
      timing_frames = std::stoll(a.substr(16));
    } else if (a.starts_with("--benchmark")) {
      // scripts/bench.sh passes Google Benchmark's options to every binary: not ours.
    } else {
      fmt::print(stderr, "usage: bench_sfm [--scenarios=A,B] [--seconds=N] [--config=FILE]\n");
      return 2;
    }
  }
  auto config = loadConfig(config_path);
  auto timing_config = loadConfig(timing_path);
  if (!config || !timing_config) {
    fmt::print(stderr, "{}\n", (config ? timing_config : config).error().message);
    return 2;
  }
  // Rendering dominates (seconds per full-size frame on a curve): the accuracy runs may use a
  // smaller camera (--config) and a lower rate (--rate); the timing always runs on the default
  // 1280x1024 camera.
  if (feature_timing > 0) {
    featureTiming(*timing_config, feature_timing);
    return 0;
  }
  if (rate) config->track.rate_hz = *rate;
  if (prior_sigma) config->sfm.direction_prior_sigma_rad = *prior_sigma;
  fmt::print("accuracy runs: {}x{} at {} Hz ({}); timing: {}x{}, {} frames of curve-r800\n",
             config->track.model.width, config->track.model.height, config->track.rate_hz,
             config_path, timing_config->track.model.width, timing_config->track.model.height,
             timing_frames);
  LoggingConfig quiet = config->logging;
  quiet.level = "warn";
  if (auto r = configureLogging(quiet); !r) fmt::print(stderr, "{}\n", r.error().message);
  const auto known = sim::scenarioNames();
  std::vector<Row> rows;
  for (const std::string& n : names) {
    if (std::find(known.begin(), known.end(), n) == known.end()) {
      fmt::print("{}: not a scenario of this simulator (known: {}), skipped\n", n,
                 fmt::join(known, ", "));
      continue;
    }
    const auto t0 = Clock::now();
    auto r = run(*config, n, secs, std::nullopt, start_s);
    if (!r) continue;
    repeatability(*r, *config);
    fmt::print("{}: {} frames, {:.0f} m, render {:.0f} s, total {:.0f} s\n", n, r->frames,
               r->distance_m, r->render_s, seconds(t0));
    std::fflush(stdout);
    rows.push_back(std::move(*r));
  }
  // The product's binning against full resolution (binning 1), in two alternating rounds: this
  // machine's speed drifts by up to 2x over minutes, so the rounds share the drift.
  std::vector<Row> timings;
  if (timing_frames > 0) {
    std::vector<int> binnings = {timing_config->sfm.binning};
    if (timing_config->sfm.binning != 1) binnings.push_back(1);
    for (int round = 0; round < 2; ++round)
      for (std::size_t i = 0; i < binnings.size(); ++i) {
        Config c = *timing_config;
        c.sfm.binning = binnings[i];
        auto t = run(c, "curve-r800", std::nullopt, timing_frames);
        if (!t) continue;
        if (timings.size() <= i) {
          t->scenario =
              fmt::format("{}x{} b{}", c.track.model.width, c.track.model.height, binnings[i]);
          timings.push_back(std::move(*t));
        } else {
          Row& r = timings[i];
          r.time_ms.insert(r.time_ms.end(), t->time_ms.begin(), t->time_ms.end());
          r.time_feat_ms.insert(r.time_feat_ms.end(), t->time_feat_ms.begin(),
                                t->time_feat_ms.end());
          r.cpu_sfm_ms.insert(r.cpu_sfm_ms.end(), t->cpu_sfm_ms.begin(), t->cpu_sfm_ms.end());
          r.base_time_ms.insert(r.base_time_ms.end(), t->base_time_ms.begin(),
                                t->base_time_ms.end());
          r.base_tried += t->base_tried;
          r.base_ok += t->base_ok;
        }
      }
  }
  fmt::print(
      "\n== Yaw rate and heading (targets: rate rms <= 0.02 deg/s on curve-r800, heading "
      "<= 0.1 deg after 1 km, SfM 3-sigma >= 99 % on passing-train, time <= 4 ms)\n");
  fmt::print(
      "{:<14} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>7} {:>7} "
      "{:>7} {:>7}\n",
      "scenario", "dist_m", "fus_dps", "nosfm_dps", "sfm_dps", "sfmgt_dps", "base_dps", "head_deg",
      "nosfm_deg", "sfmch_deg", "sfm3s_%", "fus3s_%", "valid_%", "kept", "rej", "gated");
  for (const Row& r : rows) {
    fmt::print(
        "{:<14} {:>7.0f} {:>9.4f} {:>9.4f} {:>9.4f} {:>9.4f} {:>9.4f} {:>9.4f} {:>9.4f} {:>9.4f} "
        "{:>8.2f} {:>8.2f} {:>7.1f} {:>7.0f} {:>7.0f} {:>7}\n",
        r.scenario, r.distance_m, r.fused_rate.value() * kDeg, r.fused_rate_nosfm.value() * kDeg,
        r.sfm_rate.value() * kDeg, r.truth_fed_rate.value() * kDeg, r.base_rate.value() * kDeg,
        r.heading_err * kDeg, r.heading_err_nosfm * kDeg, r.sfm_heading_err * kDeg,
        r.sfm_3s.percent(), r.fused_3s.percent(),
        r.sfm_measurable
            ? 100.0 * static_cast<double>(r.sfm_valid) / static_cast<double>(r.sfm_measurable)
            : 0.0,
        r.sfm_valid ? r.kept / static_cast<double>(r.sfm_valid) : 0.0,
        r.sfm_valid ? r.rejected / static_cast<double>(r.sfm_valid) : 0.0, r.gated_out);
  }
  fmt::print(
      "(fus: fused with SfM; nosfm: fused without SfM (rails' curvature only); sfm: the "
      "module alone, mean rate over its keyframe interval; sfmgt: the module fed the true "
      "travel, yaw rate and body motion; base: findEssentialMat RANSAC + "
      "recoverPose on the same feature sets; head: fused heading error at the end; sfmch: "
      "SfM rotations chained over keyframes)\n");
  fmt::print(
      "\n== SfM yaw error in its own sigmas (|error| / sigma: 3 covers 99.7 % of a Gaussian)\n");
  fmt::print("{:<14} {:>7} {:>7} {:>7} {:>7} {:>7}\n", "scenario", "p50", "p90", "p95", "p99",
             "max");
  for (const Row& r : rows)
    fmt::print("{:<14} {:>7.2f} {:>7.2f} {:>7.2f} {:>7.2f} {:>7.2f}\n", r.scenario,
               percentile(r.sfm_z, 50.0), percentile(r.sfm_z, 90.0), percentile(r.sfm_z, 95.0),
               percentile(r.sfm_z, 99.0), percentile(r.sfm_z, 100.0));
  fmt::print("\n== SfM: measurable frames without an estimate, by status\n");
  for (const Row& r : rows) {
    fmt::print("{:<14}", r.scenario);
    for (const auto& [status, n] : r.sfm_status) fmt::print(" {}: {};", status, n);
    fmt::print("\n{:<14} failed/measurable per 100 m:", "");
    for (const auto& [bin, n] : r.sfm_by_100m)
      fmt::print(" {}: {}/{}", bin * 100, n.first, n.second);
    fmt::print("\n");
  }
  fmt::print(
      "\n== Time per frame, ms (SfM on one OpenCV thread; baseline includes its matching)\n");
  fmt::print("{:<14} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n", "scenario", "sfm_med", "sfm_p99",
             "feat_med", "base_med", "base_ok_%", "frames", "cpu_med");
  for (Row& t : timings) rows.push_back(std::move(t));
  for (const Row& r : rows)
    fmt::print("{:<14} {:>9.2f} {:>9.2f} {:>9.2f} {:>9.2f} {:>9.1f} {:>9} {:>9.2f}\n", r.scenario,
               median(r.time_ms), percentile(r.time_ms, 99.0), median(r.time_feat_ms),
               median(r.base_time_ms),
               r.base_tried
                   ? 100.0 * static_cast<double>(r.base_ok) / static_cast<double>(r.base_tried)
                   : 0.0,
               r.time_ms.size(), median(r.cpu_sfm_ms));
  fmt::print("\n== Repeatability: stored keyframe pairs, ten runs each (threads 1, 2, 1, ...)\n");
  fmt::print("{:<14} {:>7} {:>14} {:>14}\n", "scenario", "pairs", "sfm_differ", "base_differ");
  for (const Row& r : rows)
    fmt::print("{:<14} {:>7} {:>14} {:>14}\n", r.scenario, r.repeat_pairs, r.repeat_differ_sfm,
               r.repeat_differ_base);
  return 0;
}
