#include "workflows/loop/confirmation.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <numeric>
#include <stdexcept>

#include "surrogate/response_surface.hpp"
#include "workflows/io/format.hpp"

namespace workflows {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// The calibrate and diagnose tests whose sample could be prepared, with the calibration's
// target properties their curves resolve (sds: the manifest's repeatability). Chosen from the
// data alone: a test the base model cannot run stays, so an effect that can run it is credited.
std::vector<FittingTest> fitting_tests(const LoopRun& run, const std::vector<TestEvaluation>& before,
                                       const TestSamples& samples) {
  std::vector<FittingTest> out;
  for (const auto& e : before) {
    const std::size_t i = run.set.index_of(e.test);
    if (e.test->role == TestRole::kPredict || !samples.failures[i].empty()) continue;
    FittingTest f{e.test, {}};
    for (const auto& t : run.targets.targets) {
      if (e.measured.unresolved.count(t.property)) continue;
      const double v = macro_value(e.measured, t.property);
      f.targets.push_back({t.property, v, run.set.repeatability.sd(t.property, v)});
    }
    if (!f.targets.empty()) out.push_back(f);
  }
  return out;
}

SeedSamples seed_samples(LoopRun& run, const std::vector<FittingTest>& fit,
                         const std::vector<double>& porosity_targets, const TestSamples& own,
                         std::size_t replicates) {
  SeedSamples out;
  std::vector<SampleJob> jobs;
  for (std::uint64_t s = 0; s < std::max<std::size_t>(replicates, 1); ++s) {
    out.seed.push_back(run.prep.sample.seed + s);
    out.path.emplace_back(), out.failure.emplace_back();
    for (const auto& f : fit) {
      const std::size_t i = run.set.index_of(f.test);
      if (s == 0) {
        out.path[0].push_back(own.paths[i]), out.failure[0].push_back(own.failures[i]);
        continue;
      }
      jobs.push_back(seed_sample_job(run, porosity_targets, i, s));
      out.path[s].push_back(jobs.back().path);
    }
  }
  const std::vector<std::string> failures = prepare_samples(run, jobs);
  for (std::size_t j = 0; j < jobs.size(); ++j) out.failure[1 + j / fit.size()].push_back(failures[j]);
  return out;
}

HeldOutRuns held_out_runs(LoopRun& run, const JointFit& model, const std::vector<FittingTest>& fit,
                          const SeedSamples& seeds) {
  using Outputs = std::map<std::string, double>;
  const std::size_t n_seeds = seeds.seed.size(), n = fit.size();
  HeldOutRuns out{std::vector<std::vector<double>>(n_seeds, std::vector<double>(n, std::nan(""))),
                  std::vector<std::vector<Outputs>>(n_seeds, std::vector<Outputs>(n)),
                  std::vector<std::vector<bool>>(n_seeds, std::vector<bool>(n, false))};
  if (model.held_out_parameters.size() != n) return out;  // fewer than 2 fitting tests
  std::atomic<std::size_t> done{0};
  const auto runs = map_side_by_side<Outputs>(
      n_seeds * n, run.runs.at_once, run.runs.omp_threads, [&](std::size_t j) {
        const std::size_t s = j / n, k = j % n;
        std::string outcome = seeds.failure[s][k];
        Outputs macro;
        if (outcome.empty()) {
          const std::string path = seeds.path[s][k];
          const auto failure = failure_of([&] {
            const TestSimulator sim = loop_simulator(run, [path](const MeasuredTest&) { return path; });
            macro = sim(model.held_out_parameters[k], *fit[k].test, model.held_out_overrides[k]).macro;
          });
          outcome = failure ? "failed: " + *failure : "cost " + formatted(target_cost(fit[k], macro), "%.2f");
        }
        run.say("[" + std::to_string(++done) + "/" + std::to_string(n_seeds * n) + "] " + model.model +
                " held out on " + fs::path(fit[k].test->file).filename().string() + ", seed " +
                std::to_string(seeds.seed[s]) + ": " + outcome);
        return macro;
      });
  run.dem_runs += int(runs.size());
  for (std::size_t j = 0; j < runs.size(); ++j) {
    out.outputs[j / n][j % n] = runs[j];
    if (!runs[j].empty()) out.cost[j / n][j % n] = target_cost(fit[j % n], runs[j]);
  }
  return out;
}

// Held-out cost summed over the fitting tests, per seed (NaN where a failed run is not charged).
std::vector<double> held_out_totals(const HeldOutRuns& h) {
  std::vector<double> out;
  for (const auto& row : h.cost) out.push_back(std::accumulate(row.begin(), row.end(), 0.0));
  return out;
}

// The outputs of each model at each held-out estimate over the seeds: the DEM's scatter
// between clouds, in target sd units.
NoiseInSdUnits held_out_noise(const std::vector<const HeldOutRuns*>& models,
                              const std::vector<FittingTest>& fit) {
  std::vector<ReplicatesOfTest> sets;
  for (const HeldOutRuns* h : models)
    for (std::size_t k = 0; k < fit.size(); ++k) {
      ReplicatesOfTest r{&fit[k], {}};
      for (const auto& row : h->outputs)
        if (!row[k].empty()) r.runs.push_back(row[k]);
      sets.push_back(r);
    }
  return noise_in_sd_units(sets);
}

// The choice among the confirmed effects (choose_effect), and why none when two are not told apart.
void choose_and_say_why(Confirmation& c, double min_se) {
  std::vector<EffectEvidence> evidence;
  for (const Confirmed& e : c.effects) evidence.push_back({held_out_totals(e.held_out), e.gain, e.confirmed});
  const EffectChoice choice = choose_effect(evidence, min_se);
  c.chosen = choice.chosen;
  c.undistinguished = choice.undistinguished;
  if (choice.chosen || !choice.best) return;
  c.why_none = c.effects[*choice.best].fit.model + " gains most, but not by " + formatted(min_se, "%g") +
               " standard errors over";
  for (const auto& r : c.undistinguished)
    c.why_none += " " + c.effects[r.effect].fit.model + " (lead " + formatted(r.lead_of_best.mean, "%.2f") +
                  " ± " + formatted(r.lead_of_best.se, "%.2f") + ")";
  c.why_none += ": an effect is missing, but which is not distinguished";
}

JointFitSettings joint_settings(const LoopRun& run, const LoopSettings& settings, std::size_t free_base) {
  JointFitSettings js;
  // The points are for a model with the effect's parameter; base_refit gets as many fewer as
  // its surfaces have fewer terms (the same residual degrees of freedom). Default: twice a
  // quadratic's terms, so that leave-one-out Q2 means something (23 points on 21 terms gave
  // Q2 of -4 on the YADE twin).
  const std::size_t d = free_base + 1;
  js.points = settings.joint_points ? settings.joint_points : 2 * surrogate::PolynomialBasis{d, 2}.n_terms();
  js.points_free = d;
  js.seed = run.cal.design.seed;
  js.degree = run.cal.fit.degree;
  for (const auto& t : run.targets.targets) js.properties.push_back(t.property);
  js.inversion_starts = run.cal.inversion_starts;
  js.at_once = run.runs.at_once;
  js.omp_threads = run.runs.omp_threads;
  js.follow_rounds = settings.joint_follow_rounds;
  js.space = run.cal.space;
  js.half_width = settings.joint_half_width;
  try {  // base_refit's points: a message that names the key before any joint fit runs
    points_for_model(js.points, d, free_base, js.degree);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument("--joint-points = " + std::to_string(js.points) + ": " + e.what() +
                                "; give 0 (the default) or at least " +
                                std::to_string(points_needed(d, 1)));
  }
  return js;
}

// Where the confirmation's joint fits start from: the fitting tests, the base box around the
// calibrated estimate, and the settings both models get.
struct JointSetup {
  surrogate::ParameterSpace box;
  JointFitSettings settings;
};

// base_refit: the base model on the fitting tests, every test predicted at its estimate, and
// its held-out runs on every seed's clouds. False (with why_none) when it could not be fitted.
bool refit_base(LoopRun& run, const JointSetup& setup, const TestSimulator& simulate, Confirmation& c) {
  run.say("base_refit: the base model on " + std::to_string(c.tests.size()) + " fitting tests, " +
          std::to_string(points_for_model(setup.settings.points, setup.settings.points_free,
                                          setup.box.free_count(), setup.settings.degree)) +
          " points each (the effects' " + std::to_string(setup.settings.points) +
          ", less their surfaces' extra terms)");
  if (const auto failure = failure_of([&] {
        c.base_refit = joint_fit("base_refit", setup.box, std::nullopt, c.tests, setup.settings, simulate,
                                 [&run](const std::string& text) { run.say(text); }, run.dem_runs);
      })) {
    c.why_none = "the base model's refit failed, so no effect can be credited: " + *failure;
    run.say(c.why_none);
    return false;
  }
  c.base_refit_evs = evaluate_all(run, simulate, c.base_refit->parameters, {});
  return true;
}

// One effect calibrated jointly with the base parameters and judged against base_refit on the
// same held-out runs (same tests, same clouds); nullopt when its fit failed, which is said and
// kept in `c.failed_fits` (the candidate is not ranked).
std::optional<Confirmed> confirm_effect(LoopRun& run, const JointSetup& setup, const EffectCandidate& cand,
                                        const TestSimulator& simulate, Confirmation& c) {
  run.say("confirming " + cand.name + ": calibrated jointly with the base parameters");
  Confirmed e;
  if (const auto failure = failure_of([&] {
        e.fit = joint_fit(cand.name, setup.box, joint_effect(cand), c.tests, setup.settings, simulate,
                          [&run](const std::string& text) { run.say(text); }, run.dem_runs);
      })) {
    c.failed_fits.push_back(cand.name + ": its joint fit failed, so it is not ranked (" + *failure + ")");
    run.say(c.failed_fits.back());
    return std::nullopt;
  }
  e.held_out = held_out_runs(run, e.fit, c.tests, c.seeds);
  return e;
}

// Each effect's held-out gain over base_refit, paired by seed, once every model's failed runs
// are charged (they are charged against each other).
void judge_effects(LoopRun& run, Confirmation& c, double min_se) {
  std::vector<HeldOutRuns*> models = {&c.base_held_out};
  for (Confirmed& e : c.effects) models.push_back(&e.held_out);
  charge_failed_runs(models);
  for (Confirmed& e : c.effects) {
    const PairedDifference gain =
        paired_difference(held_out_totals(c.base_held_out), held_out_totals(e.held_out));
    e.gain = gain.mean, e.se = gain.se;
    e.confirmed = std::isfinite(e.se) && e.gain > min_se * e.se;
    run.say(e.fit.model + ": held-out gain over base_refit " + formatted(e.gain, "%.2f") + " +- " +
            formatted(e.se, "%.2f") + " (sd units squared; " +
            (e.confirmed ? "confirmed)" : "not above the noise)"));
  }
}

json held_out_json(const HeldOutRuns& h, const SeedSamples& seeds) {
  json per_seed = json::array();
  const std::vector<double> totals = held_out_totals(h);
  for (std::size_t s = 0; s < h.cost.size(); ++s) {
    json costs = json::array();
    for (double x : h.cost[s]) costs.push_back(std::isfinite(x) ? json(x) : json(nullptr));
    per_seed.push_back({{"seed", seeds.seed[s]},
                        {"cost_per_test", costs},
                        {"failure_charged", h.charged[s]},
                        {"total", std::isfinite(totals[s]) ? json(totals[s]) : json(nullptr)}});
  }
  return per_seed;
}

// The confirmed effects the best one does not beat: each with its lead over it and se.
json undistinguished_json(const Confirmation& c) {
  json out = json::array();
  if (c.undistinguished.empty()) return out;
  for (const auto& r : c.undistinguished)
    out.push_back({{"effect", c.effects[r.effect].fit.model},
                   {"lead_of_best", r.lead_of_best.mean},
                   {"lead_se", r.lead_of_best.se}});
  return out;
}

}  // namespace

void charge_failed_runs(const std::vector<HeldOutRuns*>& models) {
  if (models.empty()) return;
  for (std::size_t s = 0; s < models[0]->cost.size(); ++s)
    for (std::size_t k = 0; k < models[0]->cost[s].size(); ++k) {
      double worst = 0;
      for (const HeldOutRuns* m : models)
        if (std::isfinite(m->cost[s][k])) worst = std::max(worst, m->cost[s][k]);
      for (HeldOutRuns* m : models)
        if (!std::isfinite(m->cost[s][k])) m->cost[s][k] = worst, m->charged[s][k] = true;
    }
}

void confirm(LoopRun& run, const LoopSettings& settings, const std::vector<TestEvaluation>& before,
             const std::vector<double>& porosity_targets, const TestSamples& samples,
             const std::map<std::string, double>& params_before, const TestSimulator& simulate,
             Confirmation& c) {
  c.tests = fitting_tests(run, before, samples);
  if (c.tests.empty()) {
    c.why_none = "no calibrate or diagnose test ran: nothing to refit on";
    return;
  }
  JointSetup setup{box_around(run.cal.space, params_before, settings.joint_half_width), {}};
  setup.settings = joint_settings(run, settings, setup.box.free_count());
  if (!refit_base(run, setup, simulate, c)) return;
  // The other seeds' samples only once there is a base_refit to credit effects against.
  if (c.tests.size() >= 2)
    c.seeds = seed_samples(run, c.tests, porosity_targets, samples, settings.noise_replicates);
  c.base_held_out = held_out_runs(run, *c.base_refit, c.tests, c.seeds);
  std::vector<const HeldOutRuns*> all_runs = {&c.base_held_out};
  const std::vector<EffectCandidate> candidates =
      settings.candidates.empty()
          ? default_candidates(*run.targets.confinement_kPa, calibration_overlap_ratio(before))
          : settings.candidates;
  if (c.tests.size() >= 2)
    for (const auto& cand : candidates)
      if (auto e = confirm_effect(run, setup, cand, simulate, c)) c.effects.push_back(std::move(*e));
  judge_effects(run, c, settings.confirm_min_se);
  std::stable_sort(c.effects.begin(), c.effects.end(), [](const Confirmed& a, const Confirmed& b) {
    return std::isfinite(a.gain) && (!std::isfinite(b.gain) || a.gain > b.gain);
  });
  for (const auto& e : c.effects) all_runs.push_back(&e.held_out);
  c.noise = held_out_noise(all_runs, c.tests);
  choose_and_say_why(c, settings.confirm_min_se);
  if (c.chosen || !c.undistinguished.empty()) return;
  c.why_none = c.tests.size() < 2 ? "one fitting test: no held-out evidence"
               : c.effects.empty() ? "no candidate's joint fit could be made"
                                   : "no effect's held-out gain over base_refit exceeds " +
                                         formatted(settings.confirm_min_se, "%g") + " standard errors";
}

void evaluate_confirmed(LoopRun& run, const TestSimulator& simulate, Confirmation& c) {
  for (Confirmed& e : c.effects)
    if (e.confirmed) e.every_test = evaluate_all(run, simulate, e.fit.parameters, e.fit.effect_overrides);
}

json ranking_json(const Confirmation& c) {
  json ranking = json::array();
  auto number = [](double x) { return std::isfinite(x) ? json(x) : json(nullptr); };
  for (const auto& e : c.effects)
    ranking.push_back({{"effect", e.fit.model},
                       {"value", e.fit.effect_value ? json(*e.fit.effect_value) : json(nullptr)},
                       {"overrides", e.fit.effect_overrides},
                       {"score", number(e.gain)},
                       {"se", number(e.se)},
                       {"confirmed", e.confirmed}});
  return ranking;
}

json confirmation_json(const Confirmation& c, const LoopSettings& settings) {
  json tests = json::array();
  for (const auto& f : c.tests) {
    json targets = json::object();
    for (const auto& t : f.targets) targets[t.property] = {{"value", t.value}, {"sd", t.standard_deviation}};
    tests.push_back({{"file", f.test->file}, {"confinement_kPa", f.test->confinement_kPa}, {"targets", targets}});
  }
  json base = c.base_refit ? to_json(*c.base_refit) : json(nullptr);
  if (c.base_refit) base["held_out_dem"] = held_out_json(c.base_held_out, c.seeds);
  json effects = json::array();
  for (const auto& e : c.effects) {
    json j = to_json(e.fit);
    j["held_out_dem"] = held_out_json(e.held_out, c.seeds);
    j["held_out_gain"] = std::isfinite(e.gain) ? json(e.gain) : json(nullptr);
    j["held_out_gain_se"] = std::isfinite(e.se) ? json(e.se) : json(nullptr);
    j["confirmed"] = e.confirmed;
    effects.push_back(j);
  }
  return {{"method",
           "base_refit and each candidate effect calibrated on the same fitting tests (calibrate + "
           "diagnose), the same design points and seed; each fitting test left out of the "
           "inversion in turn and run by DEM at that estimate on the clouds of " +
               std::to_string(c.seeds.seed.size()) +
               " seeds; held-out cost: the squared residuals of its targets in sd units, summed "
               "over the fitting tests (a failed run charged the largest cost any model reached "
               "on that test and seed, 0 where none ran: failure_charged); gain: base_refit "
               "minus the effect, paired by seed, mean and standard error over the seeds; "
               "confirmed when the gain exceeds " +
               formatted(settings.confirm_min_se, "%g") + " standard errors"},
          {"fitting_tests", tests},
          {"seeds", c.seeds.seed},
          {"noise_sd_units", c.noise.sd_units},
          {"noise_dof", c.noise.dof},
          {"base_refit", base},
          {"effects", effects},
          {"chosen", c.chosen ? c.effects[*c.chosen].fit.model : "none"},
          {"undistinguished", undistinguished_json(c)},
          {"failed_joint_fits", c.failed_fits},
          {"why_none", c.why_none}};
}

}  // namespace workflows
