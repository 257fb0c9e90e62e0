#include "recording/recording_reader.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <sys/stat.h>
#include <unistd.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>

#include "core/logging.hpp"
#include "core/text.hpp"
#include "core/yaml_reader.hpp"
#include "recording/byte_order.hpp"

namespace trainmouse::recording {

namespace fs = std::filesystem;

namespace {

class MemoryBytes final : public ByteSource {
 public:
  explicit MemoryBytes(std::vector<std::uint8_t> bytes) : bytes_(std::move(bytes)) {}
  std::uint64_t size() const override { return bytes_.size(); }
  bool read(std::uint64_t offset, std::span<std::uint8_t> out) override {
    if (offset > bytes_.size() || out.size() > bytes_.size() - offset) return false;
    std::memcpy(out.data(), bytes_.data() + offset, out.size());
    return true;
  }

 private:
  std::vector<std::uint8_t> bytes_;
};

class FileBytes final : public ByteSource {
 public:
  static std::unique_ptr<FileBytes> open(const fs::path& p, std::string& error) {
    const int fd = ::open(p.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
      error = systemErrorText(errno);
      return nullptr;
    }
    struct stat st {};
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
      error = "not a regular file";
      ::close(fd);
      return nullptr;
    }
    return std::unique_ptr<FileBytes>(new FileBytes(fd, static_cast<std::uint64_t>(st.st_size)));
  }
  ~FileBytes() override { ::close(fd_); }
  FileBytes(const FileBytes&) = delete;
  FileBytes& operator=(const FileBytes&) = delete;
  std::uint64_t size() const override { return size_; }
  bool read(std::uint64_t offset, std::span<std::uint8_t> out) override {
    std::size_t done = 0;
    while (done < out.size()) {
      const ssize_t n =
          ::pread(fd_, out.data() + done, out.size() - done, static_cast<off_t>(offset + done));
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return false;
      done += static_cast<std::size_t>(n);
    }
    return true;
  }

 private:
  FileBytes(int fd, std::uint64_t size) : fd_(fd), size_(size) {}
  int fd_;
  std::uint64_t size_;
};

std::uint64_t recordBytes(const RecordHeader& h) {
  return kHeaderBytes + std::uint64_t{h.payload_bytes} + kCrcBytes;
}

std::string frameName(const RecordHeader& h) {
  return fmt::format("{} frame {}", cameraName(static_cast<RecordCamera>(h.camera)), h.sequence);
}

bool isPlainFileName(std::string_view n) {
  if (n.empty() || n == "." || n == ".." || n.size() > 255) return false;
  return std::none_of(n.begin(), n.end(), [](char c) {
    return c == '/' || c == '\\' || static_cast<unsigned char>(c) < 0x20;
  });
}

}  // namespace

std::string_view indexUseName(IndexUse u) {
  switch (u) {
    case IndexUse::none:
      return "none";
    case IndexUse::used:
      return "used";
    case IndexUse::missing:
      return "missing, rebuilt";
    case IndexUse::stale:
      return "stale, rebuilt";
    case IndexUse::bad:
      return "damaged, rebuilt";
  }
  return "unknown";
}

std::string calibrationYaml(const SequenceInfo& info) {
  YAML::Emitter out;
  out << YAML::BeginMap;
  emitGaugeAndCameras(out, info);
  out << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

Expected<SequenceInfo> parseCalibrationYaml(const std::string& text, const std::string& where) {
  try {
    YamlMap m = YamlMap::fromNode(YAML::Load(text), where);
    SequenceInfo info;
    info.track_gauge_m = m.number("track_gauge_m", Range::closed(0.5, 2.0));
    YamlMap cams = m.map("cameras");
    {
      YamlMap t = cams.map("track");
      info.track = readCameraModel(t);
      t.finish();
    }
    if (auto t = cams.optionalMap("tags")) {
      info.tags = readCameraModel(*t);
      t->finish();
    }
    cams.finish();
    m.finish();
    return info;
  } catch (const YamlError& e) {
    return fail(e.what());
  } catch (const YAML::Exception& e) {
    return fail(fmt::format("{}: {}", where, e.what()));
  }
}

RecordingReader::RecordingReader() = default;
RecordingReader::RecordingReader(RecordingReader&&) noexcept = default;
RecordingReader& RecordingReader::operator=(RecordingReader&&) noexcept = default;
RecordingReader::~RecordingReader() = default;

Expected<RecordingReader> RecordingReader::open(const fs::path& path, OpenOptions o) {
  std::error_code ec;
  const bool dir = fs::is_directory(path, ec);
  const fs::path stream = dir ? path / kStreamFile : path;
  RecordingReader r;
  r.name_ = stream.string();
  std::string why;
  auto bytes = FileBytes::open(stream, why);
  if (!bytes) {
    if (dir && !fs::exists(stream, ec))
      return fail(fmt::format("{}: not a recording directory (no {})", path.string(), kStreamFile));
    return fail(fmt::format("{}: cannot open: {}", r.name_, why));
  }
  r.stream_bytes_ = bytes->size();
  r.bytes_ = std::move(bytes);
  if (dir) {
    const fs::path index = path / kIndexFile;
    if (!fs::exists(index, ec)) {
      r.index_use_ = IndexUse::missing;
    } else if (r.loadIndex(index)) {
      r.index_use_ = IndexUse::used;
    }
    // loadIndex() sets stale or bad itself.
  }
  if (r.index_use_ != IndexUse::used)
    if (auto w = r.walk(); !w) return std::unexpected(w.error());
  if (auto f = r.finishOpen(); !f) return std::unexpected(f.error());
  if (dir && r.index_use_ != IndexUse::used && o.write_index && r.problems_.empty())
    r.writeIndex(path / kIndexFile);
  return r;
}

Expected<RecordingReader> RecordingReader::fromMemory(std::vector<std::uint8_t> bytes,
                                                      std::string name) {
  RecordingReader r;
  r.name_ = std::move(name);
  r.stream_bytes_ = bytes.size();
  r.bytes_ = std::make_unique<MemoryBytes>(std::move(bytes));
  if (auto w = r.walk(); !w) return std::unexpected(w.error());
  if (auto f = r.finishOpen(); !f) return std::unexpected(f.error());
  return r;
}

Expected<void> RecordingReader::walk() {
  const std::uint64_t size = stream_bytes_;
  std::uint64_t off = complete_bytes_;  // 0, or where a current index ends
  std::array<std::uint8_t, kHeaderBytes> hb{};
  // The next offset at or after `from` whose 64 bytes decode as a header; or the offset of a
  // magic too close to the end to hold a header; or size.
  auto resync = [&](std::uint64_t from) -> std::uint64_t {
    constexpr std::size_t kChunk = 1 << 20;
    std::vector<std::uint8_t> buf;
    for (std::uint64_t pos = from; pos < size;) {
      const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(kChunk, size - pos));
      buf.resize(n);
      if (!bytes_->read(pos, buf)) return size;
      for (std::size_t i = 0; i < n; ++i) {
        if (buf[i] != kMagic[0]) continue;
        const std::uint64_t cand = pos + i;
        if (size - cand < kHeaderBytes) {
          // A header cut off by the end of the data, if it matches the magic as far as it goes.
          std::array<std::uint8_t, 4> m{};
          const std::size_t have =
              static_cast<std::size_t>(std::min<std::uint64_t>(4, size - cand));
          if (!bytes_->read(cand, std::span(m.data(), have))) return size;
          if (std::equal(m.begin(), m.begin() + static_cast<std::ptrdiff_t>(have), kMagic.begin()))
            return cand;
          continue;
        }
        if (!bytes_->read(cand, hb)) return size;
        if (decodeHeader(hb).header) return cand;
      }
      if (n == kChunk) {
        pos += n;
      } else {
        break;
      }
    }
    return size;
  };

  while (off < size) {
    if (size - off < kHeaderBytes) {
      std::array<std::uint8_t, 4> m{};
      const std::size_t have = static_cast<std::size_t>(std::min<std::uint64_t>(4, size - off));
      const bool magic =
          bytes_->read(off, std::span(m.data(), have)) &&
          std::equal(m.begin(), m.begin() + static_cast<std::ptrdiff_t>(have), kMagic.begin());
      end_note_ =
          magic ? fmt::format(
                      "cut at byte {} inside a record header that starts at byte {} ({} "
                      "of {} bytes): that record is lost",
                      size, off, size - off, kHeaderBytes)
                : fmt::format("the last {} bytes, from byte {} to the end at {}, are not a record",
                              size - off, off, size);
      return {};
    }
    if (!bytes_->read(off, hb)) return fail(fmt::format("{}: byte {}: read error", name_, off));
    const HeaderDecode d = decodeHeader(hb);
    if (!d.header) {
      const std::uint64_t next = resync(off + 1);
      problems_.push_back(
          {off, fmt::format("damaged record ({}): skipped {} bytes to {}", d.problem, next - off,
                            next < size ? fmt::format("the next good header at byte {}", next)
                                        : std::string("the end of the data"))});
      off = next;
      continue;
    }
    const RecordHeader& h = *d.header;
    const std::uint64_t end = off + recordBytes(h);
    if (end > size) {
      end_note_ = fmt::format(
          "cut at byte {} inside a {} record that starts at byte {} ({} of its {} bytes){}", size,
          recordTypeName(static_cast<std::uint8_t>(h.type)), off, size - off, recordBytes(h),
          h.type == RecordType::frame ? fmt::format(": {} is lost", frameName(h)) : "");
      return {};
    }
    if (auto a = acceptRecord(off, h); !a) return a;
    off = end;
    complete_bytes_ = end;
  }
  return {};
}

Expected<void> RecordingReader::acceptRecord(std::uint64_t offset, const RecordHeader& h) {
  records_.emplace_back(offset, h);
  if (h.type == RecordType::frame) {
    auto& list = frames_[h.camera];
    if (!list.empty()) {
      const RecordHeader& last = list.back().header;
      if (h.sequence <= last.sequence || h.capture_ns <= last.capture_ns) {
        problems_.push_back(
            {offset, fmt::format("{} at capture time {} ns does not follow {} at {} ns (frame "
                                 "numbers and capture times must increase): skipped",
                                 frameName(h), h.capture_ns, frameName(last), last.capture_ns)});
        return {};
      }
    }
    list.push_back({offset, h});
    return {};
  }
  // A text record: small, read and checked now.
  std::string text(h.payload_bytes, '\0');
  std::array<std::uint8_t, kCrcBytes> crc_bytes{};
  auto* data = reinterpret_cast<std::uint8_t*>(text.data());
  if (!bytes_->read(offset + kHeaderBytes, std::span(data, text.size())) ||
      !bytes_->read(offset + kHeaderBytes + h.payload_bytes, crc_bytes))
    return fail(fmt::format("{}: byte {}: read error", name_, offset));
  const auto type = recordTypeName(static_cast<std::uint8_t>(h.type));
  if (crc32(std::span(data, text.size())) != getLe<std::uint32_t>(crc_bytes.data())) {
    problems_.push_back({offset, fmt::format("{} record: payload CRC mismatch: skipped", type)});
    return {};
  }
  const std::string where = fmt::format("{}: byte {}: {} record", name_, offset, type);
  // name NUL content
  auto split = [&](std::string& name, std::string& content) -> bool {
    const auto nul = text.find('\0');
    if (nul == std::string::npos) return false;
    name = text.substr(0, nul);
    content = text.substr(nul + 1);
    return true;
  };
  switch (h.type) {
    case RecordType::stream: {
      std::string format;
      try {
        const YAML::Node n = YAML::Load(text);
        if (n.IsMap() && n["format"] && n["format"].IsScalar()) format = n["format"].Scalar();
      } catch (const YAML::Exception&) {
        format.clear();  // not YAML: no format named, which is reported below
      }
      if (format != kRecordingFormat)
        return fail(fmt::format("{}: format: '{}' is not '{}'", where, format, kRecordingFormat));
      stream_record_seen_ = true;
      return {};
    }
    case RecordType::config:
      if (!split(config_name_, config_text_))
        problems_.push_back({offset, "config record without its file name: skipped"});
      return {};
    case RecordType::calibration: {
      auto info = parseCalibrationYaml(text, where);
      if (!info) return std::unexpected(info.error());
      if (calibration_) {
        problems_.push_back({offset, "a second calibration record: ignored"});
        return {};
      }
      calibration_ = std::move(*info);
      return {};
    }
    case RecordType::attachment: {
      Attachment a;
      a.offset = offset;
      if (!split(a.name, a.bytes) || !isPlainFileName(a.name)) {
        problems_.push_back({offset, "attachment without a plain file name: skipped"});
        return {};
      }
      attachments_.push_back(std::move(a));
      return {};
    }
    case RecordType::end:
      end_text_ = text.empty() ? std::string("{}") : text;
      return {};
    case RecordType::frame:
      break;
  }
  return {};
}

Expected<void> RecordingReader::finishOpen() {
  if (records_.empty())
    return fail(fmt::format("{}: not a trainmouse recording: no record found in its {} bytes{}",
                            name_, stream_bytes_,
                            end_note_.empty() ? std::string() : fmt::format(" ({})", end_note_)));
  if (!stream_record_seen_)
    problems_.push_back(
        {0, fmt::format("no good stream record (format {}) at the start", kRecordingFormat)});
  // Frames must be those of the calibrated cameras; without a calibration, of one size each.
  for (std::size_t c = 0; c < kCameras; ++c) {
    auto& list = frames_[c];
    std::optional<CameraModel> model;
    if (calibration_) model = c == 0 ? std::optional(calibration_->track) : calibration_->tags;
    std::vector<FrameRecord> kept;
    kept.reserve(list.size());
    for (const FrameRecord& f : list) {
      const RecordHeader& h = f.header;
      std::string problem;
      if (calibration_ && !model) {
        problem = "the calibration has no tags camera";
      } else if (model && (h.width != model->width || h.height != model->height ||
                           h.bit_depth != model->bit_depth)) {
        problem = fmt::format("{}x{} at {} bits, the calibration says {}x{} at {} bits", h.width,
                              h.height, h.bit_depth, model->width, model->height, model->bit_depth);
      } else if (!model && !kept.empty() &&
                 (h.width != kept.front().header.width || h.height != kept.front().header.height ||
                  h.bit_depth != kept.front().header.bit_depth)) {
        problem = "size or bit depth differs from the camera's first frame";
      }
      if (problem.empty()) {
        kept.push_back(f);
      } else {
        problems_.push_back({f.offset, fmt::format("{}: {}: skipped", frameName(h), problem)});
      }
    }
    list = std::move(kept);
  }
  std::sort(problems_.begin(), problems_.end(),
            [](const RecordProblem& a, const RecordProblem& b) { return a.offset < b.offset; });
  if (end_note_.empty()) {
    if (complete_bytes_ < stream_bytes_)
      end_note_ = fmt::format("the last {} bytes, from byte {}, hold no complete record",
                              stream_bytes_ - complete_bytes_, complete_bytes_);
    else if (records_.back().second.type != RecordType::end)
      end_note_ = fmt::format(
          "ends at byte {} after a complete record, without the end record: the writer did not "
          "close it (crash or power loss); no complete frame is lost",
          complete_bytes_);
  }
  return {};
}

bool RecordingReader::loadIndex(const fs::path& index_file) {
  std::ifstream in(index_file, std::ios::binary);
  std::vector<std::uint8_t> b((std::istreambuf_iterator<char>(in)),
                              std::istreambuf_iterator<char>());
  index_use_ = IndexUse::bad;
  if (b.size() < kIndexPreambleBytes + kCrcBytes ||
      !std::equal(kIndexMagic.begin(), kIndexMagic.end(), b.begin()) ||
      getLe<std::uint32_t>(b.data() + 4) != 1)
    return false;
  const std::size_t body = b.size() - kCrcBytes;
  if (crc32(std::span(b.data(), body)) != getLe<std::uint32_t>(b.data() + body)) return false;
  const std::uint64_t covered = getLe<std::uint64_t>(b.data() + 8);
  const std::uint64_t complete = getLe<std::uint64_t>(b.data() + 16);
  const std::uint64_t count = getLe<std::uint64_t>(b.data() + 24);
  if (count != (body - kIndexPreambleBytes) / kIndexEntryBytes ||
      (body - kIndexPreambleBytes) % kIndexEntryBytes != 0 || complete > covered)
    return false;
  if (covered != stream_bytes_) {
    index_use_ = IndexUse::stale;
    return false;
  }
  std::vector<std::pair<std::uint64_t, RecordHeader>> entries;
  entries.reserve(count);
  std::uint64_t next_min = 0;
  for (std::uint64_t i = 0; i < count; ++i) {
    const std::uint8_t* e = b.data() + kIndexPreambleBytes + i * kIndexEntryBytes;
    const std::uint64_t off = getLe<std::uint64_t>(e);
    const HeaderDecode d = decodeHeader(std::span<const std::uint8_t, kHeaderBytes>(e + 8, 64));
    if (!d.header || off < next_min || off + recordBytes(*d.header) > complete) return false;
    next_min = off + recordBytes(*d.header);
    entries.emplace_back(off, *d.header);
  }
  // Accept the records as a walk would (text records are read and checked again).
  for (const auto& [off, h] : entries)
    if (!acceptRecord(off, h)) {
      records_.clear();
      problems_.clear();
      for (auto& f : frames_) f.clear();
      attachments_.clear();
      calibration_.reset();
      stream_record_seen_ = false;
      return false;
    }
  complete_bytes_ = complete;
  if (complete < stream_bytes_) (void)walk();  // only to describe the tail
  return true;
}

void RecordingReader::writeIndex(const fs::path& index_file) const {
  const auto b = encodeIndex(records_, stream_bytes_, complete_bytes_);
  const fs::path tmp = fs::path(index_file).concat(".tmp");
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
    if (!out) {
      logger("recording")->debug("{}: index not written (read-only?)", tmp.string());
      std::error_code ec;
      fs::remove(tmp, ec);
      return;
    }
  }
  std::error_code ec;
  fs::rename(tmp, index_file, ec);
  if (ec) logger("recording")->debug("{}: {}", index_file.string(), ec.message());
}

Expected<void> RecordingReader::readFrame(const FrameRecord& frame, cv::Mat& into) {
  const RecordHeader& want = frame.header;
  const std::string what =
      fmt::format("{}: byte {}: frame record ({})", name_, frame.offset, frameName(want));
  std::array<std::uint8_t, kHeaderBytes> hb{};
  if (!bytes_->read(frame.offset, hb)) return fail(fmt::format("{}: read error", what));
  const HeaderDecode d = decodeHeader(hb);
  if (!d.header || !(*d.header == want))
    return fail(
        fmt::format("{}: the header is not the one read at open (the file changed?)", what));
  const std::size_t n = want.payload_bytes;
  scratch_.resize(n + kCrcBytes);
  if (!bytes_->read(frame.offset + kHeaderBytes, scratch_))
    return fail(fmt::format("{}: read error", what));
  const std::span<const std::uint8_t> payload(scratch_.data(), n);
  if (crc32(payload) != getLe<std::uint32_t>(scratch_.data() + n))
    return fail(fmt::format("{}: payload CRC mismatch: the frame is damaged", what));
  const int type = want.bit_depth <= 8 ? CV_8UC1 : CV_16UC1;
  into.create(want.height, want.width, type);
  const UnpackResult u =
      unpackImage(want.storage, payload, minimumLineBytes(want.storage, want.width), into);
  if (u != UnpackResult::ok) return fail(fmt::format("{}: {}", what, unpackResultName(u)));
  if (type == CV_16UC1 && want.bit_depth < 16) {
    const std::uint16_t limit = static_cast<std::uint16_t>((1u << want.bit_depth) - 1);
    for (int y = 0; y < into.rows; ++y) {
      const auto* row = into.ptr<std::uint16_t>(y);
      for (int x = 0; x < into.cols; ++x)
        if (row[x] > limit)
          return fail(fmt::format("{}: pixel ({}, {}) is {}, above 2^{} - 1", what, x, y, row[x],
                                  want.bit_depth));
    }
  }
  return {};
}

std::string RecordingReader::describe() const {
  std::string out =
      fmt::format("{}: {} bytes, {} track frames, {} tag frames, index {}\n", name_, stream_bytes_,
                  frames_[0].size(), frames_[1].size(), indexUseName(index_use_));
  for (const auto& p : problems_) out += fmt::format("{}: byte {}: {}\n", name_, p.offset, p.what);
  if (!end_note_.empty()) out += fmt::format("{}: {}\n", name_, end_note_);
  return out;
}

}  // namespace trainmouse::recording
