#pragma once
// Rotation and direction of motion between a keyframe and the current frame, from features
// matched under the epipole the correlator predicts (paper, "Robust Key-frame-based Monocular
// Motion Estimation"). No RANSAC, no randomness: every choice is made by a total order.
//
// 1. Candidates: the knn features of the current frame nearest in descriptor distance, among
//    those inside a window around the predicted flow segment of each keyframe feature.
// 2. Rotation compensation with the predicted R (paper: l = R^T p, p' = f l / l_z): the flow of
//    a static point is then pure translation, a segment on the line through its start point and
//    the epipole. Per feature the candidate closest to that line within coarse_tolerance_px is
//    kept (ties: descriptor distance, then line distance, then feature order); a current
//    feature claimed twice goes to the better claim.
// 3. The kept end points are refined to sub-pixel (translation of a 7x7 patch, Lucas-Kanade).
// 4. Gauss-Newton (Eigen) on rotation and translation direction, started from the prediction,
//    with Cauchy weights; then only matches within epipole_tolerance_px of the estimated
//    epipolar lines are kept and the estimate is repeated as plain least squares.
//    The ground plane is known (normal and height from the mount, travel from the
//    correlator), which fixes the position along each epipolar line too (homography
//    R - T n^T / d), where the epipolar residual is blind: a second residual for matches whose
//    start ray meets the ground, robust in the first pass (structure in front of the ground
//    falls out), kept in the final pass within ground_tolerance_px; the travel's scale is a
//    sixth unknown with a loose prior at the correlator's. And a match whose end point falls
//    short of the ground's (a point behind the ground) is dropped: on a curve of constant
//    radius the rails' image stands still, and corners on the rails' edges matched in place
//    passed the epipolar test within the first pass's tolerance and pulled the yaw towards
//    none (issue 8: the curve's under-read yaw).
// 5. The epipole by the paper's pseudo-inverse on the rotation-compensated flow lines, and the
//    covariances from how far the lines miss it (paper's P) and from the normal equations.
//
// The tolerance is measured at the end point (its distance from the epipolar line through the
// start point and the epipole), not at the epipole: the paper's "passes the epipole within
// 0.5 px" grows with the ratio of the distance to the epipole to the flow length, which makes
// short flow lines fail and long ones pass anything; the end point's distance is the detection
// error itself, the same for every line.
#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string_view>
#include <vector>

#include "core/config.hpp"
#include "core/error.hpp"
#include "core/geometry.hpp"
#include "sfm/features.hpp"

namespace trainmouse::sfm {

// What is known of the motion since the keyframe before looking at the images. Keyframe camera
// coordinates (x right, y down, z forward); a point X of the keyframe camera is
// R * (X - T) in the current one.
struct MotionPrediction {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d T = Eigen::Vector3d::Zero();  // current camera centre, metres
  // The ground plane in the keyframe camera: unit normal pointing up and the camera's height.
  Eigen::Vector3d ground_up{0.0, -1.0, 0.0};
  double height_m = 2.6;
  double sigma_z = 0.0;  // the correlator's along-track sigma, m
  // How the predicted travel follows the vehicle's yaw since the keyframe: a vehicle held by
  // the rails moves along the chord of its arc, at half its turn, so the direction of motion is
  // not free beside the rotation. dT_dyaw: d T / d yaw (keyframe camera, m/rad); yaw_axis: the
  // vehicle's yaw as a rotation of the current camera (a small rotation w, R = exp(w) R_pred,
  // turns the vehicle by yaw_axis . w). Zero: the direction prior stays at T.
  Eigen::Vector3d dT_dyaw = Eigen::Vector3d::Zero();
  Eigen::Vector3d yaw_axis = Eigen::Vector3d::Zero();
  // The track bed, where the ground plane holds: within bed_half_width_m of the track's centre
  // line, which runs from the keyframe's vehicle origin with the curvature given (1/m, + left).
  // kf_to_vehicle / kf_centre: the keyframe camera in the keyframe's vehicle axes. 0: anywhere.
  double bed_half_width_m = 0.0;
  double curvature = 0.0;
  Eigen::Matrix3d kf_to_vehicle = Eigen::Matrix3d::Identity();
  Eigen::Vector3d kf_centre = Eigen::Vector3d::Zero();
};

struct MotionEstimate {
  bool valid = false;
  std::string_view status = "none";                     // "ok" or why not
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();      // keyframe -> current camera
  Eigen::Vector3d direction = Eigen::Vector3d::Zero();  // unit, keyframe camera coordinates
  // Rotation uncertainty: covariance of a small rotation w in R = exp([w]x) R_est, rad^2.
  Eigen::Matrix3d rotation_cov = Eigen::Matrix3d::Zero();
  Eigen::Vector2d epipole_px = Eigen::Vector2d::Zero();  // from the principal point, pixels
  Eigen::Matrix2d epipole_cov_px2 = Eigen::Matrix2d::Zero();
  // Paper's P: the spread of the flow lines' miss distances scaled to metres at the camera's
  // travel (image x and y axes), with sigma_z^2 of the correlator as the third (z) entry.
  Eigen::Matrix3d motion_cov_m2 = Eigen::Matrix3d::Zero();
  int features = 0;           // keyframe features
  int candidates = 0;         // keyframe features with at least one candidate in their window
  int kept = 0;               // matches used by the final estimate
  int rejected = 0;           // features with candidates but no kept match
  double rms_px = 0.0;        // final residual rms at the end points
  double mean_flow_px = 0.0;  // mean length of the compensated flow lines
  double max_miss_px = 0.0;   // largest miss distance at the epipole
  int iterations = 0;
  int ground = 0;        // kept matches whose transfer by the ground plane fits
  double scale_m = 0.0;  // the travel the ground's transfer gave (the correlator's without it)
};

struct Match {
  int kf = 0, cur = 0;          // indices into the keyframe's and the current frame's feature sets
  int distance = 0;             // Hamming
  double line_px = 0.0;         // end point from the predicted epipolar line (first pass)
  Eigen::Vector2d start{0, 0};  // keyframe, normalised
  Eigen::Vector2d end{0, 0};    // current, normalised, refined
  Eigen::Vector2d end_px{0, 0};
  double weight = 1.0;
  double residual_px = 0.0;
  double ground_px = 0.0;  // along the epipolar line, from the ground plane's transfer
  bool ground = false;     // the final pass uses the ground's transfer for it
};

class MotionEstimator {
 public:
  static Expected<MotionEstimator> create(const CameraModel& camera, const SfmParams& params);

  // kf_gray / cur_gray: the 8-bit images the feature sets were extracted from.
  const MotionEstimate& estimate(const FeatureSet& kf, const cv::Mat& kf_gray,
                                 const FeatureSet& cur, const cv::Mat& cur_gray,
                                 const MotionPrediction& prediction);

  // The matches of the last estimate() (after the final filter) and every candidate per
  // keyframe feature (indices into the current set, -1 unused): for tests and benchmarks.
  const std::vector<Match>& matches() const { return final_; }
  const std::vector<Match>& firstPass() const { return first_; }
  int candidate(int kf_index, int k) const {
    const int slot = kf_index * params_.knn + k;
    return candidates_[static_cast<std::size_t>(slot)].cur;
  }
  int candidateCount(int kf_index) const {
    return candidate_count_[static_cast<std::size_t>(kf_index)];
  }
  const MotionEstimate& last() const { return out_; }
  // The final pass's cost (sum of squared residuals over point_sigma, without the priors) of
  // the last estimate's matches at a given motion: for benchmarks comparing it at the truth.
  double cost(const Eigen::Matrix3d& R, const Eigen::Vector3d& T, double scale,
              const MotionPrediction& p, double* epipolar = nullptr) const;

 private:
  MotionEstimator() = default;
  void collectCandidates(const FeatureSet& kf, const FeatureSet& cur, const MotionPrediction& p);
  // The same, compiled for the POPCNT instruction (most of its time is descriptor distances);
  // called only where the processor has it. Both give the same candidates.
  void collectCandidatesPopcnt(const FeatureSet& kf, const FeatureSet& cur,
                               const MotionPrediction& p);
  template <bool kPopcnt>
  void collectCandidatesWith(const FeatureSet& kf, const FeatureSet& cur,
                             const MotionPrediction& p);
  void chooseFirstPass(const FeatureSet& kf, const FeatureSet& cur, const MotionPrediction& p);
  bool refine(const cv::Mat& kf_gray, const cv::Mat& cur_gray, const Feature& start,
              Eigen::Vector2d& end_px) const;
  // Rotation, two direction components, the travel's scale.
  using Normal = Eigen::Matrix<double, 6, 6>;
  // Gauss-Newton from (R, T, scale); robust: Cauchy weights, and every match whose start ray
  // meets the ground gets the ground's transfer residual; else only those marked ground.
  // Returns the iterations; normal: the normal matrix of the last one.
  int solve(std::vector<Match>& set, const MotionPrediction& p, bool robust, Eigen::Matrix3d& R,
            Eigen::Vector3d& T, double& scale, Normal& normal) const;
  void finish(const MotionPrediction& p, const Normal& normal);
  // The match's end point lies short of where the ground would put it by more than the
  // tolerance: seen through the ground, so not a static point. On a curve the rails' image
  // does not move, and a corner on a rail's edge matched in place votes for no turn at all.
  bool behindGround(const Match& m, const Eigen::Matrix3d& Rt, const Eigen::Vector3d& T,
                    double scale, const MotionPrediction& p, double tolerance_px) const;

  CameraModel camera_;
  SfmParams params_;
  double f_ = 1.0;  // focal length, pixels (fx)
  bool has_popcnt_ = false;
  MotionEstimate out_;
  // Current features compensated by the predicted rotation, bucketed in a grid.
  std::vector<Eigen::Vector2d> compensated_;
  static constexpr int kGridMax = 64;
  double grid_x0_ = 0, grid_y0_ = 0, grid_cell_ = 1;
  int grid_cols_ = 0, grid_rows_ = 0;
  std::vector<int> grid_count_, grid_start_, grid_items_;
  struct Candidate {
    int cur = -1;
    int distance = 0;
  };
  std::vector<Candidate> candidates_;  // knn per keyframe feature
  std::vector<int> candidate_count_;
  std::vector<int> owner_;  // per current feature: the first-pass match claiming it
  std::vector<Match> first_, final_;
};

}  // namespace trainmouse::sfm
