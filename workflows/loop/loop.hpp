#pragma once
// The loop with measured data (`demcal loop`): calibrate the paper's model on the `calibrate`
// tests of a measured set, predict every test by DEM, refit the base model and each candidate
// effect (nested extensions of the law, off by default) on the calibrate and diagnose tests,
// choose an effect by held-out evidence above the noise, and predict again; report the errors
// before, refitted without the effect, and after.
//
// Choices (see README):
// - Targets come from the measured curves' macro properties (E50, nu, phi_peak, psi,
//   q_residual), through the same extraction as the DEM's, so both sides are measured alike.
// - Every DEM sample is the same cloud (seed) compacted at the calibration confinement and
//   re-equilibrated at the test's confinement, so tests differ by confinement and density only.
// - Measured initial densities (when the manifest gives e_min and e_max and every test has an
//   initial void ratio): a DEM porosity is not a sand's void ratio, so the map goes through the
//   relative density. A test's I_D = (e_max - e0) / (e_max - e_min) places its DEM sample at the
//   same share between the cloud's densest packing (compacted frictionless) and its loosest
//   (compacted at kMaxPreparationMuDeg): n = n_loose - I_D (n_loose - n_dense); the preparation
//   friction that gives n is searched (prepare_sample). The calibration runs on the calibrate
//   tests' density. Without e_min/e_max every test runs on the calibration's sample (densest)
//   and loop.json says why.
// - An effect is credited only with what it gains over `base_refit`, the base model refitted on
//   the same tests (calibrate + diagnose) with the same design effort: each candidate's parameter
//   is calibrated jointly with the base parameters (joint_fit.hpp), each fitting test is left
//   out in turn and run by DEM at that estimate on clouds of several seeds, and the effect is
//   chosen only when its gain in held-out cost exceeds twice its standard error over the seeds.
// - The predict errors (before, base_refit, after) are means over the same seeds' clouds, with
//   after's gain over base_refit paired by seed (predict_seeds.hpp).
// - A failed DEM run is recorded with its reason and the loop goes on; what it leaves unjudged
//   is listed in loop.json's `not_judged`. A loop that cannot finish writes loop.json with
//   `status: "failed"` and its reason before the error leaves (README beside this).
#include <csignal>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/calibration/calibration.hpp"
#include "workflows/io/measured_data.hpp"

namespace workflows {

// One candidate effect: a config section switched on with `enabled`, one searched parameter.
struct EffectCandidate {
  std::string name;                  // the config section, e.g. "pressure_dependent_stiffness"
  std::string parameter;             // the key searched, e.g. "exponent"
  std::vector<double> values;        // the search grid, physical units of the key
  std::vector<std::string> tied;     // keys of the section given the same value
  std::vector<std::string> also;     // further overrides ("section.key=value")
  // enabled=true, parameter=value, tied=value, also.
  std::vector<std::string> overrides(double value) const;
};

// pressure_dependent_stiffness, twisting_resistance, platen_friction, contact_cohesion, with
// grids scaled to the calibration confinement; reference_overlap_ratio: where the
// pressure-dependent stiffness equals the calibrated linear one.
std::vector<EffectCandidate> default_candidates(double calibration_confinement_kPa,
                                               double reference_overlap_ratio);

struct LoopSettings {
  std::vector<EffectCandidate> candidates;  // empty: default_candidates()
  // The joint fits (workflows/loop/joint_fit.hpp): design points of each effect's model (0:
  // twice the terms of a quadratic in the base's free parameters and the effect's; base_refit
  // gets the same residual degrees of freedom, points_for_model), the base box's
  // half-width around the calibrated estimate (unit coordinates), the cloud seeds of the
  // held-out runs (the loop's own and R - 1 more), and the held-out gain over base_refit an
  // effect needs, in standard errors.
  std::size_t joint_points = 0;
  double joint_half_width = 0.25;
  // More designs for a joint fit whose box does not hold it, each around its estimate (the same
  // rule for every model); 0: one design each.
  std::size_t joint_follow_rounds = 0;
  std::size_t noise_replicates = 3;
  double confirm_min_se = 2.0;
};

// The calibrate config the loop uses when none is given (sizes for this machine).
std::string default_loop_config_text();

// Targets from the calibrate tests' curves (one confinement); throws naming the manifest when
// there is no calibrate test or they are at several confinements. A property some calibrate
// curve's sampling cannot resolve (MacroProperties::unresolved) is left out, with a line in
// `left_out` saying why.
TargetSet targets_from_measured(const MeasuredSet& set, const std::vector<std::string>& properties,
                                std::vector<std::string>* left_out = nullptr);

// Relative density of a void ratio between the limiting ones (1 = densest); not clamped.
double relative_density(double void_ratio, double e_min, double e_max);
// The DEM porosity at that relative density between the cloud's densest and loosest porosity;
// clamped to that range (a DEM cloud packs no denser than frictionless).
double porosity_at_relative_density(double relative_density, double densest_porosity,
                                    double loosest_porosity);
// The DEM porosity each test of `set` is prepared at (same order as set.tests), or empty with
// `why_not` set when the set does not allow the map (see the choices above).
std::vector<double> dem_porosity_targets(const MeasuredSet& set, double densest_porosity,
                                         double loosest_porosity, std::string& why_not);

// A DEM run of one test: `run` at `parameters` (name -> value), the test's confinement, extra
// config overrides (an effect), on the test's sample (`sample_of`). Returns its curve and macro
// properties.
struct SimulatedTest {
  dem::Curve curve;
  std::map<std::string, double> macro;
  double loaded_overlap_ratio = 0;  // at the start of shear, see dem::loaded_overlap_ratio
};
using TestSimulator = std::function<SimulatedTest(const std::map<std::string, double>& parameters,
                                                  const MeasuredTest& test,
                                                  const std::vector<std::string>& overrides)>;
using SampleOf = std::function<std::string(const MeasuredTest&)>;  // a prepared sample's path
// The config of one test's DEM run: `run` with the overrides, the sample, the test's
// confinement and the local parameters.
RunConfig test_run_config(const RunConfig& run, const std::string& sample_path,
                          const std::map<std::string, double>& parameters, const MeasuredTest& test,
                          const std::vector<std::string>& overrides);
// Runs test_run_config's run; `stop_requested` (may be null) interrupts it (Interrupted).
TestSimulator dem_test_simulator(const RunConfig& run, SampleOf sample_of,
                                 const volatile std::sig_atomic_t* stop_requested = nullptr);

struct LoopHooks {
  bool quiet = false;
  bool plots = true;
  const volatile std::sig_atomic_t* stop_requested = nullptr;
  // DEM runs at once: the calibrations' sweep points and the loop's own predictions and
  // diagnoses (runs_side_by_side; 0 = auto)
  std::size_t side_by_side = 0;
  // Wraps the DEM simulator of the loop's own runs (not the calibrations'): tests plant failures
  // or stand-in responses with it. Empty: the DEM as it is.
  std::function<TestSimulator(TestSimulator)> decorate_simulator;
};

// Runs the loop into DIR (DIR/loop.json, DIR/report/); returns loop.json's document.
nlohmann::json run_loop(const std::string& manifest_path, const CalibrationConfig& config,
                        const LoopSettings& settings, const std::string& dir,
                        const LoopHooks& hooks = {});

}  // namespace workflows
