// libFuzzer target for the recording reader (src/recording): the bytes are opened as a
// trainmouse-recording/1 stream from memory and every frame is read. Whatever the bytes, the
// reader must not crash, hang or allocate without bound: it either refuses the stream with a
// message or lists what it found. Seeds: tests/fuzz/corpus/fuzz_recording/.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "recording/recording_reader.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace trainmouse::recording;
  auto reader =
      RecordingReader::fromMemory(std::vector<std::uint8_t>(data, data + size), "fuzz.tmrec");
  if (!reader) return 0;
  cv::Mat image;
  for (const auto camera : {RecordCamera::track, RecordCamera::tags})
    for (const auto& frame : reader->frames(camera)) (void)reader->readFrame(frame, image);
  (void)reader->describe();
  return 0;
}
