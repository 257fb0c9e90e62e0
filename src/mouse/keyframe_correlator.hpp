#pragma once
// The Train Mouse correlator (paper, "Robust Estimation of Metric Motion Parameters"): the
// keyframe's template is searched in the new top view by SSD in a band around the predicted
// shift, then refined to sub-pixel. The search runs in true ground coordinates: each frame's
// top view is mapped to the ground with that frame's pose over the rails, so body pitch and
// heave do not read as motion.
#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string_view>
#include <vector>

#include "core/config.hpp"
#include "core/error.hpp"
#include "mouse/rectifier.hpp"

namespace trainmouse::mouse {

enum class Refinement : std::uint8_t { LucasKanade, GradientAverage };

// Where a new keyframe's template is cut: at the far end when moving forward (the texture
// then travels the whole region towards the vehicle), at the near end when reversing.
enum class TemplatePlace : std::uint8_t { Far, Middle, Near };

struct ShiftMeasurement {
  bool ok = false;
  std::string_view reason;        // empty when ok; else a short static explanation
  Eigen::Vector2d shift_m{0, 0};  // vehicle travel since the keyframe (x forward, y left), m
  Eigen::Matrix2d cov_m2 = Eigen::Matrix2d::Zero();
  double dx_px = 0.0;         // template motion in top-view pixels: columns
  double dy_px = 0.0;         // rows (positive: forward travel)
  double sigma_z = 0.0;       // paper eq. "sigma": spread of the per-pixel along-track responses, m
  double best_score = 0.0;    // normalised SSD of the best integer match
  double second_score = 0.0;  // of the best match outside its neighbourhood
  bool ambiguous = false;
  // Brightness model keyframe = gain * frame + offset (DN): a frame g times as bright as its
  // keyframe reads gain = 1 / g.
  double gain = 1.0;
  double offset = 0.0;
  int iterations = 0;
  int pixels = 0;  // template pixels used by the refinement
};

class KeyframeCorrelator {
 public:
  static Expected<KeyframeCorrelator> create(const TopViewGeometry& geometry,
                                             const MouseParams& params, Refinement refinement);

  // Cuts the template from `top` (this frame's top view, mapped to the ground by
  // `top_to_ground`). Returns false when the template has too little texture.
  bool setKeyframe(const cv::Mat& top, const Eigen::Matrix3d& top_to_ground, TemplatePlace place);
  bool hasKeyframe() const { return has_keyframe_; }

  // Finds the template in `top`. predicted_shift_m: expected travel since the keyframe;
  // search_px: half width of the SSD band around it, top-view pixels.
  ShiftMeasurement measure(const cv::Mat& top, const Eigen::Matrix3d& top_to_ground,
                           const Eigen::Vector2d& predicted_shift_m, double search_px) {
    return measure(top, top_to_ground, predicted_shift_m, search_px, search_px);
  }
  // The band's half widths along the track (rows) and across it (columns) separately.
  ShiftMeasurement measure(const cv::Mat& top, const Eigen::Matrix3d& top_to_ground,
                           const Eigen::Vector2d& predicted_shift_m, double along_px,
                           double across_px);

  // The part of the top view that measure() reads with these arguments, and that
  // setKeyframe() reads for a template at `place`: the odometer rectifies only these.
  cv::Rect searchArea(const Eigen::Matrix3d& top_to_ground,
                      const Eigen::Vector2d& predicted_shift_m, double along_px,
                      double across_px) const;
  cv::Rect templateArea(TemplatePlace place) const;

  // Would the template, moved by `shift_m` and widened by `margin_px`, still lie in the view?
  bool fits(const Eigen::Matrix3d& top_to_ground, const Eigen::Vector2d& shift_m,
            double margin_px) const;

  Refinement refinement() const { return refinement_; }
  // Where the keyframe's template was cut, in the top view (for debug views).
  const cv::Rect& templateRect() const { return template_rect_; }
  // The template's centre on the ground, in the keyframe's vehicle frame, m.
  Eigen::Vector2d templateCentreGround() const;

 private:
  KeyframeCorrelator() = default;
  TopViewGeometry geometry_;
  MouseParams params_;
  Refinement refinement_ = Refinement::LucasKanade;
  bool has_keyframe_ = false;
  cv::Rect template_rect_;  // in the keyframe's top view
  cv::Mat template_;        // CV_32F
  Eigen::Matrix3d keyframe_to_ground_ = Eigen::Matrix3d::Identity();
  // The searched area's size follows the predicted shift's uncertainty; these views into
  // buffers of the whole top view's size keep the loop free of allocations whatever it is.
  cv::Mat search_coef_buffer_, search_half_buffer_, score_buffer_;
  cv::Mat search_coef_;  // spline coefficients of the searched area
  std::vector<float> spline_work_;
  double last_gain_ = 1.0, last_offset_ = 0.0;
  cv::Mat template_half_, search_half_;  // for the half-resolution SSD
  // The template pixels the refinement uses (gradient above eps_G, the strongest up to a fixed
  // budget), in raster order: ground point, value and gradient.
  std::vector<double> ground_x_, ground_y_;
  std::vector<float> tmpl_value_, tmpl_gx_, tmpl_gy_;
  std::vector<int> tmpl_index_;
  std::vector<float> magnitude_;
  double template_mean_ = 0.0, template_std_ = 0.0;
  cv::Mat score_;  // the SSD band, allocated once
};

}  // namespace trainmouse::mouse
