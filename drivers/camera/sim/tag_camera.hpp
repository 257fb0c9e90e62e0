#pragma once
// The simulated tag camera: the long-focal camera (config cameras.tags) on the same train as
// the track camera, looking at the AprilTags on the poles beside the track. Each pixel near a
// tag or pole is the mean of n x n samples, each a ray of the calibrated camera (with its
// distortion) at its own instant of the exposure, intersected with the tag plates and poles
// (nearest wins): edges are area-correct and motion blurs over the exposure. Elsewhere one ray
// per pixel (at mid-exposure) sees the track bed (the track camera's, TrackBed::sample) below the
// horizon and a smooth sky gradient above it. Sensor noise and quantisation as for the track
// camera, from their own stream. Output depends only on the inputs, not on the thread count.
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <vector>

#include "camera/sim/renderer.hpp"
#include "camera/sim/scenario.hpp"
#include "camera/sim/tag_pattern.hpp"
#include "camera/sim/tag_scene.hpp"
#include "camera/sim/track_bed.hpp"
#include "camera/sim/vehicle_motion.hpp"
#include "core/config.hpp"
#include "core/error.hpp"
#include "core/sequence.hpp"

namespace trainmouse::sim {

struct TagCameraOptions {
  std::uint64_t seed = 1;  // the simulator's seed (the same as the track camera's)
  bool suspension = true;  // body bounce and pitch, as for the track camera
  bool noise = true;
  int supersampling = 8;  // samples per axis on pixels near a tag or pole, >= 4
  TagPlacement placement;
  // The track camera's bed (simulate() shares it); null: the procedural one of the seed.
  std::shared_ptr<const TrackBed> bed;
};

class TagCameraSimulation {
 public:
  // Needs config.tags (the camera model, rate and exposure); the camera need not be enabled.
  static Expected<std::unique_ptr<TagCameraSimulation>> create(const Config& config,
                                                               Scenario scenario,
                                                               const TagCameraOptions& options);
  ~TagCameraSimulation();

  const CameraModel& camera() const { return camera_; }
  const VehicleMotion& motion() const { return motion_; }
  const std::vector<TagMapEntry>& tagMap() const { return map_; }
  std::int64_t firstFrame() const { return first_frame_; }  // at or after scenario start_s
  std::int64_t frameSlots() const { return frame_slots_; }  // end: frames [first, slots)
  // Mid-exposure capture time on the track camera's clock (frame 0 at scenario time 0).
  std::int64_t captureTimeNs(std::int64_t frame) const;
  double captureTimeS(std::int64_t frame) const;  // scenario time of captureTimeNs
  CameraPose cameraPose(double t_s) const { return motion_.cameraPose(camera_.mount, t_s); }
  // Indices into tagMap() of the tags whose whole plate is in front of the camera and inside
  // the image at mid-exposure of `frame`.
  std::vector<std::size_t> tagsInView(std::int64_t frame) const;
  // Radiance before the sensor (CV_32FC1), and the sensor's output (CV_8U or CV_16U).
  void renderRadiance(std::int64_t frame, cv::Mat& radiance) const;
  void render(std::int64_t frame, cv::Mat& image) const;

  struct Item;  // a tag plate or a pole: a rectangle in a plane (internal)

 private:
  TagCameraSimulation(const Config& config, Scenario scenario, const TagCameraOptions& options);
  Config config_;
  TagCameraOptions options_;
  CameraModel camera_;
  VehicleMotion motion_;
  std::shared_ptr<const TrackBed> bed_;
  std::vector<TagMapEntry> map_;
  std::vector<Item> items_;
  std::vector<TagPattern> patterns_;
  std::int64_t first_frame_ = 0;
  std::int64_t frame_slots_ = 0;
  // Undistorted normalised coordinates of the pixel corners, (width+1) x (height+1).
  std::vector<Eigen::Vector2d> corners_;
};

}  // namespace trainmouse::sim
