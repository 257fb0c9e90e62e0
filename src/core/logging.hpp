#pragma once
// spdlog set-up: one logger ("category") per src/ folder, e.g. core, mouse, sim, app, so that
// `--log-level mouse=debug,info` raises one component without flooding the others.
#include <spdlog/spdlog.h>

#include <memory>
#include <string>
#include <string_view>

#include "core/config.hpp"
#include "core/error.hpp"

namespace trainmouse {

// The logger of a category, created on first use with the current default level.
std::shared_ptr<spdlog::logger> logger(std::string_view category);

// Applies the config's logging section, then the command line's --log-level text on top of it.
// Text form: "LEVEL" or "CATEGORY=LEVEL", comma separated ("info,mouse=debug").
Expected<void> configureLogging(const LoggingConfig& config, std::string_view command_line = "");

}  // namespace trainmouse
