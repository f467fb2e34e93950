#pragma once
// `demcal bench`: particle-steps per second of the triaxial shear phase on a dense packing under
// the moment law, neighbour search, walls and servo included. The packing is prepared first
// (untimed), then sheared for `steps` steps.
#include <cstdint>
#include <string>

#include <nlohmann/json.hpp>

#include "workflows/config.hpp"

namespace workflows {

struct BenchOptions {
  std::int64_t particles = 10000;
  std::int64_t steps = 2000;
  int threads = 1;
  std::string save_sample_to;  // if set, the prepared sample is saved here (for load_from)
};

nlohmann::json run_bench(const RunConfig& config, const BenchOptions& options, bool quiet);

}  // namespace workflows
