#pragma once
// Step 3 of the loop: base_refit and every candidate effect calibrated jointly on the same
// fitting tests (joint_fit.hpp), each judged by held-out DEM runs on the clouds of several seeds,
// and the choice among them (choose_effect). Internal to the loop (loop.cpp).
#include <cstdint>
#include <limits>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/loop/evaluation.hpp"
#include "workflows/loop/joint_fit.hpp"
#include "workflows/loop/loop_run.hpp"

namespace workflows {

// The fitting tests' samples on the clouds of the loop's seed + s, s = 0..R-1: s = 0 is the
// loop's own, the others are prepared at each test's density. [s][k]: the path, or why not.
struct SeedSamples {
  std::vector<std::uint64_t> seed;
  std::vector<std::vector<std::string>> path, failure;
};

// One model run by DEM at each fitting test's held-out estimate, on the cloud of every seed:
// cost[s][k] (target_cost; NaN for a failed run until charged) and the outputs (empty for a
// failed run).
struct HeldOutRuns {
  std::vector<std::vector<double>> cost;
  std::vector<std::vector<std::map<std::string, double>>> outputs;
  std::vector<std::vector<bool>> charged;  // [s][k]: the cost is a failure's charge
};

// Every model's failed held-out runs charged (models: the same tests and seeds). A model that
// cannot run test k on seed s pays the largest cost any model reached there, so a failure never
// scores better than the worst run and an effect that can run a test the base law cannot is not
// denied that credit; where no model ran, every model pays 0 (the test weighs nothing there).
void charge_failed_runs(const std::vector<HeldOutRuns*>& models);

// One effect's joint fit against base_refit: its held-out gain and that gain's standard error.
struct Confirmed {
  JointFit fit;
  HeldOutRuns held_out;
  std::vector<TestEvaluation> every_test;  // a confirmed effect's every test at its joint estimate
  double gain = 0, se = std::numeric_limits<double>::quiet_NaN();
  bool confirmed = false;
};

struct Confirmation {
  std::vector<FittingTest> tests;
  SeedSamples seeds;
  std::optional<JointFit> base_refit;
  HeldOutRuns base_held_out;
  std::vector<TestEvaluation> base_refit_evs;  // every test by DEM at base_refit's estimate
  NoiseInSdUnits noise;
  std::vector<Confirmed> effects;
  std::optional<std::size_t> chosen;  // in effects
  std::string why_none;               // when nothing was confirmed or chosen
  std::vector<EffectChoice::Rival> undistinguished;  // confirmed, not beaten by the best (effects)
  std::vector<std::string> failed_fits;  // "<candidate>: why its joint fit failed" (not ranked)
};

// Step 3: base_refit and every candidate effect calibrated jointly on the calibrate and
// diagnose tests; the effect with the largest held-out gain above `confirm_min_se` standard
// errors is chosen.
void confirm(LoopRun& run, const LoopSettings& settings, const std::vector<TestEvaluation>& before,
             const std::vector<double>& porosity_targets, const TestSamples& samples,
             const std::map<std::string, double>& params_before, const TestSimulator& simulate,
             Confirmation& c);

// Every test by DEM at each confirmed effect's joint estimate, on the loop's own cloud: what
// each effect does to the residual and its trends (the chosen one's runs are `after`).
void evaluate_confirmed(LoopRun& run, const TestSimulator& simulate, Confirmation& c);

// The candidates by held-out gain over base_refit, each with its standard error.
nlohmann::json ranking_json(const Confirmation& c);

// loop.json's `confirmation`: the method, the fitting tests, the seeds and their noise, every
// model's fit and held-out runs, the choice and why none.
nlohmann::json confirmation_json(const Confirmation& c, const LoopSettings& settings);

}  // namespace workflows
