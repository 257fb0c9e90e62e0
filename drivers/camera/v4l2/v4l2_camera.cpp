#include "camera/v4l2/v4l2_camera.hpp"

#include <fmt/format.h>
#include <poll.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <ctime>
#include <optional>
#include <span>
#include <utility>

#include "core/logging.hpp"

namespace trainmouse {

namespace {

constexpr v4l2_buf_type kCapture = V4L2_BUF_TYPE_VIDEO_CAPTURE;
constexpr int kMaxBuffers = 64;
// A driver that sets a rate further than this from the asked one has refused it.
constexpr double kRateTolerance = 0.01;

std::int64_t monotonicNs() noexcept {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec * 1'000'000'000LL + ts.tv_nsec;
}

// The warning is formatted only the first time, so that a repeated condition in grab() does
// not allocate.
template <class... Args>
void warnOnce(spdlog::logger& log, bool& warned, fmt::format_string<Args...> f, Args&&... args) {
  if (warned) return;
  warned = true;
  log.warn(fmt::format(f, std::forward<Args>(args)...));
}

struct Control {
  std::uint32_t id = 0;
  const char* name = "";
  ControlRange range;
  bool writable = false;
};

// A control the driver has and does not disable, or nullopt.
std::optional<Control> queryControl(int fd, std::uint32_t id, const char* name) {
  v4l2_queryctrl q{};
  q.id = id;
  if (v4l2::xioctl(fd, VIDIOC_QUERYCTRL, &q) != 0) return std::nullopt;
  if ((q.flags & V4L2_CTRL_FLAG_DISABLED) != 0) return std::nullopt;
  Control c;
  c.id = id;
  c.name = name;
  c.range = {q.minimum, q.maximum, q.step, q.default_value};
  c.writable = (q.flags & (V4L2_CTRL_FLAG_READ_ONLY | V4L2_CTRL_FLAG_GRABBED)) == 0;
  return c;
}

int setControl(int fd, std::uint32_t id, std::int64_t value) {
  v4l2_control c{};
  c.id = id;
  c.value = static_cast<std::int32_t>(value);
  return v4l2::xioctl(fd, VIDIOC_S_CTRL, &c);
}

std::optional<std::int64_t> getControl(int fd, std::uint32_t id) {
  v4l2_control c{};
  c.id = id;
  if (v4l2::xioctl(fd, VIDIOC_G_CTRL, &c) != 0) return std::nullopt;
  return c.value;
}

std::string_view timestampType(std::uint32_t flags) {
  switch (flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) {
    case V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC:
      return "monotonic";
    case V4L2_BUF_FLAG_TIMESTAMP_COPY:
      return "copied from the output side";
    case V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN:
      return "unknown";
    default:
      return "unrecognised";
  }
}

}  // namespace

Expected<std::unique_ptr<V4l2Camera>> V4l2Camera::create(const CameraConfig& config,
                                                         std::string role) {
  const std::string device = config.device.empty() ? std::string("/dev/video0") : config.device;
  const std::string context = fmt::format("{} (v4l2 {}): ", role, device);

  std::optional<PixelFormat> format;
  if (config.pixel_format.empty()) {
    format = unpackedFormatFor(config.model.bit_depth);
    if (!format)
      return fail(
          fmt::format("{}bit_depth {}: no V4L2 greyscale format carries it (8, 10, 12 or "
                      "16), and pixel_format is not set",
                      context, config.model.bit_depth));
  } else {
    format = parsePixelFormat(config.pixel_format);
    if (!format)
      return fail(
          fmt::format("{}pixel_format '{}' is unknown (V4L2 takes mono8, mono10, mono12, "
                      "mono16 or y10p)",
                      context, config.pixel_format));
  }
  auto fourcc = requireV4l2Fourcc(*format, context);
  if (!fourcc) return std::unexpected(fourcc.error());
  if (pixelFormatBits(*format) != config.model.bit_depth)
    return fail(fmt::format("{}pixel_format {} carries {} bits but bit_depth is {}", context,
                            pixelFormatName(*format), pixelFormatBits(*format),
                            config.model.bit_depth));
  if (config.model.width <= 0 || config.model.height <= 0)
    return fail(fmt::format("{}image size {}x{} is not positive", context, config.model.width,
                            config.model.height));
  if (minimumLineBytes(*format, config.model.width) == 0)
    return fail(
        fmt::format("{}pixel_format {} packs 4 pixels in 5 bytes: width {} must be a "
                    "multiple of 4",
                    context, pixelFormatName(*format), config.model.width));
  if (frameIntervalFor(config.rate_hz).rateHz() <= 0.0)
    return fail(fmt::format("{}rate_hz {} is not a usable frame rate", context, config.rate_hz));
  if (!(config.exposure_us > 0.0) || !std::isfinite(config.exposure_us))
    return fail(fmt::format("{}exposure_us {} must be positive", context, config.exposure_us));
  if (!std::isfinite(config.gain_db))
    return fail(fmt::format("{}gain_db {} is not a number", context, config.gain_db));
  if (config.buffers < 2 || config.buffers > kMaxBuffers)
    return fail(fmt::format("{}buffers {} must be 2 .. {}", context, config.buffers, kMaxBuffers));
  if (config.trigger != "free_run")
    return fail(
        fmt::format("{}trigger {}: V4L2 has no standard trigger control; set external "
                    "triggering up in the sensor driver and use trigger free_run",
                    context, config.trigger));
  return std::unique_ptr<V4l2Camera>(new V4l2Camera(config, std::move(role), *format, *fourcc));
}

V4l2Camera::V4l2Camera(const CameraConfig& config, std::string role, PixelFormat format,
                       std::uint32_t fourcc)
    : config_(config),
      role_(std::move(role)),
      device_(config.device.empty() ? std::string("/dev/video0") : config.device),
      name_(fmt::format("v4l2 {}", device_)),
      context_(fmt::format("{} ({}): ", role_, name_)),
      format_(format),
      fourcc_(fourcc),
      log_(logger("camera")) {
  settings_.fourcc = fourcc;
}

V4l2Camera::~V4l2Camera() {
  release();
}

Expected<void> V4l2Camera::open() {
  auto fd = v4l2::openDevice(device_, context_);
  if (!fd) return std::unexpected(fd.error());
  fd_ = std::move(*fd);
  if (auto caps = v4l2::checkCapabilities(fd_.get(), v4l2::Direction::capture, context_); !caps)
    return caps;
  auto negotiated = v4l2::setFormat(fd_.get(), kCapture, format_, fourcc_, config_.model.width,
                                    config_.model.height, context_);
  if (!negotiated) return std::unexpected(negotiated.error());
  if (negotiated->fixed_by_driver)
    log_->info("{}the device is busy and keeps its format; it is the one asked for", context_);
  settings_.stride = negotiated->stride;
  settings_.sizeimage = negotiated->sizeimage;
  frame_bytes_ = negotiated->frame_bytes;
  return {};
}

Expected<void> V4l2Camera::setFrameRate() {
  settings_.rate_hz = 0.0;
  v4l2_streamparm parm{};
  parm.type = kCapture;
  if (const int e = v4l2::xioctl(fd_.get(), VIDIOC_G_PARM, &parm); e != 0) {
    warnOnce(*log_, warned_rate_,
             "{}the driver neither reports nor sets a frame rate (VIDIOC_G_PARM: {}): rate_hz {} "
             "is not applied, frames come at the device's own rate",
             context_, v4l2::errnoName(e), config_.rate_hz);
    return {};
  }
  if ((parm.parm.capture.capability & V4L2_CAP_TIMEPERFRAME) == 0) {
    settings_.rate_hz = FrameInterval{parm.parm.capture.timeperframe.numerator,
                                      parm.parm.capture.timeperframe.denominator}
                            .rateHz();
    warnOnce(*log_, warned_rate_,
             "{}the driver lacks V4L2_CAP_TIMEPERFRAME: rate_hz {} is not applied, the device "
             "runs at {} Hz (0: unknown)",
             context_, config_.rate_hz, settings_.rate_hz);
    return {};
  }
  const FrameInterval want = frameIntervalFor(config_.rate_hz);
  parm = v4l2_streamparm{};
  parm.type = kCapture;
  parm.parm.capture.timeperframe.numerator = want.numerator;
  parm.parm.capture.timeperframe.denominator = want.denominator;
  if (const int e = v4l2::xioctl(fd_.get(), VIDIOC_S_PARM, &parm); e != 0) {
    const std::string offered =
        v4l2::describeFrameRates(fd_.get(), fourcc_, config_.model.width, config_.model.height);
    return fail(fmt::format("{}rate_hz {}: VIDIOC_S_PARM failed with {}{}", context_,
                            config_.rate_hz, v4l2::errnoText(e),
                            offered.empty() ? "" : "; the driver offers " + offered));
  }
  const double got = FrameInterval{parm.parm.capture.timeperframe.numerator,
                                   parm.parm.capture.timeperframe.denominator}
                         .rateHz();
  if (got <= 0.0) {
    warnOnce(*log_, warned_rate_,
             "{}the driver accepted rate_hz {} but reports no frame interval back", context_,
             config_.rate_hz);
    return {};
  }
  if (std::abs(got - config_.rate_hz) > kRateTolerance * config_.rate_hz) {
    const std::string offered =
        v4l2::describeFrameRates(fd_.get(), fourcc_, config_.model.width, config_.model.height);
    return fail(fmt::format("{}rate_hz {} refused, driver set {:g} Hz{}", context_, config_.rate_hz,
                            got, offered.empty() ? "" : "; it offers " + offered));
  }
  settings_.rate_hz = got;
  return {};
}

Expected<void> V4l2Camera::setExposure() {
  const CameraConfig defaults;
  settings_.exposure_control = false;
  settings_.exposure_us = config_.exposure_us;
  const int fd = fd_.get();
  const auto absolute = queryControl(fd, V4L2_CID_EXPOSURE_ABSOLUTE, "V4L2_CID_EXPOSURE_ABSOLUTE");
  if (!absolute || !absolute->writable) {
    if (config_.exposure_us != defaults.exposure_us)
      warnOnce(*log_, warned_exposure_control_,
               "{}exposure_us {} is not applied: the driver has no writable "
               "V4L2_CID_EXPOSURE_ABSOLUTE; mid-exposure times assume it anyway",
               context_, config_.exposure_us);
    return {};
  }
  // Automatic exposure first off, since the absolute control is inactive while it is on.
  if (const auto automatic = queryControl(fd, V4L2_CID_EXPOSURE_AUTO, "V4L2_CID_EXPOSURE_AUTO");
      automatic && automatic->writable) {
    if (const int e = setControl(fd, V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL); e != 0)
      return fail(
          fmt::format("{}exposure_us {}: the driver refuses manual exposure "
                      "(V4L2_CID_EXPOSURE_AUTO = V4L2_EXPOSURE_MANUAL: {})",
                      context_, config_.exposure_us, v4l2::errnoText(e)));
  }
  const std::int64_t value = exposureControlValue(config_.exposure_us, absolute->range);
  if (const int e = setControl(fd, V4L2_CID_EXPOSURE_ABSOLUTE, value); e != 0)
    return fail(
        fmt::format("{}exposure_us {}: setting V4L2_CID_EXPOSURE_ABSOLUTE to {} (100 us "
                    "units, range {}..{}) failed: {}",
                    context_, config_.exposure_us, value, absolute->range.minimum,
                    absolute->range.maximum, v4l2::errnoText(e)));
  const std::int64_t applied = getControl(fd, V4L2_CID_EXPOSURE_ABSOLUTE).value_or(value);
  settings_.exposure_control = true;
  settings_.exposure_us = exposureFromControl(applied);
  if (std::abs(settings_.exposure_us - config_.exposure_us) > 50.0)
    log_->warn(
        "{}exposure_us {} set as {} us (V4L2_CID_EXPOSURE_ABSOLUTE counts 100 us, range "
        "{}..{})",
        context_, config_.exposure_us, settings_.exposure_us, absolute->range.minimum,
        absolute->range.maximum);
  return {};
}

Expected<void> V4l2Camera::setGain() {
  const CameraConfig defaults;
  settings_.gain_control = false;
  settings_.gain_db = config_.gain_db;
  const int fd = fd_.get();
  auto gain = queryControl(fd, V4L2_CID_GAIN, "V4L2_CID_GAIN");
  if (!gain || !gain->writable)
    gain = queryControl(fd, V4L2_CID_ANALOGUE_GAIN, "V4L2_CID_ANALOGUE_GAIN");
  if (!gain || !gain->writable) {
    if (config_.gain_db != defaults.gain_db)
      warnOnce(*log_, warned_gain_control_,
               "{}gain_db {} is not applied: the driver has no writable V4L2_CID_GAIN or "
               "V4L2_CID_ANALOGUE_GAIN",
               context_, config_.gain_db);
    return {};
  }
  if (const auto automatic = queryControl(fd, V4L2_CID_AUTOGAIN, "V4L2_CID_AUTOGAIN");
      automatic && automatic->writable) {
    if (const int e = setControl(fd, V4L2_CID_AUTOGAIN, 0); e != 0)
      return fail(
          fmt::format("{}gain_db {}: the driver refuses to switch automatic gain off "
                      "(V4L2_CID_AUTOGAIN = 0: {})",
                      context_, config_.gain_db, v4l2::errnoText(e)));
  }
  const auto value = gainControlValue(config_.gain_db, gain->range);
  if (!value) {
    if (config_.gain_db != defaults.gain_db)
      warnOnce(*log_, warned_gain_control_,
               "{}gain_db {} is not applied: {} has default {}, so no value of it means 0 dB",
               context_, config_.gain_db, gain->name, gain->range.default_value);
    return {};
  }
  if (const int e = setControl(fd, gain->id, *value); e != 0)
    return fail(fmt::format("{}gain_db {}: setting {} to {} (range {}..{}) failed: {}", context_,
                            config_.gain_db, gain->name, *value, gain->range.minimum,
                            gain->range.maximum, v4l2::errnoText(e)));
  const std::int64_t applied = getControl(fd, gain->id).value_or(*value);
  settings_.gain_control = true;
  settings_.gain_db = gainFromControl(applied, gain->range).value_or(config_.gain_db);
  if (std::abs(settings_.gain_db - config_.gain_db) > 0.5)
    log_->warn("{}gain_db {} set as {:.2f} dB ({} = {}, default {} taken as 0 dB, range {}..{})",
               context_, config_.gain_db, settings_.gain_db, gain->name, applied,
               gain->range.default_value, gain->range.minimum, gain->range.maximum);
  return {};
}

Expected<void> V4l2Camera::startStreaming() {
  const int fd = fd_.get();
  auto buffers = v4l2::mapBuffers(fd, kCapture, config_.buffers, frame_bytes_, context_);
  if (!buffers) return std::unexpected(buffers.error());
  buffers_ = std::move(*buffers);
  settings_.buffers = static_cast<int>(buffers_.size());
  if (settings_.buffers < config_.buffers)
    log_->info("{}buffers: asked for {}, the driver gave {}", context_, config_.buffers,
               settings_.buffers);
  for (std::uint32_t i = 0; i < buffers_.size(); ++i) {
    v4l2_buffer buf{};
    buf.type = kCapture;
    buf.memory = V4L2_MEMORY_MMAP;
    buf.index = i;
    if (const int e = v4l2::xioctl(fd, VIDIOC_QBUF, &buf); e != 0)
      return fail(fmt::format("{}buffers: VIDIOC_QBUF of buffer {} failed: {}", context_, i,
                              v4l2::errnoText(e)));
  }
  v4l2_buf_type type = kCapture;
  if (const int e = v4l2::xioctl(fd, VIDIOC_STREAMON, &type); e != 0)
    return fail(fmt::format("{}VIDIOC_STREAMON failed: {}", context_, v4l2::errnoText(e)));
  streaming_ = true;
  return {};
}

Expected<void> V4l2Camera::start() {
  if (fd_) return fail(fmt::format("{}start() while the device is open: stop() first", context_));
  last_error_.clear();
  settings_ = V4l2StreamSettings{};
  settings_.fourcc = fourcc_;
  Expected<void> result = open();
  if (result) result = setFrameRate();
  if (result) result = setExposure();
  if (result) result = setGain();
  if (result) result = startStreaming();
  if (!result) {
    release();
    last_error_ = result.error().message;
    return result;
  }
  sequence_.newStream();
  last_stamp_us_ = -1;
  if (was_lost_) {
    ++counters_.reconnects;
    was_lost_ = false;
  }
  log_->info(
      "{}streaming {} {}x{}, {} bytes per line, {:g} Hz, {} buffers, exposure {:g} us{}, "
      "gain {:g} dB{}",
      context_, fourccName(fourcc_), config_.model.width, config_.model.height, settings_.stride,
      settings_.rate_hz, settings_.buffers, settings_.exposure_us,
      settings_.exposure_control ? "" : " (not set: no control)", settings_.gain_db,
      settings_.gain_control ? "" : " (not set: no control)");
  return {};
}

void V4l2Camera::release() noexcept {
  if (fd_) {
    v4l2_buf_type type = kCapture;
    // Also when STREAMON never came: STREAMOFF takes back buffers queued before it.
    if (streaming_ || !buffers_.empty()) (void)v4l2::xioctl(fd_.get(), VIDIOC_STREAMOFF, &type);
    buffers_.clear();  // unmapped before the driver is asked to free them
    v4l2::releaseBuffers(fd_.get(), kCapture);
    fd_.reset();
  }
  buffers_.clear();
  streaming_ = false;
}

void V4l2Camera::stop() noexcept {
  release();
}

GrabResult V4l2Camera::lose(std::string message) {
  last_error_ = std::move(message);
  was_lost_ = true;
  log_->error(last_error_);
  return GrabResult::lost;
}

bool V4l2Camera::requeue(const v4l2_buffer& buf) {
  v4l2_buffer again{};
  again.type = kCapture;
  again.memory = V4L2_MEMORY_MMAP;
  again.index = buf.index;
  if (const int e = v4l2::xioctl(fd_.get(), VIDIOC_QBUF, &again); e != 0) {
    lose(fmt::format("{}VIDIOC_QBUF of buffer {} failed: {}", context_, buf.index,
                     v4l2::errnoText(e)));
    return false;
  }
  return true;
}

bool V4l2Camera::takeBuffer(const v4l2_buffer& buf, CameraFrame& into, std::int64_t host_ns) {
  SequenceTracker::Step step = sequence_.next(buf.sequence);
  const std::int64_t stamp_us =
      static_cast<std::int64_t>(buf.timestamp.tv_sec) * 1'000'000 + buf.timestamp.tv_usec;
  const bool same_stamp = stamp_us == last_stamp_us_;
  last_stamp_us_ = stamp_us;
  if (step.repeated && !same_stamp) {
    warnOnce(*log_, warned_unnumbered_,
             "{}the driver does not advance its frame counter (sequence {}): frames are numbered "
             "here, and dropped frames cannot be counted",
             context_, buf.sequence);
    step = sequence_.unnumbered();
  }
  counters_.dropped += step.missed;
  if (step.restarted)
    warnOnce(*log_, warned_restart_,
             "{}the driver's frame counter went back (to {}); sequence numbers go on from {}",
             context_, buf.sequence, step.sequence);
  if (step.repeated) {
    warnOnce(*log_, warned_repeat_,
             "{}the driver delivered frame {} again; repeated frames are skipped", context_,
             buf.sequence);
    return false;
  }
  if ((buf.flags & V4L2_BUF_FLAG_ERROR) != 0 || buf.bytesused < frame_bytes_) {
    ++counters_.incomplete;
    return false;
  }
  const v4l2::MappedBuffer& mapped = buffers_[buf.index];
  const std::span<const std::uint8_t> bytes(mapped.data(),
                                            std::min<std::size_t>(buf.bytesused, mapped.length()));
  const UnpackResult unpacked = unpackImage(format_, bytes, settings_.stride, into.image);
  if (unpacked != UnpackResult::ok) {
    ++counters_.incomplete;
    if (unpacked == UnpackResult::bad_destination)
      warnOnce(*log_, warned_unpack_,
               "{}the frame pool's image is not {}x{} {}: frames cannot be delivered", context_,
               config_.model.width, config_.model.height,
               unpackedDepth(format_) == CV_8U ? "CV_8UC1" : "CV_16UC1");
    return false;
  }
  const CaptureTime time = midExposureTime(buf.timestamp.tv_sec, buf.timestamp.tv_usec, buf.flags,
                                           settings_.exposure_us, host_ns);
  if (!time.from_device) {
    settings_.device_timestamps = false;
    warnOnce(*log_, warned_clock_,
             "{}buffers are not stamped with CLOCK_MONOTONIC (timestamp type {}): capture times "
             "come from the dequeue time, late by the transfer",
             context_, timestampType(buf.flags));
  }
  FrameMeta& meta = into.meta;
  meta.sequence = step.sequence;
  meta.capture_ns = time.capture_ns;
  meta.host_ns = host_ns;
  meta.exposure_us = settings_.exposure_us;
  meta.gain_db = settings_.gain_db;
  meta.format = format_;
  meta.capture_clock_monotonic = true;
  return true;
}

GrabResult V4l2Camera::grab(CameraFrame& into, std::int64_t timeout_ns) {
  if (!streaming_) {
    if (last_error_.empty()) last_error_ = context_ + "grab() before start()";
    return GrabResult::lost;
  }
  const int fd = fd_.get();
  const std::int64_t deadline = monotonicNs() + std::max<std::int64_t>(timeout_ns, 0);
  for (;;) {
    v4l2_buffer buf{};
    buf.type = kCapture;
    buf.memory = V4L2_MEMORY_MMAP;
    const int e = v4l2::xioctl(fd, VIDIOC_DQBUF, &buf);
    if (e == 0) {
      const std::int64_t host_ns = monotonicNs();
      if (buf.index >= buffers_.size())
        return lose(fmt::format("{}VIDIOC_DQBUF returned buffer {} of {}", context_, buf.index,
                                buffers_.size()));
      const bool good = takeBuffer(buf, into, host_ns);
      if (!requeue(buf)) return GrabResult::lost;
      if (good) {
        ++counters_.frames;
        return GrabResult::frame;
      }
      // Damaged or repeated: wait on for a good one, but not past the deadline even when the
      // driver has damaged buffers ready without pause.
      if (monotonicNs() >= deadline) {
        ++counters_.timeouts;
        return GrabResult::timeout;
      }
      continue;
    }
    if (e == EAGAIN) {
      const std::int64_t remaining = deadline - monotonicNs();
      if (remaining <= 0) {
        ++counters_.timeouts;
        return GrabResult::timeout;
      }
      pollfd pfd{fd, POLLIN, 0};
      const timespec wait{remaining / 1'000'000'000, remaining % 1'000'000'000};
      const int r = ::ppoll(&pfd, 1, &wait, nullptr);
      if (r < 0) {
        if (errno == EINTR) continue;
        return lose(fmt::format("{}ppoll failed: {}", context_, v4l2::errnoText(errno)));
      }
      if (r == 0) {
        ++counters_.timeouts;
        return GrabResult::timeout;
      }
      if ((pfd.revents & (POLLERR | POLLHUP | POLLNVAL)) != 0)
        return lose(
            fmt::format("{}the device reports an error (poll revents 0x{:x}): it was "
                        "unplugged or its driver stopped streaming",
                        context_, static_cast<unsigned>(pfd.revents)));
      continue;
    }
    if (e == ENODEV)
      return lose(fmt::format("{}the device is gone (VIDIOC_DQBUF: ENODEV)", context_));
    if (e == EIO)
      return lose(fmt::format("{}the driver reports an I/O error (VIDIOC_DQBUF: EIO)", context_));
    return lose(fmt::format("{}VIDIOC_DQBUF failed: {}", context_, v4l2::errnoText(e)));
  }
}

}  // namespace trainmouse
