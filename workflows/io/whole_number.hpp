#pragma once
// Whole numbers that arrive as doubles (TOML floats, HDF5 attributes). The range is checked on
// the double: casting NaN, inf or a value beyond int64 to an integer is undefined behaviour.
#include <cmath>
#include <cstdint>
#include <optional>

namespace workflows {

// Counts stored as doubles (HDF5 attributes) read back exactly up to here: 2^53 - 1.
inline constexpr std::int64_t kMaxExactCount = (std::int64_t{1} << 53) - 1;

// x as an integer if it is a whole number in [low, high]; nullopt otherwise.
inline std::optional<std::int64_t> whole_number_in(double x, std::int64_t low, std::int64_t high) {
  constexpr double kInt64End = 0x1p63;  // int64 holds [-2^63, 2^63)
  if (!(x >= -kInt64End && x < kInt64End) || x != std::floor(x)) return std::nullopt;
  const auto n = static_cast<std::int64_t>(x);
  if (n < low || n > high) return std::nullopt;
  return n;
}

}  // namespace workflows
