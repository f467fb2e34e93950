#pragma once
// A stable 64-bit hash of a text (FNV-1a), as 16 hex digits: names of stores' files and the
// identity of a design. Stable across builds and machines, unlike std::hash.
#include <cstdint>
#include <cstdio>
#include <string>

namespace workflows {

inline std::string fnv1a_hex(const std::string& text) {
  std::uint64_t h = 14695981039346656037ull;
  for (unsigned char c : text) {
    h ^= c;
    h *= 1099511628211ull;
  }
  char buffer[17];
  std::snprintf(buffer, sizeof buffer, "%016llx", static_cast<unsigned long long>(h));
  return buffer;
}

}  // namespace workflows
