#pragma once
// Numbers in reports, logs and messages.
#include <cstdio>
#include <string>

namespace workflows {

// `x` printed with a printf conversion for one double, e.g. "%.3g" or "%.1f".
inline std::string formatted(double x, const char* spec = "%.4g") {
  char buf[64];
  std::snprintf(buf, sizeof buf, spec, x);
  return buf;
}

}  // namespace workflows
