#pragma once
// One run's configuration: a TOML file plus `--set section.key=value` overrides, parsed here and
// nowhere else. Units are in the key names; unknown keys and out-of-range values are errors that
// name the key and the allowed range.
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "dem/contact_law.hpp"
#include "dem/simulation.hpp"

namespace workflows {

// The search range of prepare_sample's preparation friction: [0, kMaxPreparationMuDeg].
inline constexpr double kMaxPreparationMuDeg = 40;

struct SampleSpec {
  std::int64_t particles = 10000;
  double mean_radius_m = 1e-3;
  double radius_spread = 0.3;            // radii uniform within +-30 % of the mean
  double initial_solid_fraction = 0.25;  // of the loose cloud before compaction
  double preparation_mu_deg = 0;         // friction during compaction (lower = denser)
  // How the cloud is compacted: "uniform" (the walls and every centre close in on the box's
  // centre together until the cloud jams, then the servo walls), which leaves no density
  // gradient from the walls inwards; or "walls" (servo walls alone close in on it), which
  // compacts a rough cloud from the outside in and leaves its centre loose
  // (data/labenne/README.md).
  std::string compaction = "uniform";
  double target_porosity = 0;            // > 0: the preparation friction is searched to reach it
  double porosity_tolerance = 0.002;     // how near target_porosity the search must come
  // Where target_porosity is measured: "core" (the box without workflows::kCoreMarginRadii mean
  // radii along each wall, which the walls' layering loosens) or "box" (between the walls).
  std::string porosity_region = "core";
  // > 0: the search's first try. It changes only which friction within the tolerance is found
  // (so the sample), and how fast: a calibration sets it from its earlier runs' frictions.
  double preparation_mu_guess_deg = 0;
  double equilibrium_unbalanced = 0.01;  // unbalanced-force ratio that counts as equilibrium
  double preparation_damping = 0.7;      // Cundall damping while compacting (not in the test)
  double preparation_unbalanced = 0.05;  // unbalanced-force ratio that ends the compaction
  std::uint64_t seed = 1;
  std::string load_from;                 // a prepared sample (run.h5 / sample.h5) to reuse
};

struct TriaxialSpec {
  double confinement_kPa = 100;
  double max_axial_strain = 0.2;
  double inertial_number = 1e-3;         // I = rate * d_mean * sqrt(rho / p); sets the strain rate
  double record_every_strain = 5e-4;     // curve row spacing in axial strain
  double servo_gain = 0.5;               // fraction of the wall-force error corrected per step
  double servo_integral_gain = 2e-3;     // per step: how fast the servo learns a steady wall speed
  double loading_ramp_strain = 5e-3;     // platens accelerate smoothly over this axial strain
  double wall_friction_deg = 0;          // frictionless platens and side walls by default
  // > 0: the test ends this much axial strain past the last of the deviator's peak, the stress
  // ratio's peak and the steepest dilation (E50, nu, phi_peak and psi are then known; the
  // residual deviator is not, and is marked unresolved). 0: it runs to max_axial_strain.
  double end_after_features_strain = 0;
};

struct OutputSpec {
  double vtk_every_strain = 0;           // 0 = no VTK dumps
  double checkpoint_every_strain = 0;    // 0 = none
};

struct RunConfig {
  dem::Material material;
  dem::EngineSettings engine;
  SampleSpec sample;
  TriaxialSpec triaxial;
  OutputSpec output;
  int threads = 0;                       // 0 = OpenMP default
  std::string source;                    // the file it came from
};

// Parses `path` (empty: all defaults) and applies overrides "section.key=value" (TOML values).
RunConfig load_config(const std::string& path, const std::vector<std::string>& overrides = {});
// Same, from TOML text (for tests and embedded defaults).
RunConfig parse_config(const std::string& toml_text, const std::string& name,
                       const std::vector<std::string>& overrides = {});
// Checks every range; throws std::invalid_argument naming the key.
void validate(const RunConfig& config);
// The fully resolved configuration, for provenance in every output file.
nlohmann::json to_json(const RunConfig& config);
// Back from to_json's output (e.g. read from a run's files; `name` says where it came from), then
// `overrides` on top.
RunConfig config_from_json(const nlohmann::json& j, const std::string& name,
                           const std::vector<std::string>& overrides = {});
// `config` with overrides "section.key=value" applied (checked as --set is).
RunConfig with_overrides(const RunConfig& config, const std::vector<std::string>& overrides);

struct ConfigError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

}  // namespace workflows
