#include "camera/v4l2/v4l2_device.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <sys/ioctl.h>
#include <sys/stat.h>

#include <cerrno>
#include <cstring>

#include "camera/v4l2/v4l2_formats.hpp"

namespace trainmouse::v4l2 {

namespace {

// Enumerations are cut here: an error message lists what the driver offers, not all of it.
constexpr int kMaxListed = 8;

std::string_view fileKind(mode_t mode) {
  if (S_ISREG(mode)) return "a regular file";
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a device file";
}

std::string capabilityNames(std::uint32_t caps) {
  struct Name {
    std::uint32_t bit;
    const char* text;
  };
  constexpr Name kNames[] = {
      {V4L2_CAP_VIDEO_CAPTURE, "video capture"},
      {V4L2_CAP_VIDEO_CAPTURE_MPLANE, "multi-planar video capture"},
      {V4L2_CAP_VIDEO_OUTPUT, "video output"},
      {V4L2_CAP_VIDEO_OUTPUT_MPLANE, "multi-planar video output"},
      {V4L2_CAP_VIDEO_M2M, "memory-to-memory"},
      {V4L2_CAP_VIDEO_M2M_MPLANE, "multi-planar memory-to-memory"},
      {V4L2_CAP_META_CAPTURE, "metadata capture"},
      {V4L2_CAP_VBI_CAPTURE, "VBI capture"},
      {V4L2_CAP_SDR_CAPTURE, "SDR capture"},
      {V4L2_CAP_TUNER, "tuner"},
      {V4L2_CAP_RADIO, "radio"},
      {V4L2_CAP_TOUCH, "touch"},
      {V4L2_CAP_STREAMING, "streaming I/O"},
      {V4L2_CAP_READWRITE, "read/write I/O"},
  };
  std::string out;
  for (const auto& n : kNames) {
    if ((caps & n.bit) == 0) continue;
    if (!out.empty()) out += ", ";
    out += n.text;
  }
  return out.empty() ? std::string("nothing") : out;
}

std::string frameSizes(int fd, std::uint32_t fourcc) {
  std::string out;
  v4l2_frmsizeenum size{};
  size.pixel_format = fourcc;
  for (size.index = 0; size.index < kMaxListed; ++size.index) {
    if (xioctl(fd, VIDIOC_ENUM_FRAMESIZES, &size) != 0) break;
    if (!out.empty()) out += ", ";
    if (size.type == V4L2_FRMSIZE_TYPE_DISCRETE) {
      out += fmt::format("{}x{}", size.discrete.width, size.discrete.height);
    } else {
      out += fmt::format("{}x{}..{}x{}", size.stepwise.min_width, size.stepwise.min_height,
                         size.stepwise.max_width, size.stepwise.max_height);
      break;  // a range is the only entry
    }
  }
  return out;
}

std::string fieldName(std::uint32_t field) {
  switch (field) {
    case V4L2_FIELD_ANY:
      return "any";
    case V4L2_FIELD_NONE:
      return "progressive";
    case V4L2_FIELD_TOP:
      return "top field";
    case V4L2_FIELD_BOTTOM:
      return "bottom field";
    case V4L2_FIELD_INTERLACED:
    case V4L2_FIELD_INTERLACED_TB:
    case V4L2_FIELD_INTERLACED_BT:
      return "interlaced";
    case V4L2_FIELD_SEQ_TB:
    case V4L2_FIELD_SEQ_BT:
      return "sequential fields";
    case V4L2_FIELD_ALTERNATE:
      return "alternate fields";
    default:
      return fmt::format("field {}", field);
  }
}

}  // namespace

int xioctl(int fd, unsigned long request, void* arg) noexcept {
  for (;;) {
    if (::ioctl(fd, request, arg) == 0) return 0;
    if (errno != EINTR) return errno;
  }
}

std::string_view errnoName(int e) noexcept {
  const char* s = ::strerrorname_np(e);
  return s != nullptr ? s : "unknown errno";
}

std::string errnoText(int e) {
  const char* d = ::strerrordesc_np(e);
  return fmt::format("{} ({})", errnoName(e), d != nullptr ? d : "unknown error");
}

Expected<UniqueFd> openDevice(const std::string& path, std::string_view context) {
  UniqueFd fd(::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC));
  if (!fd) {
    const int e = errno;
    switch (e) {
      case ENOENT:
        return fail(fmt::format(
            "{}cannot open {}: no such device node ({}); is the device connected and its driver "
            "loaded?",
            context, path, errnoName(e)));
      case EACCES:
      case EPERM:
        return fail(fmt::format(
            "{}cannot open {}: permission denied ({}); the service user needs access to it "
            "(group video)",
            context, path, errnoName(e)));
      case ENODEV:
      case ENXIO:
        return fail(fmt::format("{}cannot open {}: no device behind the node ({})", context, path,
                                errnoName(e)));
      default:
        return fail(fmt::format("{}cannot open {}: {}", context, path, errnoText(e)));
    }
  }
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0)
    return fail(fmt::format("{}cannot stat {}: {}", context, path, errnoText(errno)));
  if (!S_ISCHR(st.st_mode))
    return fail(fmt::format("{}{} is not a V4L2 device: it is {}, not a character device", context,
                            path, fileKind(st.st_mode)));
  return fd;
}

Expected<void> checkCapabilities(int fd, Direction direction, std::string_view context) {
  v4l2_capability cap{};
  if (const int e = xioctl(fd, VIDIOC_QUERYCAP, &cap); e != 0) {
    if (e == ENOTTY || e == EINVAL)
      return fail(fmt::format("{}not a V4L2 device: VIDIOC_QUERYCAP failed with {}", context,
                              errnoName(e)));
    return fail(fmt::format("{}VIDIOC_QUERYCAP failed: {}", context, errnoText(e)));
  }
  const std::uint32_t caps =
      (cap.capabilities & V4L2_CAP_DEVICE_CAPS) != 0 ? cap.device_caps : cap.capabilities;
  const auto driver =
      std::string_view(reinterpret_cast<const char*>(cap.driver),
                       ::strnlen(reinterpret_cast<const char*>(cap.driver), sizeof(cap.driver)));
  const std::uint32_t single =
      direction == Direction::capture ? V4L2_CAP_VIDEO_CAPTURE : V4L2_CAP_VIDEO_OUTPUT;
  const std::uint32_t multi = direction == Direction::capture ? V4L2_CAP_VIDEO_CAPTURE_MPLANE
                                                              : V4L2_CAP_VIDEO_OUTPUT_MPLANE;
  const char* what = direction == Direction::capture ? "capture" : "output";
  if ((caps & single) == 0) {
    if ((caps & multi) != 0)
      return fail(
          fmt::format("{}driver {} offers only multi-planar video {} (V4L2_CAP_VIDEO_{}_MPLANE); "
                      "single-planar video {} (V4L2_CAP_VIDEO_{}) is needed",
                      context, driver, what, direction == Direction::capture ? "CAPTURE" : "OUTPUT",
                      what, direction == Direction::capture ? "CAPTURE" : "OUTPUT"));
    return fail(
        fmt::format("{}driver {} is not a video {} device (V4L2_CAP_VIDEO_{} missing; "
                    "it offers {})",
                    context, driver, what, direction == Direction::capture ? "CAPTURE" : "OUTPUT",
                    capabilityNames(caps)));
  }
  if ((caps & V4L2_CAP_STREAMING) == 0)
    return fail(fmt::format(
        "{}driver {} has no streaming I/O (V4L2_CAP_STREAMING missing; it offers {}): mmap "
        "streaming is needed",
        context, driver, capabilityNames(caps)));
  return {};
}

std::string describeOffers(int fd, v4l2_buf_type type) {
  std::string out;
  v4l2_fmtdesc desc{};
  desc.type = type;
  for (desc.index = 0; desc.index < kMaxListed; ++desc.index) {
    if (xioctl(fd, VIDIOC_ENUM_FMT, &desc) != 0) break;
    if (!out.empty()) out += ", ";
    out += fourccName(desc.pixelformat);
    if (const std::string sizes = frameSizes(fd, desc.pixelformat); !sizes.empty())
      out += fmt::format(" ({})", sizes);
  }
  return out.empty() ? std::string("no formats (VIDIOC_ENUM_FMT lists none)") : out;
}

std::string describeFrameRates(int fd, std::uint32_t fourcc, int width, int height) {
  std::string out;
  v4l2_frmivalenum ival{};
  ival.pixel_format = fourcc;
  ival.width = static_cast<std::uint32_t>(width);
  ival.height = static_cast<std::uint32_t>(height);
  for (ival.index = 0; ival.index < kMaxListed; ++ival.index) {
    if (xioctl(fd, VIDIOC_ENUM_FRAMEINTERVALS, &ival) != 0) break;
    if (!out.empty()) out += ", ";
    if (ival.type == V4L2_FRMIVAL_TYPE_DISCRETE) {
      out += fmt::format(
          "{:g}", FrameInterval{ival.discrete.numerator, ival.discrete.denominator}.rateHz());
    } else {
      // The longest interval is the lowest rate.
      out += fmt::format(
          "{:g}..{:g}",
          FrameInterval{ival.stepwise.max.numerator, ival.stepwise.max.denominator}.rateHz(),
          FrameInterval{ival.stepwise.min.numerator, ival.stepwise.min.denominator}.rateHz());
      break;
    }
  }
  return out.empty() ? out : out + " Hz";
}

Expected<NegotiatedFormat> setFormat(int fd, v4l2_buf_type type, PixelFormat format,
                                     std::uint32_t fourcc, int width, int height,
                                     std::string_view context) {
  const std::string asked = fmt::format("{} {}x{}", fourccName(fourcc), width, height);
  v4l2_format f{};
  f.type = type;
  f.fmt.pix.width = static_cast<std::uint32_t>(width);
  f.fmt.pix.height = static_cast<std::uint32_t>(height);
  f.fmt.pix.pixelformat = fourcc;
  f.fmt.pix.field = V4L2_FIELD_NONE;
  NegotiatedFormat out;
  if (int e = xioctl(fd, VIDIOC_S_FMT, &f); e != 0) {
    // Another user (a loopback's producer, a streaming reader) holds the format: take it as it
    // is if it is exactly ours, which the checks below decide.
    if (e != EBUSY)
      return fail(fmt::format("{}format {} refused: VIDIOC_S_FMT failed with {}; driver offers {}",
                              context, asked, errnoText(e), describeOffers(fd, type)));
    f = v4l2_format{};
    f.type = type;
    if (e = xioctl(fd, VIDIOC_G_FMT, &f); e != 0)
      return fail(
          fmt::format("{}format {}: the device is busy (VIDIOC_S_FMT: EBUSY) and "
                      "VIDIOC_G_FMT failed with {}",
                      context, asked, errnoText(e)));
    out.fixed_by_driver = true;
  }
  const v4l2_pix_format& got = f.fmt.pix;
  const bool progressive = got.field == V4L2_FIELD_NONE || got.field == V4L2_FIELD_ANY;
  if (got.pixelformat != fourcc || got.width != static_cast<std::uint32_t>(width) ||
      got.height != static_cast<std::uint32_t>(height) || !progressive)
    return fail(fmt::format(
        "{}format {} progressive refused, driver set {} {}x{} {}{}; driver "
        "offers {}",
        context, asked, fourccName(got.pixelformat), got.width, got.height, fieldName(got.field),
        out.fixed_by_driver ? " (it is busy: the format is fixed)" : "", describeOffers(fd, type)));
  const std::size_t line = minimumLineBytes(format, width);
  out.stride = got.bytesperline != 0 ? got.bytesperline : line;
  if (out.stride < line)
    return fail(
        fmt::format("{}format {}: driver's bytesperline {} is shorter than a line of {} "
                    "bytes",
                    context, asked, got.bytesperline, line));
  out.frame_bytes = out.stride * static_cast<std::size_t>(height);
  out.sizeimage = got.sizeimage;
  if (out.sizeimage < out.frame_bytes)
    return fail(
        fmt::format("{}format {}: driver's sizeimage {} is less than height {} x "
                    "bytesperline {} = {} bytes",
                    context, asked, got.sizeimage, height, out.stride, out.frame_bytes));
  return out;
}

Expected<std::vector<MappedBuffer>> mapBuffers(int fd, v4l2_buf_type type, int count,
                                               std::size_t min_bytes, std::string_view context) {
  v4l2_requestbuffers req{};
  req.count = static_cast<std::uint32_t>(count);
  req.type = type;
  req.memory = V4L2_MEMORY_MMAP;
  if (const int e = xioctl(fd, VIDIOC_REQBUFS, &req); e != 0) {
    if (e == EINVAL)
      return fail(
          fmt::format("{}buffers: the driver does not do mmap streaming (VIDIOC_REQBUFS "
                      "V4L2_MEMORY_MMAP: EINVAL)",
                      context));
    return fail(fmt::format("{}buffers: VIDIOC_REQBUFS for {} mmap buffers failed: {}", context,
                            count, errnoText(e)));
  }
  if (req.count < 2)
    return fail(
        fmt::format("{}buffers: asked for {}, the driver gave {}; at least 2 are needed "
                    "to stream",
                    context, count, req.count));
  std::vector<MappedBuffer> buffers;
  buffers.reserve(req.count);
  for (std::uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer buf{};
    buf.type = type;
    buf.memory = V4L2_MEMORY_MMAP;
    buf.index = i;
    if (const int e = xioctl(fd, VIDIOC_QUERYBUF, &buf); e != 0)
      return fail(fmt::format("{}buffers: VIDIOC_QUERYBUF of buffer {} failed: {}", context, i,
                              errnoText(e)));
    if (buf.length < min_bytes)
      return fail(fmt::format("{}buffers: buffer {} has {} bytes, a frame needs {}", context, i,
                              buf.length, min_bytes));
    void* p = ::mmap(nullptr, buf.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd, buf.m.offset);
    if (p == MAP_FAILED)
      return fail(fmt::format("{}buffers: mmap of buffer {} ({} bytes) failed: {}", context, i,
                              buf.length, errnoText(errno)));
    buffers.emplace_back(static_cast<std::uint8_t*>(p), buf.length);
  }
  return buffers;
}

void releaseBuffers(int fd, v4l2_buf_type type) noexcept {
  v4l2_requestbuffers req{};
  req.count = 0;
  req.type = type;
  req.memory = V4L2_MEMORY_MMAP;
  (void)xioctl(fd, VIDIOC_REQBUFS, &req);
}

}  // namespace trainmouse::v4l2
