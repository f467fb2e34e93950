#include "workflows/io/progress.hpp"

#include <unistd.h>

#include <algorithm>
#include <cstdio>

namespace workflows {

Progress::Progress(std::string label, bool quiet)
    : label_(std::move(label)),
      quiet_(quiet),
      terminal_(isatty(fileno(stderr)) != 0),
      start_(std::chrono::steady_clock::now()),
      last_print_(start_) {}

void Progress::update(double fraction, const std::string& detail) {
  if (quiet_) return;
  fraction = std::clamp(fraction, 0.0, 1.0);
  const auto now = std::chrono::steady_clock::now();
  const double elapsed = std::chrono::duration<double>(now - start_).count();
  const double since_print = std::chrono::duration<double>(now - last_print_).count();
  const double eta = fraction > 1e-6 ? elapsed * (1 - fraction) / fraction : 0;
  if (terminal_) {
    if (since_print < 0.2 && fraction < 1) return;
    const int width = 30, filled = int(fraction * width);
    std::fprintf(stderr, "\r%-12s [%s%s] %5.1f%%  %6.0fs elapsed  ETA %6.0fs  %s\033[K",
                 label_.c_str(), std::string(filled, '#').c_str(),
                 std::string(width - filled, '.').c_str(), 100 * fraction, elapsed, eta,
                 detail.c_str());
  } else {
    if (fraction - last_fraction_printed_ < 0.1 && since_print < 60) return;
    std::fprintf(stderr, "%s: %3.0f%%  %.0fs elapsed, ETA %.0fs  %s\n", label_.c_str(),
                 100 * fraction, elapsed, eta, detail.c_str());
    last_fraction_printed_ = fraction;
  }
  std::fflush(stderr);
  last_print_ = now;
}

void Progress::finish(const std::string& detail) {
  if (quiet_) return;
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  std::fprintf(stderr, "%s%s: done in %.1fs  %s\n", terminal_ ? "\r\033[K" : "", label_.c_str(),
               elapsed, detail.c_str());
  std::fflush(stderr);
}

}  // namespace workflows
