#pragma once
// The fixed top view of the rail plane (paper eq. 1, H = K_v R K^-1 with T = 0), merged with the
// undistortion into one precomputed fixed-point remap table. Only the configured region of the
// ground is computed.
#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "core/config.hpp"
#include "core/error.hpp"
#include "core/geometry.hpp"

namespace trainmouse::mouse {

// Top-view pixel grid on the rail plane, vehicle frame (x forward, y left). Column c grows to the
// right (y falls), row r grows towards the vehicle (x falls): forward travel moves the ground
// texture to larger rows. Pixel centres sit at integer (c, r).
struct TopViewGeometry {
  int cols = 0;
  int rows = 0;
  double ahead_max_m = 0.0;   // x of the top edge of row 0
  double half_width_m = 0.0;  // y of the left edge of column 0
  double gsd_m = 0.0;         // metres per top-view pixel, L / f_v of the virtual camera

  Eigen::Vector2d pixelToGround(double c, double r) const;
  Eigen::Vector2d groundToPixel(const Eigen::Vector2d& xy) const;
  // Homogeneous (c, r, 1) -> (x, y, 1) on the nominal ground.
  Eigen::Matrix3d pixelToGroundMatrix() const;
};

class Rectifier {
 public:
  // Fails with a message naming the field when the region leaves the camera's image.
  static Expected<Rectifier> create(const CameraModel& camera, const RectifiedRegion& region);

  const TopViewGeometry& geometry() const { return geometry_; }
  const CameraModel& camera() const { return camera_; }

  // raw: CV_8UC1 or CV_16UC1 of the camera's size. top: CV_32FC1 (geometry rows x cols),
  // reallocated only when its size or type is wrong, so the steady state does not allocate.
  void rectify(const cv::Mat& raw, cv::Mat& top);
  // Only the pixels of `area` (clipped to the view); the rest of `top` is left as it was.
  void rectify(const cv::Mat& raw, cv::Mat& top, const cv::Rect& area);

 private:
  Rectifier() = default;
  CameraModel camera_;
  TopViewGeometry geometry_;
  cv::Mat map_xy_;    // CV_16SC2 integer source pixel
  cv::Mat map_frac_;  // CV_16UC1 fractional table index (OpenCV fixed point, 1/32 px)
  cv::Mat scratch_;   // remap output in the input's depth
};

}  // namespace trainmouse::mouse
