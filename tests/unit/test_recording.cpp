// trainmouse-recording/1 (src/recording): format round trips in every storage, the real-time
// writer, the camera tap, replay from a recording, conversion both ways, and what a reader does
// with a stream cut at 100 seeded-random offsets, with single-byte corruption, with a missing,
// stale or damaged index, and with malformed records (each message names file and offset).
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "app/recording_tools.hpp"
#include "camera/replay/recording_source.hpp"
#include "camera/replay/sequence_source.hpp"
#include "core/config.hpp"
#include "core/sequence.hpp"
#include "recording/byte_order.hpp"
#include "recording/recording_reader.hpp"
#include "recording/recording_tap.hpp"
#include "recording/recording_writer.hpp"

namespace trainmouse::recording {
namespace {

namespace fs = std::filesystem;

class TempDir {
 public:
  TempDir() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = fs::temp_directory_path() / fmt::format("trainmouse_test_recording_{}_{}_{}",
                                                    info->test_suite_name(), info->name(),
                                                    static_cast<long>(::getpid()));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

std::vector<std::uint8_t> readBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void writeBytes(const fs::path& p, const std::vector<std::uint8_t>& b) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// A frame whose every pixel depends on the frame number, within `bits`.
cv::Mat testImage(int w, int h, int bits, std::int64_t n) {
  cv::Mat m(h, w, bits <= 8 ? CV_8UC1 : CV_16UC1);
  std::mt19937 rng(static_cast<std::uint32_t>(n * 7919 + bits));
  const unsigned limit = (1u << bits) - 1;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const auto v = static_cast<unsigned>(rng() & limit);
      if (bits <= 8)
        m.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(v);
      else
        m.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>(v);
    }
  return m;
}

bool sameImage(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::countNonZero(a != b) == 0;
}

SequenceInfo calibration(int w, int h, int bits, bool tags = false) {
  SequenceInfo info;
  info.track.width = w;
  info.track.height = h;
  info.track.bit_depth = bits;
  info.track.K = {100, 0, w / 2.0, 0, 100, h / 2.0, 0, 0, 1};
  if (tags) info.tags = info.track;
  return info;
}

RecordHeader frameHeader(RecordCamera cam, std::int64_t n, int w, int h, int bits,
                         PixelFormat storage) {
  RecordHeader hd;
  hd.type = RecordType::frame;
  hd.camera = static_cast<std::uint8_t>(cam);
  hd.sequence = n;
  hd.capture_ns = 1'000'000'000 + n * 16'666'667;
  hd.host_ns = hd.capture_ns + 1234;
  hd.exposure_us = 200.0 + static_cast<double>(n);
  hd.gain_db = 0.5 * static_cast<double>(n);
  hd.storage = storage;
  hd.wire = storage;
  hd.bit_depth = static_cast<std::uint8_t>(bits);
  hd.width = static_cast<std::uint16_t>(w);
  hd.height = static_cast<std::uint16_t>(h);
  hd.payload_bytes = static_cast<std::uint32_t>(framePayloadBytes(storage, w, h));
  return hd;
}

// A small recording written by StreamWriter: config, calibration, `frames` track frames.
struct Built {
  std::vector<std::uint8_t> bytes;
  std::vector<std::uint64_t> frame_offsets;  // of each frame record
  std::vector<std::uint64_t> frame_ends;
  std::vector<cv::Mat> images;
};

Built buildRecording(const fs::path& dir, int frames, int w = 32, int h = 16, int bits = 10) {
  auto s = StreamWriter::create(dir);
  EXPECT_TRUE(s) << s.error().message;
  EXPECT_TRUE(s->writeConfig("test.yaml", "cameras: {}\n"));
  EXPECT_TRUE(s->writeCalibration(calibration(w, h, bits)));
  Built b;
  const PixelFormat storage = packedStorageFor(bits, w);
  for (int n = 0; n < frames; ++n) {
    cv::Mat img = testImage(w, h, bits, n);
    std::vector<std::uint8_t> packed(framePayloadBytes(storage, w, h));
    EXPECT_EQ(packImage(storage, img, minimumLineBytes(storage, w), packed), UnpackResult::ok);
    b.frame_offsets.push_back(s->bytesWritten());
    EXPECT_TRUE(s->writeFrame(frameHeader(RecordCamera::track, n, w, h, bits, storage), packed));
    b.frame_ends.push_back(s->bytesWritten());
    b.images.push_back(img);
  }
  EXPECT_TRUE(s->close("counters: {}\n"));
  b.bytes = readBytes(dir / kStreamFile);
  return b;
}

TEST(RecordingFormat, HeaderRoundTripAndEveryByteIsCovered) {
  const RecordHeader h = frameHeader(RecordCamera::tags, 42, 64, 4, 12, PixelFormat::mono12p);
  const auto b = encodeHeader(h);
  const HeaderDecode d = decodeHeader(b);
  ASSERT_TRUE(d.header) << d.problem;
  EXPECT_EQ(*d.header, h);
  for (std::size_t i = 0; i < b.size(); ++i) {
    auto c = b;
    c[i] ^= 0x10;
    EXPECT_FALSE(decodeHeader(c).header) << "byte " << i;
  }
}

TEST(RecordingFormat, InconsistentFieldsAreRefusedWithAReason) {
  auto check = [](RecordHeader h, std::string_view want) {
    const HeaderDecode d = decodeHeader(encodeHeader(h));
    EXPECT_FALSE(d.header);
    EXPECT_NE(d.problem.find(want), std::string::npos) << d.problem;
  };
  RecordHeader h = frameHeader(RecordCamera::track, 1, 64, 4, 10, PixelFormat::mono10p);
  RecordHeader bad = h;
  bad.payload_bytes += 1;
  check(bad, "payload length");
  bad = h;
  bad.bit_depth = 12;  // mono10p cannot hold 12 bits
  check(bad, "bit depth");
  bad = h;
  bad.storage = PixelFormat::y10p;
  check(bad, "storage pixel format");
  bad = h;
  bad.camera = 7;
  check(bad, "camera");
  bad = h;
  bad.exposure_us = std::numeric_limits<double>::quiet_NaN();
  check(bad, "finite");
  bad = h;
  bad.type = RecordType::config;
  bad.payload_bytes = kMaxTextPayload + 1;
  check(bad, "at most");
}

TEST(RecordingFormat, PackedStorageIsTheTightestLosslessOne) {
  EXPECT_EQ(packedStorageFor(8, 1280), PixelFormat::mono8);
  EXPECT_EQ(packedStorageFor(10, 1280), PixelFormat::mono10p);
  EXPECT_EQ(packedStorageFor(12, 1280), PixelFormat::mono12p);
  EXPECT_EQ(packedStorageFor(16, 1280), PixelFormat::mono16);
  EXPECT_EQ(packedStorageFor(10, 1282), PixelFormat::mono12p);  // 1282 is not a multiple of 4
  EXPECT_EQ(packedStorageFor(12, 1281), PixelFormat::mono16);
  EXPECT_EQ(framePayloadBytes(PixelFormat::mono10p, 1280, 1024), 1280u * 1024u * 5 / 4);
}

// The real-time writer, every storage: frames and metadata come back exactly.
TEST(RecordingWriter, EveryStorageRoundTripsFramesAndMetadata) {
  struct Case {
    int bits;
    std::optional<PixelFormat> storage;
  };
  for (const Case c :
       {Case{8, std::nullopt}, Case{10, std::nullopt}, Case{12, std::nullopt},
        Case{16, std::nullopt}, Case{10, PixelFormat::mono16}, Case{12, PixelFormat::mono16}}) {
    SCOPED_TRACE(
        fmt::format("{} bits in {}", c.bits, c.storage ? pixelFormatName(*c.storage) : "packed"));
    TempDir tmp;
    const int w = 48, h = 16;
    RecorderSetup setup;
    setup.calibration = calibration(w, h, c.bits, true);
    setup.config_name = "cfg.yaml";
    setup.config_text = "track_gauge_m: 1.435\n";
    setup.cameras = {{RecordCamera::track, w, h, c.bits, c.storage, 64},
                     {RecordCamera::tags, w, h, c.bits, c.storage, 64}};
    auto writer = RecordingWriter::create(tmp.path() / "rec", setup);
    ASSERT_TRUE(writer) << writer.error().message;
    std::vector<CameraFrame> sent;
    for (int n = 0; n < 20; ++n) {
      CameraFrame f;
      f.image = testImage(w, h, c.bits, n);
      f.meta.sequence = 100 + n;
      f.meta.capture_ns = 5'000'000'000 + n * 16'666'667;
      f.meta.host_ns = f.meta.capture_ns + 777;
      f.meta.exposure_us = 123.5;
      f.meta.gain_db = 1.25;
      f.meta.format = c.bits == 8 ? PixelFormat::mono8 : PixelFormat::mono16;
      ASSERT_TRUE((*writer)->submit(n % 2 ? RecordCamera::tags : RecordCamera::track, f,
                                    n == 3 ? FrameStatus::loop_dropped : FrameStatus::ok));
      sent.push_back(f);
    }
    ASSERT_TRUE((*writer)->finish());
    EXPECT_EQ((*writer)->counters(RecordCamera::track).written, 10u);
    EXPECT_EQ((*writer)->counters(RecordCamera::tags).written, 10u);

    auto r = RecordingReader::open(tmp.path() / "rec");
    ASSERT_TRUE(r) << r.error().message;
    EXPECT_EQ(r->indexUse(), IndexUse::used);
    EXPECT_TRUE(r->problems().empty()) << r->describe();
    EXPECT_TRUE(r->endNote().empty()) << r->endNote();
    EXPECT_TRUE(r->endRecordSeen());
    EXPECT_EQ(r->configName(), "cfg.yaml");
    EXPECT_EQ(r->configText(), "track_gauge_m: 1.435\n");
    ASSERT_TRUE(r->calibration());
    EXPECT_EQ(r->calibration()->track.K, setup.calibration.track.K);
    ASSERT_EQ(r->frames(RecordCamera::track).size(), 10u);
    ASSERT_EQ(r->frames(RecordCamera::tags).size(), 10u);
    cv::Mat img;
    for (int n = 0; n < 20; ++n) {
      const auto& f = r->frames(n % 2 ? RecordCamera::tags : RecordCamera::track)[n / 2];
      EXPECT_EQ(f.header.sequence, sent[n].meta.sequence);
      EXPECT_EQ(f.header.capture_ns, sent[n].meta.capture_ns);
      EXPECT_EQ(f.header.host_ns, sent[n].meta.host_ns);
      EXPECT_EQ(f.header.exposure_us, 123.5);
      EXPECT_EQ(f.header.gain_db, 1.25);
      EXPECT_EQ(f.header.status, n == 3 ? FrameStatus::loop_dropped : FrameStatus::ok);
      EXPECT_EQ(f.header.storage, c.storage.value_or(packedStorageFor(c.bits, w)));
      ASSERT_TRUE(r->readFrame(f, img));
      EXPECT_TRUE(sameImage(img, sent[n].image)) << "frame " << n;
    }
  }
}

TEST(RecordingWriter, RefusesLossyStorageAndANonEmptyDirectory) {
  TempDir tmp;
  RecorderSetup setup;
  setup.calibration = calibration(64, 16, 10);
  setup.cameras = {{RecordCamera::track, 64, 16, 10, PixelFormat::mono8, 8}};
  auto w = RecordingWriter::create(tmp.path() / "a", setup);
  ASSERT_FALSE(w);
  EXPECT_NE(w.error().message.find("losslessly"), std::string::npos) << w.error().message;
  setup.cameras[0].storage.reset();
  std::ofstream(tmp.path() / "file");
  auto w2 = RecordingWriter::create(tmp.path(), setup);
  ASSERT_FALSE(w2);
  EXPECT_NE(w2.error().message.find("not empty"), std::string::npos) << w2.error().message;
}

// Submissions faster than the disk: drops are counted, every frame accounted for, and what was
// written reads back intact.
TEST(RecordingWriter, DropsAndCountsInsteadOfWaiting) {
  TempDir tmp;
  const int w = 1280, h = 1024;
  RecorderSetup setup;
  setup.calibration = calibration(w, h, 16);
  setup.cameras = {{RecordCamera::track, w, h, 16, std::nullopt, 2}};
  auto writer = RecordingWriter::create(tmp.path() / "rec", setup);
  ASSERT_TRUE(writer);
  CameraFrame f;
  f.image = testImage(w, h, 16, 1);
  int accepted = 0;
  for (int n = 0; n < 200; ++n) {
    f.meta.sequence = n;
    f.meta.capture_ns = n + 1;
    accepted += (*writer)->submit(RecordCamera::track, f, FrameStatus::ok) ? 1 : 0;
  }
  ASSERT_TRUE((*writer)->finish());
  const auto c = (*writer)->counters(RecordCamera::track);
  EXPECT_EQ(c.submitted, 200u);
  EXPECT_EQ(c.written + c.dropped, 200u);
  EXPECT_EQ(c.written, static_cast<std::uint64_t>(accepted));
  EXPECT_GT(c.dropped, 0u) << "2 slots of 2.6 MB against 200 back-to-back frames";
  auto r = RecordingReader::open(tmp.path() / "rec");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->frames(RecordCamera::track).size(), c.written);
  cv::Mat img;
  ASSERT_TRUE(r->readFrame(r->frames(RecordCamera::track).back(), img));
  EXPECT_TRUE(sameImage(img, f.image));
  EXPECT_NE(r->endText().find(fmt::format("dropped: {}", c.dropped)), std::string::npos)
      << r->endText();
}

// A sequence directory of `frames` 10-bit track frames with ground truth.
SequenceInfo writeSequence(const fs::path& dir, int frames, int w, int h) {
  SequenceInfo info = calibration(w, h, 10);
  auto s = SequenceWriter::create(dir, info);
  EXPECT_TRUE(s) << s.error().message;
  for (int n = 0; n < frames; ++n) {
    FrameEntry e;
    e.frame = n + (n > 5 ? 1 : 0);  // one dropped frame
    e.t_ns = 1'000'000 + e.frame * 16'666'667;
    e.exposure_us = 100.0 + n;
    e.gain_db = 2.0;
    EXPECT_TRUE(s->writeFrame(SequenceCamera::Track, e, testImage(w, h, 10, n)));
    EXPECT_TRUE(s->writeGroundTruth({e.t_ns, 0.1 * n, 22.2, 0.0, 0.0, 0.0, {}}));
  }
  EXPECT_TRUE(s->close());
  return info;
}

CameraConfig cameraConfig(const SequenceInfo& info) {
  CameraConfig c;
  c.model = info.track;
  return c;
}

// record -> convert -> replay: identical frames all the way, both directions.
TEST(RecordingConvert, SequenceToRecordingToSequenceKeepsEveryFrame) {
  TempDir tmp;
  const int w = 64, h = 16;
  const SequenceInfo info = writeSequence(tmp.path() / "seq", 12, w, h);
  const fs::path cfg = tmp.path() / "cfg.yaml";
  std::ofstream(cfg) << "# test config\n";
  Config config;
  config.track.model = info.track;
  app::ConvertOptions o;
  o.config_file = cfg;
  o.in = tmp.path() / "seq";
  o.out = tmp.path() / "rec";
  ASSERT_EQ(app::runConvert(config, o), 0);
  o.in = tmp.path() / "rec";
  o.out = tmp.path() / "seq2";
  ASSERT_EQ(app::runConvert(config, o), 0);

  auto a = SequenceReader::open(tmp.path() / "seq");
  auto b = SequenceReader::open(tmp.path() / "seq2");
  ASSERT_TRUE(a && b);
  ASSERT_EQ(a->frames(SequenceCamera::Track).size(), b->frames(SequenceCamera::Track).size());
  for (std::size_t i = 0; i < a->frames(SequenceCamera::Track).size(); ++i) {
    const auto& ea = a->frames(SequenceCamera::Track)[i];
    const auto& eb = b->frames(SequenceCamera::Track)[i];
    EXPECT_EQ(ea.frame, eb.frame);
    EXPECT_EQ(ea.t_ns, eb.t_ns);
    EXPECT_EQ(ea.exposure_us, eb.exposure_us);
    auto ia = a->readFrame(SequenceCamera::Track, i);
    auto ib = b->readFrame(SequenceCamera::Track, i);
    ASSERT_TRUE(ia && ib);
    EXPECT_TRUE(sameImage(*ia, *ib)) << i;
  }
  ASSERT_TRUE(b->groundTruth());
  EXPECT_EQ(b->groundTruth()->rows.size(), 12u);
  EXPECT_TRUE(fs::exists(tmp.path() / "seq2" / "recorded-config.yaml"));

  // The replay source on the recording gives the sequence source's frames and metadata.
  auto rs = replay::RecordingSource::open(tmp.path() / "rec", RecordCamera::track,
                                          cameraConfig(info), 0.0, "cameras.track");
  auto ss = replay::SequenceSource::open(tmp.path() / "seq", SequenceCamera::Track,
                                         cameraConfig(info), 0.0, "cameras.track");
  ASSERT_TRUE(rs) << rs.error().message;
  ASSERT_TRUE(ss) << ss.error().message;
  ASSERT_TRUE((*rs)->start() && (*ss)->start());
  CameraFrame fr, fs_;
  fr.image.create(h, w, CV_16UC1);
  fs_.image.create(h, w, CV_16UC1);
  int n = 0;
  while ((*ss)->grab(fs_, 1'000'000'000) == GrabResult::frame) {
    ASSERT_EQ((*rs)->grab(fr, 1'000'000'000), GrabResult::frame);
    EXPECT_TRUE(sameImage(fr.image, fs_.image));
    EXPECT_EQ(fr.meta.sequence, fs_.meta.sequence);
    EXPECT_EQ(fr.meta.capture_ns, fs_.meta.capture_ns);
    EXPECT_EQ(fr.meta.exposure_us, fs_.meta.exposure_us);
    ++n;
  }
  EXPECT_EQ(n, 12);
  EXPECT_EQ((*rs)->grab(fr, 1'000'000), GrabResult::end_of_stream);
  EXPECT_EQ((*rs)->counters().dropped, (*ss)->counters().dropped);
  EXPECT_EQ((*rs)->counters().dropped, 1u);
}

// The tap marks frames grabbed into the drop target; replay skips them (the live loop never saw
// them) without counting them as camera drops.
TEST(RecordingTap, LoopDroppedFramesAreMarkedAndSkippedInReplay) {
  TempDir tmp;
  const int w = 64, h = 16;
  const SequenceInfo info = writeSequence(tmp.path() / "seq", 8, w, h);
  auto ss = replay::SequenceSource::open(tmp.path() / "seq", SequenceCamera::Track,
                                         cameraConfig(info), 0.0, "cameras.track");
  ASSERT_TRUE(ss);
  RecorderSetup setup;
  setup.calibration = info;
  setup.cameras = {{RecordCamera::track, w, h, 10, std::nullopt, 16}};
  auto created = RecordingWriter::create(tmp.path() / "rec", setup);
  ASSERT_TRUE(created);
  std::shared_ptr<RecordingWriter> writer = std::move(*created);
  RecordingTap tap(std::move(*ss), writer, RecordCamera::track);
  CameraFrame pool, scratch;
  pool.image.create(h, w, CV_16UC1);
  scratch.image.create(h, w, CV_16UC1);
  tap.setDropTarget(&scratch);
  ASSERT_TRUE(tap.start());
  std::vector<std::int64_t> seen_by_loop;
  for (int n = 0; n < 8; ++n) {
    CameraFrame& into = (n == 2 || n == 5) ? scratch : pool;
    ASSERT_EQ(tap.grab(into, 1'000'000'000), GrabResult::frame);
    if (&into == &pool) seen_by_loop.push_back(into.meta.sequence);
  }
  ASSERT_TRUE(writer->finish());
  auto rs = replay::RecordingSource::open(tmp.path() / "rec", RecordCamera::track,
                                          cameraConfig(info), 0.0, "cameras.track");
  ASSERT_TRUE(rs);
  ASSERT_TRUE((*rs)->start());
  std::vector<std::int64_t> replayed;
  while ((*rs)->grab(pool, 1'000'000'000) == GrabResult::frame)
    replayed.push_back(pool.meta.sequence);
  EXPECT_EQ(replayed, seen_by_loop);
  EXPECT_EQ((*rs)->loopDroppedSkipped(), 2u);
  EXPECT_EQ((*rs)->counters().dropped, 1u);  // the sequence's own gap only
}

// Cut at 100 seeded-random offsets (and next to every record boundary): every complete frame
// before the cut is there and intact, nothing after it, and the note says where it ends.
TEST(RecordingCrashSafety, TruncationKeepsEveryCompleteFrame) {
  TempDir tmp;
  const Built b = buildRecording(tmp.path() / "rec", 30);
  std::mt19937_64 rng(20240916);
  std::vector<std::uint64_t> cuts;
  for (int i = 0; i < 100; ++i) cuts.push_back(rng() % b.bytes.size());
  for (std::uint64_t e : b.frame_ends)
    for (std::int64_t d : {-1, 0, 1, 63, 64, 65})
      cuts.push_back(static_cast<std::uint64_t>(static_cast<std::int64_t>(e) + d));
  cv::Mat img;
  for (std::uint64_t cut : cuts) {
    if (cut > b.bytes.size()) continue;
    SCOPED_TRACE(fmt::format("cut at byte {} of {}", cut, b.bytes.size()));
    std::vector<std::uint8_t> part(b.bytes.begin(),
                                   b.bytes.begin() + static_cast<std::ptrdiff_t>(cut));
    auto r = RecordingReader::fromMemory(std::move(part), "cut.tmrec");
    if (!r) {
      // Only a cut inside the very first record leaves nothing to open.
      EXPECT_LT(cut, b.frame_offsets.front());
      EXPECT_NE(r.error().message.find("cut.tmrec"), std::string::npos) << r.error().message;
      continue;
    }
    const std::size_t complete = static_cast<std::size_t>(
        std::upper_bound(b.frame_ends.begin(), b.frame_ends.end(), cut) - b.frame_ends.begin());
    const auto& frames = r->frames(RecordCamera::track);
    ASSERT_EQ(frames.size(), complete);
    EXPECT_TRUE(r->problems().empty()) << r->describe();
    for (std::size_t i = 0; i < frames.size(); ++i) {
      ASSERT_TRUE(r->readFrame(frames[i], img)) << i;
      EXPECT_TRUE(sameImage(img, b.images[i])) << i;
    }
    if (cut < b.bytes.size()) {
      EXPECT_FALSE(r->endNote().empty());
      const bool names_cut = r->endNote().find(fmt::format("byte {}", cut)) != std::string::npos ||
                             r->endNote().find(fmt::format("at {}", cut)) != std::string::npos ||
                             r->endNote().find("without the end record") != std::string::npos;
      EXPECT_TRUE(names_cut) << r->endNote();
    }
  }
}

// One byte changed anywhere (seeded-random positions): no crash, every record but the damaged
// one is read intact, and the damaged one is reported with its offset, never read as a frame.
TEST(RecordingCrashSafety, SingleByteCorruptionIsReportedAndSkipped) {
  TempDir tmp;
  const Built b = buildRecording(tmp.path() / "rec", 20);
  std::mt19937_64 rng(77);
  cv::Mat img;
  for (int trial = 0; trial < 200; ++trial) {
    const std::uint64_t pos = rng() % b.bytes.size();
    std::vector<std::uint8_t> bad = b.bytes;
    bad[pos] ^= static_cast<std::uint8_t>(1 + rng() % 255);
    SCOPED_TRACE(fmt::format("byte {} changed", pos));
    auto r = RecordingReader::fromMemory(std::move(bad), "bad.tmrec");
    // The first records hold the stream, config and calibration; damage there loses no frame.
    ASSERT_TRUE(r) << r.error().message;
    // Which frame record holds the damaged byte, if any.
    std::optional<std::size_t> hit;
    for (std::size_t i = 0; i < b.frame_offsets.size(); ++i)
      if (pos >= b.frame_offsets[i] && pos < b.frame_ends[i]) hit = i;
    std::set<std::int64_t> read_ok;
    std::vector<std::string> frame_errors;
    for (const auto& f : r->frames(RecordCamera::track)) {
      if (auto ok = r->readFrame(f, img); ok) {
        EXPECT_TRUE(sameImage(img, b.images[static_cast<std::size_t>(f.header.sequence)]));
        read_ok.insert(f.header.sequence);
      } else {
        frame_errors.push_back(ok.error().message);
      }
    }
    if (hit) {
      const std::string at = fmt::format("byte {}", b.frame_offsets[*hit]);
      EXPECT_EQ(read_ok.size(), b.images.size() - 1);
      EXPECT_FALSE(read_ok.contains(static_cast<std::int64_t>(*hit)));
      // Reported either at open (damaged header) or when read (payload or its CRC).
      const bool at_open =
          std::any_of(r->problems().begin(), r->problems().end(),
                      [&](const RecordProblem& p) { return p.offset == b.frame_offsets[*hit]; });
      const bool at_read = frame_errors.size() == 1 &&
                           frame_errors[0].find(at) != std::string::npos &&
                           frame_errors[0].find("bad.tmrec") != std::string::npos;
      EXPECT_TRUE(at_open != at_read)
          << r->describe() << (frame_errors.empty() ? "" : frame_errors[0]);
    } else {
      EXPECT_EQ(read_ok.size(), b.images.size());
      if (pos < b.frame_offsets.front() || pos >= b.frame_ends.back()) {
        EXPECT_GE(r->problems().size(), 1u) << r->describe();  // a text record
      }
    }
  }
}

TEST(RecordingIndex, MissingStaleAndDamagedIndexesAreRebuilt) {
  TempDir tmp;
  const fs::path dir = tmp.path() / "rec";
  const Built b = buildRecording(dir, 5);
  const fs::path index = dir / kIndexFile;
  {
    auto r = RecordingReader::open(dir);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->indexUse(), IndexUse::used);
  }
  fs::remove(index);
  {
    auto r = RecordingReader::open(dir);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->indexUse(), IndexUse::missing);
    EXPECT_EQ(r->frames(RecordCamera::track).size(), 5u);
  }
  ASSERT_TRUE(fs::exists(index)) << "written back after the rebuild";
  EXPECT_EQ(RecordingReader::open(dir)->indexUse(), IndexUse::used);
  // A crash after more frames: the stream grew (here: half a record more).
  {
    std::vector<std::uint8_t> grown = b.bytes;
    grown.insert(grown.end(), b.bytes.begin() + static_cast<std::ptrdiff_t>(b.frame_offsets[0]),
                 b.bytes.begin() + static_cast<std::ptrdiff_t>(b.frame_offsets[0] + 100));
    writeBytes(dir / kStreamFile, grown);
    auto r = RecordingReader::open(dir);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->indexUse(), IndexUse::stale);
    EXPECT_EQ(r->frames(RecordCamera::track).size(), 5u);
    EXPECT_NE(r->endNote().find(fmt::format("cut at byte {}", grown.size())), std::string::npos)
        << r->endNote();
  }
  {
    auto idx = readBytes(index);
    idx[idx.size() / 2] ^= 1;
    writeBytes(index, idx);
    auto r = RecordingReader::open(dir);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->indexUse(), IndexUse::bad);
    EXPECT_EQ(r->frames(RecordCamera::track).size(), 5u);
  }
  // Same length, different content: a frame read through a current-looking index refuses it.
  writeBytes(dir / kStreamFile, b.bytes);
  ASSERT_EQ(RecordingReader::open(dir)->indexUse(), IndexUse::stale);  // covers the grown stream
  ASSERT_EQ(RecordingReader::open(dir)->indexUse(), IndexUse::used);
  {
    auto r = RecordingReader::open(dir);
    std::vector<std::uint8_t> changed = b.bytes;
    changed[b.frame_offsets[2] + 10] ^= 1;  // inside the header of frame 2
    writeBytes(dir / kStreamFile, changed);
    auto r2 = RecordingReader::open(dir, {.write_index = false});
    ASSERT_TRUE(r2);
    cv::Mat img;
    auto bad = r2->readFrame(r2->frames(RecordCamera::track)[2], img);
    ASSERT_FALSE(bad);
    EXPECT_NE(bad.error().message.find(fmt::format("byte {}", b.frame_offsets[2])),
              std::string::npos)
        << bad.error().message;
  }
}

// Bad inputs: errors name the file and the offset or field.
TEST(RecordingBadInput, ErrorsNameFileAndOffset) {
  TempDir tmp;
  {
    auto r = RecordingReader::fromMemory({}, "empty.tmrec");
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("empty.tmrec: not a trainmouse recording"), std::string::npos)
        << r.error().message;
  }
  {
    std::vector<std::uint8_t> png{0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    png.resize(500, 0);
    auto r = RecordingReader::fromMemory(png, "image.png");
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("image.png"), std::string::npos);
  }
  {
    auto r = RecordingReader::open(tmp.path());
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("not a recording directory"), std::string::npos)
        << r.error().message;
  }
  // Records that are well formed but wrong, written by hand.
  auto record = [](RecordHeader h, const std::string& payload) {
    h.payload_bytes = static_cast<std::uint32_t>(payload.size());
    const auto head = encodeHeader(h);
    std::vector<std::uint8_t> out(kHeaderBytes + payload.size());
    std::memcpy(out.data(), head.data(), kHeaderBytes);
    std::memcpy(out.data() + kHeaderBytes, payload.data(), payload.size());
    std::uint8_t crc[4];
    putLe<std::uint32_t>(crc, crc32(std::span(reinterpret_cast<const std::uint8_t*>(payload.data()),
                                              payload.size())));
    out.insert(out.end(), crc, crc + 4);
    return out;
  };
  RecordHeader text;
  text.type = RecordType::stream;
  {
    auto r = RecordingReader::fromMemory(record(text, "format: trainmouse-recording/9\n"),
                                         "future.tmrec");
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("future.tmrec: byte 0: stream record: format"),
              std::string::npos)
        << r.error().message;
  }
  std::vector<std::uint8_t> s = record(text, "format: trainmouse-recording/1\n");
  RecordHeader cal;
  cal.type = RecordType::calibration;
  const std::uint64_t cal_at = s.size();
  auto bad_cal = s;
  const auto cal_rec = record(cal, "track_gauge_m: 1.435\ncameras: {track: {width: -3}}\n");
  bad_cal.insert(bad_cal.end(), cal_rec.begin(), cal_rec.end());
  {
    auto r = RecordingReader::fromMemory(bad_cal, "cal.tmrec");
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find(fmt::format("cal.tmrec: byte {}: calibration record", cal_at)),
              std::string::npos)
        << r.error().message;
    EXPECT_NE(r.error().message.find("width"), std::string::npos) << r.error().message;
  }
  // Frames out of order and of the wrong size are problems with their offsets, not frames.
  const auto good_cal = record(cal, calibrationYaml(calibration(16, 16, 8)));
  s.insert(s.end(), good_cal.begin(), good_cal.end());
  auto frame = [&](std::int64_t n, std::int64_t t, int w) {
    RecordHeader h = frameHeader(RecordCamera::track, n, w, 16, 8, PixelFormat::mono8);
    h.capture_ns = t;
    return record(h, std::string(static_cast<std::size_t>(w) * 16, '\x05'));
  };
  std::vector<std::uint64_t> at;
  for (const auto& f :
       {frame(1, 100, 16), frame(2, 90, 16), frame(3, 300, 32), frame(4, 400, 16)}) {
    at.push_back(s.size());
    s.insert(s.end(), f.begin(), f.end());
  }
  auto r = RecordingReader::fromMemory(s, "order.tmrec");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->frames(RecordCamera::track).size(), 2u);
  EXPECT_EQ(r->frames(RecordCamera::track)[1].header.sequence, 4);
  ASSERT_EQ(r->problems().size(), 2u) << r->describe();
  EXPECT_EQ(r->problems()[0].offset, at[1]);
  EXPECT_NE(r->problems()[0].what.find("must increase"), std::string::npos);
  EXPECT_EQ(r->problems()[1].offset, at[2]);
  EXPECT_NE(r->problems()[1].what.find("the calibration says 16x16"), std::string::npos);
  EXPECT_NE(r->describe().find(fmt::format("order.tmrec: byte {}", at[2])), std::string::npos);
  // A value above the bit depth in a 16-bit container is refused when read.
  RecordHeader h = frameHeader(RecordCamera::track, 9, 2, 1, 10, PixelFormat::mono16);
  std::vector<std::uint8_t> v = record(text, "format: trainmouse-recording/1\n");
  const std::uint64_t fat = v.size();
  const auto over = record(h, std::string("\xff\x03\x00\x04", 4));  // 1023, 1024
  v.insert(v.end(), over.begin(), over.end());
  auto r2 = RecordingReader::fromMemory(v, "range.tmrec");
  ASSERT_TRUE(r2);
  cv::Mat img;
  auto e = r2->readFrame(r2->frames(RecordCamera::track)[0], img);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message.find(fmt::format("range.tmrec: byte {}", fat)), std::string::npos);
  EXPECT_NE(e.error().message.find("pixel (1, 0) is 1024"), std::string::npos) << e.error().message;
}

}  // namespace
}  // namespace trainmouse::recording
