#include "recording/recording_format.hpp"

#include <fmt/format.h>
#include <zlib.h>

#include <bit>
#include <cmath>
#include <cstring>
#include <limits>

#include "recording/byte_order.hpp"

namespace trainmouse::recording {

std::string_view recordTypeName(std::uint8_t type) {
  switch (static_cast<RecordType>(type)) {
    case RecordType::stream:
      return "stream";
    case RecordType::config:
      return "config";
    case RecordType::calibration:
      return "calibration";
    case RecordType::frame:
      return "frame";
    case RecordType::attachment:
      return "attachment";
    case RecordType::end:
      return "end";
  }
  return "unknown";
}

std::string_view cameraName(RecordCamera c) {
  return c == RecordCamera::track ? "track" : "tags";
}

std::uint32_t crc32(std::span<const std::uint8_t> bytes, std::uint32_t crc) {
  // zlib's crc32 takes a uInt length: feed large payloads in pieces.
  uLong c = crc;
  std::size_t done = 0;
  while (done < bytes.size()) {
    const std::size_t n = std::min<std::size_t>(bytes.size() - done, 1u << 30);
    c = ::crc32(c, bytes.data() + done, static_cast<uInt>(n));
    done += n;
  }
  return static_cast<std::uint32_t>(c);
}

std::array<std::uint8_t, kHeaderBytes> encodeHeader(const RecordHeader& h) {
  std::array<std::uint8_t, kHeaderBytes> b{};
  std::memcpy(b.data(), kMagic.data(), 4);
  b[4] = kHeaderVersion;
  b[5] = static_cast<std::uint8_t>(h.type);
  b[6] = h.camera;
  b[7] = static_cast<std::uint8_t>(h.status);
  putLe<std::uint64_t>(b.data() + 8, static_cast<std::uint64_t>(h.sequence));
  putLe<std::uint64_t>(b.data() + 16, static_cast<std::uint64_t>(h.capture_ns));
  putLe<std::uint64_t>(b.data() + 24, static_cast<std::uint64_t>(h.host_ns));
  putLe<std::uint64_t>(b.data() + 32, std::bit_cast<std::uint64_t>(h.exposure_us));
  putLe<std::uint64_t>(b.data() + 40, std::bit_cast<std::uint64_t>(h.gain_db));
  b[48] = static_cast<std::uint8_t>(h.storage);
  b[49] = static_cast<std::uint8_t>(h.wire);
  b[50] = h.bit_depth;
  b[51] = h.flags;
  putLe<std::uint16_t>(b.data() + 52, h.width);
  putLe<std::uint16_t>(b.data() + 54, h.height);
  putLe<std::uint32_t>(b.data() + 56, h.payload_bytes);
  putLe<std::uint32_t>(b.data() + 60, crc32(std::span(b.data(), 60)));
  return b;
}

bool isStorageFormat(PixelFormat f) {
  return f == PixelFormat::mono8 || f == PixelFormat::mono16 || f == PixelFormat::mono10p ||
         f == PixelFormat::mono12p;
}

PixelFormat packedStorageFor(int bit_depth, int width) {
  if (bit_depth <= 8) return PixelFormat::mono8;
  if (bit_depth <= 10 && minimumLineBytes(PixelFormat::mono10p, width) > 0)
    return PixelFormat::mono10p;
  if (bit_depth <= 12 && minimumLineBytes(PixelFormat::mono12p, width) > 0)
    return PixelFormat::mono12p;
  return PixelFormat::mono16;
}

std::size_t framePayloadBytes(PixelFormat storage, int width, int height) {
  return minimumLineBytes(storage, width) * static_cast<std::size_t>(height);
}

HeaderDecode decodeHeader(std::span<const std::uint8_t, kHeaderBytes> b) {
  HeaderDecode out;
  if (std::memcmp(b.data(), kMagic.data(), 4) != 0) {
    out.problem = "no record magic \"TMRC\"";
    return out;
  }
  const std::uint32_t want = getLe<std::uint32_t>(b.data() + 60);
  if (crc32(b.first(60)) != want) {
    out.problem = "header CRC mismatch";
    return out;
  }
  if (b[4] != kHeaderVersion) {
    out.problem = fmt::format("header version {} (this reader knows {})", b[4], kHeaderVersion);
    return out;
  }
  RecordHeader h;
  h.type = static_cast<RecordType>(b[5]);
  h.camera = b[6];
  h.status = static_cast<FrameStatus>(b[7]);
  h.sequence = static_cast<std::int64_t>(getLe<std::uint64_t>(b.data() + 8));
  h.capture_ns = static_cast<std::int64_t>(getLe<std::uint64_t>(b.data() + 16));
  h.host_ns = static_cast<std::int64_t>(getLe<std::uint64_t>(b.data() + 24));
  h.exposure_us = std::bit_cast<double>(getLe<std::uint64_t>(b.data() + 32));
  h.gain_db = std::bit_cast<double>(getLe<std::uint64_t>(b.data() + 40));
  h.bit_depth = b[50];
  h.flags = b[51];
  h.width = getLe<std::uint16_t>(b.data() + 52);
  h.height = getLe<std::uint16_t>(b.data() + 54);
  h.payload_bytes = getLe<std::uint32_t>(b.data() + 56);
  if (recordTypeName(b[5]) == "unknown") {
    out.problem = fmt::format("unknown record type {}", b[5]);
    return out;
  }
  if (h.type == RecordType::frame) {
    if (b[48] >= std::size(kPixelFormats) || !isStorageFormat(static_cast<PixelFormat>(b[48]))) {
      out.problem =
          fmt::format("storage pixel format {} is not mono8, mono16, mono10p or mono12p", b[48]);
      return out;
    }
    if (b[49] >= std::size(kPixelFormats)) {
      out.problem = fmt::format("wire pixel format {} is unknown", b[49]);
      return out;
    }
    h.storage = static_cast<PixelFormat>(b[48]);
    h.wire = static_cast<PixelFormat>(b[49]);
    if (h.camera >= kCameras) {
      out.problem = fmt::format("camera {} (0 track, 1 tags)", h.camera);
      return out;
    }
    if (b[7] > static_cast<std::uint8_t>(FrameStatus::loop_dropped)) {
      out.problem = fmt::format("frame status {} is unknown", b[7]);
      return out;
    }
    if (h.bit_depth < 8 || h.bit_depth > 16 || h.bit_depth > pixelFormatBits(h.storage)) {
      out.problem = fmt::format("bit depth {} does not fit storage {}", h.bit_depth,
                                pixelFormatName(h.storage));
      return out;
    }
    if (h.width == 0 || h.height == 0) {
      out.problem = fmt::format("frame size {}x{}", h.width, h.height);
      return out;
    }
    const std::size_t want_bytes = framePayloadBytes(h.storage, h.width, h.height);
    if (want_bytes == 0 || want_bytes != h.payload_bytes) {
      out.problem =
          fmt::format("payload length {} is not that of a {}x{} {} frame ({})", h.payload_bytes,
                      h.width, h.height, pixelFormatName(h.storage), want_bytes);
      return out;
    }
    if (!std::isfinite(h.exposure_us) || !std::isfinite(h.gain_db)) {
      out.problem = "exposure or gain is not a finite number";
      return out;
    }
  } else if (h.payload_bytes > kMaxTextPayload) {
    out.problem = fmt::format("{} record of {} bytes (at most {})", recordTypeName(b[5]),
                              h.payload_bytes, kMaxTextPayload);
    return out;
  }
  out.header = h;
  return out;
}

std::vector<std::uint8_t> encodeIndex(
    const std::vector<std::pair<std::uint64_t, RecordHeader>>& records, std::uint64_t stream_bytes,
    std::uint64_t complete_bytes) {
  std::vector<std::uint8_t> b(kIndexPreambleBytes + records.size() * kIndexEntryBytes + kCrcBytes);
  std::memcpy(b.data(), kIndexMagic.data(), 4);
  putLe<std::uint32_t>(b.data() + 4, 1);
  putLe<std::uint64_t>(b.data() + 8, stream_bytes);
  putLe<std::uint64_t>(b.data() + 16, complete_bytes);
  putLe<std::uint64_t>(b.data() + 24, records.size());
  for (std::size_t i = 0; i < records.size(); ++i) {
    std::uint8_t* e = b.data() + kIndexPreambleBytes + i * kIndexEntryBytes;
    putLe<std::uint64_t>(e, records[i].first);
    const auto h = encodeHeader(records[i].second);
    std::memcpy(e + 8, h.data(), h.size());
  }
  const std::size_t body = b.size() - kCrcBytes;
  putLe<std::uint32_t>(b.data() + body, crc32(std::span(b.data(), body)));
  return b;
}

}  // namespace trainmouse::recording
