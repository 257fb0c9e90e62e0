#pragma once
// The ioctl work that the capture camera and the output feeder share: opening and checking the
// device node, negotiating the format, requesting and mapping buffers. Internal to
// trainmouse_v4l2. Every error starts with the caller's `context` ("cameras.track (v4l2
// /dev/video3): ") so that it names the camera and the device.
#include <linux/videodev2.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/error.hpp"
#include "core/pixel_format.hpp"

namespace trainmouse::v4l2 {

class UniqueFd {
 public:
  UniqueFd() = default;
  explicit UniqueFd(int fd) noexcept : fd_(fd) {}
  UniqueFd(UniqueFd&& other) noexcept : fd_(std::exchange(other.fd_, -1)) {}
  UniqueFd& operator=(UniqueFd&& other) noexcept {
    if (this != &other) reset(std::exchange(other.fd_, -1));
    return *this;
  }
  UniqueFd(const UniqueFd&) = delete;
  UniqueFd& operator=(const UniqueFd&) = delete;
  ~UniqueFd() { reset(); }

  int get() const noexcept { return fd_; }
  explicit operator bool() const noexcept { return fd_ >= 0; }
  void reset(int fd = -1) noexcept {
    if (fd_ >= 0) ::close(fd_);
    fd_ = fd;
  }

 private:
  int fd_ = -1;
};

// One driver buffer mapped into our address space; unmapped when it goes.
class MappedBuffer {
 public:
  MappedBuffer(std::uint8_t* data, std::size_t length) noexcept : data_(data), length_(length) {}
  MappedBuffer(MappedBuffer&& other) noexcept
      : data_(std::exchange(other.data_, nullptr)), length_(std::exchange(other.length_, 0)) {}
  MappedBuffer& operator=(MappedBuffer&& other) noexcept {
    if (this != &other) {
      unmap();
      data_ = std::exchange(other.data_, nullptr);
      length_ = std::exchange(other.length_, 0);
    }
    return *this;
  }
  MappedBuffer(const MappedBuffer&) = delete;
  MappedBuffer& operator=(const MappedBuffer&) = delete;
  ~MappedBuffer() { unmap(); }

  std::uint8_t* data() const noexcept { return data_; }
  std::size_t length() const noexcept { return length_; }

 private:
  void unmap() noexcept {
    if (data_ != nullptr) ::munmap(data_, length_);
    data_ = nullptr;
  }
  std::uint8_t* data_ = nullptr;
  std::size_t length_ = 0;
};

// ioctl, repeated on EINTR: 0, or the errno of the failure.
int xioctl(int fd, unsigned long request, void* arg) noexcept;
// "ENOENT (No such file or directory)"; allocation-free.
std::string_view errnoName(int e) noexcept;
std::string errnoText(int e);

// Opens `path` (O_RDWR | O_NONBLOCK | O_CLOEXEC) and checks it is a character device.
Expected<UniqueFd> openDevice(const std::string& path, std::string_view context);

enum class Direction : std::uint8_t { capture, output };
// VIDIOC_QUERYCAP: the node must do single-planar video capture (or output) and streaming I/O;
// device_caps are the node's own when the driver sets V4L2_CAP_DEVICE_CAPS.
Expected<void> checkCapabilities(int fd, Direction direction, std::string_view context);

// "GREY (640x480), Y16 (16x16..4096x4096)": what VIDIOC_ENUM_FMT / ENUM_FRAMESIZES offer.
std::string describeOffers(int fd, v4l2_buf_type type);
// "30, 60 Hz" or "1..120 Hz" for one format and size (VIDIOC_ENUM_FRAMEINTERVALS); empty when
// the driver does not say.
std::string describeFrameRates(int fd, std::uint32_t fourcc, int width, int height);

struct NegotiatedFormat {
  std::size_t stride = 0;        // bytesperline
  std::size_t sizeimage = 0;     // bytes of a whole image as the driver counts them
  std::size_t frame_bytes = 0;   // height * stride: what a complete frame fills at least
  bool fixed_by_driver = false;  // S_FMT said EBUSY and the current format was taken as it is
};
// VIDIOC_S_FMT with `fourcc` width x height progressive, then checks the driver kept all of it.
Expected<NegotiatedFormat> setFormat(int fd, v4l2_buf_type type, PixelFormat format,
                                     std::uint32_t fourcc, int width, int height,
                                     std::string_view context);

// VIDIOC_REQBUFS (mmap) for `count` buffers, VIDIOC_QUERYBUF and mmap each. At least 2 buffers,
// each at least `min_bytes` long; the caller logs when the driver gave fewer than asked.
Expected<std::vector<MappedBuffer>> mapBuffers(int fd, v4l2_buf_type type, int count,
                                               std::size_t min_bytes, std::string_view context);
// VIDIOC_REQBUFS with count 0: the driver frees its buffers (after they are unmapped).
void releaseBuffers(int fd, v4l2_buf_type type) noexcept;

}  // namespace trainmouse::v4l2
