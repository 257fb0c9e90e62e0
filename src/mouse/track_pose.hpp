#pragma once
// The camera's pose over the track, frame by frame, from the two rails: their inner edges are
// lines on the rail plane a known gauge apart, so their vanishing point and their width in the
// image give the camera's pitch, yaw and height over the rails (the body pitches and heaves on
// its suspension, which a fixed rectification cannot follow). Curvature of the track (and its rate,
// in transition curves) is fitted too, so that curves do not read as yaw or pitch.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "core/geometry.hpp"
#include "mouse/rectifier.hpp"

namespace trainmouse::mouse {

struct TrackPose {
  Mount mount;                       // the camera's mount as seen over the rails this frame
  double curvature_1pm = 0.0;        // track curvature at the vehicle, 1/m, positive to the left
  double curvature_rate_1pm2 = 0.0;  // its change per metre ahead (transition curves), 1/m^2
  double head_width_m = 0.07;        // rail head width, fitted (UIC 60: 0.072)
  double rms_px = 0.0;               // rms distance of the edge points from the fitted rails
  // Variances of the fitted pitch (rad^2) and height (m^2), and their covariance; the edge
  // points are taken as independent, so these are lower bounds.
  double pitch_var = 0.0, height_var = 0.0, pitch_height_cov = 0.0;
  double curvature_var = 0.0;       // (1/m)^2, same caveat
  double curvature_rate_var = 0.0;  // (1/m^2)^2
  double curvature_cov = 0.0;       // of curvature and its rate, 1/m^3
  int edge_points = 0;              // edge points used
  bool valid = false;               // false: too few rail edges found; the nominal mount is kept
  // Raised or flush rails. A rail standing on sleepers shows, just inside its gauge face, the
  // steel of its own foot (seen past the head from a camera over the track centre) and, where
  // the foot ends, the bed below: a step in brightness parallel to the rail, about 8 cm inside
  // the gauge face on the rail plane for a UIC 60 rail 2.6 m below the camera. A flush rail
  // (street track, level crossing) has the surface up to its head. raised_step is that step,
  // the smaller of the two rails', in units of the bed's own contrast (row standard deviation),
  // averaged along the rails in the correlator's view; raised_offset_m where it lies.
  double raised_step = 0.0;
  double raised_offset_m = 0.0;
  int raised_rows = 0;  // rows that went into it
  // The same step in bands of kRaisedBandM along the track from kRaisedNearM ahead, so that a
  // patch of the bed can be told apart from the rest of the view (a level crossing begins inside
  // it). Rows per band: the fewer of the two rails'; 0 where nothing was measured.
  static constexpr double kRaisedNearM = 3.5, kRaisedFarM = 12.0, kRaisedBandM = 1.0;
  static constexpr int kRaisedBands = 9;  // ceil((far - near) / band)
  std::array<float, kRaisedBands> raised_band_step{};
  std::array<std::uint8_t, kRaisedBands> raised_band_rows{};
  // The rows-weighted step of the bands that overlap [near_m, far_m] ahead; rows: how many rows
  // went into it (0: none measured there).
  double raisedStepBetween(double near_m, double far_m, int& rows) const;
};

struct TrackPoseParams {
  double gauge_m = 1.435;
  double search_px = 10.0;       // half window around the predicted edge
  double wide_search_px = 40.0;  // first frame, or after a failed frame
  int row_step = 3;              // image rows between edge samples
  double far_m = 25.0;           // rails are sampled from this far ahead to the image bottom
  int min_points = 40;
};

class TrackPoseEstimator {
 public:
  static constexpr int kFootBins = 41;  // the rail foot's cross profile: 0 .. 0.2 m in 5 mm
  TrackPoseEstimator(const CameraModel& camera, const TopViewGeometry& region,
                     const TrackPoseParams& params);
  // raw: the camera image (CV_8UC1 / CV_16UC1). Starts from the last valid pose.
  TrackPose estimate(const cv::Mat& raw);
  void reset();

 private:
  struct EdgeSample {
    double u = 0.0, v = 0.0;    // pixel
    double xn = 0.0, yn = 0.0;  // undistorted normalised coordinates
    int side = 0;               // +1 left rail, -1 right rail
    bool outer = false;         // the rail head's outer edge (else its inner, gauge face)
  };
  static int edgeOf(const EdgeSample& s) { return (s.side > 0 ? 0 : 2) + (s.outer ? 1 : 0); }
  bool findEdges(const cv::Mat& raw, const TrackPose& prior, double window);
  void measureRailFoot(const cv::Mat& raw, TrackPose& pose);
  TrackPose fit(const TrackPose& start);

  CameraModel camera_;
  TopViewGeometry region_;
  TrackPoseParams params_;
  std::vector<int> rows_;                  // image rows sampled
  std::vector<Eigen::Vector2d> polyline_;  // one rail edge's predicted image
  std::vector<EdgeSample> samples_;
  // Work buffers, kept between frames so that the steady state does not allocate.
  std::vector<double> residuals_, sorted_, r0_, r1_;
  std::vector<char> inlier_;
  // Cross profiles inside each rail's gauge face, per band along the track and per rail: sums
  // over rows of normalised brightness at kFootBins offsets.
  using FootProfile = std::array<double, kFootBins>;
  std::array<std::array<FootProfile, 2>, TrackPose::kRaisedBands> foot_profile_{};
  std::array<std::array<int, 2>, TrackPose::kRaisedBands> foot_rows_{};
  TrackPose last_;
  bool have_last_ = false;
};

// Homography of one frame: top-view pixel (c, r, 1) -> true ground (x, y, 1) in the vehicle
// frame of that frame, for the camera at `actual` while the remap table was built for `nominal`.
Eigen::Matrix3d topViewToGround(const TopViewGeometry& g, const Mount& nominal,
                                const Mount& actual);

}  // namespace trainmouse::mouse
