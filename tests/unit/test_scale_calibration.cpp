// The unit's distance-scale calibration file (fusion/scale_calibration): exact round trip, every
// bad input refused with its file and field, atomic writes.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "fusion/scale_calibration.hpp"

namespace trainmouse::fusion {
namespace {

namespace fs = std::filesystem;

constexpr std::int64_t kWritten = 1766376000;  // 2025-12-22T04:00:00Z

class TempDir {
 public:
  TempDir() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = fs::temp_directory_path() / fmt::format("trainmouse_test_scale_calibration_{}_{}_{}",
                                                    info->test_suite_name(), info->name(),
                                                    static_cast<long>(::getpid()));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::permissions(path_, fs::perms::owner_all, fs::perm_options::add, ec);
    fs::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

std::string readText(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void writeText(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << text;
}

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.push_back(e.path().filename().string());
  std::sort(out.begin(), out.end());
  return out;
}

// A calibration whose numbers need every digit: 0.1 + 0.2, thirds, -0, a subnormal.
ScaleCalibration sample() {
  ScaleCalibration c;
  c.scale_error = {1.2e-4 + 1e-20, -3.0e-3 / 3.0, -0.0};
  c.covariance << 4e-6 / 3.0, 1e-6 * (0.1 + 0.2), 4.9406564584124654e-324,  //
      1e-6 * (0.1 + 0.2), 9e-6, -1e-7 / 7.0,                                //
      4.9406564584124654e-324, -1e-7 / 7.0, 2.5e-5;
  c.software_version = "0.1.0";
  c.written_unix_s = kWritten;
  c.camera_fingerprint = cameraFingerprint(CameraModel{});
  c.distance_m = 1234.5678901234567;
  c.fixes = 7;
  return c;
}

void expectBitIdentical(const ScaleCalibration& a, const ScaleCalibration& b) {
  for (std::size_t i = 0; i < a.scale_error.size(); ++i)
    EXPECT_EQ(std::bit_cast<std::uint64_t>(a.scale_error[i]),
              std::bit_cast<std::uint64_t>(b.scale_error[i]))
        << "scale_error[" << i << "]: " << a.scale_error[i] << " vs " << b.scale_error[i];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      EXPECT_EQ(std::bit_cast<std::uint64_t>(a.covariance(i, j)),
                std::bit_cast<std::uint64_t>(b.covariance(i, j)))
          << "covariance(" << i << "," << j << ")";
  EXPECT_EQ(std::bit_cast<std::uint64_t>(a.distance_m), std::bit_cast<std::uint64_t>(b.distance_m));
  EXPECT_EQ(a.software_version, b.software_version);
  EXPECT_EQ(a.written_unix_s, b.written_unix_s);
  EXPECT_EQ(a.camera_fingerprint, b.camera_fingerprint);
  EXPECT_EQ(a.fixes, b.fixes);
}

// The file the writer makes of sample(), as text, for the bad-input cases to edit.
class ScaleCalibrationFile : public ::testing::Test {
 protected:
  void SetUp() override {
    file_ = dir_.path() / "scale-calibration.yaml";
    const auto w = writeScaleCalibration(file_, sample());
    ASSERT_TRUE(w.has_value()) << w.error().message;
    valid_ = readText(file_);
  }

  Expected<ScaleCalibration> readAs(const std::string& text, std::int64_t now = kWritten + 100) {
    writeText(file_, text);
    return readScaleCalibration(file_, sample().camera_fingerprint, CalibrationLimits{}, now);
  }

  // The message of a file that must be refused; it must name the file.
  std::string errorOf(const std::string& text, std::int64_t now = kWritten + 100) {
    const auto r = readAs(text, now);
    EXPECT_FALSE(r.has_value()) << "expected an error for:\n" << text;
    if (r) return {};
    EXPECT_NE(r.error().message.find(file_.string()), std::string::npos) << r.error().message;
    return r.error().message;
  }

  // The valid text with the line of `key` replaced by `line` (or removed when empty).
  std::string withLine(const std::string& key, const std::string& line) const {
    std::istringstream in(valid_);
    std::string out, l;
    bool found = false;
    while (std::getline(in, l)) {
      if (l.rfind(key + ":", 0) == 0) {
        found = true;
        if (!line.empty()) out += line + "\n";
      } else {
        out += l + "\n";
      }
    }
    EXPECT_TRUE(found) << key;
    return out;
  }

  TempDir dir_;
  fs::path file_;
  std::string valid_;
};

#define EXPECT_MENTIONS(message, text) \
  EXPECT_NE((message).find(text), std::string::npos) << "'" << (text) << "' not in: " << (message)

// ---------------------------------------------------------------------------------------------
// Round trip and format

TEST_F(ScaleCalibrationFile, RoundTripIsBitIdentical) {
  const auto r =
      readScaleCalibration(file_, sample().camera_fingerprint, CalibrationLimits{}, kWritten + 100);
  ASSERT_TRUE(r.has_value()) << r.error().message;
  expectBitIdentical(sample(), *r);
  EXPECT_TRUE(std::signbit(r->scale_error[2]));  // -0 stays -0
  EXPECT_EQ(r->covariance(0, 2), 4.9406564584124654e-324);
}

TEST_F(ScaleCalibrationFile, RandomCalibrationsRoundTripBitIdentical) {
  std::mt19937_64 rng(20261222);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_int_distribution<int> exponent(-40, 0);
  const auto value = [&] { return std::ldexp(unit(rng), exponent(rng)); };
  for (int n = 0; n < 100; ++n) {
    ScaleCalibration c = sample();
    for (double& k : c.scale_error) k = value() * 0.05;
    Eigen::Matrix3d a;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) a(i, j) = value() * 0.05;
    c.covariance = a * a.transpose();
    c.covariance = (0.5 * (c.covariance + c.covariance.transpose())).eval();
    c.distance_m = std::abs(value()) * 1e6;
    c.fixes = static_cast<int>(rng() % 100000);
    c.written_unix_s = static_cast<std::int64_t>(rng() % 4000000000ULL);
    ASSERT_TRUE(writeScaleCalibration(file_, c).has_value());
    const auto r =
        readScaleCalibration(file_, c.camera_fingerprint, CalibrationLimits{1.0, 1.0}, 0);
    ASSERT_TRUE(r.has_value()) << r.error().message << "\n" << readText(file_);
    expectBitIdentical(c, *r);
  }
}

TEST_F(ScaleCalibrationFile, WritesTheDocumentedFormat) {
  ScaleCalibration c;
  c.scale_error = {1.2e-4, -3.0e-3, 0.0};
  c.covariance << 4e-6, 1e-6, 1e-6, 1e-6, 9e-6, 1e-6, 1e-6, 1e-6, 2.5e-5;
  c.software_version = "0.1.0";
  c.written_unix_s = kWritten;
  c.camera_fingerprint = "4f1b0c3a8e2d9f70";
  c.distance_m = 1234.5;
  c.fixes = 7;
  ASSERT_TRUE(writeScaleCalibration(file_, c).has_value());
  EXPECT_EQ(readText(file_),
            "# trainmouse distance-scale calibration of this unit (docs/calibration-file.md)\n"
            "format: trainmouse-scale-calibration/1\n"
            "software_version: \"0.1.0\"\n"
            "written_unix_s: 1766376000\n"
            "written_utc: \"2025-12-22T04:00:00Z\"\n"
            "camera_fingerprint: \"4f1b0c3a8e2d9f70\"\n"
            "constructions: [flush, ballasted, slab]\n"
            "scale_error: [0.00012, -0.003, 0]\n"
            "covariance: [[4e-06, 1e-06, 1e-06], [1e-06, 9e-06, 1e-06], [1e-06, 1e-06, 2.5e-05]]\n"
            "distance_m: 1234.5\n"
            "fixes: 7\n");
}

TEST_F(ScaleCalibrationFile, VersionTextWithQuotesRoundTrips) {
  ScaleCalibration c = sample();
  c.software_version = R"(0.1.0+g3ddf26d "dirty" \ # not: a comment)";
  ASSERT_TRUE(writeScaleCalibration(file_, c).has_value());
  const auto r = readScaleCalibration(file_, "", CalibrationLimits{}, 0);
  ASSERT_TRUE(r.has_value()) << r.error().message;
  EXPECT_EQ(r->software_version, c.software_version);
}

TEST_F(ScaleCalibrationFile, ExampleOfTheDocumentationReads) {
  const std::string example = R"(format: trainmouse-scale-calibration/1
software_version: "0.1.0"
written_unix_s: 1766376000
written_utc: "2025-12-22T04:00:00Z"   # for people; the reader uses written_unix_s
camera_fingerprint: "4f1b0c3a8e2d9f70"
constructions: [flush, ballasted, slab]
scale_error: [1.2e-4, -3.0e-3, 0.0]
covariance: [[4e-06, 1e-06, 1e-06], [1e-06, 9e-06, 1e-06], [1e-06, 1e-06, 2.5e-05]]
distance_m: 1234.5
fixes: 7
)";
  writeText(file_, example);
  const auto r = readScaleCalibration(file_, "", CalibrationLimits{}, kWritten);
  ASSERT_TRUE(r.has_value()) << r.error().message;
  EXPECT_EQ(r->scale_error[1], -3.0e-3);
  EXPECT_EQ(r->covariance(2, 2), 2.5e-5);
  EXPECT_EQ(r->fixes, 7);
}

// ---------------------------------------------------------------------------------------------
// Bad input: each refused, naming the file and the field

TEST_F(ScaleCalibrationFile, EveryTruncationIsRefused) {
  for (std::size_t n = 0; n < valid_.size(); ++n) {
    const std::string message = errorOf(valid_.substr(0, n));
    // Every message says what is wrong: YAML broken, empty, cut short, or a field.
    bool named = message.find("not YAML") != std::string::npos ||
                 message.find("empty") != std::string::npos ||
                 message.find("truncated") != std::string::npos;
    for (const char* field :
         {"format", "software_version", "written_unix_s", "written_utc", "camera_fingerprint",
          "constructions", "scale_error", "covariance", "distance_m", "fixes"})
      named = named || message.find(field) != std::string::npos;
    EXPECT_TRUE(named) << "prefix of " << n << " bytes: " << message;
  }
  // Cut inside the last number: YAML and every field are fine, only the newline is missing.
  const std::string message = errorOf(valid_.substr(0, valid_.size() - 1));
  EXPECT_MENTIONS(message, "fixes");
  EXPECT_MENTIONS(message, "truncated");
}

TEST_F(ScaleCalibrationFile, NotYamlIsRefused) {
  EXPECT_MENTIONS(errorOf("format: [trainmouse\nfixes: {\n"), "not YAML");
  EXPECT_MENTIONS(errorOf(std::string("\x89PNG\r\n\x1a\n\0\0\0\rIHDR", 16)), file_.string());
  EXPECT_MENTIONS(errorOf("- flush\n- slab\n"), "expected a map");
  EXPECT_MENTIONS(errorOf(""), "empty");
  EXPECT_MENTIONS(errorOf(valid_ + "---\n" + valid_), "second YAML document");
}

TEST_F(ScaleCalibrationFile, MissingOrUnreadableFileIsRefused) {
  const auto missing = readScaleCalibration(dir_.path() / "none.yaml", "", CalibrationLimits{}, 0);
  ASSERT_FALSE(missing.has_value());
  EXPECT_MENTIONS(missing.error().message, (dir_.path() / "none.yaml").string());
  const auto directory = readScaleCalibration(dir_.path(), "", CalibrationLimits{}, 0);
  ASSERT_FALSE(directory.has_value());
  EXPECT_MENTIONS(directory.error().message, "directory");
  EXPECT_MENTIONS(errorOf(valid_ + std::string(70000, '#') + "\n"), "larger than");
}

TEST_F(ScaleCalibrationFile, WrongFormatIsRefused) {
  std::string m = errorOf(withLine("format", "format: trainmouse-scale-calibration/2"));
  EXPECT_MENTIONS(m, "format");
  EXPECT_MENTIONS(m, "trainmouse-scale-calibration/2");
  // Another of the daemon's files (a config) is named by its missing format, not its keys.
  m = errorOf("cameras:\n  track:\n    width: 1280\n");
  EXPECT_MENTIONS(m, "format");
  EXPECT_MENTIONS(m, "missing");
}

TEST_F(ScaleCalibrationFile, EachMissingFieldIsRefused) {
  for (const std::string field :
       {"software_version", "written_unix_s", "written_utc", "camera_fingerprint", "constructions",
        "scale_error", "covariance", "distance_m", "fixes"}) {
    const std::string m = errorOf(withLine(field, ""));
    EXPECT_MENTIONS(m, field + ": missing");
  }
}

TEST_F(ScaleCalibrationFile, ExtraOrDuplicateFieldIsRefused) {
  std::string m = errorOf(valid_ + "comment: learned on line 5\n");
  EXPECT_MENTIONS(m, "comment: unknown field");
  m = errorOf(valid_ + "fixes: 8\n");
  EXPECT_MENTIONS(m, "fixes: duplicate field");
  m = errorOf(valid_ + "[a, b]: 1\n");
  EXPECT_MENTIONS(m, "plain field name");
}

TEST_F(ScaleCalibrationFile, NonFiniteNumbersAreRefused) {
  for (const char* bad : {"nan", "inf", "-inf", ".nan", ".inf", "1e999", "0x1p3", "null", "~"}) {
    const std::string m =
        errorOf(withLine("scale_error", fmt::format("scale_error: [0.001, {}, 0]", bad)));
    EXPECT_MENTIONS(m, "scale_error[1]");
  }
  std::string m =
      errorOf(withLine("covariance", "covariance: [[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, nan]]"));
  EXPECT_MENTIONS(m, "covariance[2][2]: must be finite");
  m = errorOf(withLine("distance_m", "distance_m: inf"));
  EXPECT_MENTIONS(m, "distance_m: must be finite");
  m = errorOf(withLine("fixes", "fixes: 7.5"));
  EXPECT_MENTIONS(m, "fixes: expected an integer");
  m = errorOf(withLine("written_unix_s", "written_unix_s: 1.7e9"));
  EXPECT_MENTIONS(m, "written_unix_s: expected an integer");
}

TEST_F(ScaleCalibrationFile, ScaleErrorAboveTheLimitIsRefused) {
  std::string m = errorOf(withLine("scale_error", "scale_error: [0.001, -0.0500001, 0]"));
  EXPECT_MENTIONS(m, "scale_error[1]");
  EXPECT_MENTIONS(m, "above the limit 0.05");
  EXPECT_TRUE(readAs(withLine("scale_error", "scale_error: [0.05, -0.05, 0]")).has_value());
  writeText(file_, withLine("scale_error", "scale_error: [0.001, -0.02, 0]"));
  const auto strict =
      readScaleCalibration(file_, "", CalibrationLimits{0.01, 0.05}, kWritten + 100);
  ASSERT_FALSE(strict.has_value());
  EXPECT_MENTIONS(strict.error().message, "scale_error[1]");
  m = errorOf(withLine("scale_error", "scale_error: [0.001, 0.002]"));
  EXPECT_MENTIONS(m, "scale_error: expected a list of 3");
}

TEST_F(ScaleCalibrationFile, AsymmetricCovarianceIsRefused) {
  std::string m = errorOf(withLine(
      "covariance", "covariance: [[1e-6, 2.000001e-7, 0], [2e-7, 1e-6, 0], [0, 0, 1e-6]]"));
  EXPECT_MENTIONS(m, "covariance[0][1]: not symmetric");
  // Within 1e-12 of the largest entry: accepted.
  EXPECT_TRUE(readAs(withLine("covariance",
                              "covariance: [[1e-6, 2.0000000000001e-7, 0], [2e-7, 1e-6, 0], "
                              "[0, 0, 1e-6]]"))
                  .has_value());
  m = errorOf(withLine("covariance", "covariance: [[1e-6, 0, 0], [0, 1e-6], [0, 0, 1e-6]]"));
  EXPECT_MENTIONS(m, "covariance[1]: expected a row of 3");
  m = errorOf(withLine("covariance", "covariance: [1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6]"));
  EXPECT_MENTIONS(m, "covariance: expected a list of 3");
}

TEST_F(ScaleCalibrationFile, CovarianceNotPositiveSemiDefiniteIsRefused) {
  // Variances fine, correlation 2: eigenvalues -1e-6, 2e-6, 3e-6 (times 1)... not a covariance.
  std::string m = errorOf(
      withLine("covariance", "covariance: [[1e-6, 2e-6, 0], [2e-6, 1e-6, 0], [0, 0, 1e-6]]"));
  EXPECT_MENTIONS(m, "covariance: not positive semi-definite");
  m = errorOf(withLine("covariance", "covariance: [[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, -1e-9]]"));
  EXPECT_MENTIONS(m, "covariance[2][2]: a variance must be >= 0");
  // Fully correlated (rank 1, as when one shared calibration dominates): semi-definite, accepted.
  const Eigen::Vector3d v(1e-3, 2e-3, 3e-3);
  const Eigen::Matrix3d c = v * v.transpose();
  ScaleCalibration s = sample();
  s.covariance = c;
  ASSERT_TRUE(writeScaleCalibration(file_, s).has_value());
  const auto r = readScaleCalibration(file_, "", CalibrationLimits{}, 0);
  EXPECT_TRUE(r.has_value()) << r.error().message;
  // All zero (nothing known of the error... or everything): semi-definite, accepted.
  EXPECT_TRUE(
      readAs(withLine("covariance", "covariance: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]")).has_value());
}

TEST_F(ScaleCalibrationFile, SigmaAboveTheLimitIsRefused) {
  const std::string m =
      errorOf(withLine("covariance", "covariance: [[1e-6, 0, 0], [0, 0.0026, 0], [0, 0, 1e-6]]"));
  EXPECT_MENTIONS(m, "covariance[1][1]");
  EXPECT_MENTIONS(m, "above the limit 0.05");
  EXPECT_TRUE(
      readAs(withLine("covariance", "covariance: [[1e-6, 0, 0], [0, 0.0025, 0], [0, 0, 1e-6]]"))
          .has_value());
}

TEST_F(ScaleCalibrationFile, NegativeCountsAreRefused) {
  EXPECT_MENTIONS(errorOf(withLine("fixes", "fixes: -1")), "fixes: must be in [0, 2147483647]");
  EXPECT_MENTIONS(errorOf(withLine("fixes", "fixes: 2147483648")), "fixes");
  EXPECT_MENTIONS(errorOf(withLine("distance_m", "distance_m: -0.5")), "distance_m: must be >= 0");
  EXPECT_TRUE(readAs(withLine("fixes", "fixes: 0")).has_value());
}

TEST_F(ScaleCalibrationFile, ForeignCameraIsRefused) {
  CameraModel remounted;
  remounted.mount.pitch_rad += 0.01;
  writeText(file_, valid_);
  const auto r = readScaleCalibration(file_, cameraFingerprint(remounted), CalibrationLimits{},
                                      kWritten + 100);
  ASSERT_FALSE(r.has_value());
  EXPECT_MENTIONS(r.error().message, file_.string());
  EXPECT_MENTIONS(r.error().message, "camera_fingerprint: foreign");
  EXPECT_TRUE(readScaleCalibration(file_, "", CalibrationLimits{}, kWritten + 100).has_value());
  EXPECT_MENTIONS(errorOf(withLine("camera_fingerprint", "camera_fingerprint: \"9F3C\"")),
                  "camera_fingerprint: must be 16 lowercase hex digits");
}

TEST_F(ScaleCalibrationFile, TimeInTheFutureIsRefused) {
  const std::string m = errorOf(valid_, kWritten - 86401);
  EXPECT_MENTIONS(m, "written_unix_s");
  EXPECT_MENTIONS(m, "future");
  EXPECT_TRUE(readAs(valid_, kWritten - 86400).has_value());  // a day of clock error is fine
  EXPECT_TRUE(readAs(valid_, 0).has_value());                 // no clock: not checked
  EXPECT_MENTIONS(errorOf(withLine("written_unix_s", "written_unix_s: -5")),
                  "written_unix_s: must be in");
}

TEST_F(ScaleCalibrationFile, BadUtcTextIsRefused) {
  for (const char* bad : {"2025-02-29T00:00:00Z", "2025-12-22T24:00:00Z", "2025-12-22 04:00:00",
                          "yesterday", "2025-12-22T04:00:00+01:00"}) {
    const std::string m = errorOf(withLine("written_utc", fmt::format("written_utc: \"{}\"", bad)));
    EXPECT_MENTIONS(m, "written_utc: expected a UTC time");
  }
  EXPECT_TRUE(readAs(withLine("written_utc", "written_utc: \"2024-02-29T23:59:59Z\"")).has_value());
}

TEST_F(ScaleCalibrationFile, WrongConstructionsAreRefused) {
  EXPECT_MENTIONS(errorOf(withLine("constructions", "constructions: [ballasted, flush, slab]")),
                  "constructions[0]");
  EXPECT_MENTIONS(errorOf(withLine("constructions", "constructions: [flush, ballasted]")),
                  "constructions: expected a list of 3");
}

TEST_F(ScaleCalibrationFile, BadVersionIsRefused) {
  EXPECT_MENTIONS(errorOf(withLine("software_version", "software_version: \"\"")),
                  "software_version: must have 1 to 200 characters");
  EXPECT_MENTIONS(errorOf(withLine("software_version", "software_version: \"a\\tb\"")),
                  "software_version: must be printable ASCII");
  EXPECT_MENTIONS(errorOf(withLine("software_version", "software_version: [0, 1]")),
                  "software_version: expected a string");
}

// ---------------------------------------------------------------------------------------------
// The camera fingerprint

TEST(ScaleCalibrationFingerprint, IsFnv1aOfTheModelText) {
  // FNV-1a 64 of "trainmouse-camera/1 width=1280 height=1024 K=1400,0,640,0,1400,512,0,0,1
  // distortion=0,0,0,0,0 mount=x_m:0,y_m:0,height_m:2.6,pitch_rad:0.35,roll_rad:0,yaw_rad:0",
  // computed outside (Python): stable across builds and releases.
  EXPECT_EQ(cameraFingerprint(CameraModel{}), "7533e120a317394c");
}

TEST(ScaleCalibrationFingerprint, ChangesWithEveryGeometricField) {
  const CameraModel base;
  const std::string f0 = cameraFingerprint(base);
  std::vector<CameraModel> changed;
  auto add = [&](auto edit) {
    CameraModel c = base;
    edit(c);
    changed.push_back(c);
  };
  add([](CameraModel& c) { c.width = 1281; });
  add([](CameraModel& c) { c.height = 1023; });
  for (std::size_t i = 0; i < 9; ++i)
    add([i](CameraModel& c) { c.K[i] = std::nextafter(c.K[i], 1e9); });
  for (std::size_t i = 0; i < 5; ++i) add([i](CameraModel& c) { c.distortion[i] = 1e-9; });
  add([](CameraModel& c) { c.mount.x_m = 1e-6; });
  add([](CameraModel& c) { c.mount.y_m = 1e-6; });
  add([](CameraModel& c) { c.mount.height_m = std::nextafter(2.6, 3.0); });
  add([](CameraModel& c) { c.mount.pitch_rad = 0.3500001; });
  add([](CameraModel& c) { c.mount.roll_rad = 1e-6; });
  add([](CameraModel& c) { c.mount.yaw_rad = 1e-6; });
  std::set<std::string> seen{f0};
  for (std::size_t i = 0; i < changed.size(); ++i) {
    const std::string f = cameraFingerprint(changed[i]);
    EXPECT_EQ(f.size(), 16u);
    EXPECT_TRUE(seen.insert(f).second) << "change " << i << " gives a fingerprint seen before";
  }
  CameraModel same = base;
  same.bit_depth = 12;         // not geometry
  same.mount.roll_rad = -0.0;  // -0 is 0
  same.distortion[3] = -0.0;
  EXPECT_EQ(cameraFingerprint(same), f0);
}

// ---------------------------------------------------------------------------------------------
// Atomic writes

TEST(ScaleCalibrationWrite, LeavesOnlyTheTargetBehind) {
  TempDir dir;
  const fs::path file = dir.path() / "scale.yaml";
  ASSERT_TRUE(writeScaleCalibration(file, sample()).has_value());
  ScaleCalibration second = sample();
  second.fixes = 8;
  ASSERT_TRUE(writeScaleCalibration(file, second).has_value());  // over the old one
  EXPECT_EQ(entries(dir.path()), std::vector<std::string>{"scale.yaml"});
  const auto r = readScaleCalibration(file, "", CalibrationLimits{}, 0);
  ASSERT_TRUE(r.has_value()) << r.error().message;
  EXPECT_EQ(r->fixes, 8);
}

TEST(ScaleCalibrationWrite, IntoAMissingDirectoryFailsAndCreatesNothing) {
  TempDir dir;
  const fs::path file = dir.path() / "state" / "scale.yaml";
  const auto w = writeScaleCalibration(file, sample());
  ASSERT_FALSE(w.has_value());
  EXPECT_MENTIONS(w.error().message, file.string());
  EXPECT_MENTIONS(w.error().message, "No such file or directory");
  EXPECT_TRUE(entries(dir.path()).empty());
}

TEST(ScaleCalibrationWrite, UnwritableDirectoryKeepsTheOldFile) {
  if (::geteuid() == 0)
    GTEST_SKIP() << "running as root: chmod does not stop root's writes (the write failure is "
                    "tested through RLIMIT_FSIZE instead)";
  TempDir dir;
  const fs::path file = dir.path() / "scale.yaml";
  ASSERT_TRUE(writeScaleCalibration(file, sample()).has_value());
  const std::string old = readText(file);
  fs::permissions(dir.path(), fs::perms::owner_read | fs::perms::owner_exec);
  ScaleCalibration second = sample();
  second.fixes = 8;
  const auto w = writeScaleCalibration(file, second);
  fs::permissions(dir.path(), fs::perms::owner_all);
  ASSERT_FALSE(w.has_value());
  EXPECT_MENTIONS(w.error().message, file.string());
  EXPECT_MENTIONS(w.error().message, "Permission denied");
  EXPECT_EQ(readText(file), old);
  EXPECT_EQ(entries(dir.path()), std::vector<std::string>{"scale.yaml"});
}

// A write that fails half-way (the file size limit, which binds root too): the old file stays
// whole and the temporary file is removed.
TEST(ScaleCalibrationWrite, FailedWriteKeepsTheOldFileAndRemovesTheTemporary) {
  TempDir dir;
  const fs::path file = dir.path() / "scale.yaml";
  ASSERT_TRUE(writeScaleCalibration(file, sample()).has_value());
  const std::string old = readText(file);
  ScaleCalibration second = sample();
  second.fixes = 8;

  rlimit saved{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &saved), 0);
  struct sigaction ignore {};
  struct sigaction previous {};
  ignore.sa_handler = SIG_IGN;
  ASSERT_EQ(::sigaction(SIGXFSZ, &ignore, &previous), 0);
  rlimit small = saved;
  small.rlim_cur = 64;  // bytes: the new file's first lines only
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &small), 0);
  const auto w = writeScaleCalibration(file, second);
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &saved), 0);
  ASSERT_EQ(::sigaction(SIGXFSZ, &previous, nullptr), 0);

  ASSERT_FALSE(w.has_value());
  EXPECT_MENTIONS(w.error().message, file.string());
  EXPECT_MENTIONS(w.error().message, "cannot write");
  EXPECT_EQ(readText(file), old);
  EXPECT_EQ(entries(dir.path()), std::vector<std::string>{"scale.yaml"});
}

TEST(ScaleCalibrationWrite, RenameFailureRemovesTheTemporary) {
  TempDir dir;
  const fs::path file = dir.path() / "scale.yaml";
  fs::create_directories(file / "occupied");  // a non-empty directory where the file should be
  const auto w = writeScaleCalibration(file, sample());
  ASSERT_FALSE(w.has_value());
  EXPECT_MENTIONS(w.error().message, file.string());
  EXPECT_MENTIONS(w.error().message, "rename");
  EXPECT_EQ(entries(dir.path()), std::vector<std::string>{"scale.yaml"});
}

TEST(ScaleCalibrationWrite, InvalidCalibrationIsNotWritten) {
  TempDir dir;
  const fs::path file = dir.path() / "scale.yaml";
  ASSERT_TRUE(writeScaleCalibration(file, sample()).has_value());
  const std::string old = readText(file);
  const auto refused = [&](ScaleCalibration c, const std::string& field) {
    const auto w = writeScaleCalibration(file, c);
    ASSERT_FALSE(w.has_value()) << field;
    EXPECT_MENTIONS(w.error().message, file.string());
    EXPECT_MENTIONS(w.error().message, field);
  };
  ScaleCalibration c = sample();
  c.scale_error[0] = std::numeric_limits<double>::quiet_NaN();
  refused(c, "scale_error[0]");
  c = sample();
  c.covariance(0, 1) += 1e-9;
  refused(c, "covariance[0][1]");
  c = sample();
  c.covariance(0, 0) = -c.covariance(0, 0);
  refused(c, "covariance[0][0]");
  c = sample();
  c.fixes = -1;
  refused(c, "fixes");
  c = sample();
  c.camera_fingerprint.clear();
  refused(c, "camera_fingerprint");
  c = sample();
  c.software_version = "0.1\n";
  refused(c, "software_version");
  c = sample();
  c.written_unix_s = -1;
  refused(c, "written_unix_s");
  c = sample();
  c.distance_m = std::numeric_limits<double>::infinity();
  refused(c, "distance_m");
  EXPECT_EQ(readText(file), old);
  EXPECT_EQ(entries(dir.path()), std::vector<std::string>{"scale.yaml"});
}

}  // namespace
}  // namespace trainmouse::fusion
