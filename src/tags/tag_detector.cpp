#include "tags/tag_detector.hpp"

#include <fmt/format.h>

extern "C" {
#include <apriltag/apriltag.h>
#include <apriltag/common/matd.h>
}

#include <algorithm>
#include <tuple>

namespace trainmouse::tags {

namespace {

struct DetectionsDeleter {
  void operator()(zarray_t* z) const { apriltag_detections_destroy(z); }
};

}  // namespace

bool operator<(const TagDetection& a, const TagDetection& b) {
  const auto key = [](const TagDetection& d) {
    return std::tie(d.family, d.id, d.corners[0].x(), d.corners[0].y(), d.corners[1].x(),
                    d.corners[1].y(), d.corners[2].x(), d.corners[2].y(), d.corners[3].x(),
                    d.corners[3].y());
  };
  return key(a) < key(b);
}

struct TagDetector::Impl {
  TagDetectorParams params;
  apriltag_detector_t* detector = nullptr;
  std::vector<TagFamily> families;
  mutable std::size_t refused = 0;

  ~Impl() {
    if (detector) apriltag_detector_destroy(detector);  // before the families it refers to
  }
};

TagDetector::TagDetector(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
TagDetector::TagDetector(TagDetector&&) noexcept = default;
TagDetector& TagDetector::operator=(TagDetector&&) noexcept = default;
TagDetector::~TagDetector() = default;

const TagDetectorParams& TagDetector::params() const {
  return impl_->params;
}
std::size_t TagDetector::lastRefused() const {
  return impl_->refused;
}

Expected<TagDetector> TagDetector::create(const TagDetectorParams& p) {
  if (p.families.empty()) return fail("tag detector: families: at least one family is needed");
  if (!(p.decimate >= 1.0 && p.decimate <= 8.0))
    return fail(fmt::format("tag detector: decimate: must be in [1, 8], got {}", p.decimate));
  if (!(p.sigma >= 0.0 && p.sigma <= 10.0))
    return fail(fmt::format("tag detector: sigma: must be in [0, 10], got {}", p.sigma));
  if (p.threads < 1 || p.threads > 16)
    return fail(fmt::format("tag detector: threads: must be in [1, 16], got {}", p.threads));
  if (p.max_hamming < 0 || p.max_hamming > 2)
    return fail(fmt::format("tag detector: max_hamming: must be in [0, 2], got {}", p.max_hamming));
  if (p.roi.x < 0 || p.roi.y < 0 || p.roi.width < 0 || p.roi.height < 0)
    return fail("tag detector: roi: x, y, width and height must be >= 0");
  auto impl = std::make_unique<Impl>();
  impl->params = p;
  for (const auto& name : p.families) {
    auto family = TagFamily::create(name);
    if (!family) return fail("tag detector: family: " + family.error().message);
    for (const auto& f : impl->families)
      if (f.name() == name)
        return fail(fmt::format("tag detector: family: '{}' given twice", name));
    impl->families.push_back(std::move(*family));
  }
  impl->detector = apriltag_detector_create();
  if (!impl->detector) return fail("tag detector: apriltag_detector_create failed");
  for (const auto& f : impl->families)
    apriltag_detector_add_family_bits(impl->detector, f.get(), p.max_hamming);
  impl->detector->quad_decimate = static_cast<float>(p.decimate);
  impl->detector->quad_sigma = static_cast<float>(p.sigma);
  impl->detector->refine_edges = p.refine_edges;
  impl->detector->decode_sharpening = p.decode_sharpening;
  impl->detector->nthreads = p.threads;
  return TagDetector(std::move(impl));
}

Expected<std::vector<TagDetection>> TagDetector::detect(const cv::Mat& image) const {
  const TagDetectorParams& p = impl_->params;
  if (image.empty() || image.type() != CV_8UC1)
    return fail(
        fmt::format("tag detector: frame: expected an 8-bit single-channel image, got "
                    "type {} ({}x{})",
                    image.type(), image.cols, image.rows));
  cv::Rect roi = p.roi.area() > 0 ? p.roi : cv::Rect(0, 0, image.cols, image.rows);
  // The library thresholds in tiles of 4 decimated pixels from the image origin: an origin on
  // a multiple of 16 puts them where they are in the full frame, so that a tag inside the
  // region gets the same corners as without it.
  const int x0 = roi.x / 16 * 16, y0 = roi.y / 16 * 16;
  roi = cv::Rect(x0, y0, roi.x + roi.width - x0, roi.y + roi.height - y0);
  if ((roi & cv::Rect(0, 0, image.cols, image.rows)) != roi)
    return fail(fmt::format("tag detector: roi: {}x{} at ({}, {}) is outside the {}x{} frame",
                            roi.width, roi.height, roi.x, roi.y, image.cols, image.rows));
  const cv::Mat view = image(roi);
  // The library only reads the pixels; its image type has no const.
  image_u8_t im{view.cols, view.rows, static_cast<int32_t>(view.step[0]),
                const_cast<uint8_t*>(view.ptr<uint8_t>(0))};
  std::unique_ptr<zarray_t, DetectionsDeleter> found(
      apriltag_detector_detect(impl_->detector, &im));
  if (!found) return fail("tag detector: apriltag_detector_detect failed");

  std::vector<TagDetection> out;
  impl_->refused = 0;
  const int n = zarray_size(found.get());
  out.reserve(static_cast<std::size_t>(n));
  const double ox = roi.x, oy = roi.y;
  for (int i = 0; i < n; ++i) {
    apriltag_detection_t* det = nullptr;
    zarray_get(found.get(), i, static_cast<void*>(&det));
    if (det->hamming > p.max_hamming || det->decision_margin < p.min_decision_margin) {
      ++impl_->refused;
      continue;
    }
    TagDetection d;
    d.family = det->family->name;
    d.id = det->id;
    d.hamming = det->hamming;
    d.decision_margin = det->decision_margin;
    // The library puts the centre of the first pixel at (0.5, 0.5), OpenCV and the camera
    // model at (0, 0).
    const double sx = ox - 0.5, sy = oy - 0.5;
    for (int c = 0; c < 4; ++c) d.corners[c] = {det->p[c][0] + sx, det->p[c][1] + sy};
    d.centre = {det->c[0] + sx, det->c[1] + sy};
    Eigen::Matrix3d H;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) H(r, c) = MATD_EL(det->H, r, c);
    Eigen::Matrix3d shift = Eigen::Matrix3d::Identity();
    shift(0, 2) = sx;
    shift(1, 2) = sy;
    d.H = shift * H;
    out.push_back(std::move(d));
  }
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace trainmouse::tags
