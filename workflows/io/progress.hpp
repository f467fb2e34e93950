#pragma once
// Progress of long work: a bar with ETA on a terminal, a plain line every ~10 % (or minute)
// otherwise, so CI logs stay quiet.
#include <chrono>
#include <string>

namespace workflows {

class Progress {
 public:
  Progress(std::string label, bool quiet = false);
  // fraction in [0, 1]; `detail` is a short status (e.g. "q = 210 kPa").
  void update(double fraction, const std::string& detail = "");
  void finish(const std::string& detail = "");

 private:
  std::string label_;
  bool quiet_;
  bool terminal_;
  std::chrono::steady_clock::time_point start_, last_print_;
  double last_fraction_printed_ = -1;
};

}  // namespace workflows
