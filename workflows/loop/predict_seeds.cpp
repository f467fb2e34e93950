#include "workflows/loop/predict_seeds.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <limits>
#include <stdexcept>

#include "workflows/calibration/side_by_side.hpp"
#include "workflows/io/format.hpp"

namespace workflows {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Mean and standard error of the finite values (NaN for the se of fewer than two).
std::pair<double, double> mean_and_se(const std::vector<double>& v) {
  double sum = 0, sq = 0;
  int n = 0;
  for (double x : v)
    if (std::isfinite(x)) sum += x, sq += x * x, ++n;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (n == 0) return {nan, nan};
  const double mean = sum / n;
  if (n < 2) return {mean, nan};
  return {mean, std::sqrt(std::max(0.0, (sq - n * mean * mean) / (n - 1)) / n)};
}

// The first model with the same parameters and overrides as models[k] (k itself if none).
std::size_t same_as(const std::vector<PredictModel>& models, std::size_t k) {
  for (std::size_t j = 0; j < k; ++j)
    if (models[j].parameters == models[k].parameters && models[j].overrides == models[k].overrides)
      return j;
  return k;
}

// The predict tests' samples on the cloud of seed offset s: path, or why it could not be prepared.
TestSamples predict_samples(LoopRun& run, const std::vector<double>& porosity_targets,
                            std::uint64_t s) {
  const std::size_t n = run.set.tests.size();
  TestSamples out{std::vector<std::string>(n), std::vector<std::string>(n)};
  std::vector<SampleJob> jobs;
  std::vector<std::size_t> test_of_job;
  for (std::size_t i = 0; i < n; ++i) {
    if (run.set.tests[i].role != TestRole::kPredict) continue;
    jobs.push_back(seed_sample_job(run, porosity_targets, i, s));
    out.paths[i] = jobs.back().path;
    test_of_job.push_back(i);
  }
  const std::vector<std::string> failures = prepare_samples(run, jobs);
  for (std::size_t j = 0; j < jobs.size(); ++j) out.failures[test_of_job[j]] = failures[j];
  return out;
}

// Every model's predict tests on the cloud of seed offset s, side by side, a line per run: per
// model, every test (those not run on this seed as failed), as its own cloud's list has them.
std::vector<std::vector<TestEvaluation>> predict_on_seed(
    LoopRun& run, const std::vector<PredictModel>& models,
    const std::vector<double>& porosity_targets, std::uint64_t s) {
  const TestSamples samples = predict_samples(run, porosity_targets, s);
  const MeasuredSet& set = run.set;
  const TestSimulator simulate = loop_simulator(run, [&set, samples](const MeasuredTest& t) {
    const std::size_t i = set.index_of(&t);
    if (!samples.failures[i].empty()) throw std::runtime_error(samples.failures[i]);
    return samples.paths[i];
  });
  std::vector<std::vector<TestEvaluation>> evs(models.size());
  std::vector<std::pair<std::size_t, std::size_t>> jobs;  // (model, test)
  for (std::size_t k = 0; k < models.size(); ++k) {
    for (const MeasuredTest& t : set.tests)
      evs[k].push_back(failed_test(t, "not run on this seed"));
    if (same_as(models, k) != k) continue;
    for (std::size_t i = 0; i < set.tests.size(); ++i)
      if (set.tests[i].role == TestRole::kPredict) jobs.push_back({k, i});
  }
  std::atomic<std::size_t> done{0};
  const auto results = map_side_by_side<TestEvaluation>(
      jobs.size(), run.runs.at_once, run.runs.omp_threads, [&](std::size_t j) {
        const auto [k, i] = jobs[j];
        TestEvaluation e = run_and_evaluate(run, simulate, models[k].parameters,
                                            models[k].overrides, set.tests[i]);
        run.say(
            "[" + std::to_string(++done) + "/" + std::to_string(jobs.size()) + "] " +
            models[k].name + " predicts " + fs::path(set.tests[i].file).filename().string() +
            " on seed " + std::to_string(run.prep.sample.seed + s) + ": " +
            (e.ok() ? "NRMSE q " + formatted(e.errors.nrmse_q, "%.3f") : "failed: " + e.failure));
        return e;
      });
  run.dem_runs += int(jobs.size());
  for (std::size_t j = 0; j < jobs.size(); ++j) evs[jobs[j].first][jobs[j].second] = results[j];
  for (std::size_t k = 0; k < models.size(); ++k) evs[k] = evs[same_as(models, k)];
  return evs;
}

PredictError predict_error_of(const std::vector<PredictModel>& models,
                              const std::vector<const std::vector<TestEvaluation>*>& evaluations) {
  std::vector<NamedModel> named;
  for (std::size_t k = 0; k < models.size(); ++k) named.push_back({models[k].name, evaluations[k]});
  return predict_error(named);
}

// Per model: cloud_scatter of each predict test over the seeds where the model sheared it (a
// shear that stopped over the range it reached: pairs compare on their common range), averaged
// over the tests where it is a number. by_seed[s][k]: model k's tests on seed s.
std::vector<double> cloud_scatter_per_model(
    const std::vector<std::vector<const std::vector<TestEvaluation>*>>& by_seed) {
  std::vector<double> out;
  for (std::size_t k = 0; k < by_seed.front().size(); ++k) {
    double sum = 0;
    int tests = 0;
    for (std::size_t i = 0; i < by_seed.front()[k]->size(); ++i) {
      const TestEvaluation& own = (*by_seed.front()[k])[i];
      if (own.test->role != TestRole::kPredict) continue;
      std::vector<const dem::Curve*> curves;
      for (const auto& seed : by_seed)
        if ((*seed[k])[i].simulated.curve.size() >= 2)
          curves.push_back(&(*seed[k])[i].simulated.curve);
      const double scatter = cloud_scatter(curves, own.measured.q_peak_kPa);
      if (std::isfinite(scatter)) sum += scatter, ++tests;
    }
    out.push_back(tests ? sum / tests : std::numeric_limits<double>::quiet_NaN());
  }
  return out;
}

}  // namespace

PredictOverSeeds predict_statistics(std::vector<std::uint64_t> seeds,
                                    std::vector<std::string> models,
                                    std::vector<PredictError> per_seed, std::size_t reference) {
  PredictOverSeeds out{
      std::move(seeds), std::move(models), std::move(per_seed), {}, {}, {}, {}, {}, reference, 0};
  const std::size_t m = out.models.size();
  std::vector<std::vector<double>> error(m), gain(m);
  for (const PredictError& p : out.per_seed) {
    if (p.tests == 0) continue;
    ++out.seeds_judged;
    for (std::size_t k = 0; k < m; ++k) {
      error[k].push_back(p.mean[k]);
      gain[k].push_back(p.mean[reference] - p.mean[k]);
    }
  }
  for (std::size_t k = 0; k < m; ++k) {
    const auto [e, e_se] = mean_and_se(error[k]);
    const auto [g, g_se] = mean_and_se(gain[k]);
    out.mean.push_back(e), out.se.push_back(e_se), out.gain.push_back(g),
        out.gain_se.push_back(g_se);
  }
  return out;
}

double cloud_scatter(const std::vector<const dem::Curve*>& curves, double measured_q_peak_kPa) {
  double sum_sq = 0;
  int pairs = 0;
  for (std::size_t s = 0; s < curves.size(); ++s)
    for (std::size_t t = s + 1; t < curves.size(); ++t) {
      const ResampledPair r = resample_on_common_grid(*curves[s], *curves[t]);
      double sq = 0;
      for (std::size_t j = 0; j < r.axial_strain.size(); ++j)
        sq += std::pow(r.simulated.q_kPa[j] - r.measured.q_kPa[j], 2);
      sum_sq += sq / double(r.axial_strain.size());
      ++pairs;
    }
  if (pairs == 0 || !(measured_q_peak_kPa > 0)) return std::numeric_limits<double>::quiet_NaN();
  return std::sqrt(sum_sq / pairs / 2) / measured_q_peak_kPa;
}

PredictOverSeeds predict_over_seeds(LoopRun& run, const std::vector<PredictModel>& models,
                                    const std::vector<double>& porosity_targets,
                                    std::size_t replicates, std::size_t reference) {
  std::vector<std::string> names;
  std::vector<const std::vector<TestEvaluation>*> own;
  for (const PredictModel& m : models) names.push_back(m.name), own.push_back(m.own_cloud);
  std::vector<std::uint64_t> seeds = {run.prep.sample.seed};
  std::vector<std::vector<const std::vector<TestEvaluation>*>> by_seed = {own};
  const bool any_predict =
      std::any_of(run.set.tests.begin(), run.set.tests.end(),
                  [](const MeasuredTest& t) { return t.role == TestRole::kPredict; });
  std::vector<std::vector<std::vector<TestEvaluation>>> other_clouds;
  other_clouds.reserve(replicates);  // by_seed points into it
  for (std::uint64_t s = 1; s < replicates && any_predict; ++s) {
    seeds.push_back(run.prep.sample.seed + s);
    other_clouds.push_back(predict_on_seed(run, models, porosity_targets, s));
    by_seed.emplace_back();
    for (const auto& evs : other_clouds.back()) by_seed.back().push_back(&evs);
  }
  std::vector<PredictError> per_seed;
  for (const auto& evaluations : by_seed) per_seed.push_back(predict_error_of(models, evaluations));
  PredictOverSeeds out =
      predict_statistics(std::move(seeds), std::move(names), std::move(per_seed), reference);
  out.cloud_scatter = cloud_scatter_per_model(by_seed);
  return out;
}

json to_json(const PredictOverSeeds& p) {
  auto number = [](double x) { return std::isfinite(x) ? json(x) : json(nullptr); };
  json by_seed = json::object(), mean = json::object(), gain = json::object(),
       cloud_scatter = json::object();
  for (std::size_t k = 0; k < p.models.size(); ++k) {
    json row = json::array();
    for (const PredictError& e : p.per_seed) row.push_back(number(e.mean[k]));
    by_seed[p.models[k]] = row;
    mean[p.models[k]] = {{"mean", number(p.mean[k])}, {"se", number(p.se[k])}};
    if (k < p.cloud_scatter.size()) cloud_scatter[p.models[k]] = number(p.cloud_scatter[k]);
    if (k != p.reference)
      gain[p.models[k]] = {{"mean", number(p.gain[k])}, {"se", number(p.gain_se[k])}};
  }
  json tests = json::array(), partial = json::array();
  for (std::size_t s = 0; s < p.per_seed.size(); ++s) {
    tests.push_back(p.per_seed[s].tests);
    for (const std::string& line : p.per_seed[s].partial)
      partial.push_back("seed " + std::to_string(p.seeds[s]) + ": " + line);
  }
  return {
      {"method",
       "mean NRMSE of q over the predict tests, on the loop's own cloud and on the clouds of the "
       "confirmation's other seeds (each sample at its test's density); mean and standard error "
       "over the seeds where a test was judged; gain: " +
           p.models[p.reference] + "'s error minus the model's, paired by seed"},
      {"seeds", p.seeds},
      {"tests_judged", tests},
      {"seeds_judged", p.seeds_judged},
      {"by_seed", by_seed},
      {"over_seeds", mean},
      {"gain_over_" + p.models[p.reference], gain},
      {"partial", partial},
      {"cloud_scatter", cloud_scatter},
      {"cloud_scatter_method",
       "per model and predict test, the RMS over pairs of its curves on two clouds of RMS(q_s - "
       "q_t), relative to the measured peak q, over sqrt 2 (one cloud's deviation from the "
       "model's mean curve); mean over the predict tests. About the error a model whose mean "
       "curve is the measured one still shows on one cloud: a predict error near it, or a "
       "criterion below it, cannot be met at this sample size"}};
}

}  // namespace workflows
