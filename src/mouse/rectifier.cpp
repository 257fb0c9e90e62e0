#include "mouse/rectifier.hpp"

#include <fmt/format.h>

#include <cmath>
#include <opencv2/imgproc.hpp>

namespace trainmouse::mouse {

Eigen::Vector2d TopViewGeometry::pixelToGround(double c, double r) const {
  return {ahead_max_m - (r + 0.5) * gsd_m, half_width_m - (c + 0.5) * gsd_m};
}

Eigen::Vector2d TopViewGeometry::groundToPixel(const Eigen::Vector2d& xy) const {
  return {(half_width_m - xy.y()) / gsd_m - 0.5, (ahead_max_m - xy.x()) / gsd_m - 0.5};
}

Eigen::Matrix3d TopViewGeometry::pixelToGroundMatrix() const {
  Eigen::Matrix3d m;
  m << 0.0, -gsd_m, ahead_max_m - 0.5 * gsd_m,  //
      -gsd_m, 0.0, half_width_m - 0.5 * gsd_m,  //
      0.0, 0.0, 1.0;
  return m;
}

Expected<Rectifier> Rectifier::create(const CameraModel& camera, const RectifiedRegion& region) {
  if (!(region.ground_sampling_m > 0.0) || !(region.ahead_max_m > region.ahead_min_m) ||
      !(region.lateral_half_width_m > 0.0))
    return fail("rectified: the region must have a positive size and ground_sampling_m");
  Rectifier r;
  r.camera_ = camera;
  TopViewGeometry& g = r.geometry_;
  g.gsd_m = region.ground_sampling_m;
  g.ahead_max_m = region.ahead_max_m;
  g.half_width_m = region.lateral_half_width_m;
  g.cols = static_cast<int>(std::lround(2.0 * region.lateral_half_width_m / g.gsd_m));
  g.rows = static_cast<int>(std::lround((region.ahead_max_m - region.ahead_min_m) / g.gsd_m));
  if (g.cols < 16 || g.rows < 16 || static_cast<double>(g.cols) * g.rows > 16e6)
    return fail(fmt::format(
        "rectified: the top view would be {} x {} pixels; choose ground_sampling_m so that it has "
        "16 .. 16e6 pixels",
        g.cols, g.rows));

  const Eigen::Matrix3d R_cv = cameraToVehicle(camera.mount);
  const Eigen::Vector3d C = cameraCentreInVehicle(camera.mount);
  cv::Mat map_x(g.rows, g.cols, CV_32FC1), map_y(g.rows, g.cols, CV_32FC1);
  for (int row = 0; row < g.rows; ++row) {
    auto* mx = map_x.ptr<float>(row);
    auto* my = map_y.ptr<float>(row);
    for (int col = 0; col < g.cols; ++col) {
      const Eigen::Vector2d xy = g.pixelToGround(col, row);
      const Eigen::Vector3d p_cam = R_cv.transpose() * (Eigen::Vector3d(xy.x(), xy.y(), 0.0) - C);
      if (!(p_cam.z() > 1e-6))
        return fail(fmt::format(
            "rectified: the ground point {:.2f} m ahead, {:.2f} m left is behind the track "
            "camera (cameras.track.mount)",
            xy.x(), xy.y()));
      const Eigen::Vector2d px = projectToPixel(camera, p_cam);
      if (px.x() < 0.0 || px.y() < 0.0 || px.x() > camera.width - 1.0 ||
          px.y() > camera.height - 1.0)
        return fail(fmt::format(
            "rectified: the ground point {:.2f} m ahead, {:.2f} m left falls outside the track "
            "camera's image, at pixel ({:.1f}, {:.1f})",
            xy.x(), xy.y(), px.x(), px.y()));
      mx[col] = static_cast<float>(px.x());
      my[col] = static_cast<float>(px.y());
    }
  }
  // OpenCV's fixed-point tables: integer source pixel plus a 1/32-pixel interpolation index.
  cv::convertMaps(map_x, map_y, r.map_xy_, r.map_frac_, CV_16SC2, false);
  return r;
}

void Rectifier::rectify(const cv::Mat& raw, cv::Mat& top) {
  rectify(raw, top, cv::Rect(0, 0, geometry_.cols, geometry_.rows));
}

void Rectifier::rectify(const cv::Mat& raw, cv::Mat& top, const cv::Rect& area) {
  top.create(geometry_.rows, geometry_.cols, CV_32FC1);
  scratch_.create(geometry_.rows, geometry_.cols, raw.type());
  const cv::Rect a = area & cv::Rect(0, 0, geometry_.cols, geometry_.rows);
  if (a.empty()) return;
  cv::Mat out = scratch_(a);
  cv::remap(raw, out, map_xy_(a), map_frac_(a), cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  cv::Mat dst = top(a);
  out.convertTo(dst, CV_32F);
}

}  // namespace trainmouse::mouse
