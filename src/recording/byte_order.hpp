#pragma once
// Little-endian fields of the recording format, whatever the host's byte order.
#include <concepts>
#include <cstddef>
#include <cstdint>

namespace trainmouse::recording {

template <std::unsigned_integral T>
void putLe(std::uint8_t* p, T v) {
  for (std::size_t i = 0; i < sizeof(T); ++i) p[i] = static_cast<std::uint8_t>(v >> (8 * i));
}

template <std::unsigned_integral T>
T getLe(const std::uint8_t* p) {
  T v = 0;
  for (std::size_t i = 0; i < sizeof(T); ++i) v = static_cast<T>(v | (T{p[i]} << (8 * i)));
  return v;
}

}  // namespace trainmouse::recording
