#pragma once
// A model calibrated on several tests at once (the loop's `base_refit` and each confirmed
// effect): one design over the base parameters, in a box around an estimate, and optionally one
// effect parameter; every design point run by DEM on every fitting test; a response surface per
// (property, test); one inversion on all the fitting tests' targets; and, for each fitting test,
// the estimate of the inversion without that test's targets (leave one test out), where the
// loop runs that test by DEM on clouds of several seeds. Two models given the same tests, the
// same design seed and the same residual degrees of freedom (design points less their
// surfaces' terms, points_for_model) have had the same data and the same effort, so their
// held-out costs compare fairly. The same number of points would not be: a model with one
// parameter more spends more of them on its surfaces' terms.
#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "surrogate/inversion.hpp"
#include "surrogate/parameter_space.hpp"
#include "workflows/loop/loop.hpp"

namespace workflows {

// A test the model is fitted to: its measured macro properties with their sds (property units).
struct FittingTest {
  const MeasuredTest* test = nullptr;
  std::vector<surrogate::Target> targets;
};

// The effect a model adds: its candidate and the parameter's search range (from the grid).
struct JointEffect {
  EffectCandidate candidate;
  surrogate::Dimension dimension;  // name "<section>.<parameter>"
};
// The range of the candidate's grid: log scale when it spans a factor of 4 or more.
JointEffect joint_effect(const EffectCandidate& candidate);

// The base box: each free dimension of `space` cut to a window of half-width `half_width`
// (unit coordinates of `space`) around `estimate`. The window follows an estimate on or past a
// bound of `space` beyond it, and moves inside only at the physical limits (physical_limits):
// a calibration that wanted a softer K^n than the space offers is refitted around what it
// wanted. Fixed dimensions are kept. Throws std::invalid_argument unless 0 < half_width <= 0.5.
surrogate::ParameterSpace box_around(const surrogate::ParameterSpace& space,
                                     const std::map<std::string, double>& estimate,
                                     double half_width);

struct JointFitSettings {
  // Design points (LHS) of a model with `points_free` free parameters; a model with another
  // number gets the same residual degrees of freedom (points_for_model). 0: this model's own.
  std::size_t points = 0;
  std::size_t points_free = 0;
  std::uint64_t seed = 1;  // LHS seed, shared by the models
  int degree = 2;          // lowered to 1 (said in `warnings`) when the points cannot carry it
  std::vector<std::string> properties;  // fitted and inverted, e.g. E_MPa, phi_peak_deg
  std::size_t inversion_starts = 16;
  std::size_t at_once = 1;  // DEM runs side by side, one OpenMP thread count each
  int omp_threads = 1;
  // A box that follows its fit: while a fit's box does not hold it (JointFit::box_holds_fit)
  // and a base parameter is on its bound, up to `follow_rounds` more designs, each in
  // box_around(space, the fit's estimate, half_width). 0: one design, in the box given.
  std::size_t follow_rounds = 0;
  surrogate::ParameterSpace space;  // the whole space the boxes are cut from
  double half_width = 0.25;
};

// The design points of a model with `free` parameters that leave it the residual degrees of
// freedom of `points` for `points_free` parameters: `points` less the difference of their
// surfaces' terms, at the degree those points carry (2 when they are at least a quadratic's
// terms + 2, else 1, as the fit lowers it). Throws std::invalid_argument when too few remain.
std::size_t points_for_model(std::size_t points, std::size_t points_free, std::size_t free, int degree);

struct JointFit {
  std::string model;  // "base_refit" or the effect's name
  surrogate::ParameterSpace space;
  std::map<std::string, double> parameters;  // the estimate of the base parameters
  std::optional<double> effect_value;         // the estimate of the effect's parameter
  std::vector<std::string> effect_overrides;  // empty for the base model
  int degree = 0;                             // the lowest degree among the surfaces
  std::map<std::string, double> q2;           // "<property>@<test file>" -> leave-one-out Q2
  std::size_t points = 0, failed_runs = 0;
  std::size_t rounds = 1;  // designs run: 1 + the rounds its box followed the estimate
  double cost = 0;  // in sample: sum of squared residuals in sd units, every fitting test
  // Where the box may not hold the model's fit (box_limits): free parameters whose estimate is
  // on the box's bound, and targets ("<property>@<test file>") outside the range their surface
  // was trained on. Both at once: the box does not reach the data, and the model's held-out
  // costs are those of the box's edge, weak evidence against it where that edge could move.
  std::vector<std::string> at_bound, targets_outside_training;
  bool box_holds_fit() const { return at_bound.empty() || targets_outside_training.empty(); }
  // Per fitting test (order of the tests given), left out of the inversion: the estimate
  // (base parameters, effect overrides) and the surfaces' residuals there in sd units. Empty
  // with fewer than 2 tests.
  std::vector<std::map<std::string, double>> held_out_parameters;
  std::vector<std::vector<std::string>> held_out_overrides;
  std::vector<std::map<std::string, double>> held_out_residual_surrogate;
  std::vector<std::string> warnings;
};

// Sum of squared residuals in sd units of one test's targets given its outputs (property
// units); NaN when an output is missing or not finite.
double target_cost(const FittingTest& test, const std::map<std::string, double>& outputs);

// The fit's design points less the terms of its surfaces (at the `degree` fitted).
// points_for_model gives every model of one loop the same at the degree asked; a model whose
// failed runs lowered its degree shows more.
std::size_t residual_dof(const JointFit& fit);

// DEM runs: the model's points (points_for_model) x tests.size(), side by side; `say` gets a line per run. A test
// whose surfaces cannot be fitted (too many failed runs) leaves the inversion, said in
// `warnings`; throws when no test's can, or the inversion fails.
JointFit joint_fit(const std::string& model, const surrogate::ParameterSpace& base_box,
                   const std::optional<JointEffect>& effect, const std::vector<FittingTest>& tests,
                   const JointFitSettings& settings, const TestSimulator& simulate,
                   const std::function<void(const std::string&)>& say, int& dem_runs);

// One DEM run's scatter between cloud seeds in sd units of each target property, pooled over
// replicate sets: each holds one test's outputs at one parameter point, one map per seed.
struct ReplicatesOfTest {
  const FittingTest* test = nullptr;
  std::vector<std::map<std::string, double>> runs;
};
struct NoiseInSdUnits {
  std::map<std::string, double> sd_units;  // property -> pooled sd / target sd
  std::size_t dof = 0;                      // sum over sets of (runs - 1)
};
NoiseInSdUnits noise_in_sd_units(const std::vector<ReplicatesOfTest>& sets);

// The mean over seeds of a[s] - b[s], paired by seed over the seeds where both are finite, and
// its standard error (sd / sqrt(n)); NaN mean with no pair, NaN se below 2 pairs.
struct PairedDifference {
  double mean, se;
};
PairedDifference paired_difference(const std::vector<double>& a, const std::vector<double>& b);

// Each candidate's evidence: its held-out cost total per seed and whether its gain over the
// base refit stands above min_se standard errors.
struct EffectEvidence {
  std::vector<double> held_out_totals;
  double gain = 0;
  bool confirmed = false;
};
// The confirmed effect with the largest gain, chosen only when it beats every other confirmed
// effect by more than min_se standard errors of their paired difference; `undistinguished`
// lists the others it does not beat (then nothing is chosen): the data say an effect is
// missing, not which.
struct EffectChoice {
  std::optional<std::size_t> best, chosen;  // indices into the evidence
  struct Rival {
    std::size_t effect;
    PairedDifference lead_of_best;  // the rival's cost minus the best's, per seed
  };
  std::vector<Rival> undistinguished;
};
EffectChoice choose_effect(const std::vector<EffectEvidence>& effects, double min_se);

nlohmann::json to_json(const JointFit& fit);

}  // namespace workflows
