// Tests write under the system temp dir, in files and folders named demcal_*_<pid>...: a test
// program that ends with every test passed removes its own; a failure keeps them to look at.
// Compiled into every test program (tests/CMakeLists.txt).
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <regex>
#include <string>

namespace {

class RemoveScratchOnSuccess : public ::testing::EmptyTestEventListener {
  void OnTestProgramEnd(const ::testing::UnitTest& unit) override {
    if (!unit.Passed()) return;
    namespace fs = std::filesystem;
    // The pid ends the name or is followed by a separator, so pid 12 leaves 123's files alone.
    const std::regex mine("demcal_.*_" + std::to_string(::getpid()) + "([._].*)?");
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(fs::temp_directory_path(), ec))
      if (std::regex_match(e.path().filename().string(), mine)) fs::remove_all(e.path(), ec);
  }
};

const bool registered = [] {
  ::testing::UnitTest::GetInstance()->listeners().Append(new RemoveScratchOnSuccess);
  return true;
}();

}  // namespace
