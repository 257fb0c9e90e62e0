#include "pipeline/navigation_step.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>

#include "core/logging.hpp"
#include "fusion/scale_calibration.hpp"

namespace trainmouse::pipeline {

fusion::CorrelatorObservation correlatorObservation(const mouse::OdometryEstimate& e) {
  fusion::CorrelatorObservation o;
  o.frame = e.frame;
  o.t_ns = e.t_ns;
  // Only shifts that passed every check of the odometer (rail pose, plausibility) are used.
  o.has_shift = e.valid && std::isfinite(e.shift_m) && e.var_shift > 0.0;
  if (o.has_shift) {
    o.shift_m = e.shift_m;
    o.var_shift = e.var_shift;
    o.shift_keyframe = e.shift_keyframe;
    o.construction = static_cast<int>(e.shift_construction);
  }
  o.keyframe = e.keyframe;
  o.standstill = e.valid && e.standstill;
  o.motion_start = e.motion_start;
  o.has_curvature = e.valid && e.pose.valid && e.pose.curvature_var > 0.0;
  o.curvature_1pm = e.pose.curvature_1pm;
  o.curvature_var = e.pose.curvature_var;
  o.curvature_rate_1pm2 = e.pose.curvature_rate_1pm2;
  o.curvature_rate_var = e.pose.curvature_rate_var;
  o.curvature_cov = e.pose.curvature_cov;
  return o;
}

void addRotation(fusion::CorrelatorObservation& o, const sfm::SfmResult& r) {
  o.rotation_expected = r.measurable;
  o.has_rotation = r.valid && std::isfinite(r.yaw_rad) && r.var_yaw > 0.0;
  if (o.has_rotation) {
    o.yaw_since_keyframe_rad = r.yaw_rad;
    o.var_yaw = r.var_yaw;
  }
  o.rotation_keyframe = r.keyframe;
  o.rotation_keyframe_next = r.next_keyframe;
}

namespace {
constexpr double kCalibrationFloor = 1e-4;  // relative, 1 sigma
}  // namespace

fusion::ScaleState scalePriorOf(const Config& config) {
  fusion::ScaleState prior = fusion::scalePriorFromConfig(config);
  const std::string& file = config.fusion.calibration_file;
  if (file.empty()) return prior;
  auto log = logger("fusion");
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) {
    log->info("no scale calibration in {} yet: the scale starts from the error budget", file);
    return prior;
  }
  const auto now = std::chrono::duration_cast<std::chrono::seconds>(
                       std::chrono::system_clock::now().time_since_epoch())
                       .count();
  auto cal = fusion::readScaleCalibration(file, fusion::cameraFingerprint(config.track.model),
                                          fusion::CalibrationLimits{}, now);
  if (!cal) {
    log->warn("scale calibration ignored, the scale starts from the error budget: {}",
              cal.error().message);
    return prior;
  }
  prior.mean = cal->scale_error;
  // Never start certain: a line's gauge and bed change between runs by more than this.
  prior.covariance =
      cal->covariance + Eigen::Matrix3d::Identity() * kCalibrationFloor * kCalibrationFloor;
  log->info(
      "scale calibration from {} (software {}, {} fixes over {:.0f} m): flush {:+.5f}, "
      "ballasted {:+.5f}, slab {:+.5f}",
      file, cal->software_version, cal->fixes, cal->distance_m, prior.mean[0], prior.mean[1],
      prior.mean[2]);
  return prior;
}

Expected<NavigationStep> NavigationStep::create(const Config& config) {
  auto odometer = mouse::TrackOdometer::create(config);
  if (!odometer) return std::unexpected(odometer.error());
  std::optional<sfm::SfmTracker> tracker;
  if (config.sfm.enabled) {
    auto t = sfm::SfmTracker::create(config);
    if (!t) return std::unexpected(t.error());
    tracker.emplace(std::move(*t));
  }
  auto fusion = fusion::NavigationFusion::create(config.fusion, scalePriorOf(config));
  if (!fusion) return std::unexpected(fusion.error());
  return NavigationStep(std::move(*odometer), std::move(tracker), std::move(*fusion),
                        config.track.model.mount);
}

NavigationStep::NavigationStep(mouse::TrackOdometer odometer, std::optional<sfm::SfmTracker> sfm,
                               fusion::NavigationFusion fusion, const Mount& nominal_mount)
    : odometer_(std::move(odometer)),
      sfm_(std::move(sfm)),
      fusion_(std::move(fusion)),
      nominal_mount_(nominal_mount),
      fuse_sfm_(sfm_ && sfm_->fusesHeading()) {
  out_.sfm.status = sfm_ ? "none" : "disabled";
}

const NavigationStep::Output& NavigationStep::process(std::int64_t frame, std::int64_t t_ns,
                                                      const cv::Mat& image,
                                                      const LoopHealth& health) {
  bool dropped_now = false;
  const bool started_before = started_;
  if (started_ && frame > last_frame_ + 1) {
    frame_drops_ += static_cast<std::uint32_t>(frame - last_frame_ - 1);
    dropped_now = true;
  }
  started_ = true;
  last_frame_ = frame;
  // The fusion's yaw rate of the last frame predicts this frame's turn (none before the first).
  const double predicted_yaw_rate = started_before ? out_.fused.yaw_rate_rps : 0.0;
  out_.odometry = odometer_.process(frame, t_ns, image);
  fusion::CorrelatorObservation obs = correlatorObservation(out_.odometry);
  if (sfm_) {
    // The SfM runs after the correlator: its travel and the camera's pose over the rails
    // predict the epipole and the rotation.
    const mouse::OdometryEstimate& e = out_.odometry;
    sfm::SfmFrame in;
    in.frame = frame;
    in.t_ns = t_ns;
    in.motion_valid = e.valid && std::isfinite(e.s_m);
    in.s_m = e.s_m;
    in.yaw_rate_rps = predicted_yaw_rate;
    in.mount = e.pose.valid ? e.pose.mount : nominal_mount_;
    in.sigma_z = e.sigma_z;
    in.bed_depth_m = e.bed_depth_m;
    out_.sfm = sfm_->process(in, image);
    if (fuse_sfm_) addRotation(obs, out_.sfm);
  }
  out_.fused = fusion_.process(obs);
  out_.report = makeReport(out_.fused, health, dropped_now);
  out_.frames = encoder_.encode(out_.report);
  return out_;
}

const NavigationStep::Output& NavigationStep::stalled(const LoopHealth& health) {
  LoopHealth h = health;
  h.camera_stalled = true;
  out_.report = makeReport(out_.fused, h, false);
  out_.frames = encoder_.encode(out_.report);
  return out_;
}

NavigationReport NavigationStep::makeReport(const fusion::FusedEstimate& f,
                                            const LoopHealth& health, bool dropped_now) {
  NavigationReport r;
  r.t_ns = f.t_ns;
  r.s_m = f.s_m;
  r.v_mps = f.v_mps;
  r.a_mps2 = f.a_mps2;
  r.heading_rad = f.heading_rad;
  r.yaw_rate_rps = f.yaw_rate_rps;
  r.s_lower_m = f.s_lower_m;
  r.s_upper_m = f.s_upper_m;
  r.v_lower_mps = f.v_lower_mps;
  r.v_upper_mps = f.v_upper_mps;
  r.sigma_s_m = std::sqrt(std::max(0.0, f.var_s));
  r.sigma_v_mps = std::sqrt(std::max(0.0, f.var_v));
  r.sigma_heading_rad = std::sqrt(std::max(0.0, f.var_heading));
  const double denom = std::sqrt(f.var_s * f.var_v);
  r.rho_sv = denom > 0.0 ? std::clamp(f.cov_sv / denom, -1.0, 1.0) : 0.0;
  r.standstill = f.standstill;
  r.motion_start = f.motion_start;
  r.chainage_absolute = f.chainage_absolute;
  r.direction = f.direction == fusion::Direction::forward   ? TravelDirection::forward
                : f.direction == fusion::Direction::reverse ? TravelDirection::reverse
                                                            : TravelDirection::unknown;
  std::uint16_t reasons = degraded_none;
  if (f.correlator_missing || f.dead_reckoning_too_long) reasons |= degraded_correlator_missing;
  if (f.correlator_rejected) reasons |= degraded_correlator_rejected;
  if (f.fix_rejected) reasons |= degraded_tag_fix_rejected;
  if (f.sfm_missing) reasons |= degraded_sfm_missing;
  if (f.sfm_rejected) reasons |= degraded_sfm_rejected;
  if (!f.chainage_absolute) reasons |= degraded_no_absolute_fix;
  if (f.bounds_too_wide) reasons |= degraded_bounds_too_wide;
  if (dropped_now) reasons |= degraded_camera_drops;
  if (health.deadline_missed_now) reasons |= degraded_deadline_miss;
  if (health.can_tx_trouble_now) reasons |= degraded_can_tx;
  if (health.camera_stalled || health.camera_lost) reasons |= degraded_camera_stalled;
  if (health.no_realtime) reasons |= degraded_no_realtime;
  if (health.tag_camera_trouble) reasons |= degraded_tag_camera;
  r.degraded_reasons = reasons;
  r.valid = f.valid && !health.camera_stalled && !health.camera_lost;
  ever_valid_ = ever_valid_ || r.valid;
  // A relative chainage is what the run has until a tag is seen: shown, but not a fault.
  const bool faults = (reasons & ~degraded_no_absolute_fix) != 0;
  r.state = health.camera_lost     ? HealthState::failed
            : !ever_valid_         ? HealthState::starting
            : (r.valid && !faults) ? HealthState::running
                                   : HealthState::degraded;
  r.tag_fix_age_ns = f.last_fix_t_ns >= 0 ? f.t_ns - f.last_fix_t_ns : -1;
  r.frame_drops = frame_drops_ + health.ring_drops;
  r.deadline_misses = health.deadline_misses;
  r.gate_rejections = static_cast<std::uint32_t>(fusion_.counters().rejections());
  r.can_tx_drops = health.can_tx_drops;
  r.latency_ns = health.latency_ns;
  return r;
}

}  // namespace trainmouse::pipeline
