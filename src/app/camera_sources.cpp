#include "app/camera_sources.hpp"

#include <fmt/format.h>

#include "camera/aravis/aravis_camera.hpp"
#include "camera/replay/recording_source.hpp"
#include "camera/replay/sequence_source.hpp"
#include "camera/sim/simulated_camera.hpp"
#include "camera/v4l2/v4l2_camera.hpp"
#include "gpio/gpiod/gpiod_lines.hpp"

namespace trainmouse::app {

Expected<std::unique_ptr<CameraSource>> makeCameraSource(const Config& config,
                                                         const CameraConfig& camera,
                                                         const std::string& role) {
  const bool tags = role == "cameras.tags";
  if (camera.driver == "replay") {
    if (camera.device.empty())
      return fail(fmt::format(
          "{}.device: the replay driver needs a sequence directory or a recording", role));
    if (auto r = checkReplayDirectory(camera.device, role); !r) return std::unexpected(r.error());
    if (isRecordingDirectory(camera.device)) {
      auto s = replay::RecordingSource::open(
          camera.device, tags ? recording::RecordCamera::tags : recording::RecordCamera::track,
          camera, camera.replay_rate, role);
      if (!s) return std::unexpected(s.error());
      return std::unique_ptr<CameraSource>(std::move(*s));
    }
    auto s = replay::SequenceSource::open(camera.device,
                                          tags ? SequenceCamera::Tags : SequenceCamera::Track,
                                          camera, camera.replay_rate, role);
    if (!s) return std::unexpected(s.error());
    return std::unique_ptr<CameraSource>(std::move(*s));
  }
  if (camera.driver == "sim") {
    if (tags) {
      // The same train as the track camera's, unless this camera names its own scenario.
      auto s = sim::SimulatedTagCamera::create(
          config, camera.device.empty() ? config.track.device : camera.device, camera.replay_rate,
          1);
      if (!s) return std::unexpected(s.error());
      return std::unique_ptr<CameraSource>(std::move(*s));
    }
    auto s = sim::SimulatedCamera::create(config, camera.device, camera.replay_rate, 1);
    if (!s) return std::unexpected(s.error());
    return std::unique_ptr<CameraSource>(std::move(*s));
  }
  if (camera.driver == "v4l2") {
    auto s = V4l2Camera::create(camera, role);
    if (!s) return std::unexpected(s.error());
    return std::unique_ptr<CameraSource>(std::move(*s));
  }
  if (camera.driver == "aravis") {
    auto s = AravisCamera::create(camera, role);
    if (!s) return std::unexpected(s.error());
    return std::unique_ptr<CameraSource>(std::move(*s));
  }
  return fail(fmt::format("{}.driver: unknown driver '{}'", role, camera.driver));
}

bool isRecordingDirectory(const std::filesystem::path& dir) {
  std::error_code ec;
  return std::filesystem::is_regular_file(dir / recording::kStreamFile, ec);
}

Expected<void> checkReplayDirectory(const std::filesystem::path& dir, const std::string& role) {
  std::error_code ec;
  if (std::filesystem::is_directory(dir, ec)) return {};
  return fail(fmt::format(
      "{}.device: '{}' is neither a sequence directory nor a recording (no such directory)", role,
      dir.string()));
}

Expected<std::unique_ptr<DigitalIo>> makeDigitalIo(const Config& config) {
  if (!config.gpio.enabled) return std::unique_ptr<DigitalIo>();
  auto io = GpiodLines::open(config.gpio);
  if (!io) return std::unexpected(io.error());
  return std::unique_ptr<DigitalIo>(std::move(*io));
}

}  // namespace trainmouse::app
