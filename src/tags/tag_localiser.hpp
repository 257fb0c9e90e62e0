#pragma once
// From a tag-camera frame to absolute position fixes: detect, look each tag up in the map,
// estimate its pose, pick the solution of the planar ambiguity that the map's tag orientation
// and the camera mount agree with (the train stands level on the track), and turn it into the
// vehicle's chainage, world position and heading, each with its covariance.
//
// Chainage: the tag centre in the vehicle frame (camera pose through the mount) is `ahead_m`
// in front of the vehicle's reference point, so s = s_tag - ahead_m (+ when the vehicle runs
// towards decreasing chainage). This uses the mount, not the poorly determined tag
// orientation, for the lever arm; on a curve of radius R it is off by about
// lateral * ahead / R (3 m * 20 m / 2000 m = 3 cm), which the variance includes when the
// line's minimum radius is configured.
#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/geometry.hpp"
#include "tags/tag_detector.hpp"
#include "tags/tag_map.hpp"
#include "tags/tag_pose.hpp"

namespace trainmouse::tags {

struct TagLocaliserParams {
  double corner_sigma_px = 0.3;      // corner noise floor, px (raised by the measured residual)
  double map_sigma_m = 0.10;         // survey accuracy of the tag positions, m (1 sigma)
  double max_reprojection_px = 2.0;  // a worse fit is rejected
  double max_tilt_rad = 0.1;         // the chosen pose may not imply a vehicle tilted more
  double max_range_m = 150.0;
  double min_curve_radius_m = 0.0;  // the line's tightest curve; 0: straight (no chord term)
};

struct TagFix {
  std::int64_t t_ns = 0;
  double s_m = 0.0, var_s = 0.0;                        // chainage of the vehicle reference point
  Eigen::Vector3d vehicle_w = Eigen::Vector3d::Zero();  // vehicle reference point, world ENU
  Eigen::Matrix3d cov_vehicle_w = Eigen::Matrix3d::Zero();
  double heading_rad = 0.0, var_heading = 0.0;     // vehicle x axis, from east, counterclockwise
  double ahead_m = 0.0, left_m = 0.0, up_m = 0.0;  // tag centre in the vehicle frame
  double range_m = 0.0;
  bool reversed = false;  // the vehicle faces decreasing chainage
};

struct TagObservation {
  TagDetection detection;
  bool in_map = false;
  std::optional<TagPoseSolutions> poses;             // when the size is known (tag in the map)
  double tilt_best_rad = 0.0, tilt_other_rad = 0.0;  // vehicle tilt each solution implies
  bool chose_other = false;                          // the map overruled the lower error
  std::optional<TagPose> chosen;
  std::optional<TagFix> fix;
  std::string rejected;  // why there is no fix (empty when there is one)
};

struct TagLocaliserCounters {
  std::uint64_t frames = 0, detections = 0, fixes = 0, unknown_tags = 0, rejected = 0;
};

class TagLocaliser {
 public:
  TagLocaliser(TagDetector detector, TagMap map, const CameraModel& camera,
               const TagLocaliserParams& params);

  // Every detection of the frame, in the detector's order, each with its fix or the reason it
  // has none. Errors only for an unusable frame.
  Expected<std::vector<TagObservation>> locate(const cv::Mat& frame, std::int64_t t_ns);
  // Pose and fix of one detection (public for tests and `detect-tags`).
  TagObservation observe(const TagDetection& detection, std::int64_t t_ns) const;

  const TagLocaliserCounters& counters() const { return counters_; }
  const TagMap& map() const { return map_; }
  const CameraModel& camera() const { return camera_; }

 private:
  TagDetector detector_;
  TagMap map_;
  CameraModel camera_;
  TagLocaliserParams params_;
  Eigen::Matrix3d R_vc_;  // camera -> vehicle
  Eigen::Vector3d c_v_;   // camera centre, vehicle frame
  TagLocaliserCounters counters_;
};

}  // namespace trainmouse::tags
