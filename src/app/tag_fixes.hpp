#pragma once
// The tag camera's part of the product: the config turned into a TagLocaliser, and the
// localiser seen by the tag thread (pipeline::TagFixEstimator) or run over a sequence's tag
// frames by `trainmouse replay`.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "core/config.hpp"
#include "core/sequence.hpp"
#include "fusion/navigation_fusion.hpp"
#include "pipeline/tag_worker.hpp"
#include "tags/tag_localiser.hpp"

namespace trainmouse::app {

tags::TagDetectorParams tagDetectorParams(const TagParams& params);
tags::TagLocaliserParams tagLocaliserParams(const TagParams& params);

// The map: tags.map_file, or else `fallback_map` (a sequence's tagmap.csv) when there is one,
// or else `fallback_entries` (a simulated camera's tags). Errors name the file (and line).
Expected<std::unique_ptr<tags::TagLocaliser>> makeTagLocaliser(
    const Config& config, const std::filesystem::path& fallback_map = {},
    const std::vector<TagMapEntry>& fallback_entries = {});

// Converts a frame to the detector's 8 bits (a 10..16-bit frame is shifted down).
void toDetectorImage(const cv::Mat& frame, int bit_depth, cv::Mat& out);

class TagFixSource final : public pipeline::TagFixEstimator {
 public:
  TagFixSource(std::unique_ptr<tags::TagLocaliser> localiser, int bit_depth);
  std::size_t estimate(const CameraFrame& frame, std::span<fusion::PositionFix> out) override;
  // Tag-thread statistics, read at the end of the run.
  tags::TagLocaliserCounters counters() const;

 private:
  std::unique_ptr<tags::TagLocaliser> localiser_;
  int bit_depth_;
  cv::Mat gray_;
  std::set<std::pair<std::string, int>> unknown_reported_;
  mutable std::mutex counters_mutex_;  // counters are read by the main thread at the end
  tags::TagLocaliserCounters counters_;
};

// What the detector saw in one tag frame, for the bench views (`replay --debug-video`).
struct TagFrameDetections {
  std::size_t frame_index = 0;  // into the sequence's tag frames
  std::int64_t t_ns = 0;
  struct Tag {
    std::array<Eigen::Vector2d, 4> corners;  // full-frame pixels, the detector's order
    int id = 0;
    bool fixed = false;  // gave a position fix (else not in the map, or refused)
  };
  std::vector<Tag> tags;
};

// Fixes from every tag frame of a sequence, in capture order (what `trainmouse replay` feeds
// the fusion); tags that are not in the map are reported once each. `detections`, when given,
// receives every tag frame with at least one detection.
Expected<std::vector<fusion::PositionFix>> tagFixesOfSequence(
    const SequenceReader& reader, tags::TagLocaliser& localiser,
    tags::TagLocaliserCounters* counters, std::vector<TagFrameDetections>* detections = nullptr);

fusion::PositionFix toPositionFix(const tags::TagFix& fix, int tag_id);

}  // namespace trainmouse::app
