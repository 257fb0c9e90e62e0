#pragma once
// One iteration of the navigation, the same code in the daemon's 60 Hz loop and in `trainmouse
// replay`: the Train Mouse on the track frame, the fusion, the report for the onboard unit and
// its CAN frames. Everything is allocated at create() and on the first frames; the steady state
// does not allocate.
#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>

#include "core/config.hpp"
#include "core/error.hpp"
#include "fusion/navigation_fusion.hpp"
#include "mouse/track_odometer.hpp"
#include "output/can_codec.hpp"
#include "output/navigation_report.hpp"
#include "sfm/sfm_tracker.hpp"

namespace trainmouse::pipeline {

// What the loop around the step knows of its own health; replay leaves it at zero.
struct LoopHealth {
  std::uint32_t ring_drops = 0;  // frames the acquisition ring dropped (cumulative)
  std::uint32_t deadline_misses = 0;
  bool deadline_missed_now = false;
  std::uint32_t can_tx_drops = 0;
  bool can_tx_trouble_now = false;  // frames pending or dropped in this cycle
  bool camera_stalled = false;
  bool no_realtime = false;         // configured real-time settings could not be applied
  bool tag_camera_trouble = false;  // tag camera stalled or lost
  bool camera_lost = false;         // the track camera is gone: the state is failed
  std::int64_t latency_ns = 0;
};

fusion::CorrelatorObservation correlatorObservation(const mouse::OdometryEstimate& e);
// The SfM module's rotation of this frame into the fusion's observation.
void addRotation(fusion::CorrelatorObservation& o, const sfm::SfmResult& r);

// The scale prior a run starts from: the unit's persisted calibration (fusion.calibration_file)
// when it is there and sound, else the error budget of the configuration.
fusion::ScaleState scalePriorOf(const Config& config);

class NavigationStep {
 public:
  static Expected<NavigationStep> create(const Config& config);

  struct Output {
    mouse::OdometryEstimate odometry;
    sfm::SfmResult sfm;  // status "disabled" when sfm.enabled is false
    fusion::FusedEstimate fused;
    NavigationReport report;
    CanFrames frames;  // the report as CAN frames, E2E-protected
  };
  const Output& process(std::int64_t frame, std::int64_t t_ns, const cv::Mat& image,
                        const LoopHealth& health = {});
  // No track frame came in time: the last estimate, marked not valid (camera stalled), so that
  // the onboard unit keeps hearing from the daemon and knows not to use it. t_ns stays the
  // capture time of the last frame: the estimate is for then.
  const Output& stalled(const LoopHealth& health);
  // A tag fix, in the order the tag thread delivers them; false when the queue is full.
  bool addFix(const fusion::PositionFix& fix) { return fusion_.addFix(fix); }

  const mouse::TrackOdometer& odometer() const { return odometer_; }
  const fusion::NavigationFusion& fusion() const { return fusion_; }
  // The SfM module; nullptr when sfm.enabled is false.
  const sfm::SfmTracker* sfm() const { return sfm_ ? &*sfm_ : nullptr; }
  std::uint32_t frameDrops() const { return frame_drops_; }

 private:
  NavigationStep(mouse::TrackOdometer odometer, std::optional<sfm::SfmTracker> sfm,
                 fusion::NavigationFusion fusion, const Mount& nominal_mount);
  NavigationReport makeReport(const fusion::FusedEstimate& f, const LoopHealth& health,
                              bool dropped_now);

  mouse::TrackOdometer odometer_;
  std::optional<sfm::SfmTracker> sfm_;
  fusion::NavigationFusion fusion_;
  Mount nominal_mount_;
  bool fuse_sfm_ = false;  // sfm.fuse_heading
  CanEncoder encoder_;
  Output out_;
  bool started_ = false;
  bool ever_valid_ = false;
  std::int64_t last_frame_ = 0;
  std::uint32_t frame_drops_ = 0;  // missing frame numbers of the track camera
};

}  // namespace trainmouse::pipeline
