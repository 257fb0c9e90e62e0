// Simulated passes at 40 and 140 km/h: the tag camera's rendered frames (drivers/camera/sim,
// exact ground truth) through the product's localiser (src/tags). Every tag in range is
// detected; the chainage error by range; the reported variance against the errors.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "camera/sim/tag_camera.hpp"
#include "core/config.hpp"
#include "tags/tag_localiser.hpp"

using namespace trainmouse;

namespace {

struct PassResult {
  int in_view = 0, detected = 0, fixes = 0;
  int near_n = 0;        // fixes 5..20 m ahead
  double near_sum2 = 0;  // their squared errors
  double nees_sum = 0;   // sum of err^2 / var over all fixes
  int within_3sigma = 0;
};

PassResult pass(double speed_kmh, int frames, int step) {
  auto cfg = loadConfig(TRAINMOUSE_SOURCE_DIR "/config/trainmouse.yaml");
  if (!cfg) {
    ADD_FAILURE() << cfg.error().message;
    return {};
  }
  Config c = *cfg;
  c.simulator.threads = 2;
  sim::Scenario sc;
  sc.name = "tag-pass";
  sc.initial_speed_mps = speed_kmh / 3.6;
  sc.duration_s = (frames * step + 2) / c.tags.rate_hz;
  sc.drop_probability = 0.0;
  sim::TagCameraOptions opt;
  // The first tag from about 60 m ahead down to 15 m over the frames.
  opt.placement.first_s_m = 15.0 + frames * step / c.tags.rate_hz * sc.initial_speed_mps;
  auto simulation = sim::TagCameraSimulation::create(c, sc, opt);
  EXPECT_TRUE(simulation.has_value()) << simulation.error().message;
  const auto& simu = **simulation;

  tags::TagDetectorParams dp;
  dp.decimate = 1.0;  // far tags need the full resolution
  auto detector = tags::TagDetector::create(dp);
  tags::TagLocaliserParams lp;
  lp.map_sigma_m = 0.0;  // the simulated survey is exact
  // The simulated frames' corner scatter (about 0.15 px rms; the config's 0.3 px floor is for
  // real cameras, and with it these fixes come out twice as cautious as they need to be).
  lp.corner_sigma_px = 0.15;
  tags::TagLocaliser loc(std::move(*detector), tags::TagMap(simu.tagMap()), simu.camera(), lp);

  PassResult r;
  cv::Mat image;
  std::printf("%5.0f km/h: ahead_m  error_m  sigma_m\n", speed_kmh);
  for (int i = 0; i < frames; ++i) {
    const std::int64_t k = simu.firstFrame() + i * step;
    simu.render(k, image);
    const double truth = simu.motion().stateAt(simu.captureTimeS(k)).along.s_m;
    auto obs = loc.locate(image, simu.captureTimeNs(k));
    EXPECT_TRUE(obs.has_value());
    for (const std::size_t t : simu.tagsInView(k)) {
      const auto& tag = simu.tagMap()[t];
      const double ahead = tag.s_m - truth;
      if (ahead > 60.0) continue;  // beyond what 0.4 m tags at this focal length promise
      ++r.in_view;
      bool found = false;
      for (const auto& o : *obs) {
        if (o.detection.id != tag.id) continue;
        found = true;
        if (!o.fix) {
          ADD_FAILURE() << "tag " << tag.id << " at " << ahead << " m: " << o.rejected;
          continue;
        }
        ++r.fixes;
        const double err = o.fix->s_m - truth;
        std::printf("           %7.2f  %+7.4f  %7.4f\n", ahead, err, std::sqrt(o.fix->var_s));
        r.nees_sum += err * err / o.fix->var_s;
        r.within_3sigma += std::abs(err) <= 3.0 * std::sqrt(o.fix->var_s) ? 1 : 0;
        if (ahead >= 5.0 && ahead <= 20.0) {
          ++r.near_n;
          r.near_sum2 += err * err;
        }
      }
      r.detected += found ? 1 : 0;
      EXPECT_TRUE(found) << "tag " << tag.id << " " << ahead << " m ahead not detected, frame "
                         << k;
    }
  }
  return r;
}

void checkPass(double speed_kmh, int frames, int step) {
  const PassResult r = pass(speed_kmh, frames, step);
  EXPECT_GT(r.in_view, 8);
  EXPECT_EQ(r.detected, r.in_view);
  ASSERT_GT(r.fixes, 0);
  const double nees = r.nees_sum / r.fixes;
  std::printf(
      "%5.0f km/h: %d/%d tags in range detected, %d fixes, mean NEES %.2f, %d within "
      "3 sigma; 5-20 m: %d fixes, rms %.4f m\n",
      speed_kmh, r.detected, r.in_view, r.fixes, nees, r.within_3sigma, r.near_n,
      r.near_n ? std::sqrt(r.near_sum2 / r.near_n) : 0.0);
  // Honest variances: neither much too small nor much too large on average.
  EXPECT_GT(nees, 0.3);
  EXPECT_LT(nees, 3.0);
  EXPECT_GE(r.within_3sigma, r.fixes * 9 / 10);
  if (r.near_n > 0) {
    EXPECT_LE(std::sqrt(r.near_sum2 / r.near_n), 0.05);
  }
}

}  // namespace

TEST(TagPass, At40KmhEveryTagInRangeIsDetectedAndTheFixesAreHonest) {
  checkPass(40.0, 14, 9);
}

TEST(TagPass, At140KmhEveryTagInRangeIsDetectedAndTheFixesAreHonest) {
  checkPass(140.0, 14, 3);
}
