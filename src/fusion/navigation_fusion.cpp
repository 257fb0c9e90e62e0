#include "fusion/navigation_fusion.hpp"

#include <fmt/format.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/normal.hpp>
#include <cmath>
#include <limits>
#include <tuple>

namespace trainmouse::fusion {

namespace {

// Priors at the first frame: the run's own chainage and heading start at exactly zero; speed
// and acceleration are unknown until the correlator has seen two frames.
constexpr double kPriorSpeedSigma = 50.0;    // m/s, above any train
constexpr double kPriorAccelSigma = 1.5;     // m/s^2, emergency braking
constexpr double kPriorYawRateSigma = 0.05;  // rad/s, a 200 m curve at 36 km/h
constexpr double kPriorYawAccelSigma = 0.1;  // rad/s^2, a 300 m curve entered over 60 m at 160 km/h
constexpr double kStandstillAccelSigma = 0.05;  // m/s^2 at rest
// Frames of rest that must follow a frame before its zero-velocity update: the correlator's
// standstill band (2.5 mm) is left within 15 frames by any start above 0.08 m/s^2.
constexpr int kStandstillLagFrames = 15;
// The manoeuvre allowed before a shift is rejected: white jerk of this PSD over this time,
// i.e. an acceleration change of sqrt(psd * seconds) = 1.5 m/s^2 within 0.1 s.
constexpr double kManoeuvreJerkPsd = 22.5;
constexpr double kManoeuvreSeconds = 0.1;
// Yaw rate and acceleration from the rails' curvature at the vehicle and its rate. The fit takes
// the curvature as linear over the rails it sees (25 m ahead), so where a transition curve begins
// or ends inside them it is wrong for a moment: these cover the start of a 300 m curve entered
// over 60 m (curvature rate 5.6e-5 1/m^2).
constexpr double kCurvatureModelError = 1e-5;      // 1/m
constexpr double kCurvatureRateModelError = 3e-6;  // 1/m^2
// The fit's error belongs to the stretch of track under the camera (its sleepers and ballast at
// the rail edges), not to the frame: frames less than this far apart share it, so a slow train
// or a fast camera would average the same error many times. Measured on the simulator's
// accel-0-160 and brake-140-0: correlated over 0.3-1 m.
constexpr double kRailErrorLength = 0.6;       // m
constexpr double kMinSpeedForCurvature = 2.0;  // m/s
// The rail fit's curvature bias (kCurvatureBias), 1 sigma: on straight track rendered by the
// independent ray caster, with a polished running band on the heads, the fit read 2.7-3.4e-4 1/m
// (R 3-4 km) whatever the light, with uniform heads -1e-4; on the simulator below 2e-5.
constexpr double kCurvatureBiasSigma = 3e-4;  // 1/m
constexpr int kFixQueue = 32;
constexpr double kMaxShiftNoiseScale = 25.0;  // a correlator 5x worse than it says: degraded
// Consecutive accepted shifts before the output is valid: two at the start (speed needs two
// frames); after the track was lost, more, because a dead-reckoned state with a wide covariance
// accepts almost anything once (a frozen correlator crossing the prediction, say).
constexpr int kStartFrames = 2;
constexpr int kRecoveryFrames = 10;

double sq(double x) {
  return x * x;
}

bool earlier(const PositionFix& a, const PositionFix& b) {
  return std::tie(a.t_ns, a.tag_id, a.s_m, a.var_s) < std::tie(b.t_ns, b.tag_id, b.s_m, b.var_s);
}

}  // namespace

ScaleState scalePriorFromConfig(const Config& config) {
  const TrackParams& t = config.track_bed;
  const double g = config.track_gauge_m;
  const double L = config.track.model.mount.height_m;
  // The rails give the camera's height from the gauge: a line whose gauge is off by dg, or whose
  // gauge faces are found off by b each, reads every distance off by dg / g (2 b / g).
  const double shared = sq(config.fusion.distance_scale_sigma) + sq(t.gauge_sigma_m / g) +
                        sq(2.0 * t.rail_edge_bias_sigma_m / g);
  ScaleState prior;
  prior.covariance.setConstant(shared);
  for (int c = 0; c < kTrackConstructions; ++c) {
    const BedDepth& d = t.depth[static_cast<std::size_t>(c)];
    prior.covariance(c, c) += sq(d.sigma_m / (L + d.depth_m));
  }
  return prior;
}

Expected<NavigationFusion> NavigationFusion::create(const FusionParams& params) {
  ScaleState prior;
  prior.covariance.setConstant(params.distance_scale_sigma * params.distance_scale_sigma);
  return create(params, prior);
}

ScaleState NavigationFusion::scaleState() const {
  ScaleState s;
  for (int c = 0; c < kScaleStates; ++c)
    s.mean[static_cast<std::size_t>(c)] = filter_.x()(scaleIndex(c));
  s.covariance = filter_.P().block<kScaleStates, kScaleStates>(kScaleFlush, kScaleFlush);
  return s;
}

Expected<NavigationFusion> NavigationFusion::create(const FusionParams& params,
                                                    const ScaleState& prior) {
  if (!(params.gate_probability > 0.0 && params.gate_probability < 1.0))
    return fail(
        fmt::format("fusion.gate_probability: must be in (0, 1), got {}", params.gate_probability));
  if (!(params.confidence > 0.5 && params.confidence < 1.0))
    return fail(fmt::format("fusion.confidence: must be in (0.5, 1), got {}", params.confidence));
  if (params.tag_lag_frames < 0 || params.tag_lag_frames > 600)
    return fail(
        fmt::format("fusion.tag_lag_frames: must be in 0 .. 600, got {}", params.tag_lag_frames));
  if (!(params.jerk_psd > 0.0) || !(params.yaw_accel_psd > 0.0) || !(params.yaw_jerk_psd > 0.0) ||
      !(params.standstill_speed_sigma > 0.0) || !(params.distance_scale_sigma >= 0.0) ||
      !(params.shift_bias_sigma >= 0.0))
    return fail("fusion: process noise, standstill sigma and scale sigma must be positive");
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(prior.covariance);
  if (!prior.covariance.allFinite() || eig.info() != Eigen::Success ||
      eig.eigenvalues().minCoeff() < -1e-15 ||
      !std::all_of(prior.mean.begin(), prior.mean.end(), [](double k) { return std::isfinite(k); }))
    return fail("fusion: the scale prior must be finite with a positive semi-definite covariance");
  return NavigationFusion(params, prior);
}

NavigationFusion::NavigationFusion(const FusionParams& params, const ScaleState& prior)
    : params_(params), scale_prior_(prior) {
  noise_.jerk_psd = params.jerk_psd;
  noise_.yaw_accel_psd = params.yaw_accel_psd;
  noise_.yaw_jerk_psd = params.yaw_jerk_psd;
  gate1_ = boost::math::quantile(boost::math::chi_squared(1.0), params.gate_probability);
  gate2_ = boost::math::quantile(boost::math::chi_squared(2.0), params.gate_probability);
  bound_z_ =
      boost::math::quantile(boost::math::normal(0.0, 1.0), 1.0 - 0.5 * (1.0 - params.confidence));
  history_.resize(static_cast<std::size_t>(std::max(params.tag_lag_frames, kStandstillLagFrames)) +
                  2);
  pending_.reserve(kFixQueue);
}

void NavigationFusion::initialise(const CorrelatorObservation& obs) {
  StateVector x = StateVector::Zero();
  StateMatrix P = StateMatrix::Zero();
  P(kV, kV) = kPriorSpeedSigma * kPriorSpeedSigma;
  P(kA, kA) = kPriorAccelSigma * kPriorAccelSigma;
  P(kYawRate, kYawRate) = kPriorYawRateSigma * kPriorYawRateSigma;
  P(kYawAccel, kYawAccel) = kPriorYawAccelSigma * kPriorYawAccelSigma;
  for (int c = 0; c < kScaleStates; ++c)
    x(scaleIndex(c)) = scale_prior_.mean[static_cast<std::size_t>(c)];
  P.block<kScaleStates, kScaleStates>(kScaleFlush, kScaleFlush) = scale_prior_.covariance;
  P(kShiftBias, kShiftBias) = params_.shift_bias_sigma * params_.shift_bias_sigma;
  P(kCurvatureBias, kCurvatureBias) = kCurvatureBiasSigma * kCurvatureBiasSigma;
  filter_.reset(obs.t_ns, x, P);
  clone_frame_ = obs.keyframe;
  heading_clone_ = obs.rotation_keyframe_next;
  initialised_ = true;
}

bool NavigationFusion::addFix(const PositionFix& fix) {
  if (pending_.size() >= static_cast<std::size_t>(kFixQueue) || !std::isfinite(fix.s_m) ||
      !(fix.var_s > 0.0) || !std::isfinite(fix.var_s)) {
    ++counters_.fixes_dropped;
    return false;
  }
  pending_.push_back({fix, step_count_});
  return true;
}

NavigationFusion::Step* NavigationFusion::stepAt(std::int64_t index) {
  const auto n = static_cast<std::int64_t>(history_.size());
  if (index < 0 || index >= step_count_ || index <= step_count_ - 1 - n) return nullptr;
  return &history_[static_cast<std::size_t>(index % n)];
}

FusedEstimate NavigationFusion::process(const CorrelatorObservation& obs) {
  if (initialised_ && obs.t_ns <= filter_.t_ns()) {
    ++counters_.time_not_increasing;
    FusedEstimate e = makeEstimate(obs);
    e.valid = false;
    return e;
  }
  ++counters_.frames;
  if (!initialised_) initialise(obs);
  const std::int64_t index = step_count_++;
  Step& step =
      history_[static_cast<std::size_t>(index % static_cast<std::int64_t>(history_.size()))];
  step.index = index;
  step.obs = obs;
  step.before = filter_;
  step.clone_frame_before = clone_frame_;
  step.heading_clone_before = heading_clone_;
  step.fix_count = 0;
  step.zupt = ZuptUse::none;
  runStep(step, true);
  confirmStandstill(index);
  applyDueFixes(index);
  return makeEstimate(obs);
}

double NavigationFusion::shiftNoiseScale() const {
  if (noise_count_ < kNoiseWindow / 2) return 1.0;
  double y2 = 0.0, hph = 0.0, r = 0.0;
  for (int i = 0; i < noise_count_; ++i) {
    const auto& n = noise_window_[static_cast<std::size_t>(i)];
    y2 += n.y2;
    hph += n.hph;
    r += n.r;
  }
  return std::clamp((y2 - hph) / r, 1.0, kMaxShiftNoiseScale);
}

void NavigationFusion::confirmStandstill(std::int64_t current) {
  // The correlator calls the train at rest while it stays inside a band of a few millimetres,
  // so it still says "at rest" for some frames after the train has started. A zero-velocity
  // update is therefore applied to a frame only once the frames after it, for the lag, were
  // at rest as well: then to that frame's capture time, through the history.
  const std::int64_t target = current - kStandstillLagFrames;
  Step* t = stepAt(target);
  if (!t || t->zupt != ZuptUse::none) return;
  for (std::int64_t j = target; j <= current; ++j)
    if (!stepAt(j)->obs.standstill) return;
  t->zupt = ZuptUse::decide;
  filter_ = t->before;
  clone_frame_ = t->clone_frame_before;
  heading_clone_ = t->heading_clone_before;
  runStep(*t, false);
  rerunAfter(target, current);
}

void NavigationFusion::rerunAfter(std::int64_t first, std::int64_t current) {
  for (std::int64_t j = first + 1; j <= current; ++j) {
    Step* later = stepAt(j);
    later->before = filter_;
    later->clone_frame_before = clone_frame_;
    later->heading_clone_before = heading_clone_;
    runStep(*later, false);
  }
}

void NavigationFusion::runStep(Step& step, bool first) {
  const CorrelatorObservation& obs = step.obs;
  for (int i = 0; i < step.fix_count; ++i) {
    filter_.predict(step.fixes[static_cast<std::size_t>(i)].fix.t_ns, noise_);
    applyFix(step.fixes[static_cast<std::size_t>(i)], false);
  }
  filter_.predict(obs.t_ns, noise_);

  if (obs.has_shift && obs.shift_keyframe == clone_frame_ && obs.shift_keyframe != obs.frame) {
    // The shift is distance as read: kS moves with it, and the scale errors stay out of it
    // (they only map the read distance to the true one). A shift that multiplied a scale state
    // ties it to the speed, which the shifts cannot tell apart: in a consider filter the mean
    // then drifted off the correlator by up to 1.7 % over 330 m on the 3-D bed.
    const StateVector& x = filter_.x();
    const double d = x(kS) - x(kKeyframeS);
    MeasurementMatrix<1> H = MeasurementMatrix<1>::Zero();
    H(0, kS) = 1.0;
    H(0, kKeyframeS) = -1.0;
    H(0, kShiftBias) = 1.0;
    const Eigen::Matrix<double, 1, 1> y(obs.shift_m - d - x(kShiftBias));
    if (first) step.shift_noise_scale = shiftNoiseScale();
    const Eigen::Matrix<double, 1, 1> R(obs.var_shift * step.shift_noise_scale);
    const double hph = (H * filter_.P() * H.transpose())(0, 0);
    UpdateResult r = filter_.update<1>(H, y, R, gate1_, true);
    if (!r.accepted) {
      // A train may change its acceleration faster than the steady jerk model allows (traction
      // cutting in, brakes applied): before calling the shift wrong, allow that manoeuvre and
      // try once more. A correlator mismatch is a texture period off (centimetres), far
      // outside what the manoeuvre admits.
      const TrainMotionFilter steady = filter_;
      filter_.addManoeuvre(kManoeuvreJerkPsd, kManoeuvreSeconds);
      r = filter_.update<1>(H, y, R, gate1_, true);
      if (r.accepted) {
        if (first) ++counters_.manoeuvres;
      } else {
        filter_ = steady;  // a rejected shift leaves no trace, not even the widened covariance
      }
    }
    if (first) {
      shift_missing_run_ = 0;
      if (r.accepted) {
        // Against the correlator's own variance, so the scale does not feed on itself.
        noise_window_[static_cast<std::size_t>(noise_next_)] = {y(0) * y(0), hph, obs.var_shift};
        noise_next_ = (noise_next_ + 1) % kNoiseWindow;
        noise_count_ = std::min(noise_count_ + 1, kNoiseWindow);
        counters_.shift_noise_scale = step.shift_noise_scale;
        ++counters_.shifts_accepted;
        ++shifts_accepted_total_;
        ++shift_accepted_run_;
        shift_rejected_run_ = 0;
        last_shift_t_ns_ = obs.t_ns;
      } else {
        ++counters_.shifts_rejected;
        ++shift_rejected_run_;
        shift_accepted_run_ = 0;
      }
    }
  } else if (first) {
    if (obs.has_shift && obs.shift_keyframe != obs.frame) ++counters_.keyframe_unknown;
    ++counters_.shifts_missing;
    ++shift_missing_run_;
    shift_accepted_run_ = 0;
  }

  if (step.zupt == ZuptUse::decide || step.zupt == ZuptUse::apply) {
    MeasurementMatrix<2> H = MeasurementMatrix<2>::Zero();
    H(0, kV) = 1.0;
    H(1, kA) = 1.0;
    const Eigen::Vector2d y(-filter_.x()(kV), -filter_.x()(kA));
    Eigen::Matrix2d R = Eigen::Matrix2d::Zero();
    R(0, 0) = params_.standstill_speed_sigma * params_.standstill_speed_sigma;
    R(1, 1) = kStandstillAccelSigma * kStandstillAccelSigma;
    const bool decide = step.zupt == ZuptUse::decide;
    const UpdateResult r =
        filter_.update<2>(H, y, R, decide ? gate2_ : std::numeric_limits<double>::infinity(), true);
    if (decide) {
      step.zupt = r.accepted ? ZuptUse::apply : ZuptUse::rejected;
      ++(r.accepted ? counters_.standstill_accepted : counters_.standstill_rejected);
    }
  }

  const double v = filter_.x()(kV);
  if (obs.has_curvature && std::abs(v) > kMinSpeedForCurvature && obs.curvature_var >= 0.0 &&
      obs.curvature_rate_var >= 0.0) {
    // Yaw rate kappa v and acceleration kappa' v^2 + kappa a. Speed and acceleration enter as
    // considered, not estimated: the rails' shape says nothing about how fast the train goes.
    const double a = filter_.x()(kA);
    const double kappa = obs.curvature_1pm, rate = obs.curvature_rate_1pm2;
    MeasurementMatrix<2> H = MeasurementMatrix<2>::Zero();
    H(0, kYawRate) = 1.0;
    H(1, kYawAccel) = 1.0;
    const Eigen::Vector2d y(kappa * v - filter_.x()(kYawRate),
                            rate * v * v + kappa * a - filter_.x()(kYawAccel));
    Eigen::Matrix2d fit;
    fit << obs.curvature_var + kCurvatureModelError * kCurvatureModelError, obs.curvature_cov,
        obs.curvature_cov,
        obs.curvature_rate_var + kCurvatureRateModelError * kCurvatureRateModelError;
    Eigen::Matrix2d J;  // of (yaw rate, yaw acceleration) by (kappa, kappa')
    J << v, 0.0, a, v * v;
    Eigen::Matrix2d G;  // by (v, a)
    G << kappa, 0.0, 2.0 * rate * v, kappa;
    static_assert(kA == kV + 1);
    const Eigen::Matrix2d Pva = filter_.P().block<2, 2>(kV, kV);
    const double dt = static_cast<double>(obs.t_ns - step.before.t_ns()) * 1e-9;
    const double travel = std::abs(v) * dt;
    const double shared = travel > 0.0 ? std::max(1.0, kRailErrorLength / travel) : 1.0;
    const Eigen::Matrix2d R = shared * (J * fit * J.transpose()) + G * Pva * G.transpose();
    const UpdateResult r = filter_.update<2>(H, y, R, gate2_, true);
    if (first) ++(r.accepted ? counters_.curvature_accepted : counters_.curvature_rejected);
  }

  // The SfM module's yaw since its keyframe: heading - heading at the keyframe (a clone), so
  // that rotations measured against one keyframe are not counted as independent.
  if (obs.has_rotation && obs.rotation_keyframe == heading_clone_ && obs.var_yaw > 0.0 &&
      std::isfinite(obs.yaw_since_keyframe_rad)) {
    // The true turn since the keyframe: the rails' reading less what their bias added over the
    // distance run since then.
    const StateVector& x = filter_.x();
    const double run = x(kS) - filter_.headingCloneS();
    MeasurementMatrix<1> H = MeasurementMatrix<1>::Zero();
    H(0, kHeading) = 1.0;
    H(0, kKeyframeHeading) = -1.0;
    // Not by kS: the turn hardly depends on where the train is (b is 1e-4 of it), and a gain
    // on the position from a rotation would move the distance on the SfM's noise.
    H(0, kCurvatureBias) = -run;
    const Eigen::Matrix<double, 1, 1> y(
        obs.yaw_since_keyframe_rad - (x(kHeading) - x(kKeyframeHeading) - x(kCurvatureBias) * run));
    const Eigen::Matrix<double, 1, 1> R(obs.var_yaw);
    const UpdateResult r = filter_.update<1>(H, y, R, gate1_, true);
    if (first) {
      sfm_missing_run_ = 0;
      if (r.accepted) {
        ++counters_.sfm_accepted;
        sfm_rejected_run_ = 0;
      } else {
        ++counters_.sfm_rejected;
        ++sfm_rejected_run_;
      }
    }
  } else if (first) {
    if (obs.has_rotation) ++counters_.sfm_keyframe_unknown;
    if (obs.rotation_expected) {
      ++counters_.sfm_missing;
      ++sfm_missing_run_;
    } else {
      sfm_missing_run_ = 0;
    }
  }

  filter_.addReadDistance(std::clamp(obs.construction, 0, kScaleStates - 1),
                          filter_.x()(kS) - step.before.x()(kS));
  if (obs.keyframe >= 0 && obs.keyframe != clone_frame_) {
    filter_.cloneKeyframe(params_.shift_bias_sigma * params_.shift_bias_sigma);
    clone_frame_ = obs.keyframe;
  }
  if (obs.rotation_keyframe_next >= 0 && obs.rotation_keyframe_next != heading_clone_) {
    filter_.cloneHeading();
    heading_clone_ = obs.rotation_keyframe_next;
  }
}

void NavigationFusion::applyFix(AppliedFix& f, bool first) {
  const double inf = std::numeric_limits<double>::infinity();
  if (first) {
    bool confirmed_by_before = false;
    if (!offset_started_) {
      f.use = FixUse::start_offset;
    } else {
      MeasurementMatrix<1> H = trueDistanceJacobian();
      H(0, kChainageOffset) = 1.0;
      const Eigen::Matrix<double, 1, 1> y(f.fix.s_m - trueDistance() -
                                          filter_.x()(kChainageOffset));
      const Eigen::Matrix<double, 1, 1> R(f.fix.var_s);
      const UpdateResult r = filter_.update<1>(H, y, R, gate1_);
      if (r.accepted) {
        f.use = FixUse::update;
      } else if (absolute_) {
        f.use = FixUse::rejected;
        ++counters_.fixes_rejected;
        ++fix_rejected_run_;
      } else {
        // Against a single earlier fix there is no telling which of the two is wrong. If the
        // one before that agrees with this one, the newest start was the outlier (already
        // counted); else start again from this one and wait for another to agree.
        f.use = FixUse::start_offset;
        const OffsetStart& b = start_before_;
        const double travelled = trueDistance() - b.s;
        const double miss = (f.fix.s_m - b.fix_s) - travelled;
        const MeasurementMatrix<1> J = trueDistanceJacobian();
        const double var =
            f.fix.var_s + b.fix_var + (J * filter_.P() * J.transpose())(0, 0) + b.var_s;
        if (b.set && miss * miss <= gate1_ * var) {
          confirmed_by_before = true;
        } else {
          ++counters_.fixes_rejected;
          ++fix_rejected_run_;
        }
      }
    }
    if (f.use == FixUse::start_offset) {
      const MeasurementMatrix<1> J = trueDistanceJacobian();
      filter_.initialiseChainageOffset(f.fix.s_m, f.fix.var_s, trueDistance(), J);
      offset_started_ = true;
      absolute_ = confirmed_by_before;
      start_before_ = start_newest_;
      start_newest_ = {true, f.fix.s_m, f.fix.var_s, trueDistance(),
                       (J * filter_.P() * J.transpose())(0, 0)};
      if (confirmed_by_before) {
        ++counters_.fixes_accepted;
        fix_rejected_run_ = 0;
        last_fix_t_ns_ = f.fix.t_ns;
        s_at_last_fix_ = trueDistance();
      }
    } else if (f.use == FixUse::update) {
      absolute_ = true;
      ++counters_.fixes_accepted;
      fix_rejected_run_ = 0;
      last_fix_t_ns_ = f.fix.t_ns;
      s_at_last_fix_ = trueDistance();
    }
    return;
  }
  if (f.use == FixUse::start_offset) {
    filter_.initialiseChainageOffset(f.fix.s_m, f.fix.var_s, trueDistance(),
                                     trueDistanceJacobian());
  } else if (f.use == FixUse::update) {
    MeasurementMatrix<1> H = trueDistanceJacobian();
    H(0, kChainageOffset) = 1.0;
    const Eigen::Matrix<double, 1, 1> y(f.fix.s_m - trueDistance() - filter_.x()(kChainageOffset));
    const Eigen::Matrix<double, 1, 1> R(f.fix.var_s);
    filter_.update<1>(H, y, R, inf);
  }
}

void NavigationFusion::applyDueFixes(std::int64_t current) {
  if (pending_.empty()) return;
  std::sort(pending_.begin(), pending_.end(),
            [](const PendingFix& a, const PendingFix& b) { return earlier(a.fix, b.fix); });
  const auto n = static_cast<std::int64_t>(history_.size());
  const std::int64_t oldest = std::max<std::int64_t>(0, current - n + 1);
  std::size_t kept = 0;
  for (std::size_t i = 0; i < pending_.size(); ++i) {
    const PendingFix p = pending_[i];
    // The step whose interval holds the capture time: the first frame at or after it.
    std::int64_t anchor = -1;
    for (std::int64_t j = oldest; j <= current; ++j) {
      if (stepAt(j)->obs.t_ns >= p.fix.t_ns) {
        anchor = j;
        break;
      }
    }
    if (anchor < 0) {  // captured after the newest track frame: wait
      pending_[kept++] = p;
      continue;
    }
    Step* step = stepAt(anchor);
    const bool too_old =
        p.fix.t_ns < step->before.t_ns() || (anchor == 0 && p.fix.t_ns < step->obs.t_ns);
    if (too_old || step->fix_count >= kFixesPerStep) {
      ++counters_.fixes_dropped;
      continue;
    }
    if (anchor + params_.tag_lag_frames > current) {  // not due yet
      pending_[kept++] = p;
      continue;
    }
    if (anchor + params_.tag_lag_frames < current) ++counters_.fixes_late;
    // Insert in time order, then run the history again from that step.
    int pos = step->fix_count;
    while (pos > 0 && earlier(p.fix, step->fixes[static_cast<std::size_t>(pos - 1)].fix)) {
      step->fixes[static_cast<std::size_t>(pos)] = step->fixes[static_cast<std::size_t>(pos - 1)];
      --pos;
    }
    ++step->fix_count;
    filter_ = step->before;
    clone_frame_ = step->clone_frame_before;
    heading_clone_ = step->heading_clone_before;
    for (int k = 0; k < pos; ++k) {
      filter_.predict(step->fixes[static_cast<std::size_t>(k)].fix.t_ns, noise_);
      applyFix(step->fixes[static_cast<std::size_t>(k)], false);
    }
    AppliedFix& added = step->fixes[static_cast<std::size_t>(pos)];
    added = AppliedFix{p.fix, FixUse::rejected};
    filter_.predict(p.fix.t_ns, noise_);
    applyFix(added, true);
    // The rest of this step, with the fixes after the new one, then the later steps.
    const int count = step->fix_count;
    for (int k = pos + 1; k < count; ++k) {
      filter_.predict(step->fixes[static_cast<std::size_t>(k)].fix.t_ns, noise_);
      applyFix(step->fixes[static_cast<std::size_t>(k)], false);
    }
    step->fix_count = 0;  // the fixes are applied above; run only the frame's own updates
    runStep(*step, false);
    step->fix_count = count;
    rerunAfter(anchor, current);
  }
  pending_.resize(kept);
}

double NavigationFusion::trueDistance() const {
  const StateVector& x = filter_.x();
  double s = x(kS);
  for (int c = 0; c < kScaleStates; ++c) {
    const double k = x(scaleIndex(c));
    s -= filter_.readDistance()[static_cast<std::size_t>(c)] * k / (1.0 + k);
  }
  return s;
}

MeasurementMatrix<1> NavigationFusion::trueDistanceJacobian() const {
  MeasurementMatrix<1> J = MeasurementMatrix<1>::Zero();
  J(0, kS) = 1.0;
  for (int c = 0; c < kScaleStates; ++c) {
    const double k = filter_.x()(scaleIndex(c));
    J(0, scaleIndex(c)) =
        -filter_.readDistance()[static_cast<std::size_t>(c)] / ((1.0 + k) * (1.0 + k));
  }
  return J;
}

FusedEstimate NavigationFusion::makeEstimate(const CorrelatorObservation& obs) {
  const StateVector& x = filter_.x();
  const StateMatrix& P = filter_.P();
  FusedEstimate e;
  e.t_ns = obs.t_ns;
  e.chainage_absolute = absolute_;
  e.construction = std::clamp(obs.construction, 0, kScaleStates - 1);
  // True position, speed and acceleration from the motion as read: the position less what the
  // scale errors added, the speed and acceleration divided by (1 + k) of the construction now.
  MeasurementMatrix<1> Js = trueDistanceJacobian();
  e.s_m = trueDistance();
  if (absolute_) {
    Js(0, kChainageOffset) = 1.0;
    e.s_m += x(kChainageOffset);
  }
  const int ks = scaleIndex(e.construction);
  const double g = 1.0 / (1.0 + x(ks));
  MeasurementMatrix<1> Jv = MeasurementMatrix<1>::Zero();
  Jv(0, kV) = g;
  Jv(0, ks) = -x(kV) * g * g;
  MeasurementMatrix<1> Ja = MeasurementMatrix<1>::Zero();
  Ja(0, kA) = g;
  Ja(0, ks) = -x(kA) * g * g;
  e.var_s = (Js * P * Js.transpose())(0, 0);
  e.cov_sv = (Js * P * Jv.transpose())(0, 0);
  e.v_mps = x(kV) * g;
  e.a_mps2 = x(kA) * g;
  // True heading and yaw rate: the rails' reading less what their curvature bias added.
  MeasurementMatrix<1> Jh = MeasurementMatrix<1>::Zero();
  Jh(0, kHeading) = 1.0;
  Jh(0, kCurvatureBias) = -x(kS);
  Jh(0, kS) = -x(kCurvatureBias);
  MeasurementMatrix<1> Jr = MeasurementMatrix<1>::Zero();
  Jr(0, kYawRate) = 1.0;
  Jr(0, kCurvatureBias) = -x(kV);
  Jr(0, kV) = -x(kCurvatureBias);
  e.heading_rad = x(kHeading) - x(kCurvatureBias) * x(kS);
  e.yaw_rate_rps = x(kYawRate) - x(kCurvatureBias) * x(kV);
  e.var_v = (Jv * P * Jv.transpose())(0, 0);
  e.var_a = (Ja * P * Ja.transpose())(0, 0);
  e.var_heading = (Jh * P * Jh.transpose())(0, 0);
  e.var_yaw_rate = (Jr * P * Jr.transpose())(0, 0);
  e.scale_error = x(scaleIndex(e.construction));
  e.var_scale = P(scaleIndex(e.construction), scaleIndex(e.construction));
  const double half_s = bound_z_ * std::sqrt(std::max(0.0, e.var_s));
  const double half_v = bound_z_ * std::sqrt(std::max(0.0, e.var_v));
  e.s_lower_m = e.s_m - half_s;
  e.s_upper_m = e.s_m + half_s;
  e.v_lower_mps = e.v_mps - half_v;
  e.v_upper_mps = e.v_mps + half_v;

  if (shifts_accepted_total_ > 0) {
    if (e.v_lower_mps > 0.0)
      direction_ = Direction::forward;
    else if (e.v_upper_mps < 0.0)
      direction_ = Direction::reverse;
  }
  e.direction = direction_;  // kept through standstill: the last direction of travel
  e.standstill = obs.standstill;
  e.motion_start = obs.motion_start;
  e.last_fix_t_ns = last_fix_t_ns_;

  const int n = params_.degraded_after_frames;
  e.correlator_missing = shift_missing_run_ >= n;
  e.correlator_rejected = shift_rejected_run_ >= n;
  e.fix_rejected = fix_rejected_run_ > 0;
  e.sfm_missing = sfm_missing_run_ >= n;
  e.sfm_rejected = sfm_rejected_run_ >= n;
  e.dead_reckoning_too_long =
      last_shift_t_ns_ < 0 ||
      static_cast<double>(obs.t_ns - last_shift_t_ns_) * 1e-9 > params_.max_dead_reckoning_s;
  const double travelled = std::abs(trueDistance() - s_at_last_fix_);
  e.bounds_too_wide = half_s > params_.bound_limit_m + params_.bound_limit_fraction * travelled;
  const bool finite = std::isfinite(e.s_m) && std::isfinite(e.v_mps) && std::isfinite(e.var_s) &&
                      std::isfinite(e.var_v);
  if (e.dead_reckoning_too_long && shifts_accepted_total_ >= kStartFrames) recovering_ = true;
  if (lost_ && shift_accepted_run_ >= (recovering_ ? kRecoveryFrames : kStartFrames)) lost_ = false;
  if (e.dead_reckoning_too_long) lost_ = true;
  // A correlator refused frame after frame disagrees with the motion model: one of them is
  // wrong, and dead reckoning's bounds come from the model. Under a deceleration the model does
  // not admit (1.7 g on the independent ray caster) the unit stayed valid for the whole 0.5 s of
  // dead reckoning while the truth left its bounds: not valid from the n-th refusal on.
  e.valid = initialised_ && finite && !lost_ && !e.dead_reckoning_too_long && !e.bounds_too_wide &&
            !e.correlator_rejected && fix_rejected_run_ < 2;
  return e;
}

}  // namespace trainmouse::fusion
