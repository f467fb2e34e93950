#pragma once
// Files a triaxial run leaves in its folder: curve.csv, macro.json, run.h5 (and sample.h5).
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/lab/triaxial.hpp"

namespace workflows {

// Creates `dir` if needed; throws naming the folder when it cannot be written.
void ensure_output_dir(const std::string& dir);
// The macro properties with their units in the key names (E_MPa, ...).
nlohmann::json to_json(const MacroProperties& m);
nlohmann::json macro_json(const TriaxialResult& r, const RunConfig& config, std::size_t particles);
void write_curve_csv(const std::string& path, const dem::Curve& curve);
void write_triaxial_outputs(const std::string& dir, const RunConfig& config, const TriaxialRun& run);
// A checkpoint of a shear in DIR/run.h5 (marked incomplete until the run ends), and back.
void write_checkpoint(const std::string& dir, const RunConfig& config, const dem::Simulation& sim,
                      const ShearProgress& progress);
struct Checkpoint {
  RunConfig config;
  std::unique_ptr<dem::Simulation> sim;
  ShearProgress progress;
};
Checkpoint read_checkpoint(const std::string& dir);

}  // namespace workflows
