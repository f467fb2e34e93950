#include "workflows/loop/loop_run.hpp"

#include <atomic>
#include <cmath>
#include <memory>
#include <stdexcept>

#include "workflows/io/state_io.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/lab/triaxial_output.hpp"
#include "workflows/loop/run_store.hpp"

namespace workflows {

namespace fs = std::filesystem;

TestSimulator loop_simulator(const LoopRun& run, SampleOf sample_of) {
  TestSimulator sim = dem_test_simulator(run.cal.run, sample_of, run.hooks.stop_requested);
  if (run.hooks.decorate_simulator) sim = run.hooks.decorate_simulator(sim);
  return stored_simulator(std::move(sim), loop_run_identity(run.cal.run, sample_of), run.dir / "runs",
                          run.hooks.stop_requested);
}

std::vector<std::string> prepare_samples(LoopRun& run, const std::vector<SampleJob>& jobs) {
  std::vector<std::string> failures(jobs.size());
  std::vector<std::size_t> missing;
  for (std::size_t j = 0; j < jobs.size(); ++j)
    if (fs::exists(jobs[j].path)) ensure_shared_sample(jobs[j].config, jobs[j].path, true);
    else missing.push_back(j);
  if (missing.empty()) return failures;
  run.say("preparing " + std::to_string(missing.size()) + " samples at the tests' densities");
  // Prepared side by side, saved by this thread only (as every file of the loop).
  using Prepared = std::shared_ptr<dem::Simulation>;
  run_side_by_side<Prepared>(
      missing, run.runs.at_once, run.runs.omp_threads, nullptr,
      [&](std::size_t j) -> Prepared {
        try {
          PreparationReport report;
          return std::make_shared<dem::Simulation>(
              prepare_sample(jobs[j].config, report, true, run.hooks.stop_requested));
        } catch (const Interrupted&) {
          throw;  // a stop, not a failure of this sample: the rerun prepares it
        } catch (const std::exception& e) {
          failures[j] = std::string("its sample could not be prepared: ") + e.what();
          return nullptr;
        }
      },
      [&](std::size_t j, Prepared sim) {
        if (!sim) return;
        ensure_output_dir(fs::path(jobs[j].path).parent_path().string());
        save_sample(jobs[j].path, *sim, jobs[j].config);
      });
  return failures;
}

RunConfig test_preparation(const LoopRun& run, const std::vector<double>& porosity_targets,
                           std::size_t i, std::uint64_t seed_offset) {
  RunConfig c = run.prep;
  c.sample.seed += seed_offset;
  if (i < porosity_targets.size()) c.sample.target_porosity = porosity_targets[i];
  else c.sample.target_porosity = run.cal.run.sample.target_porosity;
  return c;
}

SampleJob seed_sample_job(const LoopRun& run, const std::vector<double>& porosity_targets,
                          std::size_t i, std::uint64_t seed_offset) {
  const RunConfig c = test_preparation(run, porosity_targets, i, seed_offset);
  const fs::path path = run.dir / "samples" / ("seed" + std::to_string(c.sample.seed)) /
                        ("test" + std::to_string(i) + ".h5");
  return {path.string(), c};
}

TestEvaluation run_and_evaluate(const LoopRun& run, const TestSimulator& simulate,
                                const std::map<std::string, double>& params,
                                const std::vector<std::string>& overrides, const MeasuredTest& t) {
  try {
    return evaluate_test(t, simulate(params, t, overrides), run.max_strain, run.set.repeatability);
  } catch (const Interrupted&) {
    throw;  // a stop, not a verdict
  } catch (const ShearStopped& e) {
    return failed_test(t, e.what(), e.curve);
  } catch (const std::exception& e) {
    return failed_test(t, e.what());
  }
}

std::vector<TestEvaluation> evaluate_all(LoopRun& run, const TestSimulator& simulate,
                                         const std::map<std::string, double>& params,
                                         const std::vector<std::string>& overrides) {
  run.say("predicting " + std::to_string(run.set.tests.size()) + " tests (" +
          std::to_string(run.runs.at_once) + " side by side)");
  run.dem_runs += int(run.set.tests.size());
  const std::size_t n = run.set.tests.size();
  std::atomic<std::size_t> done{0};
  return map_side_by_side<TestEvaluation>(n, run.runs.at_once, run.runs.omp_threads, [&](std::size_t i) {
    const MeasuredTest& t = run.set.tests[i];
    const auto t0 = std::chrono::steady_clock::now();
    const TestEvaluation e = run_and_evaluate(run, simulate, params, overrides, t);
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    run.say("[" + std::to_string(++done) + "/" + std::to_string(n) + "] " +
            fs::path(t.file).filename().string() + " at " + formatted(t.confinement_kPa) + " kPa: " +
            (e.ok() ? "NRMSE q " + formatted(e.errors.nrmse_q, "%.3f") : "failed: " + e.failure) + " (" +
            formatted(wall, "%.0f") + " s)");
    return e;
  });
}

double calibration_overlap_ratio(const std::vector<TestEvaluation>& evs) {
  double sum = 0;
  int n = 0;
  for (const auto& e : evs)
    if (e.test->role == TestRole::kCalibrate && e.ok()) sum += e.simulated.loaded_overlap_ratio, ++n;
  return n ? sum / n : 1e-3;
}

}  // namespace workflows
