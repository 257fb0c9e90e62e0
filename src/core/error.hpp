#pragma once
// Error returns at module boundaries: every failure carries a message that names the file, line
// and field it is about, so an engineer on site can act on it without a debugger.
#include <expected>
#include <string>
#include <utility>

namespace trainmouse {

struct Error {
  std::string message;
};

template <class T>
using Expected = std::expected<T, Error>;

inline std::unexpected<Error> fail(std::string message) {
  return std::unexpected<Error>(Error{std::move(message)});
}

}  // namespace trainmouse
