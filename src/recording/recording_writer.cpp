#include "recording/recording_writer.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <sys/uio.h>
#include <unistd.h>

#include <bit>
#include <cerrno>
#include <chrono>
#include <cstring>

#include "core/logging.hpp"
#include "recording/byte_order.hpp"
#include "recording/recording_reader.hpp"

namespace trainmouse::recording {

namespace fs = std::filesystem;

namespace {

Expected<void> writeAllAt(int fd, const std::string& file, std::span<const iovec> parts) {
  std::vector<iovec> v(parts.begin(), parts.end());
  std::size_t first = 0;
  while (first < v.size()) {
    const ssize_t n = ::writev(fd, v.data() + first, static_cast<int>(v.size() - first));
    if (n < 0) {
      if (errno == EINTR) continue;
      return fail(fmt::format("{}: write failed: {}", file, systemErrorText(errno)));
    }
    auto left = static_cast<std::size_t>(n);
    while (first < v.size() && left >= v[first].iov_len) left -= v[first++].iov_len;
    if (first < v.size()) {
      v[first].iov_base = static_cast<std::uint8_t*>(v[first].iov_base) + left;
      v[first].iov_len -= left;
    }
  }
  return {};
}

void fsyncDirectory(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd >= 0) {
    (void)::fsync(fd);
    ::close(fd);
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// StreamWriter

StreamWriter::StreamWriter(StreamWriter&& o) noexcept
    : dir_(std::move(o.dir_)),
      file_(std::move(o.file_)),
      fd_(std::exchange(o.fd_, -1)),
      options_(o.options_),
      offset_(o.offset_),
      written_back_(o.written_back_),
      records_(std::move(o.records_)) {}

StreamWriter& StreamWriter::operator=(StreamWriter&& o) noexcept {
  if (this != &o) {
    if (fd_ >= 0) ::close(fd_);
    dir_ = std::move(o.dir_);
    file_ = std::move(o.file_);
    fd_ = std::exchange(o.fd_, -1);
    options_ = o.options_;
    offset_ = o.offset_;
    written_back_ = o.written_back_;
    records_ = std::move(o.records_);
  }
  return *this;
}

StreamWriter::~StreamWriter() {
  if (fd_ >= 0) ::close(fd_);
}

Expected<StreamWriter> StreamWriter::create(const fs::path& dir, StreamOptions o) {
  std::error_code ec;
  if (fs::exists(dir, ec)) {
    if (!fs::is_directory(dir, ec))
      return fail(fmt::format("{}: exists and is not a directory", dir.string()));
    if (!fs::is_empty(dir, ec))
      return fail(fmt::format("{}: directory exists and is not empty; refusing to overwrite",
                              dir.string()));
  }
  fs::create_directories(dir, ec);
  if (ec) return fail(fmt::format("{}: cannot create directory: {}", dir.string(), ec.message()));
  StreamWriter w;
  w.dir_ = dir;
  w.options_ = o;
  w.file_ = (dir / kStreamFile).string();
  w.fd_ = ::open(w.file_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_APPEND | O_CLOEXEC, 0644);
  if (w.fd_ < 0) return fail(fmt::format("{}: cannot create: {}", w.file_, systemErrorText(errno)));
  w.records_.reserve(1 << 16);
  if (auto r = w.writeText(RecordType::stream,
                           fmt::format("format: {}\nwriter: trainmouse\n", kRecordingFormat));
      !r)
    return std::unexpected(r.error());
  fsyncDirectory(dir);  // the file's name survives a power loss, whatever follows
  return w;
}

Expected<void> StreamWriter::append(const RecordHeader& h, std::span<const std::uint8_t> payload) {
  if (fd_ < 0) return fail(fmt::format("{}: writer is closed", file_));
  const auto head = encodeHeader(h);
  std::array<std::uint8_t, kCrcBytes> crc{};
  putLe<std::uint32_t>(crc.data(), crc32(payload));
  const iovec parts[] = {{const_cast<std::uint8_t*>(head.data()), head.size()},
                         {const_cast<std::uint8_t*>(payload.data()), payload.size()},
                         {crc.data(), crc.size()}};
  if (auto r = writeAllAt(fd_, file_, parts); !r) return r;
  records_.emplace_back(offset_, h);
  offset_ += head.size() + payload.size() + crc.size();
  if (options_.writeback_bytes > 0 && offset_ - written_back_ >= options_.writeback_bytes)
    writeback();
  return {};
}

void StreamWriter::writeback() {
  // Start writeback of the new range; wait for the previous one and drop its pages, which the
  // recorder never reads again. The waiting runs on the writer's thread only.
  const auto start = static_cast<off_t>(written_back_);
  const auto len = static_cast<off_t>(offset_ - written_back_);
  (void)::sync_file_range(fd_, start, len, SYNC_FILE_RANGE_WRITE);
  if (start > 0) {
    const auto prev = static_cast<off_t>(options_.writeback_bytes);
    const off_t from = start > prev ? start - prev : 0;
    (void)::sync_file_range(
        fd_, from, start - from,
        SYNC_FILE_RANGE_WAIT_BEFORE | SYNC_FILE_RANGE_WRITE | SYNC_FILE_RANGE_WAIT_AFTER);
    (void)::posix_fadvise(fd_, from, start - from, POSIX_FADV_DONTNEED);
  }
  written_back_ = offset_;
}

Expected<void> StreamWriter::writeText(RecordType type, const std::string& text) {
  if (text.size() > kMaxTextPayload)
    return fail(fmt::format("{}: {} record of {} bytes is too large (at most {})", file_,
                            recordTypeName(static_cast<std::uint8_t>(type)), text.size(),
                            kMaxTextPayload));
  RecordHeader h;
  h.type = type;
  h.payload_bytes = static_cast<std::uint32_t>(text.size());
  return append(h, std::span(reinterpret_cast<const std::uint8_t*>(text.data()), text.size()));
}

Expected<void> StreamWriter::writeConfig(const std::string& file_name, const std::string& text) {
  std::string payload = file_name;
  payload.push_back('\0');
  payload += text;
  return writeText(RecordType::config, payload);
}

Expected<void> StreamWriter::writeCalibration(const SequenceInfo& info) {
  return writeText(RecordType::calibration, calibrationYaml(info));
}

Expected<void> StreamWriter::writeAttachment(const std::string& file_name,
                                             const std::string& bytes) {
  std::string payload = file_name;
  payload.push_back('\0');
  payload += bytes;
  return writeText(RecordType::attachment, payload);
}

Expected<void> StreamWriter::writeFrame(const RecordHeader& h,
                                        std::span<const std::uint8_t> payload) {
  if (h.type != RecordType::frame || h.payload_bytes != payload.size() ||
      framePayloadBytes(h.storage, h.width, h.height) != payload.size())
    return fail(fmt::format("{}: frame record of {} bytes does not match its header", file_,
                            payload.size()));
  return append(h, payload);
}

Expected<void> StreamWriter::close(const std::string& end_yaml) {
  if (fd_ < 0) return fail(fmt::format("{}: writer is closed", file_));
  auto r = writeText(RecordType::end, end_yaml);
  if (r && ::fdatasync(fd_) != 0)
    r = fail(fmt::format("{}: fdatasync failed: {}", file_, systemErrorText(errno)));
  if (::close(fd_) != 0 && r)
    r = fail(fmt::format("{}: close failed: {}", file_, systemErrorText(errno)));
  fd_ = -1;
  if (!r) return r;
  // The index last: a crash before this line leaves a stream the reader indexes itself.
  const auto index = encodeIndex(records_, offset_, offset_);
  const fs::path tmp = dir_ / (std::string(kIndexFile) + ".tmp");
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0)
    return fail(fmt::format("{}: cannot create: {}", tmp.string(), systemErrorText(errno)));
  const iovec part{const_cast<std::uint8_t*>(index.data()), index.size()};
  auto w = writeAllAt(fd, tmp.string(), std::span(&part, 1));
  if (w && ::fdatasync(fd) != 0) w = fail(fmt::format("{}: fdatasync failed", tmp.string()));
  ::close(fd);
  if (!w) return w;
  std::error_code ec;
  fs::rename(tmp, dir_ / kIndexFile, ec);
  if (ec) return fail(fmt::format("{}: {}", (dir_ / kIndexFile).string(), ec.message()));
  fsyncDirectory(dir_);
  return {};
}

// ---------------------------------------------------------------------------------------------
// RecordingWriter

RecordingWriter::RecordingWriter(StreamWriter stream, fs::path dir)
    : stream_(std::move(stream)), dir_(std::move(dir)) {}

Expected<std::unique_ptr<RecordingWriter>> RecordingWriter::create(const fs::path& dir,
                                                                   const RecorderSetup& setup) {
  if (setup.cameras.empty()) return fail(fmt::format("{}: no camera to record", dir.string()));
  std::vector<std::unique_ptr<Lane>> lanes;
  for (const RecorderCamera& c : setup.cameras) {
    const std::string who = fmt::format("{}: camera {}", dir.string(), cameraName(c.camera));
    for (const auto& l : lanes)
      if (l->setup.camera == c.camera) return fail(fmt::format("{}: given twice", who));
    if (c.width < 1 || c.width > 65535 || c.height < 1 || c.height > 65535 || c.bit_depth < 8 ||
        c.bit_depth > 16)
      return fail(fmt::format("{}: {}x{} at {} bits cannot be recorded", who, c.width, c.height,
                              c.bit_depth));
    const PixelFormat storage = c.storage.value_or(packedStorageFor(c.bit_depth, c.width));
    if (!isStorageFormat(storage) || pixelFormatBits(storage) < c.bit_depth ||
        (c.bit_depth > 8 && storage == PixelFormat::mono8) ||
        minimumLineBytes(storage, c.width) == 0)
      return fail(fmt::format("{}: storage {} cannot hold {} bits of a {} pixel line losslessly",
                              who, pixelFormatName(storage), c.bit_depth, c.width));
    if (c.slots < 2 || c.slots > 4096)
      return fail(fmt::format("{}: slots must be in [2, 4096], got {}", who, c.slots));
    auto lane = std::make_unique<Lane>();
    lane->setup = c;
    lane->storage = storage;
    lane->line_bytes = minimumLineBytes(storage, c.width);
    lane->slots.resize(c.slots);
    lane->free = std::make_unique<SpscRing<std::uint32_t>>(c.slots);
    lane->ready = std::make_unique<SpscRing<std::uint32_t>>(c.slots);
    const int type = c.bit_depth <= 8 ? CV_8UC1 : CV_16UC1;
    for (std::size_t i = 0; i < c.slots; ++i) {
      lane->slots[i].image.create(c.height, c.width, type);
      lane->free->tryPush(static_cast<std::uint32_t>(i));
    }
    lane->packed.resize(lane->line_bytes * static_cast<std::size_t>(c.height));
    lanes.push_back(std::move(lane));
  }
  auto stream = StreamWriter::create(dir, setup.stream);
  if (!stream) return std::unexpected(stream.error());
  if (auto r = stream->writeConfig(setup.config_name, setup.config_text); !r)
    return std::unexpected(r.error());
  if (auto r = stream->writeCalibration(setup.calibration); !r) return std::unexpected(r.error());
  std::unique_ptr<RecordingWriter> w(new RecordingWriter(std::move(*stream), dir));
  w->lanes_ = std::move(lanes);
  for (auto& l : w->lanes_) w->by_camera_[static_cast<std::size_t>(l->setup.camera)] = l.get();
  w->bytes_.store(w->stream_.bytesWritten());
  w->thread_ = std::jthread([raw = w.get()](const std::stop_token& st) { raw->run(st); });
  return w;
}

RecordingWriter::~RecordingWriter() {
  if (!finished_) {
    if (auto r = finish(); !r) logger("recording")->error("{}", r.error().message);
  }
}

bool RecordingWriter::submit(RecordCamera camera, const CameraFrame& frame,
                             FrameStatus status) noexcept {
  Lane* lane = by_camera_[static_cast<std::size_t>(camera)];
  if (!lane) return false;
  lane->submitted.fetch_add(1, std::memory_order_relaxed);
  const auto slot = failed_.load(std::memory_order_acquire) ? std::nullopt : lane->free->tryPop();
  if (!slot) {
    lane->dropped.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  Slot& s = lane->slots[*slot];
  if (frame.image.size() != s.image.size() || frame.image.type() != s.image.type()) {
    // Not this camera's frames: a wiring error, never a reason to stop the camera.
    lane->free->tryPush(*slot);
    lane->dropped.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  frame.image.copyTo(s.image);  // same size and type: no allocation
  s.meta = frame.meta;
  s.status = status;
  lane->ready->tryPush(*slot);  // cannot fail: the slot came from the free ring of equal size
  return true;
}

bool RecordingWriter::writeOne(Lane& lane) {
  const auto slot = lane.ready->tryPop();
  if (!slot) return false;
  bool written = false;
  if (!failed_.load(std::memory_order_relaxed)) {
    const Slot& s = lane.slots[*slot];
    RecordHeader h;
    h.type = RecordType::frame;
    h.camera = static_cast<std::uint8_t>(lane.setup.camera);
    h.status = s.status;
    h.sequence = s.meta.sequence;
    h.capture_ns = s.meta.capture_ns;
    h.host_ns = s.meta.host_ns;
    h.exposure_us = s.meta.exposure_us;
    h.gain_db = s.meta.gain_db;
    h.storage = lane.storage;
    h.wire = s.meta.format;
    h.bit_depth = static_cast<std::uint8_t>(lane.setup.bit_depth);
    h.flags = s.meta.capture_clock_monotonic ? kFlagMonotonic : 0;
    h.width = static_cast<std::uint16_t>(lane.setup.width);
    h.height = static_cast<std::uint16_t>(lane.setup.height);
    h.payload_bytes = static_cast<std::uint32_t>(lane.packed.size());
    std::span<const std::uint8_t> payload;
    const bool direct =
        (lane.storage == PixelFormat::mono8 ||
         (lane.storage == PixelFormat::mono16 && std::endian::native == std::endian::little)) &&
        s.image.isContinuous();
    if (direct) {
      payload = std::span(s.image.data, lane.packed.size());
    } else {
      const UnpackResult p = packImage(lane.storage, s.image, lane.line_bytes, lane.packed);
      if (p != UnpackResult::ok && pack_note_.empty())
        pack_note_ = fmt::format("{}: {} frame {}: cannot pack as {} ({}): dropped", dir_.string(),
                                 cameraName(lane.setup.camera), s.meta.sequence,
                                 pixelFormatName(lane.storage), unpackResultName(p));
      if (p == UnpackResult::ok) payload = lane.packed;
    }
    if (!payload.empty()) {
      if (auto r = stream_.writeFrame(h, payload); !r) {
        error_ = r.error().message;
        failed_.store(true, std::memory_order_release);
      } else {
        written = true;
        lane.written.fetch_add(1, std::memory_order_relaxed);
        bytes_.store(stream_.bytesWritten(), std::memory_order_relaxed);
      }
    }
  }
  if (!written) lane.dropped.fetch_add(1, std::memory_order_relaxed);
  lane.free->tryPush(*slot);
  return true;
}

void RecordingWriter::run(const std::stop_token& stop) {
  while (true) {
    bool any = false;
    for (const auto& l : lanes_) any = writeOne(*l) || any;
    if (!any) {
      if (stop.stop_requested()) {
        // Drain: submissions that raced with the stop request.
        bool more = false;
        for (const auto& l : lanes_) more = writeOne(*l) || more;
        if (!more) return;
        continue;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
}

RecorderCounters RecordingWriter::counters(RecordCamera camera) const {
  const Lane* l = by_camera_[static_cast<std::size_t>(camera)];
  if (!l) return {};
  return {l->submitted.load(std::memory_order_relaxed), l->written.load(std::memory_order_relaxed),
          l->dropped.load(std::memory_order_relaxed)};
}

Expected<void> RecordingWriter::finish() {
  if (finished_) return {};
  finished_ = true;
  if (thread_.joinable()) {
    thread_.request_stop();
    thread_.join();
  }
  std::string end = "counters:\n";
  for (const auto& l : lanes_)
    end += fmt::format("  {}: {{submitted: {}, written: {}, dropped: {}}}\n",
                       cameraName(l->setup.camera), l->submitted.load(), l->written.load(),
                       l->dropped.load());
  if (!pack_note_.empty()) logger("recording")->error("{}", pack_note_);
  if (failed_.load()) {
    (void)stream_.close(end);
    return fail(error_);
  }
  auto r = stream_.close(end);
  bytes_.store(stream_.bytesWritten());
  return r;
}

}  // namespace trainmouse::recording
