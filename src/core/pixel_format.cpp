#include "core/pixel_format.hpp"

#include <array>
#include <cstring>

namespace trainmouse {

namespace {

constexpr std::array<std::string_view, 7> kNames{"mono8",   "mono10",  "mono12", "mono16",
                                                 "mono10p", "mono12p", "y10p"};

// Whether `rows` lines `stride` bytes apart, the last one `line` bytes long, fit in `available`
// bytes. Checked without computing (rows - 1) * stride + line, which a stride from a broken
// driver can wrap around to a small number that passes.
bool linesFit(std::size_t rows, std::size_t stride, std::size_t line, std::size_t available) {
  if (available < line) return false;
  return rows <= 1 || stride <= (available - line) / (rows - 1);
}

bool destinationFits(PixelFormat f, const cv::Mat& dst) {
  return !dst.empty() && dst.channels() == 1 && dst.depth() == unpackedDepth(f) &&
         dst.isContinuous();
}

// Little-endian 16-bit containers: copy, then check no value exceeds the bit depth, since a
// camera set to another format than the one asked for shows up as out-of-range values.
UnpackResult unpackWords(std::span<const std::uint8_t> src, std::size_t stride, cv::Mat& dst,
                         int bits) {
  const auto limit = static_cast<std::uint16_t>((1u << bits) - 1u);
  std::uint16_t over = 0;
  for (int y = 0; y < dst.rows; ++y) {
    const std::uint8_t* in = src.data() + static_cast<std::size_t>(y) * stride;
    auto* out = dst.ptr<std::uint16_t>(y);
    for (std::size_t x = 0; x < static_cast<std::size_t>(dst.cols); ++x) {
      const auto v = static_cast<std::uint16_t>(in[2 * x] | (in[2 * x + 1] << 8));
      out[x] = v;
      over |= static_cast<std::uint16_t>(v & ~limit);
    }
  }
  return over != 0 ? UnpackResult::value_out_of_range : UnpackResult::ok;
}

}  // namespace

std::string_view pixelFormatName(PixelFormat f) {
  return kNames[static_cast<std::size_t>(f)];
}

std::optional<PixelFormat> parsePixelFormat(std::string_view name) {
  for (const PixelFormat f : kPixelFormats)
    if (pixelFormatName(f) == name) return f;
  return std::nullopt;
}

int pixelFormatBits(PixelFormat f) {
  switch (f) {
    case PixelFormat::mono8:
      return 8;
    case PixelFormat::mono10:
    case PixelFormat::mono10p:
    case PixelFormat::y10p:
      return 10;
    case PixelFormat::mono12:
    case PixelFormat::mono12p:
      return 12;
    case PixelFormat::mono16:
      return 16;
  }
  return 0;
}

std::optional<PixelFormat> unpackedFormatFor(int bit_depth) {
  switch (bit_depth) {
    case 8:
      return PixelFormat::mono8;
    case 10:
      return PixelFormat::mono10;
    case 12:
      return PixelFormat::mono12;
    case 16:
      return PixelFormat::mono16;
    default:
      return std::nullopt;
  }
}

std::size_t minimumLineBytes(PixelFormat f, int width) {
  if (width <= 0) return 0;
  const auto w = static_cast<std::size_t>(width);
  switch (f) {
    case PixelFormat::mono8:
      return w;
    case PixelFormat::mono10:
    case PixelFormat::mono12:
    case PixelFormat::mono16:
      return 2 * w;
    case PixelFormat::mono10p:
    case PixelFormat::y10p:
      return w % 4 == 0 ? w / 4 * 5 : 0;
    case PixelFormat::mono12p:
      return w % 2 == 0 ? w / 2 * 3 : 0;
  }
  return 0;
}

int unpackedDepth(PixelFormat f) {
  return f == PixelFormat::mono8 ? CV_8U : CV_16U;
}

std::string_view unpackResultName(UnpackResult r) {
  switch (r) {
    case UnpackResult::ok:
      return "ok";
    case UnpackResult::short_buffer:
      return "buffer shorter than the image";
    case UnpackResult::bad_stride:
      return "line stride shorter than a line";
    case UnpackResult::bad_destination:
      return "destination image has the wrong size or depth";
    case UnpackResult::value_out_of_range:
      return "pixel value above the format's bit depth";
  }
  return "unknown";
}

UnpackResult unpackImage(PixelFormat f, std::span<const std::uint8_t> src, std::size_t stride,
                         cv::Mat& dst) {
  if (!destinationFits(f, dst)) return UnpackResult::bad_destination;
  const std::size_t line = minimumLineBytes(f, dst.cols);
  if (line == 0) return UnpackResult::bad_destination;
  if (stride < line) return UnpackResult::bad_stride;
  const auto rows = static_cast<std::size_t>(dst.rows);
  if (!linesFit(rows, stride, line, src.size())) return UnpackResult::short_buffer;
  switch (f) {
    case PixelFormat::mono8:
      for (int y = 0; y < dst.rows; ++y)
        std::memcpy(dst.ptr(y), src.data() + static_cast<std::size_t>(y) * stride, line);
      return UnpackResult::ok;
    case PixelFormat::mono10:
    case PixelFormat::mono12:
    case PixelFormat::mono16:
      return unpackWords(src, stride, dst, pixelFormatBits(f));
    case PixelFormat::mono10p:
      for (int y = 0; y < dst.rows; ++y) {
        const std::uint8_t* in = src.data() + static_cast<std::size_t>(y) * stride;
        auto* out = dst.ptr<std::uint16_t>(y);
        for (int x = 0; x < dst.cols; x += 4, in += 5) {
          const std::uint64_t b = std::uint64_t{in[0]} | std::uint64_t{in[1]} << 8 |
                                  std::uint64_t{in[2]} << 16 | std::uint64_t{in[3]} << 24 |
                                  std::uint64_t{in[4]} << 32;
          for (int k = 0; k < 4; ++k)
            out[x + k] = static_cast<std::uint16_t>((b >> (10 * k)) & 0x3ff);
        }
      }
      return UnpackResult::ok;
    case PixelFormat::mono12p:
      for (int y = 0; y < dst.rows; ++y) {
        const std::uint8_t* in = src.data() + static_cast<std::size_t>(y) * stride;
        auto* out = dst.ptr<std::uint16_t>(y);
        for (int x = 0; x < dst.cols; x += 2, in += 3) {
          out[x] = static_cast<std::uint16_t>(in[0] | ((in[1] & 0x0f) << 8));
          out[x + 1] = static_cast<std::uint16_t>((in[1] >> 4) | (in[2] << 4));
        }
      }
      return UnpackResult::ok;
    case PixelFormat::y10p:
      for (int y = 0; y < dst.rows; ++y) {
        const std::uint8_t* in = src.data() + static_cast<std::size_t>(y) * stride;
        auto* out = dst.ptr<std::uint16_t>(y);
        for (int x = 0; x < dst.cols; x += 4, in += 5)
          for (int k = 0; k < 4; ++k)
            out[x + k] = static_cast<std::uint16_t>((in[k] << 2) | ((in[4] >> (2 * k)) & 0x3));
      }
      return UnpackResult::ok;
  }
  return UnpackResult::bad_destination;
}

UnpackResult packImage(PixelFormat f, const cv::Mat& src, std::size_t stride,
                       std::span<std::uint8_t> dst) {
  if (src.empty() || src.channels() != 1 || src.depth() != unpackedDepth(f))
    return UnpackResult::bad_destination;
  const std::size_t line = minimumLineBytes(f, src.cols);
  if (line == 0) return UnpackResult::bad_destination;
  if (stride < line) return UnpackResult::bad_stride;
  const auto rows = static_cast<std::size_t>(src.rows);
  if (!linesFit(rows, stride, line, dst.size())) return UnpackResult::short_buffer;
  const int bits = pixelFormatBits(f);
  const auto limit = static_cast<std::uint32_t>((1u << bits) - 1u);
  for (int y = 0; y < src.rows; ++y) {
    std::uint8_t* out = dst.data() + static_cast<std::size_t>(y) * stride;
    if (f == PixelFormat::mono8) {
      std::memcpy(out, src.ptr(y), line);
      continue;
    }
    const auto* in = src.ptr<std::uint16_t>(y);
    for (int x = 0; x < src.cols; ++x)
      if (in[x] > limit) return UnpackResult::value_out_of_range;
    switch (f) {
      case PixelFormat::mono10:
      case PixelFormat::mono12:
      case PixelFormat::mono16:
        for (std::size_t x = 0; x < static_cast<std::size_t>(src.cols); ++x) {
          out[2 * x] = static_cast<std::uint8_t>(in[x] & 0xff);
          out[2 * x + 1] = static_cast<std::uint8_t>(in[x] >> 8);
        }
        break;
      case PixelFormat::mono10p:
        for (int x = 0; x < src.cols; x += 4, out += 5) {
          std::uint64_t b = 0;
          for (int k = 0; k < 4; ++k) b |= std::uint64_t{in[x + k]} << (10 * k);
          for (int k = 0; k < 5; ++k) out[k] = static_cast<std::uint8_t>(b >> (8 * k));
        }
        break;
      case PixelFormat::mono12p:
        for (int x = 0; x < src.cols; x += 2, out += 3) {
          out[0] = static_cast<std::uint8_t>(in[x] & 0xff);
          out[1] = static_cast<std::uint8_t>((in[x] >> 8) | ((in[x + 1] & 0x0f) << 4));
          out[2] = static_cast<std::uint8_t>(in[x + 1] >> 4);
        }
        break;
      case PixelFormat::y10p:
        for (int x = 0; x < src.cols; x += 4, out += 5) {
          out[4] = 0;
          for (int k = 0; k < 4; ++k) {
            out[k] = static_cast<std::uint8_t>(in[x + k] >> 2);
            out[4] = static_cast<std::uint8_t>(out[4] | ((in[x + k] & 0x3) << (2 * k)));
          }
        }
        break;
      case PixelFormat::mono8:
        break;
    }
  }
  return UnpackResult::ok;
}

}  // namespace trainmouse
