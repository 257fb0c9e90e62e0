#include "core/geometry.hpp"

#include <cmath>

namespace trainmouse {

bool CameraModel::hasDistortion() const {
  for (double d : distortion)
    if (d != 0.0) return true;
  return false;
}

Eigen::Matrix3d rotationX(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  r << 1, 0, 0, 0, c, -s, 0, s, c;
  return r;
}

Eigen::Matrix3d rotationY(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  r << c, 0, s, 0, 1, 0, -s, 0, c;
  return r;
}

Eigen::Matrix3d rotationZ(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  r << c, -s, 0, s, c, 0, 0, 0, 1;
  return r;
}

Eigen::Matrix3d cameraAxesToVehicle() {
  Eigen::Matrix3d r0;
  r0 << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  return r0;
}

Eigen::Matrix3d cameraToVehicle(const Mount& m) {
  return rotationZ(m.yaw_rad) * rotationY(m.pitch_rad) * rotationX(m.roll_rad) *
         cameraAxesToVehicle();
}

Eigen::Vector3d cameraCentreInVehicle(const Mount& m) {
  return {m.x_m, m.y_m, m.height_m};
}

Eigen::Vector2d distortNormalised(const CameraModel& cam, const Eigen::Vector2d& xn) {
  const auto& d = cam.distortion;
  const double x = xn.x(), y = xn.y();
  const double r2 = x * x + y * y;
  const double radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]));
  const double xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
  const double yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
  return {xd, yd};
}

Eigen::Vector2d normalisedToPixel(const CameraModel& cam, const Eigen::Vector2d& xn) {
  const Eigen::Vector2d xd = cam.hasDistortion() ? distortNormalised(cam, xn) : xn;
  return {cam.fx() * xd.x() + cam.skew() * xd.y() + cam.cx(), cam.fy() * xd.y() + cam.cy()};
}

Eigen::Vector2d projectToPixel(const CameraModel& cam, const Eigen::Vector3d& p) {
  return normalisedToPixel(cam, {p.x() / p.z(), p.y() / p.z()});
}

Eigen::Vector2d pixelToNormalised(const CameraModel& cam, const Eigen::Vector2d& px) {
  const double yd = (px.y() - cam.cy()) / cam.fy();
  const double xd = (px.x() - cam.cx() - cam.skew() * yd) / cam.fx();
  Eigen::Vector2d xn(xd, yd);
  if (!cam.hasDistortion()) return xn;
  // Gauss-Newton on distort(xn) = xd; converges in a few steps for lens distortion of cameras
  // that are calibrated with OpenCV (|k1| < 1 in the image).
  const Eigen::Vector2d target(xd, yd);
  for (int it = 0; it < 20; ++it) {
    const Eigen::Vector2d r = distortNormalised(cam, xn) - target;
    if (r.squaredNorm() < 1e-26) break;
    constexpr double h = 1e-7;
    Eigen::Matrix2d J;
    J.col(0) =
        (distortNormalised(cam, xn + Eigen::Vector2d(h, 0)) - distortNormalised(cam, xn)) / h;
    J.col(1) =
        (distortNormalised(cam, xn + Eigen::Vector2d(0, h)) - distortNormalised(cam, xn)) / h;
    xn -= J.inverse() * r;
  }
  return xn;
}

}  // namespace trainmouse
