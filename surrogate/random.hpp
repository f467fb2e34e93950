#pragma once
// Portable random numbers for designs: std::mt19937_64's raw output is fixed by the standard, but
// std::uniform_real_distribution and std::shuffle are not, so the maps from raw draws are ours.
#include <cstdint>
#include <random>

namespace surrogate {

using Rng = std::mt19937_64;

// Uniform on [0, 1): the top 53 bits of one draw, u = (x >> 11) * 2^-53.
inline double uniform01(Rng& rng) {
  return static_cast<double>(rng() >> 11) * 0x1.0p-53;
}

// Uniform on {0, ..., n - 1}, n >= 1, without modulo bias: draws below 2^64 mod n are rejected.
inline std::uint64_t uniform_index(Rng& rng, std::uint64_t n) {
  const std::uint64_t threshold = (0 - n) % n;
  for (;;) {
    const std::uint64_t x = rng();
    if (x >= threshold) return x % n;
  }
}

}  // namespace surrogate
