#pragma once
// The engine state in HDF5: particles, contact springs, walls and clock; enough to restart a
// run or to reuse a prepared sample.
#include <functional>
#include <string>

#include "dem/simulation.hpp"
#include "workflows/io/config.hpp"
#include "workflows/io/hdf5_file.hpp"

namespace workflows {

constexpr int kStateFormatVersion = 2;  // 2: extensions history (1 still read)

void write_state(H5File& file, const std::string& group, const dem::Simulation& sim);
// Rebuilds a simulation with `config`'s material and engine settings from a saved state.
dem::Simulation read_state(const H5File& file, const std::string& group, const RunConfig& config);

// A prepared sample file (written atomically: temporary name, then rename).
void save_sample(const std::string& path, const dem::Simulation& sim, const RunConfig& config);
dem::Simulation load_sample(const std::string& path, const RunConfig& config);

// Provenance common to every output file: version, seed, resolved configuration.
void write_provenance(H5File& file, const RunConfig& config);

// An HDF5 file written that way: `fill` writes into `path.tmp`, which is closed (every write
// checked) and renamed to `path`. On any failure the temporary file is removed and `path`, if it
// existed, is left as it was.
void write_hdf5_atomically(const std::string& path, const std::function<void(H5File&)>& fill);

}  // namespace workflows
