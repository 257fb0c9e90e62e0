#include "app/debug_video.hpp"

#include <fmt/format.h>

#include <array>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

namespace trainmouse::app {

namespace {

constexpr int kPanelW = 640, kPanelH = 512, kTextH = 96;

// CV_16UC1 of `bits` bits or CV_8UC1 -> CV_8UC1.
void toEight(const cv::Mat& in, int bits, cv::Mat& out) {
  if (in.depth() == CV_8U) {
    in.copyTo(out);
  } else {
    in.convertTo(out, CV_8U, 1.0 / std::ldexp(1.0, bits - 8));
  }
}

// Fits `img` into `dst` keeping its aspect; returns the scale and offset used.
std::pair<double, cv::Point2d> fitInto(const cv::Mat& img, const cv::Mat& dst) {
  const double s =
      std::min(static_cast<double>(dst.cols) / img.cols, static_cast<double>(dst.rows) / img.rows);
  const cv::Size size(static_cast<int>(img.cols * s), static_cast<int>(img.rows * s));
  const cv::Point2d off((dst.cols - size.width) / 2.0, (dst.rows - size.height) / 2.0);
  cv::Mat roi =
      dst(cv::Rect(static_cast<int>(off.x), static_cast<int>(off.y), size.width, size.height));
  cv::resize(img, roi, size, 0, 0, cv::INTER_AREA);
  return {s, off};
}

const char* stateText(std::uint8_t state) {
  static const char* kNames[] = {"starting", "running", "degraded", "failed"};
  return state < 4 ? kNames[state] : "?";
}

}  // namespace

DebugVideo::~DebugVideo() = default;

Expected<std::unique_ptr<DebugVideo>> DebugVideo::open(const std::filesystem::path& file,
                                                       double fps, int bit_depth) {
  std::unique_ptr<DebugVideo> v(new DebugVideo());
  v->file_ = file;
  v->bit_depth_ = bit_depth;
  v->writer_ = std::make_unique<cv::VideoWriter>();
  // OpenCV's built-in MJPEG/AVI writer: no codec library needed.
  const bool ok = v->writer_->open(file.string(), cv::CAP_OPENCV_MJPEG,
                                   cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps,
                                   cv::Size(2 * kPanelW, kPanelH + kTextH), true);
  if (!ok)
    return fail(
        fmt::format("{}: cannot open an MJPEG AVI writer (OpenCV {})", file.string(), CV_VERSION));
  v->canvas_.create(kPanelH + kTextH, 2 * kPanelW, CV_8UC3);
  return v;
}

Expected<void> DebugVideo::add(const cv::Mat& camera_frame, const pipeline::NavigationStep& step,
                               const pipeline::NavigationStep::Output& out,
                               const std::string& fix_note, const SfmDebug* sfm,
                               const TagDebug* tags) {
  canvas_.setTo(cv::Scalar(24, 24, 24));
  const cv::Scalar yellow(0, 220, 255), green(60, 220, 60), red(60, 60, 230), white(235, 235, 235),
      cyan(230, 200, 40);
  // Left: the camera frame, SfM on top of it.
  toEight(camera_frame, bit_depth_, gray_);
  cv::cvtColor(gray_, colour_, cv::COLOR_GRAY2BGR);
  cv::Mat left = canvas_(cv::Rect(0, 0, kPanelW, kPanelH));
  const auto [s, off] = fitInto(colour_, left);
  auto toLeft = [&](cv::Point2f p) {
    return cv::Point(static_cast<int>(off.x + p.x * s), static_cast<int>(off.y + p.y * s));
  };
  if (sfm) {
    for (const auto& [a, b] : sfm->flow) cv::line(left, toLeft(a), toLeft(b), cyan, 1, cv::LINE_AA);
    if (sfm->epipole) cv::drawMarker(left, toLeft(*sfm->epipole), red, cv::MARKER_CROSS, 24, 2);
  } else {
    cv::putText(left, "SfM: no flow lines / epipole (not provided)", {8, kPanelH - 10},
                cv::FONT_HERSHEY_SIMPLEX, 0.45, white, 1, cv::LINE_AA);
  }
  cv::putText(left, "track camera", {8, 20}, cv::FONT_HERSHEY_SIMPLEX, 0.55, white, 1, cv::LINE_AA);

  // Right: the rectified track area, the keyframe's template and its match in this frame.
  const mouse::TrackOdometer& odo = step.odometer();
  cv::Mat right = canvas_(cv::Rect(kPanelW, 0, kPanelW, kPanelH));
  if (!odo.topView().empty()) {
    toEight(odo.topView(), odo.topView().depth() == CV_8U ? 8 : bit_depth_, gray_);
    cv::cvtColor(gray_, colour_, cv::COLOR_GRAY2BGR);
    const auto [ts, toff] = fitInto(colour_, right);
    auto rect = [&](cv::Rect2d r) {
      return cv::Rect(static_cast<int>(toff.x + r.x * ts), static_cast<int>(toff.y + r.y * ts),
                      static_cast<int>(r.width * ts), static_cast<int>(r.height * ts));
    };
    const cv::Rect t = odo.correlator().templateRect();
    if (t.area() > 0) {
      cv::rectangle(right, rect(t), yellow, 1, cv::LINE_AA);
      const auto& e = out.odometry;
      if (std::isfinite(e.dx_px) && std::isfinite(e.dy_px)) {
        const cv::Rect2d m(t.x + e.dx_px, t.y + e.dy_px, t.width, t.height);
        cv::rectangle(right, rect(m), e.valid ? green : red, 2, cv::LINE_AA);
        const cv::Point c0 = (rect(t).tl() + rect(t).br()) / 2;
        const cv::Point c1 = (rect(m).tl() + rect(m).br()) / 2;
        cv::arrowedLine(right, c0, c1, green, 1, cv::LINE_AA, 0, 0.2);
      }
    }
  }
  cv::putText(right, "rectified track area: template (yellow), match (green)", {8, 20},
              cv::FONT_HERSHEY_SIMPLEX, 0.5, white, 1, cv::LINE_AA);
  if (tags && tags->seen && !tags->image.empty()) {
    constexpr int kInsetW = 256, kInsetH = 205, kMargin = 6;
    const cv::Rect box(kPanelW - kInsetW - kMargin, kPanelH - kInsetH - kMargin, kInsetW, kInsetH);
    cv::Mat inset = right(box);
    inset.setTo(cv::Scalar(0, 0, 0));
    cv::cvtColor(tags->image, colour_, cv::COLOR_GRAY2BGR);
    const auto [is, ioff] = fitInto(colour_, inset);
    auto toInset = [&](const Eigen::Vector2d& p) {
      return cv::Point(static_cast<int>(ioff.x + p.x() * is),
                       static_cast<int>(ioff.y + p.y() * is));
    };
    for (const auto& t : tags->seen->tags) {
      std::array<cv::Point, 4> q;
      for (std::size_t k = 0; k < 4; ++k) q[k] = toInset(t.corners[k]);
      const cv::Point* outline = q.data();
      const int corners = 4;
      cv::polylines(inset, &outline, &corners, 1, true, t.fixed ? green : red, 2, cv::LINE_AA);
      cv::putText(inset, fmt::format("{}", t.id), q[0] + cv::Point(2, -4), cv::FONT_HERSHEY_SIMPLEX,
                  0.45, t.fixed ? green : red, 1, cv::LINE_AA);
    }
    cv::rectangle(right, box, white, 1);
    cv::putText(right, fmt::format("tag camera frame {}", tags->seen->frame_index),
                {box.x, box.y - 6}, cv::FONT_HERSHEY_SIMPLEX, 0.45, white, 1, cv::LINE_AA);
  }

  // Below: the numbers.
  const auto& r = out.report;
  const auto& e = out.odometry;
  if (!fix_note.empty()) last_fix_ = fix_note;
  const std::string l1 = fmt::format(
      "frame {}  t {:.3f} s  v {:.2f} km/h  s {:.3f} m  {}{}  state {}", e.frame,
      static_cast<double>(r.t_ns) * 1e-9, out.fused.v_mps * 3.6, out.fused.s_m,
      out.fused.valid ? "VALID" : "not valid", out.fused.standstill ? "  STANDSTILL" : "",
      stateText(static_cast<std::uint8_t>(r.state)));
  const std::string l2 = fmt::format(
      "correlator: {}  shift ({:.2f}, {:.2f}) px  ratio {:.2f}  "
      "keyframe {}{}",
      e.status, e.dx_px, e.dy_px, e.match_ratio, e.keyframe, e.keyframe_switched ? " (new)" : "");
  const std::string l3 = last_fix_.empty() ? "no position fix yet" : "last fix: " + last_fix_;
  int y = kPanelH + 24;
  for (const auto* l : {&l1, &l2, &l3}) {
    cv::putText(canvas_, *l, {8, y}, cv::FONT_HERSHEY_SIMPLEX, 0.55,
                l == &l1 ? (out.fused.valid ? green : red) : white, 1, cv::LINE_AA);
    y += 26;
  }
  writer_->write(canvas_);
  ++frames_;
  return {};
}

Expected<void> DebugVideo::close() {
  if (writer_) writer_->release();
  return {};
}

}  // namespace trainmouse::app
