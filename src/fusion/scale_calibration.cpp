#include "fusion/scale_calibration.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <unistd.h>
#include <yaml-cpp/yaml.h>

#include <Eigen/Eigenvalues>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <fstream>
#include <limits>
#include <optional>
#include <set>
#include <string_view>
#include <utility>
#include <vector>

#include "core/text.hpp"

namespace trainmouse::fusion {

namespace {

namespace fs = std::filesystem;

constexpr std::string_view kFormat = "trainmouse-scale-calibration/1";
constexpr std::array<std::string_view, kConstructions> kConstructionNames{"flush", "ballasted",
                                                                          "slab"};
// Every field, in the order the writer puts them.
constexpr std::array<std::string_view, 10> kFields{
    "format",        "software_version", "written_unix_s", "written_utc", "camera_fingerprint",
    "constructions", "scale_error",      "covariance",     "distance_m",  "fixes"};
constexpr std::uintmax_t kMaxFileBytes = std::uintmax_t{64} * 1024;
constexpr std::int64_t kMaxUnixS = 253402300799;  // 9999-12-31T23:59:59Z
constexpr std::int64_t kFutureToleranceS = 86400;
constexpr double kRelativeTolerance = 1e-12;
constexpr std::size_t kMaxVersionChars = 200;
constexpr std::size_t kFingerprintChars = 16;

// A problem of one field, without the file: "covariance[0][1]", "not symmetric ...".
struct Problem {
  std::string field;
  std::string message;
};

// -0 is the same camera as 0; everything else as the shortest round-trip text.
std::string stableNumber(double v) {
  return formatNumber(v == 0.0 ? 0.0 : v);
}

std::string hex64(std::uint64_t v) {
  return fmt::format("{:016x}", v);
}

std::uint64_t fnv1a64(std::string_view text) {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  for (const char c : text) {
    h ^= static_cast<std::uint8_t>(c);
    h *= 0x100000001b3ULL;
  }
  return h;
}

std::optional<Problem> versionProblem(const std::string& v) {
  if (v.empty() || v.size() > kMaxVersionChars)
    return Problem{"software_version",
                   fmt::format("must have 1 to {} characters, got {}", kMaxVersionChars, v.size())};
  for (const char c : v)
    if (c < 0x20 || c > 0x7e)
      return Problem{"software_version",
                     "must be printable ASCII (no control or non-ASCII characters)"};
  return std::nullopt;
}

std::optional<Problem> fingerprintProblem(const std::string& f) {
  bool ok = f.size() == kFingerprintChars;
  for (const char c : f) ok = ok && ((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'));
  if (!ok)
    return Problem{"camera_fingerprint",
                   fmt::format("must be {} lowercase hex digits (cameraFingerprint), got '{}'",
                               kFingerprintChars, f)};
  return std::nullopt;
}

std::optional<Problem> timeProblem(std::int64_t t) {
  if (t < 0 || t > kMaxUnixS)
    return Problem{"written_unix_s", fmt::format("must be in [0, {}], got {}", kMaxUnixS, t)};
  return std::nullopt;
}

// The checks of a covariance that do not depend on the limits: finite, variances >= 0,
// symmetric and positive semi-definite, both to kRelativeTolerance of the largest entry.
std::optional<Problem> covarianceProblem(const Eigen::Matrix3d& c) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      if (!std::isfinite(c(i, j)))
        return Problem{fmt::format("covariance[{}][{}]", i, j),
                       fmt::format("must be finite, got {}", formatNumber(c(i, j)))};
  for (int i = 0; i < 3; ++i)
    if (c(i, i) < 0.0)
      return Problem{fmt::format("covariance[{}][{}]", i, i),
                     fmt::format("a variance must be >= 0, got {}", formatNumber(c(i, i)))};
  const double largest = c.cwiseAbs().maxCoeff();
  const double tolerance = kRelativeTolerance * largest;
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j)
      if (std::abs(c(i, j) - c(j, i)) > tolerance)
        return Problem{
            fmt::format("covariance[{}][{}]", i, j),
            fmt::format("not symmetric: {} against covariance[{}][{}] = {} (they may "
                        "differ by 1e-12 of the largest entry, {})",
                        formatNumber(c(i, j)), j, i, formatNumber(c(j, i)), formatNumber(largest))};
  const Eigen::Matrix3d symmetric = 0.5 * (c + c.transpose());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(symmetric, Eigen::EigenvaluesOnly);
  if (solver.info() != Eigen::Success)
    return Problem{"covariance", "its eigenvalues could not be computed"};
  const Eigen::Vector3d& ev = solver.eigenvalues();  // ascending
  if (ev(0) < -tolerance)
    return Problem{"covariance",
                   fmt::format("not positive semi-definite: eigenvalues {}, {}, {} (the smallest "
                               "may be below 0 by 1e-12 of the largest entry, {}, at most)",
                               formatNumber(ev(0)), formatNumber(ev(1)), formatNumber(ev(2)),
                               formatNumber(largest))};
  return std::nullopt;
}

// What the reader refuses whatever the limits, clock and camera: the writer refuses it too.
std::optional<Problem> structuralProblem(const ScaleCalibration& cal) {
  if (auto p = versionProblem(cal.software_version)) return p;
  if (auto p = timeProblem(cal.written_unix_s)) return p;
  if (auto p = fingerprintProblem(cal.camera_fingerprint)) return p;
  for (std::size_t i = 0; i < cal.scale_error.size(); ++i)
    if (!std::isfinite(cal.scale_error[i]))
      return Problem{fmt::format("scale_error[{}]", i),
                     fmt::format("must be finite, got {}", formatNumber(cal.scale_error[i]))};
  if (auto p = covarianceProblem(cal.covariance)) return p;
  if (!std::isfinite(cal.distance_m) || cal.distance_m < 0.0)
    return Problem{"distance_m",
                   fmt::format("must be finite and >= 0, got {}", formatNumber(cal.distance_m))};
  if (cal.fixes < 0) return Problem{"fixes", fmt::format("must be >= 0, got {}", cal.fixes)};
  return std::nullopt;
}

// "YYYY-MM-DDTHH:MM:SSZ" of a time in [0, kMaxUnixS].
std::string utcText(std::int64_t unix_s) {
  using namespace std::chrono;
  const sys_seconds t{seconds{unix_s}};
  const sys_days day = floor<days>(t);
  const year_month_day ymd{day};
  const hh_mm_ss hms{t - day};
  return fmt::format("{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z", static_cast<int>(ymd.year()),
                     static_cast<unsigned>(ymd.month()), static_cast<unsigned>(ymd.day()),
                     hms.hours().count(), hms.minutes().count(), hms.seconds().count());
}

bool validUtcText(std::string_view s) {
  constexpr std::string_view kPattern = "dddd-dd-ddTdd:dd:ddZ";
  if (s.size() != kPattern.size()) return false;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (kPattern[i] == 'd' ? !(s[i] >= '0' && s[i] <= '9') : s[i] != kPattern[i]) return false;
  }
  const auto num = [&](std::size_t at, std::size_t n) {
    int v = 0;
    for (std::size_t i = at; i < at + n; ++i) v = v * 10 + (s[i] - '0');
    return v;
  };
  const std::chrono::year_month_day ymd{std::chrono::year{num(0, 4)},
                                        std::chrono::month{static_cast<unsigned>(num(5, 2))},
                                        std::chrono::day{static_cast<unsigned>(num(8, 2))}};
  return ymd.ok() && num(11, 2) < 24 && num(14, 2) < 60 && num(17, 2) < 60;
}

// YAML double-quoted text of a string of printable ASCII (versionProblem / fingerprintProblem
// keep control characters out, so only the quote and the backslash need escaping).
std::string yamlQuoted(std::string_view s) {
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  out += '"';
  return out;
}

std::string fileText(const ScaleCalibration& cal) {
  std::string t;
  t += "# trainmouse distance-scale calibration of this unit (docs/calibration-file.md)\n";
  t += fmt::format("format: {}\n", kFormat);
  t += fmt::format("software_version: {}\n", yamlQuoted(cal.software_version));
  t += fmt::format("written_unix_s: {}\n", cal.written_unix_s);
  t += fmt::format("written_utc: \"{}\"\n", utcText(cal.written_unix_s));
  t += fmt::format("camera_fingerprint: \"{}\"\n", cal.camera_fingerprint);
  t += fmt::format("constructions: [{}, {}, {}]\n", kConstructionNames[0], kConstructionNames[1],
                   kConstructionNames[2]);
  t += fmt::format("scale_error: [{}, {}, {}]\n", formatNumber(cal.scale_error[0]),
                   formatNumber(cal.scale_error[1]), formatNumber(cal.scale_error[2]));
  t += "covariance: [";
  for (int i = 0; i < 3; ++i) {
    t += fmt::format("{}[{}, {}, {}]", i > 0 ? ", " : "", formatNumber(cal.covariance(i, 0)),
                     formatNumber(cal.covariance(i, 1)), formatNumber(cal.covariance(i, 2)));
  }
  t += "]\n";
  t += fmt::format("distance_m: {}\n", formatNumber(cal.distance_m));
  t += fmt::format("fixes: {}\n", cal.fixes);
  return t;
}

// ---------------------------------------------------------------------------------------------
// Reading

// Thrown inside the reader only, turned into an Error at its boundary.
struct ReadError {
  std::string message;
};

int lineOf(const YAML::Node& n) {
  return n.Mark().is_null() ? 0 : n.Mark().line + 1;
}

class Document {
 public:
  Document(std::string file, const YAML::Node& root) : file_(std::move(file)), root_(root) {}

  [[noreturn]] void failAt(int line, std::string_view field, std::string_view message) const {
    if (line > 0) throw ReadError{fmt::format("{}:{}: {}: {}", file_, line, field, message)};
    throw ReadError{fmt::format("{}: {}: {}", file_, field, message)};
  }
  [[noreturn]] void failAt(const YAML::Node& n, std::string_view field,
                           std::string_view message) const {
    failAt(lineOf(n), field, message);
  }

  // Keys are plain names, each at most once, each a field of the format.
  void checkKeys() const {
    std::set<std::string, std::less<>> seen;
    for (const auto& kv : root_) {
      if (!kv.first.IsScalar()) failAt(kv.first, "document", "a key must be a plain field name");
      const std::string& key = kv.first.Scalar();
      if (!seen.insert(key).second) failAt(kv.first, key, "duplicate field");
    }
    for (const auto& kv : root_) {
      const std::string& key = kv.first.Scalar();
      bool known = false;
      for (const auto f : kFields) known = known || f == key;
      if (!known)
        failAt(kv.first, key,
               fmt::format("unknown field (not part of {}; a foreign file?)", kFormat));
    }
  }

  bool has(std::string_view key) const {
    for (const auto& kv : root_)
      if (kv.first.Scalar() == key) return true;
    return false;
  }

  // The key node of the last field in the document (for a message about its end).
  std::pair<std::string, int> lastField() const {
    std::pair<std::string, int> last{"document", 0};
    for (const auto& kv : root_) last = {kv.first.Scalar(), lineOf(kv.first)};
    return last;
  }

  YAML::Node value(std::string_view key) const {
    for (const auto& kv : root_)
      if (kv.first.Scalar() == key) return kv.second;
    failAt(0, key, fmt::format("missing field (every field of {} is required)", kFormat));
  }

  int line(std::string_view key) const {
    for (const auto& kv : root_)
      if (kv.first.Scalar() == key) return lineOf(kv.first);
    return 0;
  }

  std::string string(std::string_view key) const {
    const YAML::Node n = value(key);
    if (!n.IsScalar()) failAt(line(key), key, "expected a string");
    return n.Scalar();
  }

  double numberOf(const YAML::Node& n, int line, std::string_view field) const {
    if (!n.IsScalar()) failAt(line, field, "expected a number");
    const auto v = parseDouble(n.Scalar());
    if (!v) failAt(line, field, fmt::format("expected a number, got '{}'", n.Scalar()));
    if (!std::isfinite(*v)) failAt(line, field, fmt::format("must be finite, got {}", n.Scalar()));
    return *v;
  }

  double number(std::string_view key) const { return numberOf(value(key), line(key), key); }

  std::int64_t integer(std::string_view key) const {
    const YAML::Node n = value(key);
    if (!n.IsScalar()) failAt(line(key), key, "expected an integer");
    const auto v = parseInt64(n.Scalar());
    if (!v) failAt(line(key), key, fmt::format("expected an integer, got '{}'", n.Scalar()));
    return *v;
  }

  // A list of exactly n items.
  YAML::Node list(std::string_view key, std::size_t n) const {
    const YAML::Node node = value(key);
    if (!node.IsSequence()) failAt(line(key), key, fmt::format("expected a list of {}", n));
    if (node.size() != n)
      failAt(line(key), key, fmt::format("expected a list of {}, got {} items", n, node.size()));
    return node;
  }

 private:
  std::string file_;
  YAML::Node root_;
};

ScaleCalibration parseDocument(const Document& doc, const std::string& text,
                               const std::string& expected_fingerprint,
                               const CalibrationLimits& limits, std::int64_t now_unix_s) {
  // The format first: a foreign file is named as such, not by its first unknown field.
  const std::string format = doc.string("format");
  if (format != kFormat)
    doc.failAt(doc.line("format"), "format",
               fmt::format("expected '{}', got '{}' (not a scale calibration of this software)",
                           kFormat, format));
  // The writer ends every line, the last too: a file cut anywhere but at a line end is refused
  // here, one cut at a line end lacks the last field (fixes).
  if (text.empty() || text.back() != '\n') {
    const auto [field, line] = doc.lastField();
    doc.failAt(line, field,
               "the file ends inside this field's line, without a newline (truncated?)");
  }

  doc.checkKeys();

  const auto problem = [&](const std::optional<Problem>& p) {
    if (!p) return;
    const Problem& q = *p;
    doc.failAt(doc.line(q.field.substr(0, q.field.find('['))), q.field, q.message);
  };

  ScaleCalibration cal;
  cal.software_version = doc.string("software_version");
  problem(versionProblem(cal.software_version));

  cal.written_unix_s = doc.integer("written_unix_s");
  problem(timeProblem(cal.written_unix_s));
  if (now_unix_s > 0 && cal.written_unix_s - now_unix_s > kFutureToleranceS)
    doc.failAt(doc.line("written_unix_s"), "written_unix_s",
               fmt::format("{} ({}) is {} s after the clock's {} ({}), more than a day in the "
                           "future: the file or the clock is wrong",
                           cal.written_unix_s, utcText(cal.written_unix_s),
                           cal.written_unix_s - now_unix_s, now_unix_s,
                           now_unix_s <= kMaxUnixS ? utcText(now_unix_s) : "?"));
  const std::string utc = doc.string("written_utc");
  if (!validUtcText(utc))
    doc.failAt(doc.line("written_utc"), "written_utc",
               fmt::format("expected a UTC time YYYY-MM-DDTHH:MM:SSZ, got '{}'", utc));

  cal.camera_fingerprint = doc.string("camera_fingerprint");
  problem(fingerprintProblem(cal.camera_fingerprint));
  if (!expected_fingerprint.empty() && cal.camera_fingerprint != expected_fingerprint)
    doc.failAt(doc.line("camera_fingerprint"), "camera_fingerprint",
               fmt::format("foreign calibration: learned with camera {}, this unit's track camera "
                           "is {} (another camera, or re-mounted or re-calibrated)",
                           cal.camera_fingerprint, expected_fingerprint));

  const YAML::Node names = doc.list("constructions", kConstructions);
  for (std::size_t i = 0; i < kConstructionNames.size(); ++i) {
    if (!names[i].IsScalar() || names[i].Scalar() != kConstructionNames[i])
      doc.failAt(doc.line("constructions"), fmt::format("constructions[{}]", i),
                 fmt::format("expected [{}, {}, {}] in this order", kConstructionNames[0],
                             kConstructionNames[1], kConstructionNames[2]));
  }

  const YAML::Node k = doc.list("scale_error", kConstructions);
  for (std::size_t i = 0; i < cal.scale_error.size(); ++i) {
    const std::string field = fmt::format("scale_error[{}]", i);
    cal.scale_error[i] = doc.numberOf(k[i], doc.line("scale_error"), field);
    if (std::abs(cal.scale_error[i]) > limits.max_abs_scale_error)
      doc.failAt(doc.line("scale_error"), field,
                 fmt::format("|k| = {} (of {}) is above the limit {}",
                             formatNumber(std::abs(cal.scale_error[i])), kConstructionNames[i],
                             formatNumber(limits.max_abs_scale_error)));
  }

  const YAML::Node rows = doc.list("covariance", 3);
  const int cov_line = doc.line("covariance");
  for (std::size_t i = 0; i < 3; ++i) {
    const YAML::Node row = rows[i];
    if (!row.IsSequence() || row.size() != 3)
      doc.failAt(cov_line, fmt::format("covariance[{}]", i),
                 "expected a row of 3 numbers (the covariance is 3 rows of 3, row-major)");
    for (std::size_t j = 0; j < 3; ++j)
      cal.covariance(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) =
          doc.numberOf(row[j], cov_line, fmt::format("covariance[{}][{}]", i, j));
  }
  problem(covarianceProblem(cal.covariance));
  for (int i = 0; i < 3; ++i) {
    const double sigma = std::sqrt(cal.covariance(i, i));
    if (sigma > limits.max_sigma)
      doc.failAt(cov_line, fmt::format("covariance[{}][{}]", i, i),
                 fmt::format("sigma = sqrt({}) = {} (of {}) is above the limit {}",
                             formatNumber(cal.covariance(i, i)), formatNumber(sigma),
                             kConstructionNames[static_cast<std::size_t>(i)],
                             formatNumber(limits.max_sigma)));
  }

  cal.distance_m = doc.number("distance_m");
  if (cal.distance_m < 0.0)
    doc.failAt(doc.line("distance_m"), "distance_m",
               fmt::format("must be >= 0, got {}", formatNumber(cal.distance_m)));

  const std::int64_t fixes = doc.integer("fixes");
  if (fixes < 0 || fixes > std::numeric_limits<int>::max())
    doc.failAt(doc.line("fixes"), "fixes",
               fmt::format("must be in [0, {}], got {}", std::numeric_limits<int>::max(), fixes));
  cal.fixes = static_cast<int>(fixes);
  return cal;
}

// ---------------------------------------------------------------------------------------------
// Writing

class Fd {
 public:
  explicit Fd(int fd) noexcept : fd_(fd) {}
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;
  ~Fd() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const noexcept { return fd_; }
  // Closes now and reports the error of close (it can be the first sign of a failed write).
  int close() noexcept {
    const int r = ::close(fd_);
    fd_ = -1;
    return r;
  }

 private:
  int fd_ = -1;
};

std::atomic<unsigned> g_temp_counter{0};

}  // namespace

std::string cameraFingerprint(const CameraModel& camera) {
  std::string text =
      fmt::format("trainmouse-camera/1 width={} height={} K=", camera.width, camera.height);
  for (std::size_t i = 0; i < camera.K.size(); ++i) {
    if (i > 0) text += ',';
    text += stableNumber(camera.K[i]);
  }
  text += " distortion=";
  for (std::size_t i = 0; i < camera.distortion.size(); ++i) {
    if (i > 0) text += ',';
    text += stableNumber(camera.distortion[i]);
  }
  const Mount& m = camera.mount;
  text += fmt::format(" mount=x_m:{},y_m:{},height_m:{},pitch_rad:{},roll_rad:{},yaw_rad:{}",
                      stableNumber(m.x_m), stableNumber(m.y_m), stableNumber(m.height_m),
                      stableNumber(m.pitch_rad), stableNumber(m.roll_rad), stableNumber(m.yaw_rad));
  return hex64(fnv1a64(text));
}

Expected<ScaleCalibration> readScaleCalibration(const fs::path& file,
                                                const std::string& expected_fingerprint,
                                                const CalibrationLimits& limits,
                                                std::int64_t now_unix_s) {
  const std::string name = file.string();
  if (!(limits.max_abs_scale_error >= 0.0) || !(limits.max_sigma >= 0.0))
    return fail(fmt::format(
        "{}: invalid limits: max_abs_scale_error {} and max_sigma {} must be "
        ">= 0",
        name, formatNumber(limits.max_abs_scale_error), formatNumber(limits.max_sigma)));
  std::error_code ec;
  const auto status = fs::status(file, ec);
  if (ec) return fail(fmt::format("{}: cannot read the scale calibration: {}", name, ec.message()));
  if (fs::is_directory(status))
    return fail(fmt::format("{}: is a directory, expected a scale calibration file", name));
  std::ifstream in(file, std::ios::binary);
  if (!in) return fail(fmt::format("{}: cannot open file: {}", name, systemErrorText(errno)));
  std::string text;
  std::vector<char> chunk(4096);
  while (in && text.size() <= kMaxFileBytes) {
    in.read(chunk.data(), static_cast<std::streamsize>(chunk.size()));
    text.append(chunk.data(), static_cast<std::size_t>(in.gcount()));
  }
  if (in.bad()) return fail(fmt::format("{}: cannot read file", name));
  if (text.size() > kMaxFileBytes)
    return fail(
        fmt::format("{}: larger than {} bytes, not a scale calibration file", name, kMaxFileBytes));
  try {
    std::vector<YAML::Node> docs;
    try {
      docs = YAML::LoadAll(text);
    } catch (const YAML::Exception& e) {
      return fail(fmt::format("{}:{}: not YAML: {}", name, e.mark.line + 1, e.msg));
    }
    if (docs.empty() || !docs.front().IsDefined() || docs.front().IsNull())
      return fail(fmt::format("{}: file is empty, expected a scale calibration", name));
    if (docs.size() > 1)
      return fail(fmt::format("{}:{}: document: a second YAML document; the file holds one", name,
                              lineOf(docs[1])));
    if (!docs.front().IsMap())
      return fail(
          fmt::format("{}:{}: document: expected a map of fields, the first 'format: {}' (cut "
                      "short, or not a scale calibration)",
                      name, lineOf(docs.front()), kFormat));
    const Document doc(name, docs.front());
    return parseDocument(doc, text, expected_fingerprint, limits, now_unix_s);
  } catch (const ReadError& e) {
    return fail(e.message);
  } catch (const YAML::Exception& e) {
    return fail(fmt::format("{}: {}", name, e.what()));
  }
}

Expected<void> writeScaleCalibration(const fs::path& file, const ScaleCalibration& cal) {
  const std::string name = file.string();
  if (const auto p = structuralProblem(cal)) {
    const Problem& q = *p;
    return fail(fmt::format("{}: refusing to write an invalid calibration: {}: {}", name, q.field,
                            q.message));
  }
  const std::string base = file.filename().string();
  if (base.empty() || base == "." || base == "..")
    return fail(fmt::format("{}: not a file name", name));
  const fs::path dir = file.has_parent_path() ? file.parent_path() : fs::path(".");

  const Fd dir_fd(::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC));
  if (dir_fd.get() < 0)
    return fail(fmt::format("{}: cannot write: its directory {}: {}", name, dir.string(),
                            systemErrorText(errno)));

  // A name nobody else uses: the process id and a counter, retried while taken.
  std::string temp;
  int fd = -1;
  for (int attempt = 0; attempt < 100 && fd < 0; ++attempt) {
    temp = fmt::format(".{}.tmp.{}.{}", base, static_cast<long>(::getpid()),
                       g_temp_counter.fetch_add(1, std::memory_order_relaxed));
    fd = ::openat(dir_fd.get(), temp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (fd < 0 && errno != EEXIST) break;
  }
  if (fd < 0)
    return fail(fmt::format("{}: cannot create a temporary file in {}: {}", name, dir.string(),
                            systemErrorText(errno)));
  Fd out(fd);
  const std::string temp_path = (dir / temp).string();
  const auto abandon = [&](std::string message) {
    if (out.get() >= 0) (void)out.close();
    (void)::unlinkat(dir_fd.get(), temp.c_str(), 0);
    return fail(std::move(message));
  };

  const std::string text = fileText(cal);
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(out.get(), text.data() + done, text.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      return abandon(
          fmt::format("{}: cannot write {}: {}", name, temp_path, systemErrorText(errno)));
    }
    done += static_cast<std::size_t>(n);
  }
  if (::fsync(out.get()) != 0)
    return abandon(
        fmt::format("{}: fsync of {} failed: {}", name, temp_path, systemErrorText(errno)));
  if (out.close() != 0)
    return abandon(
        fmt::format("{}: closing {} failed: {}", name, temp_path, systemErrorText(errno)));
  if (::renameat(dir_fd.get(), temp.c_str(), dir_fd.get(), base.c_str()) != 0)
    return abandon(
        fmt::format("{}: cannot rename {} over it: {}", name, temp_path, systemErrorText(errno)));
  if (::fsync(dir_fd.get()) != 0)
    return fail(
        fmt::format("{}: written, but the fsync of its directory {} failed: {} (the new "
                    "file may not survive a power loss)",
                    name, dir.string(), systemErrorText(errno)));
  return {};
}

}  // namespace trainmouse::fusion
