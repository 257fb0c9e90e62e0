#pragma once
// The one place that turns the config's driver names into concrete drivers.
#include <filesystem>
#include <memory>
#include <string>

#include "core/camera_source.hpp"
#include "core/config.hpp"
#include "core/digital_io.hpp"

namespace trainmouse::app {

// cameras.<role>.driver: v4l2 | aravis | replay | sim.
Expected<std::unique_ptr<CameraSource>> makeCameraSource(const Config& config,
                                                         const CameraConfig& camera,
                                                         const std::string& role);

// A trainmouse recording (frames.tmrec inside) rather than a sequence directory.
bool isRecordingDirectory(const std::filesystem::path& dir);

// A replay device that is no directory at all: the error names the role and says what was
// expected (a sequence directory or a recording).
Expected<void> checkReplayDirectory(const std::filesystem::path& dir, const std::string& role);

// nullptr when gpio.enabled is false.
Expected<std::unique_ptr<DigitalIo>> makeDigitalIo(const Config& config);

}  // namespace trainmouse::app
