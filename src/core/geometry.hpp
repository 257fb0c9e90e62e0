#pragma once
// Camera model and mount geometry, FORMATS.md conventions:
// camera frame x right, y down, z forward; vehicle frame x forward, y left, z up, origin on the
// rail plane; camera -> vehicle rotation R = Rz(yaw) Ry(pitch) Rx(roll) R0.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>

namespace trainmouse {

struct Mount {
  double x_m = 0.0;         // forward of the vehicle origin
  double y_m = 0.0;         // left
  double height_m = 2.6;    // camera centre above the rail plane (L in the paper)
  double pitch_rad = 0.35;  // optical axis below horizontal, positive down
  double roll_rad = 0.0;  // about the forward axis, positive when the camera's right side goes down
  double yaw_rad = 0.0;   // positive to the left
};

// Intrinsics, distortion (OpenCV order k1 k2 p1 p2 k3), image size, sensor bit depth and mount.
struct CameraModel {
  int width = 1280;
  int height = 1024;
  int bit_depth = 10;
  std::array<double, 9> K{1400.0, 0.0, 640.0, 0.0, 1400.0, 512.0, 0.0, 0.0, 1.0};
  std::array<double, 5> distortion{};
  Mount mount;

  double fx() const { return K[0]; }
  double fy() const { return K[4]; }
  double cx() const { return K[2]; }
  double cy() const { return K[5]; }
  double skew() const { return K[1]; }
  bool hasDistortion() const;
};

Eigen::Matrix3d rotationX(double a);
Eigen::Matrix3d rotationY(double a);
Eigen::Matrix3d rotationZ(double a);

// Camera axes (x right, y down, z forward) -> vehicle axes (x forward, y left, z up).
Eigen::Matrix3d cameraAxesToVehicle();
// Camera -> vehicle rotation of a mount (FORMATS.md).
Eigen::Matrix3d cameraToVehicle(const Mount& mount);
// Camera centre in the vehicle frame.
Eigen::Vector3d cameraCentreInVehicle(const Mount& mount);

// Normalised image coordinates (x/z, y/z) -> distorted normalised coordinates (OpenCV model).
Eigen::Vector2d distortNormalised(const CameraModel& cam, const Eigen::Vector2d& xn);
// Normalised (undistorted) coordinates -> pixel.
Eigen::Vector2d normalisedToPixel(const CameraModel& cam, const Eigen::Vector2d& xn);
// Point in the camera frame (z > 0) -> pixel, with distortion.
Eigen::Vector2d projectToPixel(const CameraModel& cam, const Eigen::Vector3d& p_cam);
// Pixel -> undistorted normalised coordinates (iterative inverse of the distortion model).
Eigen::Vector2d pixelToNormalised(const CameraModel& cam, const Eigen::Vector2d& pixel);

}  // namespace trainmouse
