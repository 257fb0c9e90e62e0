#pragma once
// The SfM module per track-camera frame: features of the whole image, matched against a
// keyframe under the epipole predicted from the correlator's travel, and the vehicle's rotation
// since the keyframe with its covariance (paper, "Robust Key-frame-based Monocular Motion
// Estimation"). Keyframes as in the paper: the reference is kept while enough of its features
// still match (longer flow lines, fewer switches, less drift).
//
// Prediction. Since the keyframe the vehicle has turned by the predicted yaw rate integrated
// over the frames (the fusion's), and travelled the correlator's distance along the arc, so
// along the chord at half the turn; the camera sits on it at the mount the rails showed in each
// frame (pitch, roll, yaw and height over the track, else the configured mount). That gives R
// and the camera's travel T, hence the epipole, in the keyframe camera.
//
// Everything is allocated at create(); the steady state does not allocate.
#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string_view>

#include "core/config.hpp"
#include "core/error.hpp"
#include "core/geometry.hpp"
#include "sfm/features.hpp"
#include "sfm/motion_estimator.hpp"

namespace trainmouse::sfm {

// What the navigation knows of this frame before the SfM looks at it.
struct SfmFrame {
  std::int64_t frame = 0;
  std::int64_t t_ns = 0;
  bool motion_valid = false;  // the correlator's distance of this frame passed its checks
  double s_m = 0.0;           // the correlator's distance since the start, m
  double yaw_rate_rps = 0.0;  // predicted vehicle yaw rate (positive left)
  Mount mount;                // the camera over the rails this frame
  double sigma_z = 0.0;       // the correlator's along-track sigma, m
  double bed_depth_m = 0.0;   // the track bed below the rail plane, where ground features lie
};

struct SfmResult {
  std::int64_t frame = 0;
  std::int64_t t_ns = 0;
  bool valid = false;
  // This frame should have given an estimate: not the first keyframe, not too short a travel
  // since the keyframe (at rest), and the correlator's travel was known.
  bool measurable = false;
  std::string_view status = "none";
  std::int64_t keyframe = -1;  // the frame this estimate is measured against
  std::int64_t keyframe_t_ns = 0;
  std::int64_t next_keyframe = -1;  // the keyframe in use after this frame
  bool keyframe_switched = false;   // this frame became the keyframe
  // The vehicle's rotation since the keyframe, vehicle axes (x forward, y left, z up),
  // B = Rz(yaw) Ry(pitch) Rx(roll), through the configured mount; and those divided by the
  // time since the keyframe (mean rates over it).
  double yaw_rad = 0.0, pitch_rad = 0.0, roll_rad = 0.0;
  double yaw_rate_rps = 0.0, pitch_rate_rps = 0.0, roll_rate_rps = 0.0;
  Eigen::Matrix3d rotation_cov = Eigen::Matrix3d::Zero();   // of (roll, pitch, yaw), rad^2
  double var_yaw = 0.0;                                     // rad^2
  Eigen::Vector3d direction = Eigen::Vector3d::Zero();      // of travel, vehicle axes, unit
  Eigen::Matrix3d motion_cov_m2 = Eigen::Matrix3d::Zero();  // paper's P and sigma_z^2
  Eigen::Vector2d epipole_px = Eigen::Vector2d::Zero();  // from the principal point, imageModel()
  int features = 0, candidates = 0, kept = 0, rejected = 0;
  double rms_px = 0.0, mean_flow_px = 0.0;
  // Stage times, ns (vary from run to run: never part of an output file).
  std::int64_t time_features_ns = 0, time_estimate_ns = 0, time_total_ns = 0;
};

struct SfmCounters {
  std::int64_t frames = 0, valid = 0, keyframe_switches = 0, short_baseline = 0, failed = 0;
};

class SfmTracker {
 public:
  // Uses config.track.model and config.sfm.
  static Expected<SfmTracker> create(const Config& config);

  // image: CV_8UC1 or CV_16UC1 of the track camera's size.
  const SfmResult& process(const SfmFrame& in, const cv::Mat& image);

  // The camera of the image the module works on: the track camera binned by sfm.binning. Feature
  // and match pixels, and the epipole, are in its pixels.
  const CameraModel& imageModel() const { return extractor_.camera(); }

  const SfmCounters& counters() const { return counters_; }
  bool fusesHeading() const { return params_.fuse_heading; }
  const MotionEstimator& estimator() const { return estimator_; }
  const FeatureSet& keyframeFeatures() const { return kf_set_; }
  // The keyframe features the last process() matched against (the indices of
  // estimator().matches()): after a keyframe switch at that frame, keyframeFeatures() is already
  // the new keyframe's.
  const FeatureSet& matchedKeyframeFeatures() const {
    return out_.keyframe_switched ? cur_set_ : kf_set_;
  }
  const FeatureSet& currentFeatures() const { return cur_set_; }
  // The 8-bit (binned) image of the last frame process() was given.
  const cv::Mat& frameGray() const { return out_.keyframe_switched ? kf_gray_ : cur_gray_; }
  // The prediction of the last process() (for the benchmark's baseline).
  const MotionPrediction& prediction() const { return prediction_; }

 private:
  SfmTracker(FeatureExtractor extractor, MotionEstimator estimator, const Config& config);
  MotionPrediction predict(const SfmFrame& in) const;
  void takeKeyframe(const SfmFrame& in);

  FeatureExtractor extractor_;
  MotionEstimator estimator_;
  SfmParams params_;
  Mount nominal_;
  Eigen::Matrix3d body_c_ = Eigen::Matrix3d::Identity();  // camera -> vehicle, configured mount
  int camera_bit_depth_ = 10;                             // of the frames given to process()
  FeatureSet kf_set_, cur_set_;
  cv::Mat kf_gray_, cur_gray_;
  MotionPrediction prediction_;
  SfmResult out_;
  SfmCounters counters_;
  // The keyframe and the motion predicted since it.
  bool have_keyframe_ = false;
  SfmFrame kf_;
  std::int64_t last_t_ns_ = 0;
  double yaw_since_kf_ = 0.0;
  int frames_since_kf_ = 0;
  int first_kept_ = 0;  // matches of the first estimate against this keyframe
};

}  // namespace trainmouse::sfm
