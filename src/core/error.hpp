#pragma once
// Error returns at module boundaries: every failure carries a message that names the file, line
// and field it is about, so an engineer on site can act on it without a debugger.
#include <expected>
#include <string>
#include <system_error>
#include <utility>

namespace trainmouse {

struct Error {
  std::string message;
};

template <class T>
using Expected = std::expected<T, Error>;

// The text of an errno value; thread-safe, unlike std::strerror, which may share one buffer.
inline std::string systemErrorText(int error_number) {
  return std::generic_category().message(error_number);
}

inline std::unexpected<Error> fail(std::string message) {
  return std::unexpected<Error>(Error{std::move(message)});
}

}  // namespace trainmouse
