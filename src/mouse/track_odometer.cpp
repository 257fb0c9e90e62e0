#include "mouse/track_odometer.hpp"

#include <array>
#include <chrono>
#include <cmath>
#include <limits>

namespace trainmouse::mouse {

namespace {

// Standstill: the measured distance stays inside kStillBand of an anchor for kStillFrames
// frames; motion again once it leaves kMoveBand around the frozen distance.
constexpr double kStillBand_m = 0.0015;
constexpr double kMoveBand_m = 0.0025;
constexpr int kStillFrames = 15;
// Below this speed a new keyframe goes in the middle of the view: the train may go either way.
constexpr double kSlow_mps = 0.3;
// Raised rails against flush ones (TrackPose::raised_step, in units of the bed's contrast): a
// UIC 60 rail on sleepers reads 1.3 .. 1.8 on both renderers, a flush rail 0.05 .. 0.45 (brick
// paving laid along the rails reads highest; docs/error-budget.md).
// Between them the last decision holds, and it changes only after kConstructionFrames frames
// that agree.
constexpr double kRaisedAbove = 0.7;
constexpr double kFlushBelow = 0.5;
// Rows beside a keyframe's patch (both rails) below which its own construction is not read.
constexpr int kMinPatchRows = 6;
constexpr int kConstructionFrames = 5;
// How far the depth a patch is tracked at strays from the construction's mean, 1 sigma, m
// (flush, ballasted, slab): ballast stones stand out by 2-3 cm and the sleeper tops lie 1-2 cm
// above the crib; paving and slab are flat to millimetres.
constexpr std::array<double, kTrackConstructions> kPatchDepthSigma{0.002, 0.008, 0.003};
constexpr double kHeadWidthGain = 0.05;  // per valid frame: a mean over about 20 frames

std::int64_t nowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// Variance of the along-track position of a ground point d metres ahead from the pose's:
// x = L cot(angle below the horizon), so dx/dpitch = -(d^2 + L^2) / L and dx/dL = d / L.
double poseVariance(const TrackPose& p, double d) {
  const double L = p.mount.height_m;
  const double jp = -(d * d + L * L) / L, jh = d / L;
  return jp * jp * p.pitch_var + jh * jh * p.height_var + 2.0 * jp * jh * p.pitch_height_cov;
}

TemplatePlace placeFor(double v_mps) {
  if (v_mps > kSlow_mps) return TemplatePlace::Far;
  if (v_mps < -kSlow_mps) return TemplatePlace::Near;
  return TemplatePlace::Middle;
}

}  // namespace

Refinement refinementFromConfig(const MouseParams& params) {
  return params.refinement == "gradient_average" ? Refinement::GradientAverage
                                                 : Refinement::LucasKanade;
}

Expected<TrackOdometer> TrackOdometer::create(const Config& config) {
  auto rectifier = Rectifier::create(config.track.model, config.rectified);
  if (!rectifier) return std::unexpected(rectifier.error());
  auto correlator = KeyframeCorrelator::create(rectifier->geometry(), config.mouse,
                                               refinementFromConfig(config.mouse));
  if (!correlator) return std::unexpected(correlator.error());
  TrackPoseParams pose_params;
  // The rail fit sees the edges of the bright head tops, a little outward of the gauge faces.
  pose_params.gauge_m = config.track_gauge_m + 2.0 * config.track_bed.rail_edge_inset_m;
  TrackPoseEstimator pose(config.track.model, rectifier->geometry(), pose_params);
  return TrackOdometer(std::move(*rectifier), std::move(*correlator), std::move(pose), config);
}

TrackOdometer::TrackOdometer(Rectifier rectifier, KeyframeCorrelator correlator,
                             TrackPoseEstimator pose, const Config& config)
    : rectifier_(std::move(rectifier)),
      correlator_(std::move(correlator)),
      pose_estimator_(std::move(pose)),
      params_(config.mouse),
      track_(config.track_bed),
      construction_(track_.construction_auto ? track_.raised_construction : track_.construction),
      keyframe_construction_(construction_),
      gauge_fit_m_(config.track_gauge_m + 2.0 * config.track_bed.rail_edge_inset_m) {
  top_.create(rectifier_.geometry().rows, rectifier_.geometry().cols, CV_32FC1);
}

Mount TrackOdometer::bedMount(const Mount& rails, TrackConstruction c) const {
  // The bed the correlator tracks lies below the rail plane: to the camera it is a plane
  // further away, the same view scaled by (L + D) / L.
  Mount m = rails;
  m.height_m += track_.depthOf(c).depth_m;
  return m;
}

double TrackOdometer::correctForHeadWidth(TrackPose& pose) {
  if (!pose.valid) return 0.5 * std::max(0.0, track_.rail_head_width_m - head_width_m_);
  // The head is a property of the rail, not of the frame: a slow mean, so that one frame's fit
  // does not move the scale.
  head_width_m_ = head_width_m_ > 0.0
                      ? head_width_m_ + kHeadWidthGain * (pose.head_width_m - head_width_m_)
                      : pose.head_width_m;
  const double inset = 0.5 * std::max(0.0, track_.rail_head_width_m - head_width_m_);
  // Every lateral distance of the fit, and so the camera's height, scales with the gauge it
  // assumed between the edges it found.
  const double seen = gauge_fit_m_ + 2.0 * inset;
  pose.mount.height_m *= seen / gauge_fit_m_;
  pose.height_var *= (seen / gauge_fit_m_) * (seen / gauge_fit_m_);
  pose.pitch_height_cov *= seen / gauge_fit_m_;
  return inset;
}

TrackConstruction TrackOdometer::updateConstruction(const TrackPose& pose) {
  if (!track_.construction_auto) return construction_;
  if (!pose.valid || pose.raised_rows < 10) return construction_;
  const bool raised_now = pose.raised_step > kRaisedAbove;
  const bool flush_now = pose.raised_step < kFlushBelow;
  if (!raised_now && !flush_now) return construction_;
  const TrackConstruction seen = raised_now ? track_.raised_construction : TrackConstruction::flush;
  if (!construction_known_) {
    construction_known_ = true;
    construction_ = seen;
    construction_votes_ = 0;
    return construction_;
  }
  if (seen == construction_) {
    construction_votes_ = 0;
  } else if (++construction_votes_ >= kConstructionFrames) {
    construction_ = seen;
    construction_votes_ = 0;
    ++counters_.construction_changes;
  }
  return construction_;
}

void TrackOdometer::decideKeyframePatch(const TrackPose& pose, TemplatePlace place) {
  const TopViewGeometry& g = rectifier_.geometry();
  const cv::Rect area = correlator_.templateArea(place);
  keyframe_far_m_ = g.ahead_max_m - area.y * g.gsd_m;
  keyframe_near_m_ = g.ahead_max_m - (area.y + area.height) * g.gsd_m;
  keyframe_construction_ = construction_;
  keyframe_mixed_ = false;
  if (!track_.construction_auto) return;
  int rows = 0;
  const double step = pose.raisedStepBetween(keyframe_near_m_, keyframe_far_m_, rows);
  if (!pose.valid || rows < kMinPatchRows) {
    // Nothing measured beside the patch: the view's construction, unsure until one is known.
    keyframe_mixed_ = !construction_known_;
    return;
  }
  if (step > kRaisedAbove)
    keyframe_construction_ = track_.raised_construction;
  else if (step < kFlushBelow)
    keyframe_construction_ = TrackConstruction::flush;
  else
    keyframe_mixed_ = true;
}

OdometryEstimate TrackOdometer::process(std::int64_t frame, std::int64_t t_ns,
                                        const cv::Mat& image) {
  const std::int64_t t0 = nowNs();
  OdometryEstimate e;
  e.frame = frame;
  e.t_ns = t_ns;
  ++counters_.frames;
  const CameraModel& cam = rectifier_.camera();
  const int depth = cam.bit_depth == 8 ? CV_8U : CV_16U;
  if (image.rows != cam.height || image.cols != cam.width ||
      image.type() != CV_MAKETYPE(depth, 1)) {
    // Never measured: a frame of another camera or format would read as a wrong motion.
    e.status = "frame does not match the track camera (size, bit depth)";
    e.s_m = last_s_;
    e.v_mps = last_v_;
    e.time_total_ns = nowNs() - t0;
    return e;
  }

  e.pose = pose_estimator_.estimate(image);
  if (!e.pose.valid) ++counters_.pose_failures;
  e.edge_inset_m = correctForHeadWidth(e.pose);
  updateConstruction(e.pose);
  const std::int64_t t1 = nowNs();
  const TopViewGeometry& g = rectifier_.geometry();
  if (!started_) decideKeyframePatch(e.pose, TemplatePlace::Middle);
  if (started_ && !correlator_.hasKeyframe()) decideKeyframePatch(e.pose, placeFor(last_v_));
  Eigen::Matrix3d Q =
      topViewToGround(g, rectifier_.camera().mount, bedMount(e.pose.mount, keyframe_construction_));
  // Only what the correlator will read is rectified (the whole view on request).
  std::int64_t rectify_ns = 0;
  auto rectify = [&](const cv::Rect& area) {
    const std::int64_t a = nowNs();
    if (full_top_view_)
      rectifier_.rectify(image, top_);
    else
      rectifier_.rectify(image, top_, area);
    rectify_ns += nowNs() - a;
  };
  const cv::Rect whole(0, 0, g.cols, g.rows);

  auto finish = [&](std::int64_t t3) {
    e.time_pose_ns = t1 - t0;
    e.time_rectify_ns = rectify_ns;
    e.time_match_ns = t3 - t1 - rectify_ns;
    e.time_total_ns = t3 - t0;
    e.keyframe = keyframe_frame_;
    e.construction = keyframe_construction_;
    e.bed_depth_m = track_.depthOf(keyframe_construction_).depth_m;
    if (e.valid) ++counters_.valid_frames;
    return e;
  };

  if (!started_) {
    started_ = true;
    last_frame_ = frame;
    last_t_ns_ = t_ns;
    keyframe_frame_ = frame;
    rectify(whole);
    keyframe_pose_valid_ = e.pose.valid;
    if (!correlator_.setKeyframe(top_, Q, TemplatePlace::Middle))
      e.status = "too little texture";
    else
      e.status = "first frame";
    e.keyframe_switched = true;
    need_wide_search_ = true;
    // One frame gives a position but no speed yet: unknown, not zero.
    e.v_mps = std::numeric_limits<double>::quiet_NaN();
    e.var_v = std::numeric_limits<double>::quiet_NaN();
    return finish(nowNs());
  }

  const double dt = static_cast<double>(t_ns - last_t_ns_) * 1e-9;
  if (!(dt > 0.0) || frame <= last_frame_) {
    e.status = "capture time or frame number not increasing";
    e.s_m = last_s_;
    e.v_mps = last_v_;
    return finish(nowNs());
  }
  const std::int64_t missed = frame - last_frame_ - 1;
  if (missed > 0) ++counters_.gaps;

  if (!correlator_.hasKeyframe()) {
    keyframe_s_ = last_s_;
    last_shift_.setZero();
    keyframe_frame_ = frame;
    rectify(correlator_.templateArea(placeFor(last_v_)));
    keyframe_pose_valid_ = e.pose.valid;
    e.keyframe_switched = correlator_.setKeyframe(top_, Q, placeFor(last_v_));
    if (e.keyframe_switched) ++counters_.keyframe_switches;
  }

  const Eigen::Vector2d predicted = last_shift_ + Eigen::Vector2d(last_v_, last_lat_v_) * dt;
  const double band = params_.search_band_px * static_cast<double>(1 + missed);
  const double wide = params_.max_speed_mps * dt / g.gsd_m + params_.search_band_px;
  ShiftMeasurement m;
  if (correlator_.hasKeyframe()) {
    if (!need_wide_search_) {
      rectify(correlator_.searchArea(Q, predicted, band, band));
      m = correlator_.measure(top_, Q, predicted, band, band);
    }
    if (need_wide_search_ || (!m.ok && m.reason != "template left the view")) {
      ++counters_.wide_searches;
      const double across = 2.0 * params_.search_band_px;
      rectify(correlator_.searchArea(Q, predicted, wide, across));
      m = correlator_.measure(top_, Q, predicted, wide, across);
    }
  } else {
    m.reason = "too little texture";
  }
  if (m.ambiguous) ++counters_.ambiguous;
  e.gain = m.gain;
  e.match_ratio = m.second_score > 0.0 ? m.best_score / m.second_score : 0.0;

  double s_measured = 0.0;
  double var_shift = 0.0;
  const bool shift_pose_valid = keyframe_pose_valid_;
  if (m.ok) {
    s_measured = keyframe_s_ + m.shift_m.x();
    // The shift's variance: the correlation's own, plus the rail pose's uncertainty moving
    // the view of this frame and of the keyframe (independent fits).
    var_shift = m.cov_m2(0, 0) + 2.0 * poseVariance(e.pose, correlator_.templateCentreGround().x());
    // A patch of a 3-D bed is tracked at the depth its strongest edges lie at (sleeper tops,
    // stones standing out, gaps): that depth differs from patch to patch, and every shift
    // against the keyframe scales with it.
    const double patch_rel =
        kPatchDepthSigma[static_cast<std::size_t>(keyframe_construction_)] /
        (e.pose.mount.height_m + track_.depthOf(keyframe_construction_).depth_m);
    var_shift += m.shift_m.x() * m.shift_m.x() * patch_rel * patch_rel;
    // A patch whose rails read neither raised nor flush, or that this frame's rails beside it
    // (it has come nearer) read otherwise than when it was taken: it may lie at either depth.
    if (track_.construction_auto) {
      TrackConstruction seen = keyframe_construction_;
      const TrackConstruction other = keyframe_construction_ == TrackConstruction::flush
                                          ? track_.raised_construction
                                          : TrackConstruction::flush;
      int rows = 0;
      const double now = e.pose.raisedStepBetween(keyframe_near_m_ - m.shift_m.x(),
                                                  keyframe_far_m_ - m.shift_m.x(), rows);
      const bool decisive =
          e.pose.valid && rows >= kMinPatchRows && (now > kRaisedAbove || now < kFlushBelow);
      const bool raised_now = now > kRaisedAbove;
      if (keyframe_mixed_ ||
          (decisive && raised_now != (keyframe_construction_ != TrackConstruction::flush)))
        seen = other;
      const double dd =
          track_.depthOf(seen).depth_m - track_.depthOf(keyframe_construction_).depth_m;
      const double rel =
          dd / (e.pose.mount.height_m + track_.depthOf(keyframe_construction_).depth_m);
      var_shift += m.shift_m.x() * m.shift_m.x() * rel * rel;
    }
    last_lat_v_ = (m.shift_m.y() - last_shift_.y()) / dt;
    last_shift_ = m.shift_m;
    e.dx_px = m.dx_px;
    e.dy_px = m.dy_px;
    e.sigma_z = std::sqrt(m.cov_m2(0, 0));
    e.shift_m = m.shift_m.x();
    e.var_shift = var_shift;
    e.shift_keyframe = keyframe_frame_;
    e.shift_construction = keyframe_construction_;
    need_wide_search_ = false;
  } else {
    // Dead reckoning on the last speed; the next frame searches wide.
    s_measured = last_s_measured_ + last_v_ * dt;
    last_shift_ = predicted;
    need_wide_search_ = true;
  }
  const double v_measured = (s_measured - last_s_measured_) / dt;
  last_s_measured_ = s_measured;

  // Standstill: freeze the distance instead of integrating noise.
  e.s_m = s_measured;
  e.v_mps = v_measured;
  if (m.ok) {
    if (!standstill_) {
      if (std::abs(s_measured - anchor_s_) < kStillBand_m) {
        if (++still_frames_ >= kStillFrames) {
          standstill_ = true;
          standstill_s_ = anchor_s_;
        }
      } else {
        anchor_s_ = s_measured;
        still_frames_ = 0;
      }
    } else if (std::abs(s_measured - standstill_s_) > kMoveBand_m) {
      standstill_ = false;
      e.motion_start = true;
      anchor_s_ = s_measured;
      still_frames_ = 0;
    }
  }
  if (standstill_) {
    e.s_m = standstill_s_;
    e.v_mps = 0.0;
  }
  e.standstill = standstill_;
  e.lateral_mps = last_lat_v_;
  e.var_s = keyframe_var_s_ + var_shift;
  e.var_v = 2.0 * var_shift / (dt * dt);

  // A keyframe taken without the rail pose was mapped with the nominal mount: its shifts carry
  // the body's pitch and heave of that moment, which nothing bounds.
  e.valid = m.ok && e.pose.valid && shift_pose_valid &&
            std::abs(e.v_mps) <= 1.2 * params_.max_speed_mps && std::isfinite(e.s_m) &&
            std::isfinite(e.v_mps);
  if (m.ok && !e.pose.valid)
    e.status = "rail pose not found";
  else if (m.ok && !shift_pose_valid)
    e.status = "keyframe without rail pose";
  else if (!m.ok)
    e.status = m.reason;
  else if (!e.valid)
    e.status = "implausible speed";
  else
    e.status = "ok";

  // Keyframe: keep it while the template, where the next frame will probably find it, stays in
  // the view; else this frame becomes the keyframe.
  const Eigen::Vector2d next = last_shift_ + Eigen::Vector2d(e.v_mps, last_lat_v_) * dt * 1.5;
  if (!correlator_.fits(Q, next, band + 2.0)) {
    const TrackConstruction before = keyframe_construction_;
    decideKeyframePatch(e.pose, placeFor(e.v_mps));
    if (keyframe_construction_ != before)
      Q = topViewToGround(g, rectifier_.camera().mount,
                          bedMount(e.pose.mount, keyframe_construction_));
    keyframe_s_ = s_measured;
    keyframe_var_s_ = e.var_s;
    last_shift_.setZero();
    keyframe_frame_ = frame;
    rectify(correlator_.templateArea(placeFor(e.v_mps)));
    keyframe_pose_valid_ = e.pose.valid;
    if (correlator_.setKeyframe(top_, Q, placeFor(e.v_mps))) {
      e.keyframe_switched = true;
      ++counters_.keyframe_switches;
    }
  }

  last_s_ = e.s_m;
  last_v_ = v_measured;
  last_frame_ = frame;
  last_t_ns_ = t_ns;
  return finish(nowNs());
}

}  // namespace trainmouse::mouse
