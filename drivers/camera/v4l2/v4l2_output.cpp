#include "camera/v4l2/v4l2_output.hpp"

#include <fmt/format.h>
#include <poll.h>

#include <algorithm>
#include <cerrno>
#include <ctime>
#include <span>

#include "camera/v4l2/v4l2_formats.hpp"
#include "core/logging.hpp"

namespace trainmouse {

namespace {

constexpr v4l2_buf_type kOutput = V4L2_BUF_TYPE_VIDEO_OUTPUT;

std::int64_t monotonicNs() noexcept {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec * 1'000'000'000LL + ts.tv_nsec;
}

}  // namespace

Expected<std::unique_ptr<V4l2OutputFeeder>> V4l2OutputFeeder::open(
    const V4l2OutputOptions& options) {
  const std::string context = fmt::format("v4l2 output {}: ", options.device);
  if (options.device.empty()) return fail("v4l2 output: no device given");
  auto fourcc = requireV4l2Fourcc(options.format, context);
  if (!fourcc) return std::unexpected(fourcc.error());
  if (options.width <= 0 || options.height <= 0)
    return fail(
        fmt::format("{}image size {}x{} is not positive", context, options.width, options.height));
  if (minimumLineBytes(options.format, options.width) == 0)
    return fail(fmt::format("{}{} packs 4 pixels in 5 bytes: width {} must be a multiple of 4",
                            context, pixelFormatName(options.format), options.width));
  if (options.buffers < 2 || options.buffers > 64)
    return fail(fmt::format("{}buffers {} must be 2 .. 64", context, options.buffers));
  std::unique_ptr<V4l2OutputFeeder> feeder(new V4l2OutputFeeder(options, *fourcc));
  if (auto opened = feeder->openDevice(); !opened) return std::unexpected(opened.error());
  return feeder;
}

V4l2OutputFeeder::V4l2OutputFeeder(const V4l2OutputOptions& options, std::uint32_t fourcc)
    : options_(options),
      fourcc_(fourcc),
      name_(fmt::format("v4l2 output {}", options.device)),
      context_(name_ + ": "),
      log_(logger("camera")) {}

V4l2OutputFeeder::~V4l2OutputFeeder() {
  release();
}

Expected<void> V4l2OutputFeeder::openDevice() {
  auto fd = v4l2::openDevice(options_.device, context_);
  if (!fd) return std::unexpected(fd.error());
  fd_ = std::move(*fd);
  if (auto caps = v4l2::checkCapabilities(fd_.get(), v4l2::Direction::output, context_); !caps)
    return caps;
  auto negotiated = v4l2::setFormat(fd_.get(), kOutput, options_.format, fourcc_, options_.width,
                                    options_.height, context_);
  if (!negotiated) return std::unexpected(negotiated.error());
  stride_ = negotiated->stride;
  sizeimage_ = negotiated->sizeimage;
  frame_bytes_ = negotiated->frame_bytes;
  setFrameRate();
  auto buffers = v4l2::mapBuffers(fd_.get(), kOutput, options_.buffers, frame_bytes_, context_);
  if (!buffers) {
    v4l2::releaseBuffers(fd_.get(), kOutput);
    return std::unexpected(buffers.error());
  }
  buffers_ = std::move(*buffers);
  free_.reserve(buffers_.size());
  for (std::uint32_t i = 0; i < buffers_.size(); ++i) free_.push_back(i);
  v4l2_buf_type type = kOutput;
  if (const int e = v4l2::xioctl(fd_.get(), VIDIOC_STREAMON, &type); e != 0) {
    release();
    return fail(fmt::format("{}VIDIOC_STREAMON failed: {}", context_, v4l2::errnoText(e)));
  }
  streaming_ = true;
  log_->info("{}writing {} {}x{}, {} bytes per line, {} buffers", context_, fourccName(fourcc_),
             options_.width, options_.height, stride_, buffers_.size());
  return {};
}

void V4l2OutputFeeder::setFrameRate() {
  if (options_.rate_hz <= 0.0) return;
  v4l2_streamparm parm{};
  parm.type = kOutput;
  if (v4l2::xioctl(fd_.get(), VIDIOC_G_PARM, &parm) != 0 ||
      (parm.parm.output.capability & V4L2_CAP_TIMEPERFRAME) == 0) {
    log_->warn("{}the driver does not take a frame rate; frames go at the writer's pace", context_);
    return;
  }
  const FrameInterval want = frameIntervalFor(options_.rate_hz);
  parm = v4l2_streamparm{};
  parm.type = kOutput;
  parm.parm.output.timeperframe.numerator = want.numerator;
  parm.parm.output.timeperframe.denominator = want.denominator;
  if (const int e = v4l2::xioctl(fd_.get(), VIDIOC_S_PARM, &parm); e != 0)
    log_->warn("{}VIDIOC_S_PARM for {} Hz failed: {}", context_, options_.rate_hz,
               v4l2::errnoText(e));
}

Expected<void> V4l2OutputFeeder::reclaim(std::int64_t timeout_ns) {
  const std::int64_t deadline = monotonicNs() + std::max<std::int64_t>(timeout_ns, 0);
  for (;;) {
    v4l2_buffer buf{};
    buf.type = kOutput;
    buf.memory = V4L2_MEMORY_MMAP;
    const int e = v4l2::xioctl(fd_.get(), VIDIOC_DQBUF, &buf);
    if (e == 0) {
      if (buf.index >= buffers_.size())
        return fail(fmt::format("{}VIDIOC_DQBUF returned buffer {} of {}", context_, buf.index,
                                buffers_.size()));
      free_.push_back(buf.index);
      return {};
    }
    if (e != EAGAIN)
      return fail(fmt::format("{}VIDIOC_DQBUF failed: {}", context_, v4l2::errnoText(e)));
    const std::int64_t remaining = deadline - monotonicNs();
    if (remaining <= 0)
      return fail(fmt::format("{}no buffer came back from the driver within {} ms", context_,
                              timeout_ns / 1'000'000));
    pollfd pfd{fd_.get(), POLLOUT, 0};
    const timespec wait{remaining / 1'000'000'000, remaining % 1'000'000'000};
    const int r = ::ppoll(&pfd, 1, &wait, nullptr);
    if (r < 0 && errno != EINTR)
      return fail(fmt::format("{}ppoll failed: {}", context_, v4l2::errnoText(errno)));
    if (r > 0 && (pfd.revents & (POLLERR | POLLHUP | POLLNVAL)) != 0)
      return fail(fmt::format("{}the device reports an error (poll revents 0x{:x})", context_,
                              static_cast<unsigned>(pfd.revents)));
  }
}

Expected<void> V4l2OutputFeeder::write(const cv::Mat& image, std::uint32_t sequence,
                                       std::int64_t timestamp_ns, std::int64_t timeout_ns) {
  if (!streaming_) return fail(context_ + "not streaming");
  if (image.rows != options_.height || image.cols != options_.width || image.channels() != 1 ||
      image.depth() != unpackedDepth(options_.format))
    return fail(
        fmt::format("{}frame {} is {}x{} with {} channel(s) of depth {}; {} needs {}x{} "
                    "{}",
                    context_, sequence, image.cols, image.rows, image.channels(), image.depth(),
                    pixelFormatName(options_.format), options_.width, options_.height,
                    unpackedDepth(options_.format) == CV_8U ? "CV_8UC1" : "CV_16UC1"));
  if (free_.empty()) {
    if (auto r = reclaim(timeout_ns); !r) return r;
  }
  const std::uint32_t index = free_.back();
  const v4l2::MappedBuffer& mapped = buffers_[index];
  const UnpackResult packed = packImage(options_.format, image, stride_,
                                        std::span<std::uint8_t>(mapped.data(), mapped.length()));
  if (packed != UnpackResult::ok)
    return fail(fmt::format("{}frame {}: cannot pack as {}: {}", context_, sequence,
                            pixelFormatName(options_.format), unpackResultName(packed)));
  v4l2_buffer buf{};
  buf.type = kOutput;
  buf.memory = V4L2_MEMORY_MMAP;
  buf.index = index;
  buf.field = V4L2_FIELD_NONE;
  buf.bytesused = static_cast<std::uint32_t>(std::min(sizeimage_, mapped.length()));
  buf.sequence = sequence;
  buf.timestamp.tv_sec = timestamp_ns / 1'000'000'000;
  buf.timestamp.tv_usec = (timestamp_ns % 1'000'000'000) / 1'000;
  if (const int e = v4l2::xioctl(fd_.get(), VIDIOC_QBUF, &buf); e != 0)
    return fail(fmt::format("{}frame {}: VIDIOC_QBUF of buffer {} failed: {}", context_, sequence,
                            index, v4l2::errnoText(e)));
  free_.pop_back();
  ++frames_written_;
  return {};
}

void V4l2OutputFeeder::release() noexcept {
  if (fd_) {
    v4l2_buf_type type = kOutput;
    if (streaming_ || !buffers_.empty()) (void)v4l2::xioctl(fd_.get(), VIDIOC_STREAMOFF, &type);
    buffers_.clear();
    v4l2::releaseBuffers(fd_.get(), kOutput);
    fd_.reset();
  }
  buffers_.clear();
  free_.clear();
  streaming_ = false;
}

}  // namespace trainmouse
