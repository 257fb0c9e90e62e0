// A sequence directory's text files (sequence.yaml, track/frames.csv, tags/frames.csv,
// groundtruth.csv, tagmap.csv; one input split at "--8<--" lines) through SequenceReader::open:
// an error naming a file, or a sequence whose frames are in order.
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "core/sequence.hpp"
#include "fuzz_support.hpp"

namespace fs = std::filesystem;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using trainmouse::SequenceCamera;
  const auto parts = trainmouse::fuzz::splitParts({reinterpret_cast<const char*>(data), size}, 5);
  const fs::path dir = trainmouse::fuzz::scratchDir() / "seq";
  fs::remove_all(dir);
  fs::create_directories(dir / "track");
  const char* names[] = {"sequence.yaml", "track/frames.csv", "groundtruth.csv", "tagmap.csv",
                         "tags/frames.csv"};
  for (std::size_t i = 0; i < parts.size(); ++i) {
    if (i == 4) fs::create_directories(dir / "tags");
    trainmouse::fuzz::writeFile(dir / names[i], parts[i]);
  }
  const auto seq = trainmouse::SequenceReader::open(dir);
  if (!seq) {
    FUZZ_CHECK(!seq.error().message.empty());
    return 0;
  }
  for (auto cam : {SequenceCamera::Track, SequenceCamera::Tags}) {
    const auto& frames = seq->frames(cam);
    for (std::size_t i = 1; i < frames.size(); ++i) {
      FUZZ_CHECK(frames[i].t_ns > frames[i - 1].t_ns);
      FUZZ_CHECK(frames[i].frame > frames[i - 1].frame);
    }
  }
  if (seq->groundTruth()) {
    FUZZ_CHECK(seq->groundTruth()->rows.size() == seq->frames(SequenceCamera::Track).size());
  }
  return 0;
}
