#pragma once
// What the stages of one loop share (LoopRun) and the DEM work they all do with it: samples
// prepared side by side, the loop's simulator of a test, and every test run at one parameter
// point. Internal to the loop (loop.cpp, confirmation.cpp).
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/calibration/calibration.hpp"
#include "workflows/calibration/side_by_side.hpp"
#include "workflows/io/format.hpp"
#include "workflows/loop/evaluation.hpp"
#include "workflows/loop/loop.hpp"

namespace workflows {

// Where independent DEM runs of the loop go: how many at once, with how many threads each.
struct RunsSideBySide {
  std::size_t at_once = 1;
  int omp_threads = 1;
};

// What the stages of one loop share: the measured set and its targets, the calibration config
// the loop runs, where independent DEM runs go, and the count of DEM runs.
struct LoopRun {
  std::filesystem::path dir;
  const LoopHooks& hooks;
  MeasuredSet set;
  TargetSet targets;
  double max_strain = 0;
  CalibrationConfig cal;
  CalibrationHooks calibration_hooks;
  RunsSideBySide runs;
  RunConfig prep;  // how the loop prepares a sample: the calibration's run, on its own cloud
  int dem_runs = 0;
  nlohmann::json completed = nlohmann::json::object();  // what the stages have given so far (loop.json of a failure)
  std::vector<std::string> targets_left_out;  // properties the calibrate curves do not resolve
  nlohmann::json stages = nlohmann::json::array();  // wall time and DEM runs per stage, as loop.json lists them
  std::chrono::steady_clock::time_point lap_start = std::chrono::steady_clock::now();
  int lap_runs = 0;

  LoopRun(const std::string& manifest_path, const CalibrationConfig& config, const std::filesystem::path& d,
          const LoopHooks& h)
      : dir(d), hooks(h), set(read_manifest(manifest_path)) {
    targets = targets_from_measured(set, config.fit.properties, &targets_left_out);
    max_strain = config.run.triaxial.max_axial_strain;
    cal = config;
    cal.targets = targets;
    cal.run.triaxial.confinement_kPa = *targets.confinement_kPa;
    cal.predict_confinements_kPa.clear();  // the loop runs every test itself
    // One cloud, as the loop's predictions and diagnoses use: the scatter between seeds is the
    // confirmation's to measure (README beside this). The box follows the estimate as
    // configured, so a soft set is not pinned to the space's K^n floor.
    cal.noise.replicates = 0;
    cal.verification.replicates = 1;
    cal.verification.max_replicates = 1;
    // The loop's tests run on the calibration's cloud, and so does its one verification run.
    cal.verification.own_samples = false;
    calibration_hooks.quiet = hooks.quiet;
    calibration_hooks.plots = hooks.plots;
    calibration_hooks.side_by_side = hooks.side_by_side;
    calibration_hooks.stop_requested = hooks.stop_requested;
    const std::size_t at_once = runs_side_by_side(hooks.side_by_side, cal.run.threads);
    runs = {at_once, threads_of_each_run(at_once, cal.run.threads)};
    prep = cal.run;
    prep.threads = runs.omp_threads;
    prep.sample.load_from.clear();
  }

  void say(const std::string& text) const {
    if (!hooks.quiet) std::fprintf(stderr, "loop: %s\n", text.c_str()), std::fflush(stderr);
  }

  // Closes a stage: its wall time and DEM runs since the last lap go into `stages`.
  void lap(const std::string& stage) {
    const auto now = std::chrono::steady_clock::now();
    const double wall = std::chrono::duration<double>(now - lap_start).count();
    stages.push_back({{"stage", stage}, {"wall_s", wall}, {"dem_runs", dem_runs - lap_runs}});
    say(stage + ": " + formatted(wall, "%.0f") + " s, " + std::to_string(dem_runs - lap_runs) + " DEM runs");
    lap_start = now, lap_runs = dem_runs;
  }
};

// The loop's DEM simulator of a test on the sample `sample_of` gives, as the tests' hook
// decorates it.
TestSimulator loop_simulator(const LoopRun& run, SampleOf sample_of);

// Each test's sample (path, or why it could not be prepared), in the order of the set's tests.
struct TestSamples {
  std::vector<std::string> paths;
  std::vector<std::string> failures;  // "" where prepared
};

// Samples of the loop's cloud(s), prepared side by side where missing (kept for a rerun; an
// existing file is checked against its config): `failures[j]` says why job j's could not be
// prepared, "" where it was.
struct SampleJob {
  std::string path;
  RunConfig config;
};
std::vector<std::string> prepare_samples(LoopRun& run, const std::vector<SampleJob>& jobs);

// The preparation of test i on the cloud of the loop's seed + `seed_offset`: compacted at the
// calibration's confinement (where the density map's ends are measured), to the test's target
// porosity where densities map, else to the calibration's; run_triaxial then ramps it to the
// test's confinement.
RunConfig test_preparation(const LoopRun& run, const std::vector<double>& porosity_targets,
                           std::size_t i, std::uint64_t seed_offset);

// Test i's sample on the cloud of the loop's seed + `seed_offset` > 0 (test_preparation), and
// where it is kept: samples/seed<N>/test<i>.h5.
SampleJob seed_sample_job(const LoopRun& run, const std::vector<double>& porosity_targets,
                          std::size_t i, std::uint64_t seed_offset);

// Test t run and judged; a failed run keeps its reason, and the curve up to a stop in its shear.
TestEvaluation run_and_evaluate(const LoopRun& run, const TestSimulator& simulate,
                                const std::map<std::string, double>& params,
                                const std::vector<std::string>& overrides, const MeasuredTest& t);

// Every test of the set by DEM at `params` (and `overrides`), side by side, a line per run; a
// failed run is recorded (failed_test) and the others go on.
std::vector<TestEvaluation> evaluate_all(LoopRun& run, const TestSimulator& simulate,
                                         const std::map<std::string, double>& params,
                                         const std::vector<std::string>& overrides);

// The overlap ratio that carries the load in the calibrated model at the start of shear of the
// calibrate tests (their mean).
double calibration_overlap_ratio(const std::vector<TestEvaluation>& evs);

}  // namespace workflows
