#pragma once
// The predict error with its scatter between clouds: each model's predict tests run again on the
// clouds of the confirmation's other seeds (loop seed + s, s = 1..R-1, each sample prepared at its
// test's density as the held-out runs' are), so before, base_refit and after are compared as a
// mean ± se over R realisations, and the gain of after over base_refit is paired by seed. One
// run per model on one cloud scatters by about as much as the errors it would rank.
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "workflows/loop/evaluation.hpp"
#include "workflows/loop/loop_run.hpp"

namespace workflows {

// A model as its predict tests run: its local parameters and effect overrides, and its every
// test on the loop's own cloud (seed + 0), already run.
struct PredictModel {
  std::string name;
  std::map<std::string, double> parameters;
  std::vector<std::string> overrides;
  const std::vector<TestEvaluation>* own_cloud;
};

// predict_error (evaluation.hpp) on each seed's cloud, and over the seeds: the mean and its
// standard error per model (over the seeds where a predict test was judged), and each model's
// gain over the reference model (the reference's error minus its own, paired by seed).
struct PredictOverSeeds {
  std::vector<std::uint64_t> seeds;
  std::vector<std::string> models;
  std::vector<PredictError> per_seed;  // [s]
  std::vector<double> mean, se;        // per model
  std::vector<double> gain, gain_se;   // per model, over models[reference]
  std::vector<double> cloud_scatter;   // per model: cloud_scatter, mean over the predict tests
  std::size_t reference = 0;
  int seeds_judged = 0;  // seeds where every model had a predict test judged
};

// Mean and standard error over the seeds of `per_seed`, and the gains over models[reference].
PredictOverSeeds predict_statistics(std::vector<std::uint64_t> seeds,
                                    std::vector<std::string> models,
                                    std::vector<PredictError> per_seed, std::size_t reference);

// One cloud's realisation in a model's NRMSE of q on one test: the RMS, over pairs of the model's
// curves on different clouds, of RMS(q_s - q_t) on the range the two share, relative to the
// measured peak q, over sqrt 2. If each cloud's curve is the model's mean curve plus a deviation
// of its own, this is that deviation's RMS: about what a model whose mean curve is the measured
// one still scores on one cloud, so the floor under any predict error at this sample size. NaN
// below two curves.
double cloud_scatter(const std::vector<const dem::Curve*>& curves, double measured_q_peak_kPa);

// Runs every model's predict tests on the clouds of seeds 1..replicates-1 (prepared where
// missing; each run kept in the loop's store) and gives the statistics over all seeds with the
// own cloud's errors as seed 0. A model equal to an earlier one (the same parameters and
// overrides: after with `none`) reuses its runs.
PredictOverSeeds predict_over_seeds(LoopRun& run, const std::vector<PredictModel>& models,
                                    const std::vector<double>& porosity_targets,
                                    std::size_t replicates, std::size_t reference);

// loop.json's `predict_error_seeds`.
nlohmann::json to_json(const PredictOverSeeds& p);

}  // namespace workflows
