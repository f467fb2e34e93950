#pragma once
// Calibration of the local parameters: fit surrogates to a sweep, invert them for target macro
// properties, and check the answer with the DEM.
//
//   calibrate:  sweep (design over the whole box)  -> fit -> invert -> DEM verification
//               while some target misses by more than tolerance_sd standard deviations and
//               rounds remain: a small LHS in a box around the best verified estimate
//               (half-width shrink / 2^(r-1) in unit coordinates), local refit on the points in
//               that box (degree 2 if they allow it, else 1, else the global fit), invert within
//               the box, verify again
//               -> DEM predictions at the other confinements with the best verified estimate.
// Every DEM stage is a resumable sweep store (workflows/calibration/sweep.hpp) under DIR:
//   DIR/sample.h5 (shared), DIR/sweep, DIR/round-R/refine, DIR/round-R/verify, DIR/predict;
// a rerun of the same command recomputes nothing that is stored.
//
// The calibrate config (TOML, parsed here; every table rejects unknown keys, naming them):
//   run = "labenne.toml"              base run config, relative to this file
//   set = ["sample.particles=2000"]   optional overrides of the run config
//   [design]      kind = "lhs" | "sobol" | "oat", points, seed, levels (oat)
//   [parameters.NAME]   NAME in kn_Pa, alpha, mu_deg, beta_r, eta_r: low, high,
//                 scale = "linear" | "log", fixed. Free: low < high. `fixed` alone fixes the
//                 parameter (bounds then default to [fixed/2, 2 fixed], or [fixed-1, fixed+1]
//                 for fixed <= 0: a fixed dimension's bounds only label the surrogate). A
//                 parameter without a table is fixed at the run config's [material] value.
//   [fit]         degree = 1 | 2, loss = "none" | "huber" | "cauchy", properties = [...]
//   [targets]     file = "targets.toml" (relative), or inline [targets.PROPERTY] tables
//   [inversion]   starts
//   [verification] tolerance_sd, max_rounds, refine_points (0: 2 (n_free + 1)), shrink
//   [predict]     confinements_kPa = [200, 300]
// Targets file: confinement_kPa = 100 (optional; must be the run's), [targets.PROPERTY] value,
// standard_deviation (> 0); a [reported] table is free-form and ignored.
#include <csignal>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "surrogate/fit_summary.hpp"
#include "surrogate/inversion.hpp"
#include "surrogate/parameter_space.hpp"
#include "surrogate/response_surface.hpp"
#include "surrogate/sensitivity.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/io/config.hpp"

namespace workflows {

// ---- targets -------------------------------------------------------------------------------

struct TargetSet {
  std::optional<double> confinement_kPa;  // where the targets were measured
  std::vector<surrogate::Target> targets;
  std::string source;
};
// Throws ConfigError naming the file and key.
TargetSet load_targets(const std::string& path);
TargetSet parse_targets(const std::string& toml_text, const std::string& name);

// ---- the calibrate config ------------------------------------------------------------------

struct FitSettings {
  // Fitted when present in the store; E and the strengths are fitted as logarithms (E ~ K^n for
  // linear contacts, so ln E is nearly linear in ln K^n), the others as they are.
  std::vector<std::string> properties = {"E_MPa",      "nu",         "phi_peak_deg", "psi_deg",
                                         "q_peak_kPa", "q_residual_kPa", "porosity"};
  int degree = 2;  // lowered to 1 (with a warning) when the points cannot carry 2
  surrogate::RobustLoss loss = surrogate::RobustLoss::kHuber;
};

// Replicates share the parameters and differ in the cloud's seed (run seed + k, k = 0..R-1): a
// DEM run is one realisation, and a verdict must stand above the scatter between realisations.
struct NoiseSettings {
  // Replicates at the design centre, whose scatter is the noise floor (pooled with every
  // verification's replicates). 4: 3 degrees of freedom before the first verification.
  std::size_t replicates = 4;
};

struct VerificationSettings {
  // Verified: |mean of the replicates - target| <= tolerance_sd * sd, every target.
  double tolerance_sd = 2.0;
  // Replicates at each estimate and at each prediction confinement. 3: the standard error of
  // the mean is 0.58 of one run's noise, so at a sample size whose noise is at most half a
  // target's sd the mean is known to 0.3 target sd, well inside a 2 sd tolerance; and each
  // verification adds 2 degrees of freedom to the noise estimate.
  std::size_t replicates = 3;
  // While the mean's verdict is not decided above the noise (the tolerance inside a target
  // mean's 95 % interval), `replicates` more seeds at a time, up to this many runs in all.
  std::size_t max_replicates = 9;
  int max_rounds = 2;             // refinement rounds after the first inversion (0: none)
  std::size_t refine_points = 0;  // DEM points per refinement round; 0: 2 (n_free + 1)
  double shrink = 0.25;           // first refinement box half-width, unit coordinates, in (0, 0.5]
  // An estimate on a bound of the design space extends the space past it (up to the physical
  // limits), and the box does not shrink after an estimate on its bound; false: fixed bounds.
  bool follow_estimate = true;
  // "own" (true): the noise, verification and prediction runs each prepare their sample with
  // the parameters they judge, at their confinement, as `demcal triaxial` does; the design and
  // refinement points share the design cloud, and each verification also runs the estimate on
  // it, so the next inversion corrects for that cloud's and preparation's bias. "shared": every
  // run on clouds prepared with the base run's parameters (faster; the verdict then holds for
  // that preparation only).
  bool own_samples = true;
};

// The physical limits of a local parameter (the run config's own ranges, mu below 89 deg): how
// far a design space may follow an estimate past its bounds.
std::pair<double, double> physical_limits(const std::string& name);

struct CalibrationConfig {
  std::string source;
  RunConfig run;  // the calibration confinement is run.triaxial.confinement_kPa
  surrogate::ParameterSpace space;
  DesignSpec design;
  // [design] samples = "own": the design and refinement points too prepare each its sample with
  // its parameters (own_sample_evaluator), so the surrogates map what a verification runs and
  // no design cloud's bias is left to correct. "shared" (the default): one design cloud,
  // prepared with the base run's parameters. At Labenne with a uniform compaction, that cloud
  // gave E50 12-32 MPa below an own sample at the same parameters, and the rounds that corrected
  // for it oscillated (data/labenne/calibration-6000-uniform-design-cloud/).
  bool design_own_samples = false;
  FitSettings fit;
  TargetSet targets;  // may be empty (sweep and fit need none)
  std::size_t inversion_starts = 16;
  NoiseSettings noise;
  VerificationSettings verification;
  std::vector<double> predict_confinements_kPa;
};

// `run_overrides` ("section.key=value") apply to the run config after the file's own `set`.
// Throws ConfigError naming the file, table and key (unknown key, low >= high, a bound outside
// the run config's range for that parameter, a missing file, ...).
CalibrationConfig load_calibration_config(const std::string& path,
                                          const std::vector<std::string>& run_overrides = {});
// Same from text; relative paths are taken from `base_dir`.
CalibrationConfig parse_calibration_config(const std::string& toml_text, const std::string& name,
                                           const std::string& base_dir,
                                           const std::vector<std::string>& run_overrides = {});

// The base point of the space (the run config's material values), full length.
std::vector<double> base_point(const CalibrationConfig& config);

// ---- fit -----------------------------------------------------------------------------------

struct SurrogateSet {
  surrogate::ParameterSpace space;  // of the training points (the inversion's default box)
  double confinement_kPa = 0;
  std::vector<surrogate::ResponseSurface> surfaces;
  std::vector<std::string> warnings;  // skipped properties, lowered degrees, ...
  std::string sweep;                  // where the points came from (label)
  std::string design_hash;
};

// The design points a surface of `degree` in `free` parameters needs: its terms and two residual
// degrees of freedom, so that leave-one-out means something. With fewer, a quadratic is fitted
// linear, and a linear surface not at all.
std::size_t points_needed(std::size_t free, int degree);

// One surface per property of `settings` present in the ok points (non-finite values skipped).
// Throws std::invalid_argument when no property can be fitted.
SurrogateSet fit_surrogates(const surrogate::ParameterSpace& space,
                            const std::vector<StoredPoint>& points, const FitSettings& settings);
SurrogateSet fit_store(const SweepStore& store, const FitSettings& settings);

// {"format": "demcal.surrogates", "version": 1, "sweep", "design_hash", "confinement_kPa",
//  "parameters": [...], "warnings": [...], "property_order": [NAME, ...] (fit order),
//  "properties": {NAME: {"q2_loo", "rmse",
//  "rmse_output", "n_points", "degree", "transform", "sensitivities": [{"parameter",
//  "output_at_centre", "range", "relative_range", "slope_at_centre"}], "surface": <surrogate
//  file of surrogate/surrogate_file.hpp>}}}
nlohmann::json to_json(const SurrogateSet& set);
SurrogateSet surrogates_from_json(const nlohmann::json& document, const std::string& source);
void save_surrogates(const SurrogateSet& set, const std::string& path);
SurrogateSet load_surrogates(const std::string& path);
// A fixed-width table: property, n, degree, transform, Q2_LOO, RMSE, then the relative range
// of the property over each parameter's range (the sensitivities).
std::string surrogate_table(const SurrogateSet& set);

// ---- invert --------------------------------------------------------------------------------

struct InversionReport {
  surrogate::ParameterSpace space;
  std::vector<surrogate::Target> targets;
  surrogate::InversionResult result;
};
// Within `space` (default: the surrogates' own). Throws std::invalid_argument for a target
// without a surrogate, naming the fitted properties.
InversionReport invert_targets(const SurrogateSet& set, const std::vector<surrogate::Target>& targets,
                               std::size_t n_starts,
                               const surrogate::ParameterSpace* space = nullptr);
// {"parameters": {NAME: value}, "parameter_std": {NAME: sd | null}, "fixed": [...],
//  "targets": {PROPERTY: {"value", "standard_deviation", "surrogate", "normalised_residual"}},
//  "cost", "not_identifiable": [...], "warnings": [...]}
nlohmann::json to_json(const InversionReport& report);
std::string inversion_table(const InversionReport& report);

// ---- replicates and noise ----------------------------------------------------------------------

// Replicate DEM runs of one parameter point at one confinement, on clouds of different seeds.
struct ReplicateSet {
  std::vector<StoredPoint> runs;            // every replicate, ok or failed
  std::map<std::string, double> mean, sd;   // over the ok runs, per property (sd: n_ok >= 2)
  std::size_t n_ok = 0;
};
ReplicateSet summarise_replicates(std::vector<StoredPoint> runs);

// One run's scatter between cloud seeds for a property, pooled over replicate sets:
// sqrt(sum (n_i - 1) s_i^2 / sum (n_i - 1)).
struct NoiseEstimate {
  double sd = std::numeric_limits<double>::quiet_NaN();
  std::size_t replicates = 0;  // ok runs in the sets that had two or more
  std::size_t dof = 0;         // sum (n_i - 1)
};
std::map<std::string, NoiseEstimate> pooled_noise(const std::vector<const ReplicateSet*>& sets);

// The seeds of R replicates from the first-th on: sample.seed + first, ..., + first + R - 1 (by
// default the run's own, then the next R - 1).
std::vector<std::uint64_t> replicate_seeds(const RunConfig& run, std::size_t replicates,
                                           std::size_t first = 0);

// ---- calibrate -----------------------------------------------------------------------------

struct CalibrationHooks {
  PointEvaluator evaluate;  // empty: the DEM (dem_evaluator) on the shared DIR/sample.h5
  bool quiet = false;
  bool plots = true;  // PNG plots in DIR/report (gnuplot)
  const volatile std::sig_atomic_t* stop_requested = nullptr;  // stop between points
  std::size_t side_by_side = 0;  // DEM points run at once (SweepOptions::side_by_side; 0 = auto)
};

struct CalibrationOutcome {
  nlohmann::json document;  // what DIR/calibration.json holds (empty when interrupted)
  bool verified = false;    // the best verification met the tolerance
  bool interrupted = false;
};

// Runs the whole procedure into `dir`; writes DIR/calibration.json and DIR/report/summary.md
// (with PNG plots when gnuplot is there). Throws std::runtime_error / ConfigError when it cannot
// go on (no targets, a target without a surrogate, a foreign sweep store, every sweep point
// failed, ...).
CalibrationOutcome calibrate(const CalibrationConfig& config, const std::string& dir,
                             const CalibrationHooks& hooks = {});

}  // namespace workflows
