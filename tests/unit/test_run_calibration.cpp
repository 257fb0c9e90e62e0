// trainmouse calibrate RUN.csv: the scale from a run's CSV and surveyed fixes.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include "app/run_calibration.hpp"
#include "core/config.hpp"

namespace trainmouse::app {
namespace {

class Scratch {
 public:
  Scratch() {
    dir_ = std::filesystem::temp_directory_path() /
           ("tm-runcal-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  ~Scratch() { std::filesystem::remove_all(dir_); }
  std::filesystem::path write(const std::string& name, const std::string& text) const {
    const auto p = dir_ / name;
    std::ofstream(p) << text;
    return p;
  }

 private:
  std::filesystem::path dir_;
};

const char* kHeader = "t_ns,s_m,v_mps,construction,chainage_absolute,scale_error\n";

// 60 s at 20 m/s: ballasted, then 200 m of flush track, then ballasted; the unit reads the
// ballasted distance 1.2 % long and the flush one 0.3 % long.
std::string runCsv(double k_ballasted, double k_flush) {
  std::string t = kHeader;
  double s_read = 0.0;
  for (int i = 0; i <= 600; ++i) {
    const double s_true = 20.0 * 0.1 * i;
    const bool flush = s_true > 400.0 && s_true <= 600.0;
    if (i > 0) s_read += 2.0 * (1.0 + (flush ? k_flush : k_ballasted));
    t += std::to_string(1'000'000'000LL + 100'000'000LL * i) + "," + std::to_string(s_read) +
         ",20," + (flush ? "flush" : "ballasted") + ",0,0\n";
  }
  return t;
}

std::vector<fusion::PositionFix> fixesAt(std::initializer_list<double> s_true, double sigma) {
  std::vector<fusion::PositionFix> f;
  for (const double s : s_true) {
    fusion::PositionFix x;
    x.t_ns = 1'000'000'000LL + static_cast<std::int64_t>(std::llround(s / 2.0)) * 100'000'000LL;
    x.s_m = 5000.0 + s;  // route chainage
    x.var_s = sigma * sigma;
    f.push_back(x);
  }
  return f;
}

TEST(RunCalibration, RecoversTheScaleOfEachConstructionItRanOn) {
  Scratch dir;
  const auto csv = dir.write("run.csv", runCsv(0.012, 0.003));
  auto run = readRunDistances(csv);
  ASSERT_TRUE(run) << run.error().message;
  const Config config{};  // the built-in defaults: the error budget of docs/error-budget.md
  auto cal = calibrateFromReadDistances(config, *run, fixesAt({20, 380, 620, 1100}, 0.01));
  ASSERT_TRUE(cal) << cal.error().message;
  EXPECT_NEAR(cal->scale_error[1], 0.012, 3.0 * std::sqrt(cal->covariance(1, 1)));
  EXPECT_NEAR(cal->scale_error[0], 0.003, 3.0 * std::sqrt(cal->covariance(0, 0)));
  EXPECT_LT(std::sqrt(cal->covariance(1, 1)), 1e-4);
  EXPECT_LT(std::sqrt(cal->covariance(0, 0)), 2e-4);
  // Slab was never run on: it keeps its prior, less what the shared terms taught it.
  EXPECT_GT(std::sqrt(cal->covariance(2, 2)), 5e-3);
  EXPECT_EQ(cal->fixes, 4);
  EXPECT_NEAR(cal->distance_m, 1080.0 * 1.0 + 0.012 * 880 + 0.003 * 200, 0.5);
}

TEST(RunCalibration, RefusesWhatCannotTellTheScale) {
  Scratch dir;
  const Config config{};  // the built-in defaults: the error budget of docs/error-budget.md
  auto run = readRunDistances(dir.write("run.csv", runCsv(0.01, 0.0)));
  ASSERT_TRUE(run);
  auto one = calibrateFromReadDistances(config, *run, fixesAt({100}, 0.01));
  ASSERT_FALSE(one);
  EXPECT_NE(one.error().message.find("two or more fixes"), std::string::npos);
  auto outside = calibrateFromReadDistances(config, *run, fixesAt({100, 5000}, 0.01));
  ASSERT_FALSE(outside);
  EXPECT_NE(outside.error().message.find("outside the run"), std::string::npos);
}

TEST(RunCalibration, BadRunFilesNameTheLineAndColumn) {
  Scratch dir;
  struct Case {
    std::string text, expect;
  };
  const std::vector<Case> cases{
      {"t_ns,s_m\n1,0\n2,1\n", ":1: the header must name"},
      {std::string(kHeader) + "1000,0,20,ballasted,0,0\n1000,1,20,ballasted,0,0\n",
       ":3: t_ns: not increasing"},
      {std::string(kHeader) + "1000,0,20,ballasted,0,0\n2000,nan,20,ballasted,0,0\n",
       ":3: s_m: expected a finite number"},
      {std::string(kHeader) + "1000,0,20,gravel,0,0\n2000,1,20,ballasted,0,0\n",
       ":2: construction: expected flush, ballasted or slab"},
      {std::string(kHeader) + "1000,0,20,ballasted,0,0\n2000,1,20,ballasted,1,0\n",
       ":3: the run used fixes or a scale calibration"},
      {std::string(kHeader) + "1000,0,20,ballasted,0,0\n2000,1,20,ballasted,0,0.004\n",
       ":3: the run used fixes or a scale calibration"},
      {std::string(kHeader) + "1000,0,20,ballasted,0,0\n2000,1,20\n", ":3: expected 6 columns"},
      {std::string(kHeader) + "x,0,20,ballasted,0,0\n", ":2: t_ns: expected a non-negative"},
      {std::string(kHeader) + "1000,0,20,ballasted,0,0\n", "fewer than two rows"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const auto p = dir.write("bad" + std::to_string(i) + ".csv", cases[i].text);
    auto r = readRunDistances(p);
    ASSERT_FALSE(r) << i;
    EXPECT_NE(r.error().message.find(p.string()), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(cases[i].expect), std::string::npos) << r.error().message;
  }
  EXPECT_FALSE(readRunDistances(dir.write("x", "") / "missing"));
}

}  // namespace
}  // namespace trainmouse::app
