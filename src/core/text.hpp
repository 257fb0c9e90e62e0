#pragma once
// Strict number parsing and round-trip number printing for the interchange formats: a field is
// either a whole, valid number or an error, never a prefix silently accepted.
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace trainmouse {

std::optional<double> parseDouble(std::string_view s);       // whole string, finite or inf/nan text
std::optional<std::int64_t> parseInt64(std::string_view s);  // whole string, base 10
// Shortest text that reads back to the same double (std::to_chars), "nan" for NaN.
std::string formatNumber(double v);
// "a, b, c" (or with another separator), for messages that list what is allowed.
std::string joinList(std::span<const std::string_view> items, std::string_view separator = ", ");
// Splits one CSV line on commas (no quoting: the formats never need it); trims '\r'.
std::vector<std::string_view> splitCsvLine(std::string_view line);

}  // namespace trainmouse
