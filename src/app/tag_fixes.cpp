#include "app/tag_fixes.hpp"

#include <fmt/format.h>

#include "core/logging.hpp"

namespace trainmouse::app {

tags::TagDetectorParams tagDetectorParams(const TagParams& p) {
  tags::TagDetectorParams d;
  d.families = {p.family};
  d.decimate = p.decimate;
  d.sigma = p.sigma;
  d.refine_edges = p.refine_edges;
  d.threads = p.threads;
  d.max_hamming = p.max_hamming;
  d.min_decision_margin = p.min_decision_margin;
  d.roi = cv::Rect(p.roi[0], p.roi[1], p.roi[2], p.roi[3]);
  return d;
}

tags::TagLocaliserParams tagLocaliserParams(const TagParams& p) {
  tags::TagLocaliserParams l;
  l.corner_sigma_px = p.corner_sigma_px;
  l.map_sigma_m = p.map_sigma_m;
  l.max_reprojection_px = p.max_reprojection_px;
  l.max_range_m = p.max_range_m;
  l.min_curve_radius_m = p.min_curve_radius_m;
  return l;
}

Expected<std::unique_ptr<tags::TagLocaliser>> makeTagLocaliser(
    const Config& config, const std::filesystem::path& fallback_map,
    const std::vector<TagMapEntry>& fallback_entries) {
  auto detector = tags::TagDetector::create(tagDetectorParams(config.tag_detector));
  if (!detector) return fail("tags: " + detector.error().message);
  std::filesystem::path map_file = config.tag_detector.map_file;
  if (map_file.empty()) map_file = fallback_map;
  tags::TagMap map;
  if (!map_file.empty()) {
    auto m = tags::TagMap::load(map_file);
    if (!m) return fail("tags.map_file: " + m.error().message);
    map = std::move(*m);
  } else if (!fallback_entries.empty()) {
    map = tags::TagMap(fallback_entries);
  }
  return std::make_unique<tags::TagLocaliser>(std::move(*detector), std::move(map),
                                              config.tags.model,
                                              tagLocaliserParams(config.tag_detector));
}

void toDetectorImage(const cv::Mat& frame, int bit_depth, cv::Mat& out) {
  if (frame.depth() == CV_8U) {
    out = frame;
    return;
  }
  frame.convertTo(out, CV_8U, 1.0 / static_cast<double>(1 << std::max(0, bit_depth - 8)));
}

fusion::PositionFix toPositionFix(const tags::TagFix& fix, int tag_id) {
  return fusion::PositionFix{fix.t_ns, fix.s_m, fix.var_s, tag_id};
}

TagFixSource::TagFixSource(std::unique_ptr<tags::TagLocaliser> localiser, int bit_depth)
    : localiser_(std::move(localiser)), bit_depth_(bit_depth) {}

tags::TagLocaliserCounters TagFixSource::counters() const {
  std::lock_guard lock(counters_mutex_);
  return counters_;
}

std::size_t TagFixSource::estimate(const CameraFrame& frame, std::span<fusion::PositionFix> out) {
  toDetectorImage(frame.image, bit_depth_, gray_);
  auto obs = localiser_->locate(gray_, frame.meta.capture_ns);
  {
    std::lock_guard lock(counters_mutex_);
    counters_ = localiser_->counters();
  }
  if (!obs) {
    logger("tags")->warn("tag frame {}: {}", frame.meta.sequence, obs.error().message);
    return 0;
  }
  std::size_t n = 0;
  for (const auto& o : *obs) {
    if (o.fix) {
      if (n < out.size()) out[n++] = toPositionFix(*o.fix, o.detection.id);
      continue;
    }
    if (!o.in_map) {
      if (unknown_reported_.emplace(o.detection.family, o.detection.id).second)
        logger("tags")->info("tag frame {}: {} (ignored from now on)", frame.meta.sequence,
                             o.rejected);
    } else {
      logger("tags")->debug("tag frame {}: {} {}: no fix: {}", frame.meta.sequence,
                            o.detection.family, o.detection.id, o.rejected);
    }
  }
  return n;
}

Expected<std::vector<fusion::PositionFix>> tagFixesOfSequence(
    const SequenceReader& reader, tags::TagLocaliser& localiser,
    tags::TagLocaliserCounters* counters, std::vector<TagFrameDetections>* detections) {
  std::vector<fusion::PositionFix> fixes;
  const auto& frames = reader.frames(SequenceCamera::Tags);
  const auto& tag_camera = reader.info().tags;
  const int bit_depth = tag_camera ? tag_camera->bit_depth : 8;
  std::set<std::pair<std::string, int>> unknown;
  cv::Mat gray;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    auto img = reader.readFrame(SequenceCamera::Tags, i);
    if (!img) return std::unexpected(img.error());
    toDetectorImage(*img, bit_depth, gray);
    auto obs = localiser.locate(gray, frames[i].t_ns);
    if (!obs) return fail(fmt::format("tags/{}: {}", frames[i].file, obs.error().message));
    if (detections && !obs->empty()) {
      TagFrameDetections seen{i, frames[i].t_ns, {}};
      for (const auto& o : *obs)
        seen.tags.push_back({o.detection.corners, o.detection.id, o.fix.has_value()});
      detections->push_back(std::move(seen));
    }
    for (const auto& o : *obs) {
      if (o.fix) {
        fixes.push_back(toPositionFix(*o.fix, o.detection.id));
      } else if (!o.in_map && unknown.emplace(o.detection.family, o.detection.id).second) {
        logger("tags")->info("tags/{}: {} (ignored from now on)", frames[i].file, o.rejected);
      }
    }
  }
  if (counters) *counters = localiser.counters();
  return fixes;
}

}  // namespace trainmouse::app
