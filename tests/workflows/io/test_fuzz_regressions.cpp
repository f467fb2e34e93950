// Every input under tests/fuzz/regressions/<target>/ (crashes the fuzzers found, and hand-made
// nasty files: empty, binary garbage, huge numbers, NaN, truncated HDF5) fed to the entry point
// its fuzzer uses (tests/fuzz/fuzz_entry_points.hpp): the reader must succeed or throw a
// std::exception with a message, never crash. Inputs listed in tests/fuzz/regressions/KNOWN_OPEN
// are bugs not fixed yet: skipped, naming the bug.
#include <gtest/gtest.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "tests/fuzz/fuzz_entry_points.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;

const fs::path kRegressions = fs::path(DEMCAL_SOURCE_DIR) / "tests" / "fuzz" / "regressions";

struct Target {
  const char* name;  // the folder under regressions/, as the fuzzer is named (fuzz_<name>)
  std::function<void(std::string_view)> entry;
};

const std::vector<Target>& targets() {
  static const std::vector<Target> all = {{"config", demcal_fuzz::config_input},
                                          {"kfs", demcal_fuzz::kfs_input},
                                          {"csv", demcal_fuzz::csv_input},
                                          {"sample", demcal_fuzz::sample_input}};
  return all;
}

struct Case {
  std::string target;
  fs::path file;
};

// Names the input in test listings (instead of the parameter's bytes).
void PrintTo(const Case& c, std::ostream* os) {
  *os << c.target << "/" << c.file.filename().string();
}

std::vector<Case> cases() {
  std::vector<Case> out;
  for (const Target& t : targets()) {
    const fs::path dir = kRegressions / t.name;
    if (!fs::is_directory(dir)) continue;
    std::vector<fs::path> files;
    for (const auto& entry : fs::directory_iterator(dir))
      if (entry.is_regular_file()) files.push_back(entry.path());
    std::sort(files.begin(), files.end());
    for (const fs::path& f : files) out.push_back({t.name, f});
  }
  return out;
}

// "<target>/<file>" -> the bug, from KNOWN_OPEN.
std::map<std::string, std::string> known_open() {
  std::map<std::string, std::string> open;
  std::ifstream in(kRegressions / "KNOWN_OPEN");
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::string key, reason;
    fields >> key;
    std::getline(fields >> std::ws, reason);
    open[key] = reason;
  }
  return open;
}

std::string read_bytes(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

class FuzzRegression : public ::testing::TestWithParam<Case> {};

TEST_P(FuzzRegression, EndsInSuccessOrAnExceptionWithAMessage) {
  const Case& c = GetParam();
  const std::string key = c.target + "/" + c.file.filename().string();
  const auto open = known_open();
  if (const auto it = open.find(key); it != open.end())
    GTEST_SKIP() << key << " is a known open bug: " << it->second;

  const auto target = std::find_if(targets().begin(), targets().end(),
                                   [&](const Target& t) { return c.target == t.name; });
  ASSERT_NE(target, targets().end());
  const std::string bytes = read_bytes(c.file);
  try {
    target->entry(bytes);
  } catch (const demcal_fuzz::Finding& f) {
    ADD_FAILURE() << key << ": " << f.what;
  } catch (const std::exception& e) {
    EXPECT_STRNE(e.what(), "") << key << ": expected an exception with a message";
  } catch (...) {
    ADD_FAILURE() << key << ": expected success or a std::exception, got another exception";
  }
}

std::string case_name(const ::testing::TestParamInfo<Case>& info) {
  std::string name = info.param.target + "_" + info.param.file.stem().string();
  for (char& ch : name)
    if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
  return name;
}

INSTANTIATE_TEST_SUITE_P(Inputs, FuzzRegression, ::testing::ValuesIn(cases()), case_name);

// The folders hold inputs for every target, so that none is silently left out.
TEST(FuzzRegressions, EveryTargetHasInputs) {
  const auto all = cases();
  for (const Target& t : targets()) {
    const auto n =
        std::count_if(all.begin(), all.end(), [&](const Case& c) { return c.target == t.name; });
    EXPECT_GE(n, 3) << "expected at least 3 inputs in " << (kRegressions / t.name) << ", got " << n;
  }
}

}  // namespace
}  // namespace workflows
