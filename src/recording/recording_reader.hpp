#pragma once
// Reads a trainmouse-recording/1 (recording_format.hpp) from a directory, a stream file or
// memory (the fuzzer's way in). Opening walks the record headers (or takes the index when it is
// current) and never trusts a length whose header CRC fails; payloads are checked against their
// CRC when read. What it finds is reported, never hidden:
//  - a damaged record: its byte offset and why, in problems(); it is skipped, never read as a
//    frame, and the walk resumes at the next good header;
//  - a stream cut short (power loss): every complete record before the cut is kept, and
//    endNote() says where the data ends and what was lost.
#include <cstdint>
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/sequence.hpp"
#include "recording/recording_format.hpp"

namespace trainmouse::recording {

// Random access to the stream's bytes.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  virtual std::uint64_t size() const = 0;
  // Exactly out.size() bytes at `offset`; false on an I/O error or a short read.
  virtual bool read(std::uint64_t offset, std::span<std::uint8_t> out) = 0;
};

struct FrameRecord {
  std::uint64_t offset = 0;  // of its header in the stream
  RecordHeader header;
};

struct RecordProblem {
  std::uint64_t offset = 0;
  std::string what;
};

struct Attachment {
  std::uint64_t offset = 0;
  std::string name;  // a plain file name: groundtruth.csv, tagmap.csv
  std::string bytes;
};

enum class IndexUse : std::uint8_t {
  none,     // memory or stream file: no index looked for
  used,     // frames.tmidx was current and used
  missing,  // no index: rebuilt by walking the stream
  stale,    // it covers a different stream length: rebuilt
  bad,      // damaged or not an index: rebuilt
};
std::string_view indexUseName(IndexUse u);

struct OpenOptions {
  // After a rebuild, write frames.tmidx back (best effort: a read-only medium only loses the
  // speed-up). Never when the walk found damaged records, so that they are reported each time.
  bool write_index = true;
};

class RecordingReader {
 public:
  // `path`: a recording directory (frames.tmrec inside) or a stream file.
  static Expected<RecordingReader> open(const std::filesystem::path& path, OpenOptions o = {});
  // The bytes of a stream; `name` stands for the file in messages.
  static Expected<RecordingReader> fromMemory(std::vector<std::uint8_t> bytes, std::string name);

  RecordingReader(RecordingReader&&) noexcept;
  RecordingReader& operator=(RecordingReader&&) noexcept;
  ~RecordingReader();

  const std::string& name() const { return name_; }  // the stream file, for messages
  std::uint64_t streamBytes() const { return stream_bytes_; }

  // Frames of one camera in stream order (increasing sequence and capture time: a frame that
  // breaks the order is a problem, not a frame).
  const std::vector<FrameRecord>& frames(RecordCamera c) const {
    return frames_[static_cast<std::size_t>(c)];
  }
  const std::vector<RecordProblem>& problems() const { return problems_; }
  // Empty for a stream that ends with its end record and nothing after it; otherwise where the
  // data ends and why ("cut at byte N inside a frame record that starts at byte M ...").
  const std::string& endNote() const { return end_note_; }
  bool endRecordSeen() const { return !end_text_.empty(); }
  const std::string& endText() const { return end_text_; }  // the end record's counters (YAML)
  std::uint64_t completeBytes() const { return complete_bytes_; }  // end of the last good record
  IndexUse indexUse() const { return index_use_; }

  const std::string& configName() const { return config_name_; }  // the file it came from
  const std::string& configText() const { return config_text_; }  // empty: none recorded
  const std::optional<SequenceInfo>& calibration() const { return calibration_; }
  const std::vector<Attachment>& attachments() const { return attachments_; }

  // Reads and checks one frame (its header again, the payload's CRC, values within the bit
  // depth) and unpacks it into `into`: CV_8UC1 for 8 bits, else CV_16UC1, reused when it already
  // has that size and type. Errors name the file, the byte offset and the frame.
  Expected<void> readFrame(const FrameRecord& frame, cv::Mat& into);

  // One line per finding, for logs and `trainmouse convert`.
  std::string describe() const;

 private:
  RecordingReader();
  Expected<void> walk();
  bool loadIndex(const std::filesystem::path& index_file);
  Expected<void> acceptRecord(std::uint64_t offset, const RecordHeader& h);
  Expected<void> finishOpen();
  void writeIndex(const std::filesystem::path& index_file) const;

  std::unique_ptr<ByteSource> bytes_;
  std::string name_;
  std::uint64_t stream_bytes_ = 0;
  std::uint64_t complete_bytes_ = 0;
  std::vector<FrameRecord> frames_[kCameras];
  std::vector<std::pair<std::uint64_t, RecordHeader>> records_;  // every good record, for the index
  std::vector<RecordProblem> problems_;
  std::string end_note_;
  std::string end_text_;
  IndexUse index_use_ = IndexUse::none;
  bool stream_record_seen_ = false;
  std::string config_name_;
  std::string config_text_;
  std::optional<SequenceInfo> calibration_;
  std::vector<Attachment> attachments_;
  std::vector<std::uint8_t> scratch_;
};

// The calibration record's text (sequence.yaml's track_gauge_m and cameras) and back.
std::string calibrationYaml(const SequenceInfo& info);
Expected<SequenceInfo> parseCalibrationYaml(const std::string& text, const std::string& where);

}  // namespace trainmouse::recording
