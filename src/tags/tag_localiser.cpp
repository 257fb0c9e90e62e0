#include "tags/tag_localiser.hpp"

#include <fmt/format.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <cmath>
#include <numbers>

namespace trainmouse::tags {

namespace {

double wrapAngle(double a) {
  return std::remainder(a, 2.0 * std::numbers::pi);
}

double headingOf(const Eigen::Matrix3d& R_wv) {
  return std::atan2(R_wv(1, 0), R_wv(0, 0));
}

double tiltOf(const Eigen::Matrix3d& R_wv) {
  return std::acos(std::clamp(R_wv(2, 2), -1.0, 1.0));
}

Eigen::Matrix3d expSo3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

}  // namespace

TagLocaliser::TagLocaliser(TagDetector detector, TagMap map, const CameraModel& camera,
                           const TagLocaliserParams& params)
    : detector_(std::move(detector)),
      map_(std::move(map)),
      camera_(camera),
      params_(params),
      R_vc_(cameraToVehicle(camera.mount)),
      c_v_(cameraCentreInVehicle(camera.mount)) {}

Expected<std::vector<TagObservation>> TagLocaliser::locate(const cv::Mat& frame,
                                                           std::int64_t t_ns) {
  auto found = detector_.detect(frame);
  if (!found) return std::unexpected(found.error());
  ++counters_.frames;
  std::vector<TagObservation> out;
  out.reserve(found->size());
  for (const auto& d : *found) {
    out.push_back(observe(d, t_ns));
    ++counters_.detections;
    if (out.back().fix)
      ++counters_.fixes;
    else if (!out.back().in_map)
      ++counters_.unknown_tags;
    else
      ++counters_.rejected;
  }
  return out;
}

TagObservation TagLocaliser::observe(const TagDetection& det, std::int64_t t_ns) const {
  TagObservation obs;
  obs.detection = det;
  const MappedTag* tag = map_.find(det.family, det.id);
  if (!tag) {
    obs.rejected = fmt::format("{} {} is not in the tag map", det.family, det.id);
    return obs;
  }
  obs.in_map = true;
  const TagMapEntry& e = tag->entry;
  auto poses = estimateTagPoses(det, camera_, e.size_m);
  if (!poses) {
    obs.rejected = poses.error().message;
    return obs;
  }
  obs.poses = *poses;

  // The vehicle attitude each solution implies; the train stands level on its track.
  const auto vehicleAttitude = [&](const Eigen::Matrix3d& R_ct) {
    return Eigen::Matrix3d(tag->R_wt * R_ct.transpose() * R_vc_.transpose());
  };
  const auto score = [&](const TagPose& p, double& tilt) {
    const Eigen::Matrix3d R_wv = vehicleAttitude(p.R_ct);
    tilt = tiltOf(R_wv);
    double s = tilt;
    if (e.track_heading_rad) {
      const double d = std::abs(wrapAngle(headingOf(R_wv) - *e.track_heading_rad));
      s += std::min(d, std::numbers::pi - d);  // either running direction
    }
    return s;
  };
  const std::optional<TagPose>& other = poses->other;
  const TagPose* better = &poses->best;
  obs.chose_other = false;
  if (other && score(*other, obs.tilt_other_rad) < score(poses->best, obs.tilt_best_rad)) {
    obs.chose_other = true;
    better = &*other;
  }
  const TagPose& pose = *better;
  obs.chosen = pose;
  const double tilt = obs.chose_other ? obs.tilt_other_rad : obs.tilt_best_rad;

  if (!(pose.reprojection_rms_px <= params_.max_reprojection_px)) {
    obs.rejected = fmt::format("reprojection error {:.2f} px above {:.2f} px",
                               pose.reprojection_rms_px, params_.max_reprojection_px);
    return obs;
  }
  // Corner noise: the configured floor, or what the residual says if worse (2 degrees of
  // freedom: 8 coordinates, 6 pose parameters).
  const double sigma = std::max(params_.corner_sigma_px, 2.0 * pose.reprojection_rms_px);
  const auto cov6 = poseCovariance(pose, camera_, e.size_m, sigma);
  if (!cov6) {
    obs.rejected = "pose not determined by the corners (degenerate geometry)";
    return obs;
  }

  // A far tag's orientation is poorly determined: the tilt limit allows for that (3 sigma of
  // the rotation), or every far tag would be refused for what its noise does.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> rot_es(cov6->topLeftCorner<3, 3>());
  const double sigma_rot = std::sqrt(std::max(0.0, rot_es.eigenvalues().maxCoeff()));
  const double tilt_limit = params_.max_tilt_rad + 3.0 * sigma_rot;
  if (!(tilt <= tilt_limit)) {
    obs.rejected = fmt::format(
        "pose implies a vehicle tilted by {:.1f} deg (limit {:.1f}): wrong map pose or a bad "
        "detection",
        tilt * 180.0 / std::numbers::pi, tilt_limit * 180.0 / std::numbers::pi);
    return obs;
  }
  const double range = pose.t_ct.norm();
  if (!(range <= params_.max_range_m)) {
    obs.rejected = fmt::format("range {:.1f} m beyond {:.1f} m", range, params_.max_range_m);
    return obs;
  }
  TagFix fix;
  fix.t_ns = t_ns;
  fix.range_m = range;
  const Eigen::Vector3d p_v = R_vc_ * pose.t_ct + c_v_;
  fix.ahead_m = p_v.x();
  fix.left_m = p_v.y();
  fix.up_m = p_v.z();
  const Eigen::Matrix3d cov_pv = R_vc_ * cov6->bottomRightCorner<3, 3>() * R_vc_.transpose();

  // World position and heading of the vehicle, as functions of the pose, for their covariance.
  const auto world = [&](const Eigen::Matrix<double, 6, 1>& x) {
    const Eigen::Matrix3d R_ct = pose.R_ct * expSo3(x.head<3>());
    const Eigen::Vector3d t_ct = pose.t_ct + x.tail<3>();
    const Eigen::Matrix3d R_wc = tag->R_wt * R_ct.transpose();
    const Eigen::Matrix3d R_wv = R_wc * R_vc_.transpose();
    Eigen::Vector4d r;
    r.head<3>() = tag->p_w - R_wc * t_ct - R_wv * c_v_;
    r(3) = headingOf(R_wv);
    return r;
  };
  const Eigen::Matrix<double, 6, 1> zero = Eigen::Matrix<double, 6, 1>::Zero();
  const Eigen::Vector4d w0 = world(zero);
  Eigen::Matrix<double, 4, 6> J;
  for (int k = 0; k < 6; ++k) {
    const double h = k < 3 ? 1e-7 : 1e-7 * std::max(range, 1.0);
    Eigen::Matrix<double, 6, 1> dx = zero;
    dx(k) = h;
    Eigen::Vector4d d = world(dx) - world(-dx);
    d(3) = wrapAngle(d(3));
    J.col(k) = d / (2.0 * h);
  }
  const Eigen::Matrix4d cov_w = J * *cov6 * J.transpose();
  const double map_var = params_.map_sigma_m * params_.map_sigma_m;
  fix.vehicle_w = w0.head<3>();
  fix.cov_vehicle_w = cov_w.topLeftCorner<3, 3>() + map_var * Eigen::Matrix3d::Identity();
  fix.heading_rad = w0(3);
  fix.var_heading = cov_w(3, 3);

  fix.reversed =
      e.track_heading_rad &&
      std::abs(wrapAngle(fix.heading_rad - *e.track_heading_rad)) > std::numbers::pi / 2.0;
  fix.s_m = fix.reversed ? e.s_m + fix.ahead_m : e.s_m - fix.ahead_m;
  double chord = 0.0;
  if (params_.min_curve_radius_m > 0.0)
    chord = std::abs(fix.left_m) * std::abs(fix.ahead_m) / params_.min_curve_radius_m;
  fix.var_s = cov_pv(0, 0) + map_var + chord * chord;
  obs.fix = fix;
  return obs;
}

}  // namespace trainmouse::tags
