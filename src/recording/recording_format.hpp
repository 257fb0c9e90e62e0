#pragma once
// trainmouse-recording/1: what a camera saw, raw and append-only, written in real time and read
// back on the bench. One directory holds
//   frames.tmrec   the record stream (this file's format)
//   frames.tmidx   an index of it, written on a clean close; rebuilt when missing or stale
//   can.log        the CAN frames sent (candump -L), when the daemon recorded them
// Every record is a 64-byte header, a payload and the CRC32 (zlib) of the payload:
//
//   off size  field
//     0    4  magic "TMRC"
//     4    1  header version (1)
//     5    1  record type (RecordType)
//     6    1  camera (0 track, 1 tags; 0 for records that are not frames)
//     7    1  frame status (FrameStatus)
//     8    8  sequence, int64: the camera's frame counter (gaps are frames the camera dropped)
//    16    8  capture time, int64 ns, mid-exposure (CLOCK_MONOTONIC live)
//    24    8  host time, int64 ns: when the driver handed the frame over (CLOCK_MONOTONIC)
//    32    8  exposure, float64, us
//    40    8  gain, float64, dB
//    48    1  storage pixel format (PixelFormat: mono8, mono16, mono10p or mono12p)
//    49    1  wire pixel format (PixelFormat, as the camera delivered it)
//    50    1  sensor bit depth (8 .. 16)
//    51    1  flags: bit 0 capture time on CLOCK_MONOTONIC
//    52    2  width, uint16
//    54    2  height, uint16
//    56    4  payload length, uint32, bytes
//    60    4  CRC32 of bytes 0 .. 59
//
// All integers little-endian. The header has its own CRC so that a damaged length is never
// followed: a reader that finds a bad header searches forward for the next good one. A frame's
// payload is its lines without padding, minimumLineBytes(storage, width) each.
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/pixel_format.hpp"

namespace trainmouse::recording {

inline constexpr std::string_view kRecordingFormat = "trainmouse-recording/1";
inline constexpr std::string_view kStreamFile = "frames.tmrec";
inline constexpr std::string_view kIndexFile = "frames.tmidx";
inline constexpr std::string_view kCanLogFile = "can.log";

inline constexpr std::size_t kHeaderBytes = 64;
inline constexpr std::size_t kCrcBytes = 4;
inline constexpr std::array<std::uint8_t, 4> kMagic{'T', 'M', 'R', 'C'};
inline constexpr std::uint8_t kHeaderVersion = 1;
// Text records (stream, config, calibration, attachments, end) are small; a larger length is a
// damaged header, not a record to allocate for.
inline constexpr std::uint32_t kMaxTextPayload = 64u << 20;

enum class RecordType : std::uint8_t {
  stream = 1,       // first record: "format: trainmouse-recording/1" and who wrote it (YAML)
  config = 2,       // the config file in force, as text
  calibration = 3,  // the camera models in force: sequence.yaml's track_gauge_m and cameras
  frame = 4,        // one camera frame
  attachment = 5,   // a file carried along (groundtruth.csv, tagmap.csv): name, NUL, bytes
  end = 6,          // clean close: counters (YAML)
};
std::string_view recordTypeName(std::uint8_t type);  // "frame", ... or "unknown"

enum class FrameStatus : std::uint8_t {
  ok = 0,            // the live loop processed this frame
  loop_dropped = 1,  // the camera delivered it but the loop had no room: the live run never saw it
};
inline constexpr std::uint8_t kFlagMonotonic = 1;

enum class RecordCamera : std::uint8_t { track = 0, tags = 1 };
inline constexpr std::size_t kCameras = 2;
std::string_view cameraName(RecordCamera c);  // "track", "tags"

struct RecordHeader {
  RecordType type = RecordType::frame;
  std::uint8_t camera = 0;
  FrameStatus status = FrameStatus::ok;
  std::int64_t sequence = 0;
  std::int64_t capture_ns = 0;
  std::int64_t host_ns = 0;
  double exposure_us = 0.0;
  double gain_db = 0.0;
  PixelFormat storage = PixelFormat::mono8;
  PixelFormat wire = PixelFormat::mono8;
  std::uint8_t bit_depth = 8;
  std::uint8_t flags = 0;
  std::uint16_t width = 0;
  std::uint16_t height = 0;
  std::uint32_t payload_bytes = 0;

  bool operator==(const RecordHeader&) const = default;
};

std::uint32_t crc32(std::span<const std::uint8_t> bytes, std::uint32_t crc = 0);

// Header bytes with their CRC.
std::array<std::uint8_t, kHeaderBytes> encodeHeader(const RecordHeader& h);

// Why 64 bytes are not a header, or the header. Checks magic, version, CRC and that the fields
// are consistent (a frame's payload length is its size in its storage format).
struct HeaderDecode {
  std::optional<RecordHeader> header;
  std::string problem;  // empty when header is set
};
HeaderDecode decodeHeader(std::span<const std::uint8_t, kHeaderBytes> bytes);

// The storage formats: lossless for the sensor's bit depth, tightest first.
bool isStorageFormat(PixelFormat f);
// The tightest lossless storage for `bit_depth` bits and `width` pixels a line: mono8 for 8 bits,
// mono10p for 9 .. 10 and mono12p for 11 .. 12 (when the width allows the packing), else mono16.
PixelFormat packedStorageFor(int bit_depth, int width);
std::size_t framePayloadBytes(PixelFormat storage, int width, int height);

// The index (frames.tmidx): "TMIX", version u32, covered stream bytes u64, end of the last
// complete record u64, record count u64, then per record its offset u64 and its 64 header bytes,
// then a CRC32 of everything before it. It is stale when the stream's size differs from the
// covered bytes.
inline constexpr std::array<std::uint8_t, 4> kIndexMagic{'T', 'M', 'I', 'X'};
inline constexpr std::size_t kIndexEntryBytes = 8 + kHeaderBytes;
inline constexpr std::size_t kIndexPreambleBytes = 4 + 4 + 8 + 8 + 8;
std::vector<std::uint8_t> encodeIndex(
    const std::vector<std::pair<std::uint64_t, RecordHeader>>& records, std::uint64_t stream_bytes,
    std::uint64_t complete_bytes);

}  // namespace trainmouse::recording
