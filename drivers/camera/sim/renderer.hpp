#pragma once
// Exact rendering of the track camera: each sample of each pixel is a ray of the calibrated
// camera (with its distortion) at its own instant of the exposure, intersected with the track
// bed (the rail plane on flush track; rails, sleepers, slab and ballast below it on 3-D track:
// TrackBed::samples(), docs/simulator.md), the vertical planes of passing trains and the static
// structure's planar patches (nearest wins); the pixel is the mean over n x n samples, so edges
// are area-correct and motion blurs over the exposure.
#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <vector>

#include "camera/sim/scenario.hpp"
#include "camera/sim/structure.hpp"
#include "camera/sim/track_bed.hpp"
#include "core/geometry.hpp"

namespace trainmouse::sim {

struct CameraPose {
  Eigen::Matrix3d R_wc = Eigen::Matrix3d::Identity();  // camera -> world
  Eigen::Vector3d C_w = Eigen::Vector3d::Zero();       // camera centre in the world
};

// The side of a train at one instant: the vertical strip origin + u * dir + z * up,
// u in [u_min, u_max] (metres along the train from its front), z in [z_min, z_max].
struct VerticalPlane {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  Eigen::Vector3d dir = Eigen::Vector3d::UnitX();  // horizontal unit vector
  double u_min = 0.0, u_max = 0.0, z_min = 0.0, z_max = 0.0;
  std::uint64_t livery_key = 0;
};

// Everything the renderer needs of one frame: one pose (and the planes) per exposure instant.
struct FrameScene {
  std::vector<CameraPose> poses;                   // n*n instants, in time order
  std::vector<std::vector<VerticalPlane>> planes;  // per instant
  CameraPose mid;                                  // mid-exposure, for footprints
  double s_guess = 0.0;                            // chainage of the vehicle, to start toTrack
  double heading = 0.0;                            // vehicle heading at mid-exposure
  double sky = 0.95;                               // radiance above the horizon
  const std::vector<StructurePatch>* structure = nullptr;  // static, world frame; may be null
};

// What the samples of one frame saw (integer counts: the same whatever the thread count).
struct RenderStats {
  std::int64_t samples = 0;
  std::int64_t train_samples = 0;      // on a passing train
  std::int64_t structure_samples = 0;  // on static structure
  double trainFraction() const { return samples ? double(train_samples) / double(samples) : 0.0; }
  double structureFraction() const {
    return samples ? double(structure_samples) / double(samples) : 0.0;
  }
};

class TrackRenderer {
 public:
  TrackRenderer(const CameraModel& cam, int supersampling, int threads);
  int samplesPerAxis() const { return n_; }
  // Radiance (CV_32FC1, reflectance x light) averaged over each pixel and the exposure.
  void render(const FrameScene& scene, const TrackBed& bed, const Alignment& alignment,
              cv::Mat& radiance, RenderStats* stats = nullptr) const;
  struct Frame;  // per-frame data shared by the render threads (internal)

 private:
  void renderRowsAny(const Frame& frame, const FrameScene& scene, const TrackBed& bed,
                     const Alignment& alignment, cv::Mat& radiance, int first_row,
                     int row_step) const;
  template <int N>  // samples per axis, 0: n_
  void renderRows(const Frame& frame, const FrameScene& scene, const TrackBed& bed,
                  const Alignment& alignment, cv::Mat& radiance, int first_row, int row_step) const;
  void cullStructure(const FrameScene& scene, Frame& frame) const;
  CameraModel cam_;
  int n_;
  int threads_;
  // Undistorted normalised coordinates of the pixel corners, (width+1) x (height+1).
  std::vector<Eigen::Vector2d> corners_;
};

float trainLivery(std::uint64_t key, double u, double z);

}  // namespace trainmouse::sim
