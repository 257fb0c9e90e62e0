#pragma once
// Writing trainmouse-recording/1 (recording_format.hpp).
//  - StreamWriter: the records themselves, appended to DIR/frames.tmrec from one thread; the
//    end record and the index on close(). Used by `trainmouse convert` and by RecordingWriter.
//  - RecordingWriter: the real-time path. Camera threads submit() frames into slots allocated
//    once at creation (a copy of the image and its metadata, no allocation, no lock, no I/O);
//    the writer's own thread packs and writes them. With no free slot the frame is dropped and
//    counted: the recording never stalls a camera or the loop.
// Crash safety comes from the format: records are only appended, each carries its CRC, and a
// reader keeps every complete record before a cut (no fsync per frame; the end record and the
// index are flushed with fdatasync at close).
#include <atomic>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "core/camera_source.hpp"
#include "core/error.hpp"
#include "core/sequence.hpp"
#include "core/spsc_ring.hpp"
#include "recording/recording_format.hpp"

namespace trainmouse::recording {

struct StreamOptions {
  // Start writeback every `writeback_bytes` and drop the written pages from the page cache, so
  // that a long recording at hundreds of MB/s neither fills memory with dirty pages nor stalls
  // in one large writeback. 0: leave it to the kernel.
  std::uint64_t writeback_bytes = 32ull << 20;
};

class StreamWriter {
 public:
  // Creates `dir` (which must not exist or be empty) and frames.tmrec in it, and writes the
  // stream record.
  static Expected<StreamWriter> create(const std::filesystem::path& dir, StreamOptions o = {});
  StreamWriter(StreamWriter&&) noexcept;
  StreamWriter& operator=(StreamWriter&&) noexcept;
  ~StreamWriter();  // closes without the end record when close() was not called

  const std::filesystem::path& directory() const { return dir_; }
  std::uint64_t bytesWritten() const { return offset_; }

  Expected<void> writeConfig(const std::string& file_name, const std::string& text);
  Expected<void> writeCalibration(const SequenceInfo& info);
  Expected<void> writeAttachment(const std::string& file_name, const std::string& bytes);
  // `h.type` must be frame and `h.payload_bytes` the payload's size; the CRC is added here.
  Expected<void> writeFrame(const RecordHeader& h, std::span<const std::uint8_t> payload);
  // Writes the end record (`end_yaml`: counters), flushes, writes frames.tmidx.
  Expected<void> close(const std::string& end_yaml);

 private:
  StreamWriter() = default;
  Expected<void> append(const RecordHeader& h, std::span<const std::uint8_t> payload);
  Expected<void> writeText(RecordType type, const std::string& text);
  void writeback();

  std::filesystem::path dir_;
  std::string file_;
  int fd_ = -1;
  StreamOptions options_;
  std::uint64_t offset_ = 0;
  std::uint64_t written_back_ = 0;  // bytes handed to writeback so far
  std::vector<std::pair<std::uint64_t, RecordHeader>> records_;
};

struct RecorderCamera {
  RecordCamera camera = RecordCamera::track;
  int width = 0;
  int height = 0;
  int bit_depth = 8;
  // nullopt: the tightest lossless storage (packedStorageFor); else mono8, mono16, mono10p or
  // mono12p, which must hold bit_depth bits.
  std::optional<PixelFormat> storage;
  std::size_t slots = 32;  // frames in flight to the disk (0.5 s at 60 Hz)
};

struct RecorderSetup {
  SequenceInfo calibration;
  std::string config_name;
  std::string config_text;
  std::vector<RecorderCamera> cameras;  // one per recorded camera
  StreamOptions stream;
};

struct RecorderCounters {
  std::uint64_t submitted = 0;  // frames offered by the camera
  std::uint64_t written = 0;    // frames on disk
  std::uint64_t dropped = 0;    // no free slot (the disk fell behind) or after a write error
};

class RecordingWriter {
 public:
  static Expected<std::unique_ptr<RecordingWriter>> create(const std::filesystem::path& dir,
                                                           const RecorderSetup& setup);
  ~RecordingWriter();  // finish() if not done
  RecordingWriter(const RecordingWriter&) = delete;
  RecordingWriter& operator=(const RecordingWriter&) = delete;

  // One camera thread per camera. Copies the frame into a free slot; false (and counted) when
  // there is none. Never allocates, locks or blocks.
  bool submit(RecordCamera camera, const CameraFrame& frame, FrameStatus status) noexcept;

  // Writes what is queued, the end record and the index; the first write error, if any.
  Expected<void> finish();

  RecorderCounters counters(RecordCamera camera) const;
  std::uint64_t bytesWritten() const { return bytes_.load(std::memory_order_relaxed); }
  const std::filesystem::path& directory() const { return dir_; }

 private:
  struct Slot {
    cv::Mat image;
    FrameMeta meta;
    FrameStatus status = FrameStatus::ok;
  };
  struct Lane {
    RecorderCamera setup;
    PixelFormat storage = PixelFormat::mono8;
    std::size_t line_bytes = 0;
    std::vector<Slot> slots;
    std::unique_ptr<SpscRing<std::uint32_t>> free;   // writer -> camera
    std::unique_ptr<SpscRing<std::uint32_t>> ready;  // camera -> writer
    std::vector<std::uint8_t> packed;
    std::atomic<std::uint64_t> submitted{0}, written{0}, dropped{0};
  };

  RecordingWriter(StreamWriter stream, std::filesystem::path dir);
  void run(const std::stop_token& stop);
  bool writeOne(Lane& lane);  // false when nothing was ready

  StreamWriter stream_;
  std::filesystem::path dir_;
  std::vector<std::unique_ptr<Lane>> lanes_;
  Lane* by_camera_[kCameras] = {nullptr, nullptr};  // observers into lanes_
  std::atomic<bool> failed_{false};
  std::string error_;      // written by the writer thread before failed_ is set
  std::string pack_note_;  // the first frame that could not be packed (values above bit depth)
  std::atomic<std::uint64_t> bytes_{0};
  bool finished_ = false;
  std::jthread thread_;  // last: joined before the members above go
};

}  // namespace trainmouse::recording
