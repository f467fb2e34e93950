#pragma once
// The entry points shared by the libFuzzer targets (tests/fuzz/fuzz_*.cpp) and the regression
// test (tests/workflows/io/test_fuzz_regressions.cpp): each feeds raw bytes to one reader, through a
// temporary file when the reader takes a path. A std::exception with a message is the readers'
// documented answer to bad input; a crash, a leak, undefined behaviour or a non-std exception is
// a bug.
#include <hdf5.h>
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "workflows/io/config.hpp"
#include "workflows/io/measured_data.hpp"
#include "workflows/io/state_io.hpp"

namespace demcal_fuzz {

// A broken promise found without a crash (a config that does not read back, a leaked HDF5
// handle). Deliberately not a std::exception, so that neither the fuzzers nor the regression
// test take it for the readers' documented answer.
struct Finding {
  std::string what;
};

// `data` written to a file named per process in the temp folder, removed when done.
class TempFile {
 public:
  TempFile(std::string_view data, const std::string& extension)
      : path_(std::filesystem::temp_directory_path() /
              ("demcal_fuzz_" + std::to_string(::getpid()) + extension)) {
    std::ofstream out(path_, std::ios::binary | std::ios::trunc);
    out.write(data.data(), std::streamsize(data.size()));
    if (!out) throw std::logic_error(path_.string() + ": cannot write the fuzz input");
  }
  ~TempFile() {
    std::error_code ec;
    std::filesystem::remove(path_, ec);
  }
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// TOML text; after an optional NUL byte, `--set` overrides, one per line.
inline void config_input(std::string_view data) {
  const std::size_t nul = data.find('\0');
  const std::string text(data.substr(0, nul));
  std::vector<std::string> overrides;
  if (nul != std::string_view::npos) {
    std::string_view rest = data.substr(nul + 1);
    while (!rest.empty()) {
      const std::size_t end = rest.find('\n');
      overrides.emplace_back(rest.substr(0, end));
      rest = end == std::string_view::npos ? std::string_view() : rest.substr(end + 1);
    }
  }
  const workflows::RunConfig config = workflows::parse_config(text, "fuzz.toml", overrides);
  // Every accepted config is written to the run's files (to_json) and must read back as the same
  // config (config_from_json, as a resumed or reused run does).
  std::string written, reread;
  try {
    nlohmann::json j = workflows::to_json(config);
    written = j.dump();
    reread = workflows::to_json(workflows::config_from_json(j, "fuzz.toml")).dump();
  } catch (const std::exception& e) {
    throw Finding{"an accepted config does not round-trip through to_json/config_from_json: " +
                  std::string(e.what()) + "\nwritten: " + written};
  }
  if (reread != written)
    throw Finding{"config round trip changed it:\nwritten: " + written + "\nreread:  " + reread};
}

// A parsed curve against itself and a straight line: exercises the resampling on odd values.
inline void compare_read_curve(const dem::Curve& curve) {
  try {
    workflows::compare_curves(curve, curve);
  } catch (const std::invalid_argument&) {
  }
  const dem::Curve line{{0.0, 0.5}, {0.0, 0.1}, {0.0, 100.0}, {}, {}};
  workflows::compare_curves(line, curve);
}

// A Karlsruhe .dat file: through format inference, then read_kfs itself.
inline void kfs_input(std::string_view data) {
  const TempFile file(data, ".dat");
  try {
    workflows::read_measured_curve(file.path());
  } catch (const std::runtime_error&) {
  }
  compare_read_curve(workflows::read_kfs(file.path()).curve);
}

// A CSV curve: through format inference (no .csv extension), then read_csv_curve itself.
inline void csv_input(std::string_view data) {
  {
    const TempFile file(data, ".txt");
    try {
      workflows::read_measured_curve(file.path());
    } catch (const std::runtime_error&) {
    }
  }
  const TempFile file(data, ".csv");
  compare_read_curve(workflows::read_csv_curve(file.path()).curve);
}

// HDF5 objects (files, groups, datasets, attributes) still open in this process.
inline ssize_t open_hdf5_objects() {
  return H5Fget_obj_count(H5F_OBJ_ALL, H5F_OBJ_ALL);
}

// A prepared sample (sample.h5 / run.h5); a sample that loads must also run a few steps.
inline void sample_input(std::string_view data) {
  const TempFile file(data, ".h5");
  const workflows::RunConfig config;
  try {
    dem::Simulation sim = workflows::load_sample(file.path().string(), config);
    for (int k = 0; k < 3; ++k) sim.step();
  } catch (...) {
    if (open_hdf5_objects() != 0) throw Finding{"HDF5 objects left open after a failed read"};
    throw;
  }
  if (open_hdf5_objects() != 0) throw Finding{"HDF5 objects left open after a read"};
}

}  // namespace demcal_fuzz
