#include "camera/aravis/aravis_camera.hpp"

#include <arv.h>
#include <fmt/format.h>
#include <fmt/ranges.h>

#include <algorithm>
#include <cmath>
#include <ctime>
#include <span>
#include <string_view>
#include <utility>
#include <vector>

#include "core/logging.hpp"

namespace trainmouse {
namespace {

// PFNC codes; Aravis 0.8 names no constant for the two packed ones.
constexpr std::uint32_t kPfncMono8 = 0x01080001u;
constexpr std::uint32_t kPfncMono10 = 0x01100003u;
constexpr std::uint32_t kPfncMono12 = 0x01100005u;
constexpr std::uint32_t kPfncMono16 = 0x01100007u;
constexpr std::uint32_t kPfncMono10p = 0x010a0046u;
constexpr std::uint32_t kPfncMono12p = 0x010c0047u;

// The config's defaults: a value left at its default leaves the camera's own setting alone.
double defaultRateHz() {
  return CameraConfig{}.rate_hz;
}
double defaultExposureUs() {
  return CameraConfig{}.exposure_us;
}
double defaultGainDb() {
  return CameraConfig{}.gain_db;
}

std::uint32_t pfncCode(PixelFormat f) {
  switch (f) {
    case PixelFormat::mono8:
      return kPfncMono8;
    case PixelFormat::mono10:
      return kPfncMono10;
    case PixelFormat::mono12:
      return kPfncMono12;
    case PixelFormat::mono16:
      return kPfncMono16;
    case PixelFormat::mono10p:
      return kPfncMono10p;
    case PixelFormat::mono12p:
      return kPfncMono12p;
    case PixelFormat::y10p:
      break;
  }
  return 0;
}

// A GError out-parameter that frees what it caught.
class GErrorSlot {
 public:
  GErrorSlot() = default;
  GErrorSlot(const GErrorSlot&) = delete;
  GErrorSlot& operator=(const GErrorSlot&) = delete;
  ~GErrorSlot() { clear(); }
  GError** out() {
    clear();
    return &error_;
  }
  explicit operator bool() const { return error_ != nullptr; }
  std::string_view message() const {
    return error_ != nullptr && error_->message != nullptr ? error_->message : "unknown error";
  }
  void clear() {
    if (error_ != nullptr) g_error_free(error_);
    error_ = nullptr;
  }

 private:
  GError* error_ = nullptr;
};

std::string text(const char* s) {
  return s != nullptr ? std::string(s) : std::string();
}

std::int64_t clockNs(clockid_t clock) {
  timespec t{};
  clock_gettime(clock, &t);
  return static_cast<std::int64_t>(t.tv_sec) * 1'000'000'000 + t.tv_nsec;
}

// The entries an enumeration offers now (Aravis leaves out unavailable ones).
std::vector<std::string> enumerationEntries(ArvCamera* camera, const char* feature,
                                            GErrorSlot& error) {
  guint n = 0;
  const char** entries =
      arv_camera_dup_available_enumerations_as_strings(camera, feature, &n, error.out());
  std::vector<std::string> out;
  if (entries != nullptr) {
    for (guint i = 0; i < n; ++i) out.emplace_back(text(entries[i]));
    g_free(
        static_cast<void*>(entries));  // transfer container: the strings belong to the genicam tree
  }
  return out;
}

bool contains(const std::vector<std::string>& entries, std::string_view entry) {
  return std::find(entries.begin(), entries.end(), entry) != entries.end();
}

bool fitsRange(int value, int min, int max, int increment) {
  return value >= min && value <= max && (increment <= 1 || (value - min) % increment == 0);
}

}  // namespace

std::string_view genicamPixelFormatName(PixelFormat format) {
  switch (format) {
    case PixelFormat::mono8:
      return "Mono8";
    case PixelFormat::mono10:
      return "Mono10";
    case PixelFormat::mono12:
      return "Mono12";
    case PixelFormat::mono16:
      return "Mono16";
    case PixelFormat::mono10p:
      return "Mono10p";
    case PixelFormat::mono12p:
      return "Mono12p";
    case PixelFormat::y10p:
      break;
  }
  return {};
}

void AravisCamera::ObjectUnref::operator()(void* object) const noexcept {
  if (object != nullptr) g_object_unref(object);
}

Expected<std::unique_ptr<AravisCamera>> AravisCamera::create(const CameraConfig& config,
                                                             std::string role) {
  const std::string where =
      fmt::format("{} (aravis {})", role, config.device.empty() ? "first camera" : config.device);
  const bool by_depth = config.pixel_format.empty();
  const std::optional<PixelFormat> chosen =
      by_depth ? unpackedFormatFor(config.model.bit_depth) : parsePixelFormat(config.pixel_format);
  if (!chosen && by_depth)
    return fail(fmt::format("{}: no pixel format carries bit_depth {}: use 8, 10, 12 or 16", where,
                            config.model.bit_depth));
  if (!chosen)
    return fail(fmt::format("{}: unknown pixel_format '{}'", where, config.pixel_format));
  const PixelFormat format = *chosen;
  if (genicamPixelFormatName(format).empty())
    return fail(
        fmt::format("{}: pixel_format {} is a V4L2 (MIPI CSI-2) packing that GenICam "
                    "cameras do not send; use mono10p or mono10",
                    where, pixelFormatName(format)));
  if (pixelFormatBits(format) != config.model.bit_depth)
    return fail(fmt::format("{}: pixel_format {} carries {} bits but bit_depth is {}", where,
                            pixelFormatName(format), pixelFormatBits(format),
                            config.model.bit_depth));
  if (config.model.width <= 0 || config.model.height <= 0)
    return fail(fmt::format("{}: size {}x{} is not a size", where, config.model.width,
                            config.model.height));
  if (minimumLineBytes(format, config.model.width) == 0)
    return fail(fmt::format("{}: pixel_format {} packs pixels in groups; width {} does not fit",
                            where, pixelFormatName(format), config.model.width));
  if (!(config.rate_hz > 0.0) || !(config.exposure_us > 0.0) || !std::isfinite(config.gain_db))
    return fail(
        fmt::format("{}: rate_hz {}, exposure_us {}, gain_db {}: rate and exposure must be "
                    "positive, gain finite",
                    where, config.rate_hz, config.exposure_us, config.gain_db));
  if (config.trigger != "free_run" && config.trigger != "hardware")
    return fail(fmt::format("{}: trigger '{}' is not free_run or hardware", where, config.trigger));
  if (config.trigger == "hardware" && config.trigger_source.empty())
    return fail(fmt::format("{}: trigger hardware needs a trigger_source", where));
  if (config.buffers < 2)
    return fail(fmt::format("{}: buffers {}: at least 2 (one filling, one handed over)", where,
                            config.buffers));
  if (config.packet_size < 0)
    return fail(fmt::format("{}: packet_size {} is negative", where, config.packet_size));
  return std::unique_ptr<AravisCamera>(new AravisCamera(config, std::move(role), format));
}

AravisCamera::AravisCamera(const CameraConfig& config, std::string role, PixelFormat format)
    : config_(config),
      role_(std::move(role)),
      name_(fmt::format("aravis {}", config.device.empty() ? "first camera" : config.device)),
      format_(format),
      wire_format_(pfncCode(format)),
      line_bytes_(minimumLineBytes(format, config.model.width)) {}

AravisCamera::~AravisCamera() {
  stop();
}

std::string AravisCamera::failure(std::string_view what) const {
  return fmt::format("{} ({}): {}", role_, name_, what);
}

void AravisCamera::onControlLost(void* /*device*/, void* self) {
  // Runs on Aravis's heartbeat thread: only the flag.
  static_cast<AravisCamera*>(self)->control_lost_.store(true, std::memory_order_release);
}

Expected<void> AravisCamera::start() {
  if (camera_) stop();
  last_error_.clear();
  control_lost_.store(false);
  using Step = Expected<void> (AravisCamera::*)();
  constexpr Step kSteps[] = {&AravisCamera::open,
                             &AravisCamera::configurePixelFormat,
                             &AravisCamera::configureRegion,
                             &AravisCamera::configureFrameRate,
                             &AravisCamera::configureExposureAndGain,
                             &AravisCamera::configureTrigger,
                             &AravisCamera::configureTransport,
                             &AravisCamera::startStream};
  for (const Step step : kSteps) {
    auto result = (this->*step)();
    if (!result) {
      last_error_ = result.error().message;
      release();
      return result;
    }
  }
  frame_ids_.restart();
  device_clock_.reset();
  incomplete_since_frame_ = 0;
  if (lost_reported_) {
    ++counters_.reconnects;
    lost_reported_ = false;
  }
  started_once_ = true;
  logger("camera")->info(
      "{} ({}): {} '{}', {}x{} at {},{} {}, {}, exposure {} us, gain {} dB, {}{} buffers of {} "
      "bytes",
      role_, name_, applied_.model, applied_.device_id, applied_.width, applied_.height,
      applied_.offset_x, applied_.offset_y, genicamPixelFormatName(format_),
      applied_.frame_rate_hz > 0.0 ? fmt::format("{} Hz", applied_.frame_rate_hz)
                                   : std::string("triggered"),
      applied_.exposure_us, applied_.gain_db,
      applied_.gige ? fmt::format("packet size {}, resend {}, ", applied_.packet_size,
                                  applied_.packet_resend ? "on" : "off")
                    : std::string(),
      config_.buffers, applied_.payload_bytes);
  return {};
}

Expected<void> AravisCamera::open() {
  GErrorSlot error;
  ArvCamera* camera =
      arv_camera_new(config_.device.empty() ? nullptr : config_.device.c_str(), error.out());
  if (camera == nullptr) {
    if (config_.device.empty())
      return fail(
          failure(fmt::format("no GigE Vision or USB3 Vision camera found ({})", error.message())));
    return fail(
        failure(fmt::format("cannot open camera '{}': {}", config_.device, error.message())));
  }
  camera_.reset(camera);
  applied_ = {};
  applied_.device_id = text(arv_camera_get_device_id(camera, error.out()));
  const std::string vendor = text(arv_camera_get_vendor_name(camera, error.out()));
  const std::string model = text(arv_camera_get_model_name(camera, error.out()));
  applied_.model = fmt::format("{} {}", vendor, model);
  applied_.gige = arv_camera_is_gv_device(camera) != FALSE;
  control_lost_handler_ = g_signal_connect(arv_camera_get_device(camera), "control-lost",
                                           G_CALLBACK(&AravisCamera::onControlLost), this);
  return {};
}

Expected<void> AravisCamera::configurePixelFormat() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  const std::string wanted(genicamPixelFormatName(format_));
  const auto offered = enumerationEntries(camera, "PixelFormat", error);
  if (error) return fail(failure(fmt::format("cannot read PixelFormat: {}", error.message())));
  if (!contains(offered, wanted))
    return fail(failure(fmt::format("pixel format {} (GenICam {}) refused, camera offers {}",
                                    pixelFormatName(format_), wanted, fmt::join(offered, ", "))));
  arv_camera_set_pixel_format_from_string(camera, wanted.c_str(), error.out());
  if (error)
    return fail(failure(fmt::format("cannot set PixelFormat {}: {}", wanted, error.message())));
  const auto got = static_cast<std::uint32_t>(arv_camera_get_pixel_format(camera, error.out()));
  if (error || got != wire_format_)
    return fail(
        failure(fmt::format("PixelFormat reads back as 0x{:08x} after setting {} (0x{:08x})", got,
                            wanted, wire_format_)));
  return {};
}

Expected<void> AravisCamera::configureRegion() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  const int width = config_.model.width;
  const int height = config_.model.height;
  const bool offsets = arv_camera_is_region_offset_available(camera, error.out()) != FALSE;
  // The width and height bounds depend on the offsets: start from the sensor's corner.
  if (offsets) {
    arv_camera_set_integer(camera, "OffsetX", 0, error.out());
    if (!error) arv_camera_set_integer(camera, "OffsetY", 0, error.out());
    if (error)
      return fail(failure(fmt::format("cannot reset OffsetX/OffsetY: {}", error.message())));
  }
  int wmin = 0, wmax = 0, hmin = 0, hmax = 0;
  arv_camera_get_width_bounds(camera, &wmin, &wmax, error.out());
  if (!error) arv_camera_get_height_bounds(camera, &hmin, &hmax, error.out());
  if (error)
    return fail(failure(fmt::format("cannot read Width/Height bounds: {}", error.message())));
  const int winc = std::max(1, arv_camera_get_width_increment(camera, nullptr));
  const int hinc = std::max(1, arv_camera_get_height_increment(camera, nullptr));
  if (!fitsRange(width, wmin, wmax, winc) || !fitsRange(height, hmin, hmax, hinc))
    return fail(failure(fmt::format(
        "size {}x{} (model.width x model.height) not possible: camera offers width {}..{} in steps "
        "of {}, height {}..{} in steps of {}",
        width, height, wmin, wmax, winc, hmin, hmax, hinc)));

  arv_camera_set_integer(camera, "Width", width, error.out());
  if (!error) arv_camera_set_integer(camera, "Height", height, error.out());
  if (error)
    return fail(failure(fmt::format("cannot set size {}x{}: {}", width, height, error.message())));
  if (offsets) {
    // Centred, so that the optical axis stays near the image centre whatever the size.
    const int xinc = std::max(1, arv_camera_get_x_offset_increment(camera, nullptr));
    const int yinc = std::max(1, arv_camera_get_y_offset_increment(camera, nullptr));
    const int x = (wmax - width) / 2 / xinc * xinc;
    const int y = (hmax - height) / 2 / yinc * yinc;
    arv_camera_set_integer(camera, "OffsetX", x, error.out());
    if (!error) arv_camera_set_integer(camera, "OffsetY", y, error.out());
    if (error)
      return fail(failure(fmt::format("cannot set offset {},{}: {}", x, y, error.message())));
  }
  int gx = 0, gy = 0, gw = 0, gh = 0;
  arv_camera_get_region(camera, &gx, &gy, &gw, &gh, error.out());
  if (error) return fail(failure(fmt::format("cannot read the region back: {}", error.message())));
  if (gw != width || gh != height)
    return fail(failure(fmt::format("camera set {}x{} for size {}x{}", gw, gh, width, height)));
  applied_.width = gw;
  applied_.height = gh;
  applied_.offset_x = gx;
  applied_.offset_y = gy;
  return {};
}

Expected<void> AravisCamera::configureFrameRate() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  const bool available = arv_camera_is_frame_rate_available(camera, error.out()) != FALSE;
  if (config_.trigger == "hardware") {
    // The pulses set the rate; a frame rate limit left on would swallow some of them.
    if (available) arv_camera_set_frame_rate(camera, 0.0, nullptr);
    return {};
  }
  if (!available) {
    if (config_.rate_hz != defaultRateHz())
      return fail(failure(fmt::format(
          "camera has no frame rate control (AcquisitionFrameRate): cannot set rate_hz {}",
          config_.rate_hz)));
    logger("camera")->warn("{} ({}): camera has no AcquisitionFrameRate; it runs at its own rate",
                           role_, name_);
    return {};
  }
  double min = 0.0, max = 0.0;
  arv_camera_get_frame_rate_bounds(camera, &min, &max, error.out());
  if (error)
    return fail(
        failure(fmt::format("cannot read AcquisitionFrameRate bounds: {}", error.message())));
  if (config_.rate_hz < min || config_.rate_hz > max)
    return fail(
        failure(fmt::format("rate_hz {} outside the camera's AcquisitionFrameRate {}..{} Hz",
                            config_.rate_hz, min, max)));
  arv_camera_set_frame_rate(camera, config_.rate_hz, error.out());
  if (error)
    return fail(
        failure(fmt::format("cannot set frame rate {} Hz: {}", config_.rate_hz, error.message())));
  const double got = arv_camera_get_frame_rate(camera, error.out());
  if (error || std::abs(got - config_.rate_hz) > 0.01 * config_.rate_hz)
    return fail(
        failure(fmt::format("camera set {} Hz for rate_hz {} ({})", got, config_.rate_hz,
                            error ? error.message() : std::string_view("more than 1% off"))));
  applied_.frame_rate_hz = got;
  return {};
}

Expected<void> AravisCamera::configureExposureAndGain() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  if (arv_camera_is_exposure_auto_available(camera, error.out())) {
    arv_camera_set_exposure_time_auto(camera, ARV_AUTO_OFF, error.out());
    if (error)
      return fail(failure(fmt::format("cannot turn ExposureAuto off: {}", error.message())));
  }
  if (arv_camera_is_exposure_time_available(camera, error.out())) {
    double min = 0.0, max = 0.0;
    arv_camera_get_exposure_time_bounds(camera, &min, &max, error.out());
    if (error)
      return fail(failure(fmt::format("cannot read ExposureTime bounds: {}", error.message())));
    if (config_.exposure_us < min || config_.exposure_us > max)
      return fail(failure(fmt::format("exposure_us {} outside the camera's ExposureTime {}..{} us",
                                      config_.exposure_us, min, max)));
    arv_camera_set_exposure_time(camera, config_.exposure_us, error.out());
    if (error)
      return fail(failure(
          fmt::format("cannot set exposure {} us: {}", config_.exposure_us, error.message())));
    const double got = arv_camera_get_exposure_time(camera, error.out());
    // Cameras round the exposure to whole line times.
    if (error || std::abs(got - config_.exposure_us) > std::max(1.0, 0.02 * config_.exposure_us))
      return fail(failure(
          fmt::format("camera set exposure {} us for exposure_us {}", got, config_.exposure_us)));
    applied_.exposure_us = got;
    if (applied_.frame_rate_hz > 0.0 && got > 1e6 / applied_.frame_rate_hz)
      logger("camera")->warn(
          "{} ({}): exposure {} us is longer than the frame period at {} Hz; "
          "the camera will run slower",
          role_, name_, got, applied_.frame_rate_hz);
  } else if (config_.exposure_us != defaultExposureUs()) {
    return fail(failure(
        fmt::format("camera has no exposure control (ExposureTime): cannot set exposure_us {}",
                    config_.exposure_us)));
  } else {
    logger("camera")->warn(
        "{} ({}): camera has no ExposureTime; frames are stamped with the "
        "nominal {} us",
        role_, name_, config_.exposure_us);
    applied_.exposure_us = config_.exposure_us;
  }

  if (arv_camera_is_gain_auto_available(camera, error.out())) {
    arv_camera_set_gain_auto(camera, ARV_AUTO_OFF, error.out());
    if (error) return fail(failure(fmt::format("cannot turn GainAuto off: {}", error.message())));
  }
  // Only the SFNC Gain is in dB; GainRaw is in the vendor's units, so it is left alone.
  if (arv_camera_is_feature_available(camera, "Gain", error.out())) {
    double min = 0.0, max = 0.0;
    arv_camera_get_float_bounds(camera, "Gain", &min, &max, error.out());
    if (error) return fail(failure(fmt::format("cannot read Gain bounds: {}", error.message())));
    if (config_.gain_db < min || config_.gain_db > max)
      return fail(failure(fmt::format("gain_db {} outside the camera's Gain {}..{} dB",
                                      config_.gain_db, min, max)));
    arv_camera_set_float(camera, "Gain", config_.gain_db, error.out());
    if (error)
      return fail(
          failure(fmt::format("cannot set Gain {} dB: {}", config_.gain_db, error.message())));
    const double got = arv_camera_get_float(camera, "Gain", error.out());
    if (error || std::abs(got - config_.gain_db) > 0.1)
      return fail(
          failure(fmt::format("camera set Gain {} dB for gain_db {}", got, config_.gain_db)));
    applied_.gain_db = got;
  } else if (config_.gain_db != defaultGainDb()) {
    const bool raw = arv_camera_is_feature_available(camera, "GainRaw", nullptr) != FALSE;
    return fail(
        failure(fmt::format("camera has no Gain in dB{}: cannot set gain_db {}",
                            raw ? " (only GainRaw, in its own units)" : "", config_.gain_db)));
  } else {
    applied_.gain_db = config_.gain_db;
  }
  return {};
}

Expected<void> AravisCamera::configureTrigger() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  const bool has_mode =
      arv_camera_is_feature_available(camera, "TriggerMode", error.out()) != FALSE;
  if (config_.trigger == "free_run") {
    if (!has_mode) return {};  // a camera without triggers runs free
    arv_camera_clear_triggers(camera, error.out());
    if (error) return fail(failure(fmt::format("cannot set TriggerMode Off: {}", error.message())));
    return {};
  }

  const std::string& source = config_.trigger_source;
  if (!has_mode || !arv_camera_is_feature_available(camera, "TriggerSource", nullptr))
    return fail(failure("camera has no TriggerMode/TriggerSource: cannot use trigger hardware"));
  const auto sources = enumerationEntries(camera, "TriggerSource", error);
  if (error) return fail(failure(fmt::format("cannot read TriggerSource: {}", error.message())));
  if (!contains(sources, source))
    return fail(failure(fmt::format("trigger_source {} refused, camera offers {}", source,
                                    fmt::join(sources, ", "))));
  // An AcquisitionStart trigger left on would hold the stream back.
  arv_camera_clear_triggers(camera, error.out());
  if (error) return fail(failure(fmt::format("cannot clear triggers: {}", error.message())));
  if (arv_camera_is_feature_available(camera, "TriggerSelector", nullptr)) {
    if (!arv_camera_is_enumeration_entry_available(camera, "TriggerSelector", "FrameStart",
                                                   nullptr))
      return fail(failure("camera has no TriggerSelector FrameStart: cannot use trigger hardware"));
    arv_camera_set_string(camera, "TriggerSelector", "FrameStart", error.out());
    if (error)
      return fail(
          failure(fmt::format("cannot set TriggerSelector FrameStart: {}", error.message())));
  }
  arv_camera_set_string(camera, "TriggerMode", "On", error.out());
  if (!error) arv_camera_set_string(camera, "TriggerSource", source.c_str(), error.out());
  if (error)
    return fail(failure(
        fmt::format("cannot set TriggerMode On, TriggerSource {}: {}", source, error.message())));
  if (arv_camera_is_feature_available(camera, "TriggerActivation", nullptr)) {
    if (!arv_camera_is_enumeration_entry_available(camera, "TriggerActivation", "RisingEdge",
                                                   nullptr))
      return fail(failure("camera has no TriggerActivation RisingEdge"));
    arv_camera_set_string(camera, "TriggerActivation", "RisingEdge", error.out());
    if (error)
      return fail(
          failure(fmt::format("cannot set TriggerActivation RisingEdge: {}", error.message())));
  }
  const std::string mode = text(arv_camera_get_string(camera, "TriggerMode", error.out()));
  const std::string got_source = text(arv_camera_get_string(camera, "TriggerSource", nullptr));
  if (mode != "On" || got_source != source)
    return fail(failure(
        fmt::format("trigger reads back as TriggerMode {}, TriggerSource {}", mode, got_source)));
  return {};
}

Expected<void> AravisCamera::configureTransport() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  if (!applied_.gige) {
    if (config_.packet_size != 0)
      return fail(failure(fmt::format(
          "packet_size {} is for GigE Vision cameras; this one is not (set packet_size: 0)",
          config_.packet_size)));
    if (!config_.packet_resend)
      return fail(failure(
          "packet_resend false is for GigE Vision cameras; this one is not (leave it true)"));
    return {};
  }
  if (config_.packet_size == 0) {
    // Probes with test packets where the camera can; keeps the current size where it cannot.
    applied_.packet_size = arv_camera_gv_auto_packet_size(camera, error.out());
    if (error)
      return fail(failure(fmt::format("packet size negotiation failed: {}", error.message())));
  } else {
    gint64 min = 0, max = 0;
    arv_camera_get_integer_bounds(camera, "GevSCPSPacketSize", &min, &max, error.out());
    if (error)
      return fail(
          failure(fmt::format("cannot read GevSCPSPacketSize bounds: {}", error.message())));
    if (config_.packet_size < min || config_.packet_size > max)
      return fail(failure(fmt::format("packet_size {} outside the camera's {}..{} bytes",
                                      config_.packet_size, min, max)));
    arv_camera_gv_set_packet_size(camera, config_.packet_size, error.out());
    if (error)
      return fail(failure(
          fmt::format("cannot set packet size {}: {}", config_.packet_size, error.message())));
    applied_.packet_size = arv_camera_gv_get_packet_size(camera, error.out());
    if (error || applied_.packet_size != static_cast<unsigned>(config_.packet_size))
      return fail(failure(fmt::format("camera set packet size {} for packet_size {}",
                                      applied_.packet_size, config_.packet_size)));
  }
  return {};
}

Expected<void> AravisCamera::startStream() {
  ArvCamera* camera = camera_.get();
  GErrorSlot error;
  ArvStream* stream = arv_camera_create_stream(camera, nullptr, nullptr, error.out());
  if (stream == nullptr)
    return fail(failure(fmt::format("cannot create the stream: {}", error.message())));
  stream_.reset(stream);
  if (applied_.gige && ARV_IS_GV_STREAM(stream)) {
    g_object_set(stream, "packet-resend",
                 config_.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                       : ARV_GV_STREAM_PACKET_RESEND_NEVER,
                 nullptr);
    applied_.packet_resend = config_.packet_resend;
  }
  const guint payload = arv_camera_get_payload(camera, error.out());
  if (error) return fail(failure(fmt::format("cannot read PayloadSize: {}", error.message())));
  const std::size_t image_bytes = line_bytes_ * static_cast<std::size_t>(config_.model.height);
  if (payload < image_bytes)
    return fail(failure(fmt::format("PayloadSize {} bytes is less than a {}x{} {} image ({} bytes)",
                                    payload, config_.model.width, config_.model.height,
                                    genicamPixelFormatName(format_), image_bytes)));
  applied_.payload_bytes = payload;
  for (int i = 0; i < config_.buffers; ++i)
    arv_stream_push_buffer(stream, arv_buffer_new_allocate(payload));  // the stream owns them

  arv_camera_set_acquisition_mode(camera, ARV_ACQUISITION_MODE_CONTINUOUS, error.out());
  if (error)
    return fail(failure(fmt::format("cannot set AcquisitionMode Continuous: {}", error.message())));
  arv_camera_start_acquisition(camera, error.out());
  if (error) return fail(failure(fmt::format("AcquisitionStart failed: {}", error.message())));
  return {};
}

void AravisCamera::stop() noexcept {
  if (!camera_) return;
  if (!control_lost_.load(std::memory_order_acquire)) {
    GErrorSlot error;
    arv_camera_stop_acquisition(camera_.get(), error.out());
    if (error)
      logger("camera")->warn("{} ({}): AcquisitionStop failed: {}", role_, name_, error.message());
  }
  release();
}

void AravisCamera::release() noexcept {
  stream_.reset();  // joins the stream thread and frees its buffers
  if (camera_ && control_lost_handler_ != 0)
    g_signal_handler_disconnect(arv_camera_get_device(camera_.get()), control_lost_handler_);
  control_lost_handler_ = 0;
  camera_.reset();
}

AravisStreamStatistics AravisCamera::streamStatistics() const {
  AravisStreamStatistics s;
  if (!stream_) return s;
  guint64 completed = 0, failures = 0, underruns = 0;
  arv_stream_get_statistics(stream_.get(), &completed, &failures, &underruns);
  s.completed_buffers = completed;
  s.failed_buffers = failures;
  s.underruns = underruns;
  if (ARV_IS_GV_STREAM(stream_.get())) {
    guint64 resent = 0, missing = 0;
    arv_gv_stream_get_statistics(ARV_GV_STREAM(stream_.get()), &resent, &missing);
    s.resent_packets = resent;
    s.missing_packets = missing;
  }
  return s;
}

void AravisCamera::countIncomplete() {
  ++counters_.incomplete;
  ++incomplete_since_frame_;
}

GrabResult AravisCamera::grab(CameraFrame& into, std::int64_t timeout_ns) {
  if (!stream_) {
    if (last_error_.empty()) last_error_ = failure("grab() before a successful start()");
    return GrabResult::lost;
  }
  const std::int64_t deadline = clockNs(CLOCK_MONOTONIC) + std::max<std::int64_t>(timeout_ns, 0);
  for (;;) {
    if (control_lost_.load(std::memory_order_acquire)) {
      if (!lost_reported_) last_error_ = failure("camera lost (no answer to the heartbeat)");
      lost_reported_ = true;
      return GrabResult::lost;
    }
    const std::int64_t remaining_ns = deadline - clockNs(CLOCK_MONOTONIC);
    if (remaining_ns <= 0) break;
    // Microseconds, rounded up so that a short wait is not a poll.
    ArvBuffer* buffer = arv_stream_timeout_pop_buffer(
        stream_.get(), static_cast<guint64>((remaining_ns + 999) / 1000));
    if (buffer == nullptr) continue;  // the deadline or the lost flag ends the loop

    const ArvBufferPayloadType payload_type = arv_buffer_get_payload_type(buffer);
    const bool image = payload_type == ARV_BUFFER_PAYLOAD_TYPE_IMAGE ||
                       payload_type == ARV_BUFFER_PAYLOAD_TYPE_EXTENDED_CHUNK_DATA;
    if (arv_buffer_get_status(buffer) != ARV_BUFFER_STATUS_SUCCESS || !image ||
        arv_buffer_get_image_width(buffer) != config_.model.width ||
        arv_buffer_get_image_height(buffer) != config_.model.height ||
        static_cast<std::uint32_t>(arv_buffer_get_image_pixel_format(buffer)) != wire_format_) {
      countIncomplete();
      arv_stream_push_buffer(stream_.get(), buffer);
      continue;
    }
    size_t size = 0;
    const auto* data = static_cast<const std::uint8_t*>(arv_buffer_get_image_data(buffer, &size));
    gint x_padding = 0, y_padding = 0;
    arv_buffer_get_image_padding(buffer, &x_padding, &y_padding);
    const UnpackResult unpacked =
        data == nullptr || x_padding < 0
            ? UnpackResult::short_buffer
            : unpackImage(format_, std::span<const std::uint8_t>(data, size),
                          line_bytes_ + static_cast<std::size_t>(x_padding), into.image);
    if (unpacked != UnpackResult::ok) {
      countIncomplete();
      arv_stream_push_buffer(stream_.get(), buffer);
      continue;
    }
    const auto step = frame_ids_.next(arv_buffer_get_frame_id(buffer));
    if (step.stale) {
      ++counters_.incomplete;
      arv_stream_push_buffer(stream_.get(), buffer);
      continue;
    }
    // The damaged buffers since the last good frame fill part of the gap; the rest never came.
    // (A damaged buffer's own frame id is not to be trusted: Aravis sets it from the leader,
    // which may be the packet that was lost.)
    const auto missed = static_cast<std::uint64_t>(step.missed);
    counters_.dropped += missed - std::min(missed, incomplete_since_frame_);
    incomplete_since_frame_ = 0;

    // Aravis stamps the leader's arrival on CLOCK_REALTIME; move it to CLOCK_MONOTONIC.
    const std::int64_t now_mono = clockNs(CLOCK_MONOTONIC);
    const std::int64_t now_real = clockNs(CLOCK_REALTIME);
    const auto system_ns = static_cast<std::int64_t>(arv_buffer_get_system_timestamp(buffer));
    const std::int64_t arrival_ns =
        system_ns > 0 ? std::min(now_mono, system_ns - (now_real - now_mono)) : now_mono;
    const auto device_ns = static_cast<std::int64_t>(arv_buffer_get_timestamp(buffer));
    const std::int64_t exposure_end_ns =
        device_ns > 0 ? device_clock_.map(device_ns, arrival_ns) : arrival_ns;
    const auto half_exposure_ns = static_cast<std::int64_t>(applied_.exposure_us * 500.0);
    arv_stream_push_buffer(stream_.get(), buffer);

    into.meta.sequence = step.sequence;
    into.meta.capture_ns = exposure_end_ns - half_exposure_ns;
    into.meta.host_ns = clockNs(CLOCK_MONOTONIC);
    into.meta.exposure_us = applied_.exposure_us;
    into.meta.gain_db = applied_.gain_db;
    into.meta.format = format_;
    into.meta.capture_clock_monotonic = true;
    ++counters_.frames;
    return GrabResult::frame;
  }
  ++counters_.timeouts;
  return GrabResult::timeout;
}

}  // namespace trainmouse
