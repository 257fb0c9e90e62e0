#include "tags/tag_pose.hpp"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <cmath>
#include <memory>
#include <opencv2/calib3d.hpp>
#include <vector>

namespace trainmouse::tags {

namespace {

// The library's tag coordinates of the corners, in its corner order.
constexpr double kCanonical[4][2] = {{-1.0, 1.0}, {1.0, 1.0}, {1.0, -1.0}, {-1.0, -1.0}};

double reprojectionRms(const TagPose& pose, const TagDetection& det, const CameraModel& cam,
                       double size_m) {
  const auto X = tagCornerPoints(size_m);
  double sum = 0.0;
  for (int i = 0; i < 4; ++i) {
    const Eigen::Vector3d pc = pose.R_ct * X[i] + pose.t_ct;
    if (pc.z() <= 0.0) return std::numeric_limits<double>::infinity();
    sum += (projectToPixel(cam, pc) - det.corners[i]).squaredNorm();
  }
  return std::sqrt(sum / 8.0);
}

Eigen::Matrix3d expSo3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

}  // namespace

std::array<Eigen::Vector3d, 4> tagCornerPoints(double size_m) {
  const double h = size_m / 2.0;
  std::array<Eigen::Vector3d, 4> X;
  for (int i = 0; i < 4; ++i) X[i] = {kCanonical[i][0] * h, kCanonical[i][1] * h, 0.0};
  return X;
}

Expected<TagPoseSolutions> estimateTagPoses(const TagDetection& det, const CameraModel& cam,
                                            double size_m) {
  if (!(size_m > 0.0) || !std::isfinite(size_m))
    return fail(fmt::format("tag pose: size_m: must be > 0, got {}", size_m));
  const auto X = tagCornerPoints(size_m);
  std::vector<cv::Point3d> object;
  std::vector<cv::Point2d> image;
  for (int i = 0; i < 4; ++i) {
    object.emplace_back(X[i].x(), X[i].y(), X[i].z());
    image.emplace_back(det.corners[i].x(), det.corners[i].y());
  }
  const cv::Matx33d K(cam.K[0], cam.K[1], cam.K[2], cam.K[3], cam.K[4], cam.K[5], cam.K[6],
                      cam.K[7], cam.K[8]);
  const cv::Mat dist(1, 5, CV_64F, const_cast<double*>(cam.distortion.data()));
  std::vector<cv::Mat> rvecs, tvecs;
  int n = 0;
  try {
    n = cv::solvePnPGeneric(object, image, K, dist, rvecs, tvecs, false, cv::SOLVEPNP_IPPE_SQUARE);
  } catch (const cv::Exception& e) {
    return fail(fmt::format("tag pose: {} {}: {}", det.family, det.id, e.what()));
  }
  std::vector<TagPose> found;
  for (int k = 0; k < n; ++k) {
    cv::Mat rvec = rvecs[k].clone(), tvec = tvecs[k].clone();
    // Both solutions refined by least squares on the corners (Levenberg-Marquardt, started
    // from the closed form: deterministic).
    cv::solvePnPRefineLM(object, image, K, dist, rvec, tvec);
    cv::Mat R;
    cv::Rodrigues(rvec, R);
    TagPose pose;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) pose.R_ct(i, j) = R.at<double>(i, j);
      pose.t_ct(i) = tvec.at<double>(i);
    }
    if (!pose.R_ct.allFinite() || !pose.t_ct.allFinite() || !(pose.t_ct.z() > 0.0)) continue;
    pose.reprojection_rms_px = reprojectionRms(pose, det, cam, size_m);
    // Refinement can take both starts into the same minimum: then there is one solution.
    bool same = false;
    for (const auto& f : found)
      same = same || ((f.R_ct - pose.R_ct).norm() < 1e-9 && (f.t_ct - pose.t_ct).norm() < 1e-9);
    if (!same) found.push_back(pose);
  }
  if (found.empty())
    return fail(
        fmt::format("tag pose: {} {}: no solution in front of the camera", det.family, det.id));
  std::stable_sort(found.begin(), found.end(), [](const TagPose& a, const TagPose& b) {
    return a.reprojection_rms_px < b.reprojection_rms_px;
  });
  TagPoseSolutions out;
  out.best = found[0];
  if (found.size() > 1) out.other = found[1];
  return out;
}

std::optional<Eigen::Matrix<double, 6, 6>> poseCovariance(const TagPose& pose,
                                                          const CameraModel& cam, double size_m,
                                                          double sigma_px) {
  const auto X = tagCornerPoints(size_m);
  const auto project = [&](const Eigen::Matrix<double, 6, 1>& x) {
    Eigen::Matrix<double, 8, 1> u;
    const Eigen::Matrix3d R = pose.R_ct * expSo3(x.head<3>());
    const Eigen::Vector3d t = pose.t_ct + x.tail<3>();
    for (int i = 0; i < 4; ++i)
      u.segment<2>(Eigen::Index{2} * i) = projectToPixel(cam, R * X[i] + t);
    return u;
  };
  // Central differences: steps small against the pose, large against rounding.
  Eigen::Matrix<double, 8, 6> J;
  const double range = pose.t_ct.norm();
  for (int k = 0; k < 6; ++k) {
    const double h = k < 3 ? 1e-6 : 1e-6 * std::max(range, 1.0);
    Eigen::Matrix<double, 6, 1> dx = Eigen::Matrix<double, 6, 1>::Zero();
    dx(k) = h;
    J.col(k) = (project(dx) - project(-dx)) / (2.0 * h);
  }
  const Eigen::Matrix<double, 6, 6> info = J.transpose() * J;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> es(info);
  if (es.info() != Eigen::Success) return std::nullopt;
  const double lmax = es.eigenvalues().maxCoeff();
  if (!(es.eigenvalues().minCoeff() > lmax * 1e-14)) return std::nullopt;
  return Eigen::Matrix<double, 6, 6>(sigma_px * sigma_px * info.inverse());
}

}  // namespace trainmouse::tags
