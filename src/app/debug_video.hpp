#pragma once
// `trainmouse replay --debug-video FILE`: the paper's figures as a video, one video frame per
// processed track frame (MJPEG in AVI through OpenCV's own encoder, which every OpenCV build
// has, Debian's included):
//  - left: the camera frame (8-bit), with the SfM flow lines and the epipole when given;
//  - right: the rectified track area as the correlator saw it (only the parts it reads are
//    rectified), the keyframe's template (yellow) and where this frame matched it (green);
//    inset, the last tag-camera frame with a detection: each tag's outline and id, green when
//    it gave a position fix, red when not (not in the map, or refused);
//  - below: speed, distance, valid/standstill, state, status, and the last position fix.
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "app/tag_fixes.hpp"
#include "core/error.hpp"
#include "pipeline/navigation_step.hpp"

namespace cv {
class VideoWriter;
}

namespace trainmouse::app {

// What the SfM module shows: its kept flow lines and epipole (nothing when it has no estimate).
struct SfmDebug {
  std::vector<std::pair<cv::Point2f, cv::Point2f>> flow;  // matched features, previous -> this
  std::optional<cv::Point2f> epipole;                     // image pixels
};

// The last tag-camera frame in which the detector found tags, and what it found there.
struct TagDebug {
  cv::Mat image;  // 8-bit
  const TagFrameDetections* seen = nullptr;
};

class DebugVideo {
 public:
  static Expected<std::unique_ptr<DebugVideo>> open(const std::filesystem::path& file, double fps,
                                                    int bit_depth);
  ~DebugVideo();
  DebugVideo(const DebugVideo&) = delete;
  DebugVideo& operator=(const DebugVideo&) = delete;

  // fix_note: a line about a position fix that reached the fusion at this frame, or empty.
  Expected<void> add(const cv::Mat& camera_frame, const pipeline::NavigationStep& step,
                     const pipeline::NavigationStep::Output& out, const std::string& fix_note,
                     const SfmDebug* sfm = nullptr, const TagDebug* tags = nullptr);
  Expected<void> close();
  int frames() const { return frames_; }

 private:
  DebugVideo() = default;
  std::filesystem::path file_;
  int bit_depth_ = 8;
  std::unique_ptr<cv::VideoWriter> writer_;
  cv::Mat canvas_, gray_, colour_;
  std::string last_fix_;
  int frames_ = 0;
};

}  // namespace trainmouse::app
