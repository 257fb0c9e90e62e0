#pragma once
// A trainmouse recording (src/recording) as a camera: one camera's frames at their recorded
// timing scaled by `rate` (1: as recorded, 0: as fast as the loop takes them), like
// SequenceSource. Frames the live loop never processed (status loop_dropped) are skipped, so
// that a replay computes what the live run computed. A damaged frame (CRC) is counted as
// incomplete, logged with its byte offset and skipped, as a camera's damaged frame would be.
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

#include "core/camera_source.hpp"
#include "core/config.hpp"
#include "recording/recording_reader.hpp"

namespace trainmouse::replay {

class RecordingSource final : public CameraSource {
 public:
  // Checks that the recording has frames of `camera` of the configured size and bit depth.
  static Expected<std::unique_ptr<RecordingSource>> open(const std::filesystem::path& dir,
                                                         recording::RecordCamera camera,
                                                         const CameraConfig& config, double rate,
                                                         std::string role);

  const std::string& name() const override { return name_; }
  Expected<void> start() override;
  void stop() noexcept override {}
  GrabResult grab(CameraFrame& into, std::int64_t timeout_ns) override;
  const CameraCounters& counters() const override { return counters_; }
  const std::string& lastError() const override { return last_error_; }

  // Frames skipped because the live loop had dropped them.
  std::uint64_t loopDroppedSkipped() const { return loop_dropped_; }

 private:
  RecordingSource(recording::RecordingReader reader, recording::RecordCamera camera,
                  const CameraConfig& config, double rate, std::string role);

  recording::RecordingReader reader_;
  recording::RecordCamera camera_;
  CameraConfig config_;
  double rate_;
  std::string role_;
  std::string name_;
  std::size_t next_ = 0;
  bool started_ = false;
  std::int64_t start_host_ns_ = 0;
  std::int64_t first_t_ns_ = 0;
  cv::Mat ahead_;  // the next frame, read before its release time (allocated once)
  bool ahead_ok_ = false;
  std::int64_t last_sequence_ = -1;
  std::uint64_t loop_dropped_ = 0;
  CameraCounters counters_;
  std::string last_error_;
};

}  // namespace trainmouse::replay
