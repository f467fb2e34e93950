#include "workflows/loop/loop.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <stdexcept>

#include "viz/files.hpp"
#include "workflows/calibration/side_by_side.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/io/format.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/io/version.hpp"
#include "workflows/lab/macro_properties.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/lab/triaxial_output.hpp"
#include "workflows/loop/confirmation.hpp"
#include "workflows/loop/evaluation.hpp"
#include "workflows/loop/loop_report.hpp"
#include "workflows/loop/loop_run.hpp"
#include "workflows/loop/predict_seeds.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::map<std::string, double> parameters_of(const json& calibration) {
  std::map<std::string, double> p;
  for (const auto& [name, value] : calibration.at("parameters").items()) p[name] = value.get<double>();
  return p;
}

// Why the set's void ratios cannot be mapped onto DEM porosity, or "" when they can.
std::string density_map_unavailable(const MeasuredSet& set) {
  if (!set.e_min || !set.e_max) return "the manifest gives no e_min and e_max";
  for (const auto& t : set.tests)
    if (!t.initial_void_ratio) return t.file + " has no initial void ratio";
  return "";
}

}  // namespace

std::vector<std::string> EffectCandidate::overrides(double value) const {
  std::vector<std::string> o = {name + ".enabled=true", name + "." + parameter + "=" + formatted(value, "%.9g")};
  for (const auto& key : tied) o.push_back(name + "." + key + "=" + formatted(value, "%.9g"));
  o.insert(o.end(), also.begin(), also.end());
  return o;
}

std::vector<EffectCandidate> default_candidates(double calibration_confinement_kPa,
                                               double reference_overlap_ratio) {
  const double p_Pa = calibration_confinement_kPa * 1e3;
  // The stiffness equals the calibrated linear one at the overlap that carries the load at the
  // calibration confinement: the effect leaves that test nearly as calibrated and changes how
  // the stiffness grows with p.
  const std::string reference = "pressure_dependent_stiffness.reference_overlap_ratio=" +
                                formatted(reference_overlap_ratio, "%.6g");
  return {
      // E ~ p^(e/(1+e)): 0.2, 0.33 (Hertz), 0.5.
      {"pressure_dependent_stiffness", "exponent", {0.25, 0.5, 1.0}, {}, {reference}},
      {"twisting_resistance", "beta_t", {0.1, 0.5, 2.0}, {}, {"twisting_resistance.eta_t=1"}},
      {"platen_friction", "mu_deg", {10.0, 20.0, 30.0}, {}, {}},
      // Bond strengths as multiples of the calibration confinement (a bond of strength C r^2
      // against contact forces of order p (2r)^2).
      {"contact_cohesion", "normal_strength_Pa", {0.5 * p_Pa, 2 * p_Pa, 8 * p_Pa},
       {"shear_strength_Pa"}, {}},
  };
}

std::string default_loop_config_text() {
  return R"(# demcal loop's default calibration: Table B as the start, K^n, mu, beta_r, eta_r free.
set = ["sample.particles=1000", "triaxial.max_axial_strain=0.2", "engine.threads=1"]
[design]
kind = "lhs"
points = 16
seed = 1
[parameters.kn_Pa]
low = 2.0e8
high = 4.0e9
scale = "log"
[parameters.mu_deg]
low = 15.0
high = 45.0
[parameters.beta_r]
low = 0.0
high = 0.5
[parameters.eta_r]
low = 0.2
high = 1.5
[fit]
properties = ["E_MPa", "phi_peak_deg", "psi_deg", "q_residual_kPa"]
[verification]
tolerance_sd = 2.0
max_rounds = 1
refine_points = 6
shrink = 0.25
)";
}

TargetSet targets_from_measured(const MeasuredSet& set, const std::vector<std::string>& properties,
                                std::vector<std::string>* left_out) {
  std::vector<const MeasuredTest*> cal;
  for (const auto& t : set.tests)
    if (t.role == TestRole::kCalibrate) cal.push_back(&t);
  if (cal.empty())
    throw std::invalid_argument(set.name + ": no test has role = \"calibrate\"");
  for (const auto* t : cal)
    if (std::abs(t->confinement_kPa - cal[0]->confinement_kPa) > 1e-9)
      throw std::invalid_argument(set.name + ": the calibrate tests must share one confinement (" +
                                  formatted(cal[0]->confinement_kPa) + " and " + formatted(t->confinement_kPa) +
                                  " kPa given)");
  TargetSet out;
  out.confinement_kPa = cal[0]->confinement_kPa;
  out.source = set.name + " (calibrate tests)";
  std::vector<MacroProperties> macros;
  for (const auto* t : cal) macros.push_back(measured_macro(*t));
  for (const auto& p : properties) {
    std::string why;
    for (std::size_t i = 0; i < cal.size() && why.empty(); ++i)
      if (macros[i].unresolved.count(p))
        why = p + " is not a target: " + cal[i]->file + " does not resolve it (" + macros[i].unresolved.at(p) + ")";
    if (!why.empty()) {
      if (left_out) left_out->push_back(why);
      continue;
    }
    double v = 0;
    for (const auto& m : macros) v += macro_value(m, p) / double(macros.size());
    out.targets.push_back({p, v, set.repeatability.sd(p, v)});
  }
  return out;
}

double relative_density(double void_ratio, double e_min, double e_max) {
  return (e_max - void_ratio) / (e_max - e_min);
}

double porosity_at_relative_density(double relative_density, double densest_porosity,
                                    double loosest_porosity) {
  const double share = std::clamp(relative_density, 0.0, 1.0);
  return loosest_porosity - share * (loosest_porosity - densest_porosity);
}

std::vector<double> dem_porosity_targets(const MeasuredSet& set, double densest_porosity,
                                         double loosest_porosity, std::string& why_not) {
  why_not = density_map_unavailable(set);
  if (why_not.empty() && !(loosest_porosity > densest_porosity))
    why_not = "the DEM cloud's loosest packing (" + formatted(loosest_porosity) +
              ") is not looser than its densest (" + formatted(densest_porosity) + ")";
  if (!why_not.empty()) return {};
  std::vector<double> out;
  for (const auto& t : set.tests)
    out.push_back(porosity_at_relative_density(
        relative_density(*t.initial_void_ratio, *set.e_min, *set.e_max), densest_porosity,
        loosest_porosity));
  return out;
}

RunConfig test_run_config(const RunConfig& run, const std::string& sample_path,
                          const std::map<std::string, double>& parameters, const MeasuredTest& test,
                          const std::vector<std::string>& overrides) {
  RunConfig c = with_overrides(run, overrides);
  c.sample.load_from = sample_path;
  c.triaxial.confinement_kPa = test.confinement_kPa;
  for (const auto& [name, value] : parameters) set_local_parameter(c.material, name, value);
  return c;
}

TestSimulator dem_test_simulator(const RunConfig& run, SampleOf sample_of,
                                 const volatile std::sig_atomic_t* stop_requested) {
  return [run, sample_of, stop_requested](const std::map<std::string, double>& parameters,
                                          const MeasuredTest& test,
                                          const std::vector<std::string>& overrides) {
    const RunConfig c = test_run_config(run, sample_of(test), parameters, test, overrides);
    SimulatedTest s;
    ShearHooks hooks;
    hooks.stop_requested = stop_requested;
    hooks.observer = [&s](const dem::Simulation& sim, const dem::Curve& curve, bool) {
      if (curve.size() == 1) s.loaded_overlap_ratio = dem::loaded_overlap_ratio(sim);
    };
    TriaxialRun tr = run_triaxial(c, hooks, /*quiet=*/true);  // a stopped shear: ShearStopped
    s.macro = point_outputs(tr.result);
    s.curve = std::move(tr.result.curve);
    return s;
  };
}

namespace {

struct InitialDensity {
  std::vector<double> porosity_targets;  // per test; empty: every test on the calibration's sample
  json document = json::object();
};

// Step 0: the measured initial densities on the DEM cloud (see loop.hpp); the calibration then
// runs at the calibrate tests' mean target.
InitialDensity map_initial_density(LoopRun& run) {
  InitialDensity d;
  std::string why_not = density_map_unavailable(run.set);
  if (why_not.empty()) {
    run.say("preparing the cloud's densest and loosest packings (relative density scale)");
    const std::vector<double> scale =
        map_side_by_side<double>(2, run.runs.at_once, run.runs.omp_threads, [&](std::size_t i) {
          RunConfig c = run.prep;
          c.sample.target_porosity = 0;
          c.sample.preparation_mu_deg = i == 0 ? 0.0 : kMaxPreparationMuDeg;
          PreparationReport report;
          prepare_sample(c, report, /*quiet=*/true, run.hooks.stop_requested);
          return target_region_porosity(report, c.sample);
        });
    d.porosity_targets = dem_porosity_targets(run.set, scale[0], scale[1], why_not);
    d.document = {{"e_min", *run.set.e_min},
                  {"e_max", *run.set.e_max},
                  {"densest_porosity", scale[0]},
                  {"loosest_porosity", scale[1]},
                  {"loosest_preparation_mu_deg", kMaxPreparationMuDeg}};
  }
  d.document["used"] = !d.porosity_targets.empty();
  d.document["method"] =
      d.porosity_targets.empty()
          ? "not used (" + why_not + "): every test runs on the calibration's sample"
          : "I_D = (e_max - e0)/(e_max - e_min) of each test; its DEM sample is compacted to "
            "n = n_loose - I_D (n_loose - n_dense) of the same cloud (preparation friction "
            "searched); the calibration runs at the calibrate tests' mean target";
  if (!d.porosity_targets.empty()) {
    double sum = 0;
    int n = 0;
    for (std::size_t i = 0; i < run.set.tests.size(); ++i)
      if (run.set.tests[i].role == TestRole::kCalibrate) sum += d.porosity_targets[i], ++n;
    run.cal.run.sample.target_porosity = sum / n;
  }
  return d;
}

json calibrate_stage(LoopRun& run, const CalibrationConfig& c, const std::string& sub) {
  run.say("calibrating (" + sub + ") on " + run.targets.source + " at " +
          formatted(*run.targets.confinement_kPa) + " kPa");
  const CalibrationOutcome out = calibrate(c, (run.dir / sub).string(), run.calibration_hooks);
  if (out.interrupted)
    throw Interrupted("interrupted: rerun the same command to continue (finished DEM points are "
                      "kept in " + (run.dir / sub).string() + ")");
  run.dem_runs += out.document.value("dem_runs", 0);
  return out.document;
}

// Each test's sample: the calibration's where the density is the calibration's, else the same
// cloud prepared at the test's target porosity. A preparation that fails is recorded for its
// test; the others go on.
TestSamples prepare_test_samples(LoopRun& run, const std::vector<double>& porosity_targets) {
  const std::string calibration_sample = (run.dir / "calibrate-before" / "sample.h5").string();
  TestSamples out{std::vector<std::string>(run.set.tests.size(), calibration_sample),
                  std::vector<std::string>(run.set.tests.size())};
  std::vector<std::size_t> to_prepare;
  std::vector<SampleJob> jobs;
  for (std::size_t i = 0; i < porosity_targets.size(); ++i)
    if (std::abs(porosity_targets[i] - run.cal.run.sample.target_porosity) > 1e-12) {
      out.paths[i] = (run.dir / "samples" / ("test" + std::to_string(i) + ".h5")).string();
      to_prepare.push_back(i);
      jobs.push_back({out.paths[i], test_preparation(run, porosity_targets, i, 0)});
    }
  const std::vector<std::string> failures = prepare_samples(run, jobs);
  for (std::size_t j = 0; j < jobs.size(); ++j) out.failures[to_prepare[j]] = failures[j];
  for (std::size_t i = 0; i < out.failures.size(); ++i)
    if (!out.failures[i].empty()) run.say(run.set.tests[i].file + ": " + out.failures[i]);
  return out;
}

// Each test's sample as loop.json records it: its porosity, and its target where densities map.
json samples_json(const LoopRun& run, const TestSamples& test_samples,
                  const std::vector<double>& porosity_targets) {
  const std::vector<std::string>& sample_paths = test_samples.paths;
  json samples = json::array();
  for (std::size_t i = 0; i < run.set.tests.size(); ++i) {
    const MeasuredTest& test = run.set.tests[i];
    if (!test_samples.failures[i].empty()) {
      samples.push_back({{"file", test.file}, {"status", "failed"}, {"reason", test_samples.failures[i]}});
      continue;
    }
    const dem::Simulation sim = load_sample(sample_paths[i], run.prep);
    // Measured where the target is ([sample] porosity_region): the box's, or its core's.
    const double porosity = region_porosity(sim, run.prep);
    json j = {{"file", test.file},
              {"sample", fs::relative(sample_paths[i], run.dir).string()},
              {"porosity_region", run.prep.sample.porosity_region},
              {"porosity", porosity},
              {"box_porosity", dem::porosity(sim)},
              {"preparation_mu_deg", sim.law().material().mu_deg}};
    if (!porosity_targets.empty()) {
      j["relative_density"] = relative_density(*test.initial_void_ratio, *run.set.e_min, *run.set.e_max);
      j["target_porosity"] = porosity_targets[i];
      // Small clouds' porosity jumps with the friction by more than the tolerance at times.
      j["within_tolerance"] = std::abs(porosity - porosity_targets[i]) <= run.prep.sample.porosity_tolerance;
      run.say(fs::path(test.file).filename().string() + ": I_D " +
              formatted(j["relative_density"].get<double>(), "%.3f") + ", DEM porosity (" +
              run.prep.sample.porosity_region + ") " + formatted(porosity, "%.4f") + " (target " +
              formatted(porosity_targets[i], "%.4f") + ")");
    }
    samples.push_back(j);
  }
  return samples;
}

// What loop.json reports, gathered from the stages of run_loop.
struct LoopOutcome {
  const InitialDensity& density;
  const Confirmation& confirmation;
  const std::vector<TestEvaluation>& before;
  const std::vector<TestEvaluation>& base_refit;
  const std::vector<TestEvaluation>& after;
  const std::map<std::string, double>& params_before;
  const std::map<std::string, double>& params_after;
  const std::vector<std::string>& effect_overrides;
  const LoopSettings& settings;
  const PredictOverSeeds& predict;
};

// What this run could not judge, in words: failed runs, missing roles, unjudged candidates.
std::vector<std::string> not_judged(const LoopRun& run, const LoopOutcome& o) {
  std::vector<std::string> out = run.targets_left_out;
  auto where = [](const MeasuredTest& t) {
    return fs::path(t.file).filename().string() + " (" + formatted(t.confinement_kPa) + " kPa, " +
           std::string(to_string(t.role)) + ")";
  };
  int diagnose_set = 0, diagnose_ran = 0, predict_set = 0;
  for (std::size_t i = 0; i < o.before.size(); ++i) {
    const MeasuredTest& t = *o.before[i].test;
    diagnose_set += t.role == TestRole::kDiagnose;
    predict_set += t.role == TestRole::kPredict;
    if (!o.before[i].ok()) {
      out.push_back(where(t) + ": the base model's run failed (" + o.before[i].failure + ")");
      continue;
    }
    diagnose_ran += t.role == TestRole::kDiagnose;
    if (!o.base_refit[i].ok())
      out.push_back(where(t) + ": the refitted base model's run failed (" + o.base_refit[i].failure + ")");
    if (o.confirmation.chosen && !o.after[i].ok())
      out.push_back(where(t) + ": the run with the effect failed (" + o.after[i].failure + ")");
  }
  out.insert(out.end(), o.confirmation.failed_fits.begin(), o.confirmation.failed_fits.end());
  if (!o.density.document["used"].get<bool>())
    out.push_back("the tests' own densities: " + o.density.document["method"].get<std::string>());
  if (diagnose_set == 0)
    out.push_back("which effect is missing: the set has no diagnose test, so none is chosen");
  else if (diagnose_ran == 0)
    out.push_back("which effect is missing: no diagnose test's base run ran, so none is chosen");
  else if (diagnose_ran == 1)
    out.push_back("the effects' evidence rests on one diagnose test and the calibrate tests: "
                  "each is left out in turn, so each held-out prediction spans one confinement "
                  "gap");
  if (o.confirmation.tests.size() == 1)
    out.push_back("which effect is missing: one fitting test leaves none out, so none is chosen");
  for (const auto& e : o.confirmation.effects)
    if (!std::isfinite(e.se))
      out.push_back(e.fit.model + ": its held-out gain has no standard error (fewer than 2 seeds "
                    "ran for both it and base_refit)");
  if (predict_set == 0)
    out.push_back("the prediction error: the set has no predict test");
  else if (o.predict.seeds_judged == 0)
    out.push_back("the prediction error: on no seed did a predict test run before, refitted and "
                  "after, or get past its measured peak in each");
  else if (o.predict.seeds_judged < 2)
    out.push_back("the prediction error: judged on one seed, so it has no standard error");
  return out;
}

json loop_document(const LoopRun& run, const std::string& manifest_path, const LoopOutcome& o) {
  const Confirmation& c = o.confirmation;
  const std::string chosen = c.chosen ? c.effects[*c.chosen].fit.model : "none";
  json doc;
  doc["format"] = "demcal.loop";
  doc["version"] = 1;
  doc["measured_set"] = run.set.name;
  doc["manifest"] = manifest_path;
  doc["targets"] = json::array();
  for (const auto& t : run.targets.targets)
    doc["targets"].push_back({{"property", t.property}, {"value", t.value}, {"sd", t.standard_deviation}});
  doc["initial_density"] = o.density.document;
  doc["before"] = evaluations_json(o.before, false);
  doc["base_refit"] = evaluations_json(o.base_refit, c.base_refit.has_value());
  doc["after"] = evaluations_json(o.after, c.base_refit.has_value());
  doc["repeatability"] = to_json(run.set.repeatability);
  std::vector<NamedModel> effects;
  for (const Confirmed& e : c.effects)
    if (!e.every_test.empty()) effects.push_back({e.fit.model, &e.every_test});
  doc["trends"] = trends_json({{{"before", &o.before}, {"base_refit", &o.base_refit}, {"after", &o.after}},
                               effects,
                               run.set.repeatability,
                               c.noise.sd_units});
  doc["diagnosis"] = {{"ranking", ranking_json(c)},
                      {"chosen", chosen},
                      {"method", "every candidate calibrated jointly with the base parameters; "
                                 "score: held-out gain over base_refit (confirmation)"}};
  doc["confirmation"] = confirmation_json(c, o.settings);
  doc["effect_overrides"] = o.effect_overrides;
  doc["parameters_before"] = o.params_before;
  doc["parameters_base_refit"] =
      c.base_refit ? json(c.base_refit->parameters) : json(nullptr);
  doc["parameters_after"] = o.params_after;
  const PredictOverSeeds& predict = o.predict;
  doc["status"] = "ok";
  doc["predict_error_before"] = predict.mean[0];
  doc["predict_error_base_refit"] = predict.mean[1];
  doc["predict_error_after"] = predict.mean[2];
  doc["predict_tests_judged"] = predict.per_seed.front().tests;
  doc["predict_tests_partial"] = predict.per_seed.front().partial;
  doc["predict_error_seeds"] = to_json(predict);
  doc["not_judged"] = not_judged(run, o);
  doc["dem_runs"] = run.dem_runs;
  doc["provenance"] = {{"demcal_version", demcal_version()},
                       {"seed", run.cal.run.sample.seed},
                       {"config", to_json(run.cal.run)}};
  return doc;
}

// loop.json of a loop that could not finish: the reason and what the stages had given.
void write_failure_document(const LoopRun& run, const std::string& manifest_path,
                            const std::string& reason, bool interrupted) {
  json doc = {{"format", "demcal.loop"},
              {"version", 1},
              {"status", interrupted ? "interrupted" : "failed"},
              {"reason", reason},
              {"measured_set", run.set.name},
              {"manifest", manifest_path},
              {"completed", run.completed},
              {"stages", run.stages},
              {"dem_runs", run.dem_runs},
              {"provenance", {{"demcal_version", demcal_version()}, {"config", to_json(run.cal.run)}}}};
  viz::write_file_atomically((run.dir / "loop.json").string(), doc.dump(2) + "\n");
}

json loop_stages(LoopRun& run, const std::string& manifest_path, const LoopSettings& settings,
                 std::chrono::steady_clock::time_point t0) {
  const LoopHooks& hooks = run.hooks;

  // ---- 0-2: the measured densities, the paper's model calibrated and predicting every test ----
  InitialDensity density = map_initial_density(run);
  run.lap("initial densities");
  const json cal_before = calibrate_stage(run, run.cal, "calibrate-before");
  run.lap("calibration (before)");
  const auto params_before = parameters_of(cal_before);
  run.completed["parameters_before"] = params_before;
  const TestSamples samples = prepare_test_samples(run, density.porosity_targets);
  density.document["samples"] = samples_json(run, samples, density.porosity_targets);
  run.lap("test samples");
  const MeasuredSet& set = run.set;
  const TestSimulator simulate_before = loop_simulator(run, [&set, samples](const MeasuredTest& t) {
    const std::size_t i = set.index_of(&t);
    if (!samples.failures[i].empty()) throw std::runtime_error(samples.failures[i]);
    return samples.paths[i];
  });
  const std::vector<TestEvaluation> before = evaluate_all(run, simulate_before, params_before, {});
  run.completed["before"] = evaluations_json(before, false);
  run.lap("every test (before)");

  // ---- 3: base_refit and every candidate calibrated jointly on the fitting tests ----
  Confirmation confirmation;
  confirm(run, settings, before, density.porosity_targets, samples, params_before, simulate_before,
          confirmation);
  run.lap("confirmation (joint fits)");
  const std::vector<TestEvaluation>& base_refit =
      confirmation.base_refit ? confirmation.base_refit_evs : before;

  // ---- 4: each confirmed effect's joint estimate predicting every test; the chosen one's is after ----
  evaluate_confirmed(run, simulate_before, confirmation);
  run.lap("every test (confirmed effects)");
  std::vector<TestEvaluation> after = base_refit;
  std::map<std::string, double> params_after =
      confirmation.base_refit ? confirmation.base_refit->parameters : params_before;
  std::vector<std::string> effect_overrides;
  if (confirmation.chosen) {
    const Confirmed& chosen = confirmation.effects[*confirmation.chosen];
    effect_overrides = chosen.fit.effect_overrides;
    params_after = chosen.fit.parameters;
    after = chosen.every_test;
  }

  // ---- 5: the predict tests on the confirmation's other clouds: the predict error's scatter ----
  const std::map<std::string, double> params_base_refit =
      confirmation.base_refit ? confirmation.base_refit->parameters : params_before;
  const PredictOverSeeds predict = predict_over_seeds(
      run,
      {{"before", params_before, {}, &before},
       {"base_refit", params_base_refit, {}, &base_refit},
       {"after", params_after, effect_overrides, &after}},
      density.porosity_targets, settings.noise_replicates, /*reference: base_refit*/ 1);
  run.lap("predict tests (other seeds)");

  // ---- 6: loop.json and the report ----
  const LoopOutcome outcome{density,      confirmation,     before,   base_refit, after, params_before,
                            params_after, effect_overrides, settings, predict};
  json doc = loop_document(run, manifest_path, outcome);
  write_report(run.dir.string(), doc, before, base_refit, after, run.max_strain, hooks.plots);
  run.lap("report");
  doc["stages"] = run.stages;
  doc["wall_s"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  viz::write_file_atomically((run.dir / "loop.json").string(), doc.dump(2) + "\n");
  return doc;
}

}  // namespace

json run_loop(const std::string& manifest_path, const CalibrationConfig& config,
              const LoopSettings& settings, const std::string& dir_text, const LoopHooks& hooks) {
  const auto t0 = std::chrono::steady_clock::now();
  // The loop scores whole curves and residuals against the measured tests.
  if (const double end_after = config.run.triaxial.end_after_features_strain; end_after > 0)
    throw ConfigError(config.source + ": [triaxial] end_after_features_strain = " + formatted(end_after) +
                      " would end each DEM test before the curve and residual the loop compares with "
                      "the measured tests; the loop needs 0");
  ensure_output_dir(dir_text);
  LoopRun run(manifest_path, config, fs::path(dir_text), hooks);
  try {
    return loop_stages(run, manifest_path, settings, t0);
  } catch (const std::exception& e) {
    // Whatever was computed is on disk before the error leaves (its stores and samples too).
    write_failure_document(run, manifest_path, e.what(), dynamic_cast<const Interrupted*>(&e) != nullptr);
    throw;
  }
}

}  // namespace workflows
