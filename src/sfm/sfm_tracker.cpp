#include "sfm/sfm_tracker.hpp"

#include <fmt/format.h>

#include <chrono>
#include <cmath>

namespace trainmouse::sfm {

namespace {

std::int64_t nowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

}  // namespace

Expected<SfmTracker> SfmTracker::create(const Config& config) {
  const int b = config.sfm.binning;
  if (b < 1 || config.track.model.width % b != 0 || config.track.model.height % b != 0)
    return fail(fmt::format("sfm.binning: must divide the track camera's size ({}x{}), got {}",
                            config.track.model.width, config.track.model.height, b));
  const CameraModel image_model = binnedCamera(config.track.model, b);
  auto extractor = FeatureExtractor::create(image_model, config.sfm);
  if (!extractor) return std::unexpected(extractor.error());
  auto estimator = MotionEstimator::create(image_model, config.sfm);
  if (!estimator) return std::unexpected(estimator.error());
  return SfmTracker(std::move(*extractor), std::move(*estimator), config);
}

SfmTracker::SfmTracker(FeatureExtractor extractor, MotionEstimator estimator, const Config& config)
    : extractor_(std::move(extractor)),
      estimator_(std::move(estimator)),
      params_(config.sfm),
      nominal_(config.track.model.mount),
      body_c_(cameraToVehicle(config.track.model.mount)),
      camera_bit_depth_(config.track.model.bit_depth) {
  const auto n = static_cast<std::size_t>(params_.max_features);
  kf_set_.reserve(n);
  cur_set_.reserve(n);
  const CameraModel& cam = extractor_.camera();
  kf_gray_.create(cam.height, cam.width, CV_8UC1);
  cur_gray_.create(cam.height, cam.width, CV_8UC1);
}

MotionPrediction SfmTracker::predict(const SfmFrame& in) const {
  const Eigen::Matrix3d Ck = cameraToVehicle(kf_.mount);
  const Eigen::Matrix3d Cn = cameraToVehicle(in.mount);
  // Vehicle now -> vehicle at the keyframe: the predicted turn. The travel runs along the arc,
  // i.e. along the chord at half the turn.
  const double ds = in.s_m - kf_.s_m;
  const Eigen::Vector3d ck = cameraCentreInVehicle(kf_.mount);
  const Eigen::Vector3d c_in = cameraCentreInVehicle(in.mount);
  const Eigen::Matrix3d B = rotationZ(yaw_since_kf_);
  const Eigen::Vector3d chord(ds * std::cos(0.5 * yaw_since_kf_),
                              ds * std::sin(0.5 * yaw_since_kf_), 0.0);
  MotionPrediction p;
  p.R = Cn.transpose() * B.transpose() * Ck;
  p.T = Ck.transpose() * (chord + B * c_in - ck);
  // The chord turns with the yaw (d T / d yaw, exact for the arc): R's yaw and T's direction
  // are estimated together, not traded against each other.
  const Eigen::Vector3d d_chord(-0.5 * ds * std::sin(0.5 * yaw_since_kf_),
                                0.5 * ds * std::cos(0.5 * yaw_since_kf_), 0.0);
  Eigen::Matrix3d z_cross = Eigen::Matrix3d::Zero();  // d Rz(yaw) / d yaw = [z]x Rz(yaw)
  z_cross(0, 1) = -1.0;
  z_cross(1, 0) = 1.0;
  const Eigen::Matrix3d dB = z_cross * B;
  p.dT_dyaw = Ck.transpose() * (d_chord + dB * c_in);
  p.yaw_axis = -(Cn.transpose() * Eigen::Vector3d::UnitZ());
  p.bed_half_width_m = params_.ground_half_width_m;
  p.curvature = std::abs(ds) > 1e-3 ? yaw_since_kf_ / ds : 0.0;
  p.kf_to_vehicle = Ck;
  p.kf_centre = ck;
  p.ground_up = Ck.transpose() * Eigen::Vector3d::UnitZ();
  p.height_m = ck.z() + kf_.bed_depth_m;  // over the bed the ground features lie on
  p.sigma_z = in.sigma_z;
  return p;
}

void SfmTracker::takeKeyframe(const SfmFrame& in) {
  std::swap(kf_set_, cur_set_);
  std::swap(kf_gray_, cur_gray_);
  kf_ = in;
  have_keyframe_ = true;
  yaw_since_kf_ = 0.0;
  frames_since_kf_ = 0;
  first_kept_ = 0;
  ++counters_.keyframe_switches;
}

const SfmResult& SfmTracker::process(const SfmFrame& in, const cv::Mat& image) {
  const std::int64_t t0 = nowNs();
  out_ = SfmResult{};
  out_.frame = in.frame;
  out_.t_ns = in.t_ns;
  ++counters_.frames;
  if (params_.binning > 1) {
    binToGray(image, params_.binning, camera_bit_depth_, cur_gray_);
    extractor_.extract(cur_gray_, cur_gray_, cur_set_);
  } else {
    extractor_.extract(image, cur_gray_, cur_set_);
  }
  const std::int64_t t1 = nowNs();
  out_.time_features_ns = t1 - t0;
  out_.features = static_cast<int>(cur_set_.size());

  if (!have_keyframe_) {
    out_.status = "first keyframe";
    last_t_ns_ = in.t_ns;
    takeKeyframe(in);
    out_.keyframe_switched = true;
    out_.keyframe = out_.next_keyframe = in.frame;
    out_.time_total_ns = nowNs() - t0;
    return out_;
  }
  const double dt = static_cast<double>(in.t_ns - last_t_ns_) * 1e-9;
  last_t_ns_ = in.t_ns;
  if (dt > 0.0 && std::isfinite(in.yaw_rate_rps)) yaw_since_kf_ += in.yaw_rate_rps * dt;
  ++frames_since_kf_;
  out_.keyframe = kf_.frame;
  out_.keyframe_t_ns = kf_.t_ns;

  bool switch_keyframe = false;
  if (!in.motion_valid || !std::isfinite(in.s_m)) {
    out_.status = "no correlator motion";
    ++counters_.failed;
    switch_keyframe = true;  // the travel since the keyframe is not known any more
  } else if (std::abs(in.s_m - kf_.s_m) < params_.min_baseline_m) {
    out_.status = "short baseline";
    ++counters_.short_baseline;
  } else {
    out_.measurable = true;
    prediction_ = predict(in);
    const MotionEstimate& e =
        estimator_.estimate(kf_set_, kf_gray_, cur_set_, cur_gray_, prediction_);
    out_.status = e.status;
    out_.candidates = e.candidates;
    out_.kept = e.kept;
    out_.rejected = e.rejected;
    out_.rms_px = e.rms_px;
    out_.mean_flow_px = e.mean_flow_px;
    out_.epipole_px = e.epipole_px;
    if (e.valid) {
      // The vehicle's rotation through the configured (rigid) mount: B = C R^T C^T, and a
      // small rotation w of the camera is -C w of the vehicle.
      const Eigen::Matrix3d B = body_c_ * e.R.transpose() * body_c_.transpose();
      out_.yaw_rad = std::atan2(B(1, 0), B(0, 0));
      out_.pitch_rad = std::asin(std::clamp(-B(2, 0), -1.0, 1.0));
      out_.roll_rad = std::atan2(B(2, 1), B(2, 2));
      out_.rotation_cov = body_c_ * e.rotation_cov * body_c_.transpose();
      out_.var_yaw = out_.rotation_cov(2, 2);
      out_.direction = body_c_ * e.direction;
      out_.motion_cov_m2 = e.motion_cov_m2;
      const double span = static_cast<double>(in.t_ns - kf_.t_ns) * 1e-9;
      if (span > 0.0) {
        out_.yaw_rate_rps = out_.yaw_rad / span;
        out_.pitch_rate_rps = out_.pitch_rad / span;
        out_.roll_rate_rps = out_.roll_rad / span;
      }
      out_.valid = true;
      ++counters_.valid;
      if (first_kept_ == 0) first_kept_ = e.kept;
      // Switched while this frame still has an estimate: the next would likely fall below
      // min_matches, and the turn since the keyframe would be lost with it.
      switch_keyframe = frames_since_kf_ >= params_.keyframe_max_frames ||
                        e.kept < params_.keyframe_min_fraction * first_kept_ ||
                        e.kept < params_.keyframe_min_matches;
    } else {
      ++counters_.failed;
      switch_keyframe = true;
    }
  }
  out_.time_estimate_ns = nowNs() - t1;
  if (switch_keyframe) {
    takeKeyframe(in);
    out_.keyframe_switched = true;
  }
  out_.next_keyframe = kf_.frame;
  out_.time_total_ns = nowNs() - t0;
  return out_;
}

}  // namespace trainmouse::sfm
