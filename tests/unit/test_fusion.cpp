// The navigation fusion against synthetic truth: a train driven by white jerk (the filter's own
// model) and by a timetable-like profile, seen by a simulated correlator that measures shifts
// against keyframes with a scale error, as the Train Mouse does. Monte-Carlo runs with fixed
// seeds check that the covariance is honest (NEES inside its chi-square bounds), that the
// bounds hold the truth, and that delayed, late and wrong fixes are handled.
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/normal.hpp>
#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include "core/config.hpp"
#include "fusion/navigation_fusion.hpp"

namespace trainmouse::fusion {
namespace {

constexpr double kDt = 1.0 / 60.0;

struct Truth {
  std::int64_t t_ns;
  double s, v, a;
};

// White-jerk truth, the model the filter assumes: each frame adds the exact discrete noise of
// continuous white jerk (not a piecewise-constant jerk, whose noise is smaller).
std::vector<Truth> whiteJerkTruth(std::mt19937_64& rng, int frames, double v0, double jerk_psd) {
  std::normal_distribution<double> n01(0.0, 1.0);
  const double T = kDt;
  Eigen::Matrix3d Q;
  Q << std::pow(T, 5) / 20, std::pow(T, 4) / 8, std::pow(T, 3) / 6,  //
      std::pow(T, 4) / 8, std::pow(T, 3) / 3, T * T / 2,             //
      std::pow(T, 3) / 6, T * T / 2, T;
  const Eigen::Matrix3d L = (jerk_psd * Q).llt().matrixL();
  std::vector<Truth> out;
  Eigen::Vector3d x(0.0, v0, 0.0);
  for (int i = 0; i < frames; ++i) {
    out.push_back(
        {static_cast<std::int64_t>(1'000'000'000LL + i * 16'666'667LL), x(0), x(1), x(2)});
    const Eigen::Vector3d w = L * Eigen::Vector3d(n01(rng), n01(rng), n01(rng));
    x = Eigen::Vector3d(x(0) + x(1) * T + x(2) * T * T / 2, x(1) + x(2) * T, x(2)) + w;
  }
  return out;
}

// At one speed throughout, from s = 0.
std::vector<Truth> constantSpeedTruth(int frames, double v) {
  std::vector<Truth> out;
  for (int i = 0; i < frames; ++i)
    out.push_back(
        {static_cast<std::int64_t>(1'000'000'000LL + i * 16'666'667LL), v * i * kDt, v, 0.0});
  return out;
}

// Accelerate, cruise, brake to a stop, stand, start again: jerk-limited, as a driver does.
std::vector<Truth> timetableTruth(int frames) {
  std::vector<Truth> out;
  double s = 0, v = 0, a = 0;
  for (int i = 0; i < frames; ++i) {
    const double t = i * kDt;
    out.push_back({static_cast<std::int64_t>(1'000'000'000LL + i * 16'666'667LL), s, v, a});
    double a_target = 0;
    if (t < 2)
      a_target = 0;
    else if (t < 12)
      a_target = 0.6;
    else if (t < 16)
      a_target = 0;
    else if (v > 0)
      a_target = -0.8;
    if (t > 35) a_target = 0.5;
    const double jmax = 0.5;
    const double j = std::clamp((a_target - a) / kDt, -jmax, jmax);
    a += j * kDt;
    v += a * kDt;
    if (v < 0 && t < 35) v = 0, a = 0;
    s += v * kDt;
  }
  return out;
}

struct CorrelatorModel {
  double sigma_shift = 3e-4;  // m, independent per frame
  double bias_sigma = 3e-4;   // m, shared by the frames of one keyframe
  double scale_error = 0.0;   // it reads (1 + k) * true
  double keyframe_length = 4.0;
};

// The correlator's view of the truth: shifts since a keyframe cut every keyframe_length
// metres (or after 30 frames at rest), with independent noise per frame.
std::vector<CorrelatorObservation> observe(const std::vector<Truth>& truth,
                                           const CorrelatorModel& m, std::mt19937_64& rng) {
  std::normal_distribution<double> n01(0.0, 1.0);
  std::vector<CorrelatorObservation> out;
  std::int64_t kf = 0;
  double s_kf = truth[0].s;
  double bias = m.bias_sigma * n01(rng);
  int still = 0;
  bool standstill = false;
  for (std::size_t i = 0; i < truth.size(); ++i) {
    CorrelatorObservation o;
    o.frame = static_cast<std::int64_t>(i);
    o.t_ns = truth[i].t_ns;
    if (i > 0) {
      o.has_shift = true;
      o.shift_m = (1.0 + m.scale_error) * (truth[i].s - s_kf) + bias + m.sigma_shift * n01(rng);
      o.var_shift = m.sigma_shift * m.sigma_shift;
      o.shift_keyframe = kf;
    } else {
      o.shift_keyframe = 0;
    }
    const bool at_rest = std::abs(truth[i].v) < 1e-4;
    still = at_rest ? still + 1 : 0;
    const bool was = standstill;
    standstill = still >= 15;
    o.standstill = standstill;
    o.motion_start = was && !standstill;
    if (std::abs(truth[i].s - s_kf) > m.keyframe_length) {
      kf = o.frame;
      s_kf = truth[i].s;
      bias = m.bias_sigma * n01(rng);
    }
    o.keyframe = kf;
    out.push_back(o);
  }
  return out;
}

FusionParams testParams() {
  FusionParams p;
  p.distance_scale_sigma = 1e-4;
  p.shift_bias_sigma = CorrelatorModel{}.bias_sigma;
  return p;
}

NavigationFusion makeFusion(const FusionParams& p) {
  auto f = NavigationFusion::create(p);
  EXPECT_TRUE(f.has_value());
  return std::move(*f);
}

double nees2(const FusedEstimate& e, double s_true, double v_true) {
  const double ds = e.s_m - s_true, dv = e.v_mps - v_true;
  const double det = e.var_s * e.var_v - e.cov_sv * e.cov_sv;
  return (e.var_v * ds * ds - 2 * e.cov_sv * ds * dv + e.var_s * dv * dv) / det;
}

TEST(Fusion, MonteCarloNeesOfPositionAndSpeedIsInsideItsChiSquareBounds) {
  const int runs = 200, frames = 1800;
  const FusionParams p = testParams();
  std::vector<double> sum(frames, 0.0);
  int outside_bounds = 0, samples = 0;
  for (int r = 0; r < runs; ++r) {
    std::mt19937_64 rng(1000 + r);
    const auto truth = whiteJerkTruth(rng, frames, 20.0, p.jerk_psd);
    CorrelatorModel m;
    // The scale error is one draw per run and dominates the position error of every frame of
    // it: stratified draws (normal quantiles) keep 200 runs from testing the luck of the draw.
    m.scale_error = p.distance_scale_sigma *
                    boost::math::quantile(boost::math::normal(), (r + 0.5) / runs) *
                    (r % 2 ? 1.0 : -1.0);
    const auto obs = observe(truth, m, rng);
    NavigationFusion f = makeFusion(p);
    for (int i = 0; i < frames; ++i) {
      const FusedEstimate e = f.process(obs[static_cast<std::size_t>(i)]);
      if (i < 3) continue;
      sum[static_cast<std::size_t>(i)] += nees2(e, truth[i].s, truth[i].v);
      ++samples;
      if (truth[i].s < e.s_lower_m || truth[i].s > e.s_upper_m || truth[i].v < e.v_lower_mps ||
          truth[i].v > e.v_upper_mps)
        ++outside_bounds;
    }
  }
  // The run-averaged NEES of a consistent filter is chi-square with 2 * runs dof, over runs.
  const boost::math::chi_squared chi(2.0 * runs);
  const double lo = boost::math::quantile(chi, 0.025) / runs;
  const double hi = boost::math::quantile(chi, 0.975) / runs;
  int inside = 0;
  double mean = 0;
  for (int i = 3; i < frames; ++i) {
    const double a = sum[static_cast<std::size_t>(i)] / runs;
    mean += a;
    if (a >= lo && a <= hi) ++inside;
  }
  mean /= frames - 3;
  const double fraction = static_cast<double>(inside) / (frames - 3);
  RecordProperty("nees_mean", std::to_string(mean));
  EXPECT_GT(fraction, 0.90) << "run-averaged NEES inside [" << lo << ", " << hi << "] for only "
                            << fraction << " of frames; mean " << mean;
  EXPECT_NEAR(mean, 2.0, 0.4);
  EXPECT_LE(static_cast<double>(outside_bounds) / samples, 1e-3);
}

TEST(Fusion, SpeedFromKeyframeShiftsIsNotOverconfidentNorFarTooCautious) {
  // A filter that integrated per-frame speeds as independent would call the position far less
  // certain than it is; one that ignored the scale error far more. Check the middle.
  const FusionParams p = testParams();
  std::mt19937_64 rng(7);
  const auto truth = whiteJerkTruth(rng, 3600, 25.0, p.jerk_psd);
  CorrelatorModel m;
  m.scale_error = p.distance_scale_sigma;  // a one-sigma scale error
  const auto obs = observe(truth, m, rng);
  NavigationFusion f = makeFusion(p);
  FusedEstimate e;
  for (const auto& o : obs) e = f.process(o);
  const double err = e.s_m - truth.back().s;
  const double sigma = std::sqrt(e.var_s);
  EXPECT_GT(std::abs(err) / sigma, 0.3);
  EXPECT_LT(std::abs(err) / sigma, 3.0);
}

TEST(Fusion, TimetableRunStopsStandsStillAndStartsWithDirectionKept) {
  const FusionParams p = testParams();
  std::mt19937_64 rng(3);
  const auto truth = timetableTruth(60 * 45);
  const auto obs = observe(truth, CorrelatorModel{}, rng);
  NavigationFusion f = makeFusion(p);
  bool saw_standstill = false, saw_start = false;
  double max_speed_err_at_rest = 0;
  int rest_run = 0;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    const FusedEstimate e = f.process(obs[i]);
    ASSERT_TRUE(std::isfinite(e.s_m));
    if (i > 3) {
      EXPECT_LE(e.s_lower_m, truth[i].s) << i;
      EXPECT_GE(e.s_upper_m, truth[i].s) << i;
    }
    rest_run = e.standstill ? rest_run + 1 : 0;
    if (e.standstill) {
      saw_standstill = true;
      // Zero-velocity updates reach back over their lag (15 frames): the live speed at rest is
      // what the shifts say since then, small and inside its own uncertainty.
      if (rest_run > 20) {
        max_speed_err_at_rest = std::max(max_speed_err_at_rest, std::abs(e.v_mps));
        EXPECT_LT(std::abs(e.v_mps), 4.0 * std::sqrt(e.var_v)) << i;
      }
      if (truth[i].t_ns > 20'000'000'000LL) {
        EXPECT_EQ(e.direction, Direction::forward) << "kept through the stop";
        EXPECT_TRUE(e.valid);
      }
    }
    if (e.motion_start) saw_start = true;
  }
  EXPECT_TRUE(saw_standstill);
  EXPECT_TRUE(saw_start);
  EXPECT_LT(max_speed_err_at_rest, 0.02);
  EXPECT_GT(f.counters().standstill_accepted, 300);
  EXPECT_EQ(f.counters().standstill_rejected, 0);
  EXPECT_EQ(f.counters().shifts_rejected, 0);
}

struct FixRun {
  std::vector<FusedEstimate> out;
  FusionCounters counters;
};

// Runs the timetable with fixes; each fix is handed to the fusion `arrival_frames` frames after
// its capture.
FixRun runWithFixes(const FusionParams& p, const std::vector<PositionFix>& fixes,
                    int arrival_frames, int frames = 60 * 40) {
  std::mt19937_64 rng(11);
  const auto truth = timetableTruth(frames);
  const auto obs = observe(truth, CorrelatorModel{}, rng);
  NavigationFusion f = makeFusion(p);
  FixRun run;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    for (const auto& fix : fixes) {
      const auto due = fix.t_ns + static_cast<std::int64_t>(arrival_frames) * 16'666'667LL;
      if (due <= obs[i].t_ns && (i == 0 || due > obs[i - 1].t_ns)) f.addFix(fix);
    }
    run.out.push_back(f.process(obs[i]));
  }
  run.counters = f.counters();
  return run;
}

std::vector<PositionFix> fixesFromTruth(double offset, std::vector<double> errors) {
  const auto truth = timetableTruth(60 * 40);
  std::vector<PositionFix> fixes;
  const int frames[] = {400, 700, 1000, 1300, 1600, 1900};
  for (std::size_t k = 0; k < errors.size(); ++k) {
    const auto& t = truth[static_cast<std::size_t>(frames[k])];
    // Captured between two track frames.
    fixes.push_back({t.t_ns + 5'000'000, offset + t.s + t.v * 0.005 + errors[k], 0.01,
                     static_cast<std::int32_t>(k)});
  }
  return fixes;
}

TEST(Fusion, TagFixesMakeTheChainageAbsoluteAtTheirCaptureTime) {
  FusionParams p = testParams();
  const double offset = 12345.0;
  const auto run = runWithFixes(p, fixesFromTruth(offset, {0.05, -0.08, 0.02, 0.1}), 2);
  const auto truth = timetableTruth(60 * 40);
  EXPECT_EQ(run.counters.fixes_rejected, 0);
  EXPECT_EQ(run.counters.fixes_accepted, 3) << "the first starts the offset, the rest update";
  EXPECT_FALSE(run.out[600].chainage_absolute) << "one fix alone is not trusted";
  const FusedEstimate& last = run.out.back();
  EXPECT_TRUE(last.chainage_absolute);
  EXPECT_NEAR(last.s_m, offset + truth.back().s, 4.0 * std::sqrt(last.var_s));
  EXPECT_LT(std::sqrt(last.var_s), 0.1);
  EXPECT_TRUE(last.valid);
}

TEST(Fusion, DelayedFixGivesTheSameResultWhateverItsArrivalWithinTheLag) {
  FusionParams p = testParams();
  p.tag_lag_frames = 6;
  const auto fixes = fixesFromTruth(500.0, {0.05, -0.08, 0.02});
  const auto early = runWithFixes(p, fixes, 1);
  const auto late = runWithFixes(p, fixes, 6);
  ASSERT_EQ(early.out.size(), late.out.size());
  for (std::size_t i = 0; i < early.out.size(); ++i) {
    ASSERT_EQ(std::memcmp(&early.out[i].s_m, &late.out[i].s_m, sizeof(double)), 0) << i;
    ASSERT_EQ(std::memcmp(&early.out[i].var_s, &late.out[i].var_s, sizeof(double)), 0) << i;
  }
  EXPECT_EQ(late.counters.fixes_late, 0);
  // Lag 0: applied when the next frame arrives; after the lag both agree to rounding.
  p.tag_lag_frames = 0;
  const auto instant = runWithFixes(p, fixes, 0);
  EXPECT_NEAR(instant.out.back().s_m, early.out.back().s_m, 1e-9);
  // Past the lag a fix is still applied (late, counted) while its frame is in the history.
  p.tag_lag_frames = 6;
  const auto too_late = runWithFixes(p, fixes, 7);
  EXPECT_EQ(too_late.counters.fixes_late, 3);
  const auto lost = runWithFixes(p, fixes, 20);
  EXPECT_EQ(lost.counters.fixes_dropped, 3);
  EXPECT_FALSE(lost.out.back().chainage_absolute);
}

TEST(Fusion, OutlierFixFiftyMetresAwayIsGatedAndReported) {
  const FusionParams p = testParams();
  const auto run = runWithFixes(p, fixesFromTruth(0.0, {0.05, -0.08, 50.0, 0.02}), 2);
  EXPECT_EQ(run.counters.fixes_rejected, 1);
  EXPECT_EQ(run.counters.fixes_accepted, 2);
  const auto truth = timetableTruth(60 * 40);
  bool flagged = false;
  for (std::size_t i = 1000; i < 1300; ++i) {
    flagged |= run.out[i].fix_rejected;
    EXPECT_NEAR(run.out[i].s_m, truth[i].s, 0.5) << "the outlier must not pull the position";
  }
  EXPECT_TRUE(flagged);
  EXPECT_FALSE(run.out.back().fix_rejected) << "cleared by the next good fix";
  // Two wrong fixes in a row: the map and the odometry disagree; not valid.
  const auto two = runWithFixes(p, fixesFromTruth(0.0, {0.05, -0.08, 50.0, -40.0}), 2);
  EXPECT_EQ(two.counters.fixes_rejected, 2);
  EXPECT_FALSE(two.out.back().valid);
}

TEST(Fusion, OutlierSecondFixIsFoundWhenTheThirdAgreesWithTheFirst) {
  const FusionParams p = testParams();
  const auto run = runWithFixes(p, fixesFromTruth(300.0, {0.05, 50.0, -0.08, 0.02}), 2);
  const auto truth = timetableTruth(60 * 40);
  EXPECT_EQ(run.counters.fixes_rejected, 1);
  EXPECT_EQ(run.counters.fixes_accepted, 2);
  EXPECT_FALSE(run.out[900].chainage_absolute);
  EXPECT_TRUE(run.out[1100].chainage_absolute);
  EXPECT_NEAR(run.out.back().s_m, 300.0 + truth.back().s, 0.3);
}

TEST(Fusion, WrongFirstFixIsNotTrustedUntilAnotherAgrees) {
  const FusionParams p = testParams();
  const auto run = runWithFixes(p, fixesFromTruth(0.0, {50.0, 0.05, -0.08}), 2);
  const auto truth = timetableTruth(60 * 40);
  EXPECT_EQ(run.counters.fixes_rejected, 1);
  EXPECT_FALSE(run.out[800].chainage_absolute);
  EXPECT_TRUE(run.out.back().chainage_absolute);
  EXPECT_NEAR(run.out.back().s_m, truth.back().s, 0.3);
}

TEST(Fusion, StuckCorrelatorIsRejectedThenDegradedThenNotValid) {
  const FusionParams p = testParams();
  std::mt19937_64 rng(5);
  const auto truth = whiteJerkTruth(rng, 600, 20.0, p.jerk_psd);
  auto obs = observe(truth, CorrelatorModel{}, rng);
  // From frame 300 the correlator repeats its last answer, still claiming to be fine.
  for (std::size_t i = 300; i < obs.size(); ++i) {
    obs[i].shift_m = obs[299].shift_m;
    obs[i].shift_keyframe = obs[299].keyframe;
    obs[i].keyframe = obs[299].keyframe;
  }
  NavigationFusion f = makeFusion(p);
  std::vector<FusedEstimate> out;
  for (const auto& o : obs) out.push_back(f.process(o));
  EXPECT_TRUE(out[299].valid);
  EXPECT_FALSE(out[299].correlator_rejected);
  EXPECT_TRUE(out[302].correlator_rejected);
  // Refused three frames in a row, the correlator and the motion model disagree and nothing
  // tells which is wrong (a stuck correlator, or a deceleration the model does not admit): not
  // valid from then on, though a silent correlator is dead-reckoned for max_dead_reckoning_s
  // (SilentCorrelatorMarksTheOutputMissingThenNotValid). Even where the widening prediction
  // meets the frozen answer again and accepts it once.
  EXPECT_TRUE(out[301].valid);
  for (std::size_t i = 302; i < out.size(); ++i) ASSERT_FALSE(out[i].valid) << i;
  EXPECT_GT(f.counters().shifts_rejected, 250);
  // Dead reckoning kept the truth inside the bounds while it lasted.
  for (std::size_t i = 300; i < 330; ++i) {
    EXPECT_LE(out[i].s_lower_m, truth[i].s);
    EXPECT_GE(out[i].s_upper_m, truth[i].s);
  }
}

TEST(Fusion, SilentCorrelatorMarksTheOutputMissingThenNotValid) {
  const FusionParams p = testParams();
  std::mt19937_64 rng(6);
  const auto truth = whiteJerkTruth(rng, 400, 15.0, p.jerk_psd);
  auto obs = observe(truth, CorrelatorModel{}, rng);
  for (std::size_t i = 200; i < obs.size(); ++i) obs[i].has_shift = false;
  NavigationFusion f = makeFusion(p);
  std::vector<FusedEstimate> out;
  for (const auto& o : obs) out.push_back(f.process(o));
  EXPECT_FALSE(out[201].correlator_missing);
  EXPECT_TRUE(out[202].correlator_missing);
  EXPECT_TRUE(out[225].valid);
  EXPECT_FALSE(out[235].valid);
  EXPECT_TRUE(out[235].dead_reckoning_too_long);
}

TEST(Fusion, TimeGoingBackwardsIsCountedAndNotValid) {
  NavigationFusion f = makeFusion(testParams());
  std::mt19937_64 rng(8);
  const auto truth = whiteJerkTruth(rng, 10, 10.0, 0.5);
  const auto obs = observe(truth, CorrelatorModel{}, rng);
  for (std::size_t i = 0; i < 6; ++i) f.process(obs[i]);
  const FusedEstimate e = f.process(obs[3]);
  EXPECT_FALSE(e.valid);
  EXPECT_EQ(f.counters().time_not_increasing, 1);
  EXPECT_TRUE(f.process(obs[6]).valid);
}

TEST(Fusion, BadFixesAndParamsAreRefused) {
  FusionParams p = testParams();
  NavigationFusion f = makeFusion(p);
  EXPECT_FALSE(f.addFix({0, std::nan(""), 0.01, 1}));
  EXPECT_FALSE(f.addFix({0, 10.0, 0.0, 1}));
  EXPECT_FALSE(f.addFix({0, 10.0, -1.0, 1}));
  EXPECT_EQ(f.counters().fixes_dropped, 3);
  p.gate_probability = 1.0;
  const auto bad = NavigationFusion::create(p);
  ASSERT_FALSE(bad.has_value());
  EXPECT_NE(bad.error().message.find("fusion.gate_probability"), std::string::npos);
}

TEST(Fusion, BoundsStayWellInsideTheEtcsEnvelopeBetweenFixes) {
  // 10 minutes at 30 m/s without a fix: 18 km.
  FusionParams p = testParams();
  std::mt19937_64 rng(9);
  const auto truth = whiteJerkTruth(rng, 36000, 30.0, 0.05);
  const auto obs = observe(truth, CorrelatorModel{}, rng);
  NavigationFusion f = makeFusion(p);
  double worst = 0;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    const FusedEstimate e = f.process(obs[i]);
    const double envelope = 5.0 + 0.05 * std::abs(truth[i].s);
    worst = std::max(worst, (e.s_upper_m - e.s_m) / envelope);
  }
  EXPECT_LT(worst, 0.05) << "bound half-width / ETCS envelope";
}

// A curve entered over a transition (clothoid): the curvature grows linearly with distance, so
// the yaw rate is a ramp. The rails give the curvature at the vehicle and its rate, with noise
// as large as the fit reports; the yaw rate must follow the ramp without lag.
TEST(Fusion, YawRateFollowsATransitionCurveWithoutLag) {
  constexpr double v = 27.78;  // 100 km/h
  constexpr double radius = 800.0, transition = 80.0, entry = 60.0;
  constexpr double sigma_kappa = 3e-5, sigma_rate = 3e-6;
  auto kappaAt = [&](double s) { return std::clamp((s - entry) / transition, 0.0, 1.0) / radius; };
  auto rateAt = [&](double s) {
    return s > entry && s < entry + transition ? 1.0 / (radius * transition) : 0.0;
  };
  const int frames = static_cast<int>((entry + transition + 80.0) / v / kDt);
  const std::vector<Truth> truth = constantSpeedTruth(frames, v);
  std::mt19937_64 rng(21);
  std::normal_distribution<double> n01(0.0, 1.0);
  auto obs = observe(truth, CorrelatorModel{}, rng);
  NavigationFusion f = makeFusion(testParams());
  double heading = 0.0;
  double sum_ramp = 0.0, sum_accel = 0.0, ss_all = 0.0, worst_z = 0.0;
  int ramp = 0, all = 0, inside3 = 0;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    const double s = truth[i].s;
    obs[i].has_curvature = true;
    obs[i].curvature_1pm = kappaAt(s) + sigma_kappa * n01(rng);
    obs[i].curvature_var = sigma_kappa * sigma_kappa;
    obs[i].curvature_rate_1pm2 = rateAt(s) + sigma_rate * n01(rng);
    obs[i].curvature_rate_var = sigma_rate * sigma_rate;
    const FusedEstimate e = f.process(obs[i]);
    if (i > 0) heading += 0.5 * (kappaAt(s) + kappaAt(truth[i - 1].s)) * v * kDt;
    if (!e.valid || s < 20.0) continue;
    const double err = e.yaw_rate_rps - kappaAt(s) * v;
    const double z = std::abs(err) / std::sqrt(e.var_yaw_rate);
    ++all;
    ss_all += err * err;
    inside3 += z <= 3.0;
    worst_z = std::max(worst_z, z);
    if (s > entry + 10.0 && s < entry + transition) {
      ++ramp;
      sum_ramp += err;
      sum_accel += f.filter().x()(kYawAccel);
    }
  }
  ASSERT_GT(ramp, 100);
  const double deg = 180.0 / M_PI;
  // A random-walk yaw rate lagged the ramp (0.69 deg/s^2 here) by 0.1 deg/s on bench_sfm's
  // curve; what is left is the rails' noise (0.017 deg/s rms with this noise).
  EXPECT_LT(std::abs(sum_ramp / ramp) * deg, 0.03) << "mean yaw-rate error in the ramp, deg/s";
  EXPECT_NEAR(sum_accel / ramp, v * v / (radius * transition), 0.1 * v * v / (radius * transition))
      << "mean yaw acceleration in the ramp, rad/s^2";
  EXPECT_LT(std::sqrt(ss_all / all) * deg, 0.03) << "rms yaw-rate error, deg/s";
  EXPECT_GE(static_cast<double>(inside3) / all, 0.97) << "worst |error| / sigma " << worst_z;
  EXPECT_LT(std::abs(f.filter().x()(kHeading) - heading) * deg, 0.03) << "heading, deg";
}

// The rails' error belongs to the stretch of track the camera sees, not to the frame: a slow
// train measures the same error over many frames. Its yaw rate must stay within its sigma, not
// be made certain by averaging one error over and over.
TEST(Fusion, SlowTrainDoesNotAverageTheSameRailErrorManyTimes) {
  constexpr double v = 3.0;  // m/s: 5 cm per frame at 60 Hz
  constexpr double sigma_kappa = 5e-5, stretch = 0.6;
  // And the fit's own bias, one sigma of the filter's prior for it (kCurvatureBias): with no SfM
  // here nothing tells it, so the yaw rate's sigma must hold it.
  constexpr double kRailBias = 3e-4;
  constexpr int frames = 60 * 40;
  const std::vector<Truth> truth = constantSpeedTruth(frames, v);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n01(0.0, 1.0);
  auto obs = observe(truth, CorrelatorModel{}, rng);
  NavigationFusion f = makeFusion(testParams());
  long block = -1;
  double error = 0.0;
  int counted = 0, inside3 = 0;
  double ss = 0.0, sum_sd = 0.0, sum_z2 = 0.0;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    const auto b = static_cast<long>(truth[i].s / stretch);
    if (b != block) {  // a new stretch of track: a new error of the fit
      block = b;
      error = sigma_kappa * n01(rng);
    }
    obs[i].has_curvature = true;
    obs[i].curvature_1pm = kRailBias + error + 0.1 * sigma_kappa * n01(rng);
    obs[i].curvature_var = sigma_kappa * sigma_kappa;
    obs[i].curvature_rate_1pm2 = 0.0;
    obs[i].curvature_rate_var = 1e-12;
    const FusedEstimate e = f.process(obs[i]);
    if (!e.valid || truth[i].s < 10.0) continue;
    const double sd = std::sqrt(e.var_yaw_rate);
    ++counted;
    inside3 += std::abs(e.yaw_rate_rps) <= 3.0 * sd;
    sum_z2 += e.yaw_rate_rps * e.yaw_rate_rps / (sd * sd);
    ss += e.yaw_rate_rps * e.yaw_rate_rps;
    sum_sd += sd;
  }
  ASSERT_GT(counted, 1500);
  EXPECT_GE(static_cast<double>(inside3) / counted, 0.97);
  EXPECT_LT(sum_z2 / counted, 1.5) << "mean squared error / variance (honest: 1)";
  // Honest, not merely wide: the sigma stays within a factor of the error.
  EXPECT_LT(sum_sd / counted, 3.0 * std::sqrt(ss / counted));
}

TEST(Fusion, IdenticalInputsGiveBitIdenticalOutputs) {
  const FusionParams p = testParams();
  const auto fixes = fixesFromTruth(100.0, {0.05, -0.08, 50.0, 0.02});
  const auto a = runWithFixes(p, fixes, 3);
  const auto b = runWithFixes(p, fixes, 3);
  ASSERT_EQ(a.out.size(), b.out.size());
  for (std::size_t i = 0; i < a.out.size(); ++i) {
    ASSERT_EQ(std::memcmp(&a.out[i].s_m, &b.out[i].s_m, sizeof(double)), 0);
    ASSERT_EQ(std::memcmp(&a.out[i].var_v, &b.out[i].var_v, sizeof(double)), 0);
    ASSERT_EQ(a.out[i].valid, b.out[i].valid);
  }
}

// A scale prior as scalePriorFromConfig() builds it: a part shared by the constructions (sigma
// `shared`) and the ballasted bed's own depth (`ballasted`).
ScaleState ballastedPrior(double shared, double ballasted) {
  ScaleState prior;
  prior.covariance.setConstant(shared * shared);
  prior.covariance(1, 1) += ballasted * ballasted;
  return prior;
}

// A bed deeper than the configured depth: the correlator reads 1.5 % long on ballasted track,
// 1.6 sigma of the error budget's ballasted scale. The bounds must hold it before any fix, the
// fixes must be accepted (not refused as the old 1e-4 prior refused them), and they must teach
// the ballasted scale, and the shared part to the flush scale, which was never run on.
TEST(Fusion, BedDepthErrorIsInsideTheBoundsAndFixesCalibrateItsConstruction) {
  FusionParams p = testParams();
  const double shared = 2.0e-3, ballasted = 8.9e-3;
  auto made = NavigationFusion::create(p, ballastedPrior(shared, ballasted));
  ASSERT_TRUE(made.has_value());
  NavigationFusion f = std::move(*made);
  std::mt19937_64 rng(5);
  const auto truth = timetableTruth(60 * 40);
  CorrelatorModel m;
  m.scale_error = 0.015;
  auto obs = observe(truth, m, rng);
  for (auto& o : obs) o.construction = 1;
  const auto fixes = fixesFromTruth(0.0, {0.01, -0.01, 0.005, -0.005});
  int outside = 0, valid = 0;
  std::vector<FusedEstimate> out;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    for (const auto& fix : fixes) {
      const auto due = fix.t_ns + 2 * 16'666'667LL;
      if (due <= obs[i].t_ns && (i == 0 || due > obs[i - 1].t_ns)) f.addFix(fix);
    }
    out.push_back(f.process(obs[i]));
    const FusedEstimate& e = out.back();
    if (!e.valid) continue;
    ++valid;
    const double s_true = e.chainage_absolute ? truth[i].s : truth[i].s - truth[0].s;
    if (s_true < e.s_lower_m || s_true > e.s_upper_m) ++outside;
  }
  EXPECT_GT(valid, 2000);
  EXPECT_EQ(outside, 0) << "the truth left the bounds";
  EXPECT_EQ(f.counters().fixes_rejected, 0);
  EXPECT_EQ(f.counters().fixes_accepted, 3);
  const ScaleState learned = f.scaleState();
  EXPECT_NEAR(learned.mean[1], 0.015, 3.0 * std::sqrt(learned.covariance(1, 1)));
  EXPECT_LT(std::sqrt(learned.covariance(1, 1)), 0.25 * ballasted) << "the fixes taught it";
  EXPECT_GT(learned.mean[1], 0.005) << "moved well toward the truth from 0";
  EXPECT_LT(std::sqrt(learned.covariance(0, 0)), shared * 1.0001);
  EXPECT_GT(std::sqrt(learned.covariance(0, 0)), 0.5 * shared)
      << "flush keeps its own part: it was never run on";
  EXPECT_EQ(out.back().construction, 1);
  EXPECT_NEAR(out.back().scale_error, learned.mean[1], 1e-15);
}

// Without a fix nothing tells the scale: the fused distance must be what the correlator read,
// not pulled off it by the scale's prior. (A filter that put the scale into every shift drifted
// 1.7 % below the correlator over 330 m on the simulator's 3-D bed.) The bounds widen with the
// scale's prior to hold the truth.
TEST(Fusion, WithoutFixesTheDistanceIsTheCorrelatorsReadingAndTheBoundsHoldTheScale) {
  auto made = NavigationFusion::create(testParams(), ballastedPrior(1.1e-2, 8.9e-3));
  ASSERT_TRUE(made.has_value());
  NavigationFusion f = std::move(*made);
  std::mt19937_64 rng(11);
  const auto truth = timetableTruth(60 * 40);
  CorrelatorModel m;
  m.scale_error = 0.011;
  m.sigma_shift = 9e-4;  // three times worse than it says, as on the 3-D bed
  auto obs = observe(truth, m, rng);
  for (auto& o : obs) o.construction = 1;
  int outside = 0;
  FusedEstimate e;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    obs[i].var_shift = 3e-4 * 3e-4;
    e = f.process(obs[i]);
    // Once moving: at rest, before the noise is learnt, a correlator three times worse than it
    // says leaves the truth a fraction of a millimetre outside; that is not what this is about.
    const double s_true = truth[i].s - truth[0].s;
    if (e.valid && s_true > 1.0 && (s_true < e.s_lower_m || s_true > e.s_upper_m)) ++outside;
  }
  const double travelled = truth.back().s - truth.front().s;
  ASSERT_GT(travelled, 80.0);
  EXPECT_NEAR(e.s_m / travelled, 1.011, 1e-3) << "the correlator read 1.1 % long";
  EXPECT_EQ(outside, 0);
  EXPECT_EQ(e.scale_error, 0.0);
}

TEST(Fusion, ScalePriorThatIsNotACovarianceIsRefused) {
  ScaleState bad;
  bad.covariance = Eigen::Matrix3d::Identity();
  bad.covariance(0, 0) = -1e-6;
  EXPECT_FALSE(NavigationFusion::create(testParams(), bad).has_value());
  ScaleState nan;
  nan.mean[2] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(NavigationFusion::create(testParams(), nan).has_value());
}
}  // namespace
}  // namespace trainmouse::fusion
