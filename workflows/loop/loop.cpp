#include "workflows/loop/loop.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <memory>
#include <numbers>
#include <numeric>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "viz/files.hpp"
#include "viz/plot.hpp"
#include "workflows/calibration/side_by_side.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/io/format.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/io/version.hpp"
#include "workflows/lab/macro_properties.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Relative uncertainty given to each measured target: what one test's curve allows (a repeat
// test on the same sand scatters by about this much).
double target_sd(const std::string& property, double value) {
  if (property == "nu") return 0.03;
  if (property == "phi_peak_deg") return 0.75;
  if (property == "psi_deg") return 1.5;
  return 0.05 * std::abs(value);  // E_MPa, q_peak_kPa, q_residual_kPa
}

double macro_value(const MacroProperties& m, const std::string& property) {
  const json all = to_json(m);  // the one list of macro properties
  if (!all.contains(property))
    throw std::invalid_argument("'" + property + "' is not a macro property of a measured curve");
  return all[property].get<double>();
}

MacroProperties measured_macro(const MeasuredTest& t) {
  MacroOptions o;
  o.confinement_kPa = t.confinement_kPa;
  return extract_macro_properties(t.curve, o);
}

// The errors of one simulated test against its measured curve.
struct TestEvaluation {
  const MeasuredTest* test = nullptr;
  SimulatedTest simulated;
  CurveErrors errors;
  std::map<std::string, double> macro_error;  // relative (E, q) or absolute (deg, nu)
  std::string failure;                        // why the DEM run failed; empty when it ran
  bool ok() const { return failure.empty(); }
  double cost() const {
    return ok() ? errors.nrmse_q * errors.nrmse_q + errors.nrmse_ev * errors.nrmse_ev
                : std::numeric_limits<double>::quiet_NaN();
  }
};

// A test whose DEM run failed: recorded with its reason, its errors not a number.
TestEvaluation failed_test(const MeasuredTest& t, const std::string& why) {
  TestEvaluation e;
  e.test = &t;
  e.failure = why.empty() ? "failed without a reason" : why;
  e.errors.nrmse_q = e.errors.nrmse_ev = std::numeric_limits<double>::quiet_NaN();
  return e;
}

// The measured curve cut to the strain the DEM reaches, so both cover the same range.
dem::Curve measured_up_to(const dem::Curve& c, double max_strain) {
  dem::Curve out;
  for (std::size_t i = 0; i < c.size(); ++i) {
    if (c.axial_strain[i] > max_strain + 1e-12) break;
    out.axial_strain.push_back(c.axial_strain[i]);
    out.volumetric_strain.push_back(c.volumetric_strain[i]);
    out.q_kPa.push_back(c.q_kPa[i]);
    if (!c.sigma1_kPa.empty()) out.sigma1_kPa.push_back(c.sigma1_kPa[i]);
    if (!c.sigma3_kPa.empty()) out.sigma3_kPa.push_back(c.sigma3_kPa[i]);
  }
  return out;
}

TestEvaluation evaluate_test(const MeasuredTest& t, const SimulatedTest& s, double max_strain) {
  TestEvaluation e;
  e.test = &t;
  e.simulated = s;
  e.errors = compare_curves(s.curve, measured_up_to(t.curve, max_strain));
  const MacroProperties m = measured_macro(t);
  // Errors of properties the measured curve resolves only (MacroProperties::unresolved).
  for (const char* p : {"E_MPa", "q_peak_kPa", "q_residual_kPa"})
    if (s.macro.count(p) && !m.unresolved.count(p)) e.macro_error[p] = s.macro.at(p) / macro_value(m, p) - 1;
  for (const char* p : {"nu", "phi_peak_deg", "psi_deg"})
    if (s.macro.count(p) && !m.unresolved.count(p)) e.macro_error[p] = s.macro.at(p) - macro_value(m, p);
  return e;
}

std::string role_use(TestRole role, bool effect_fitted) {
  switch (role) {
    case TestRole::kCalibrate: return "fitted: the base parameters' targets";
    case TestRole::kDiagnose:
      return effect_fitted ? "fitted: chose the effect and its parameter" : "diagnosis";
    case TestRole::kPredict: return "held out: fitted to nothing";
  }
  return "";
}

json evaluations_json(const std::vector<TestEvaluation>& evs, bool effect_fitted) {
  json out = json::array();
  for (const auto& e : evs) {
    json m = json::object();
    for (const auto& [k, v] : e.macro_error) m[k] = v;
    json j = {{"file", e.test->file},
              {"confinement_kPa", e.test->confinement_kPa},
              {"role", std::string(to_string(e.test->role))},
              {"use", role_use(e.test->role, effect_fitted)},
              {"status", e.ok() ? "ok" : "failed"},
              {"nrmse_q", e.errors.nrmse_q},
              {"nrmse_ev", e.errors.nrmse_ev},
              {"axial_strain_range", {e.errors.axial_strain_from, e.errors.axial_strain_to}},
              {"macro_errors", m},
              {"simulated_macro", e.simulated.macro}};
    if (e.test->initial_void_ratio) j["initial_void_ratio"] = *e.test->initial_void_ratio;
    if (!e.ok()) j["reason"] = e.failure;
    out.push_back(j);
  }
  return out;
}

// The mean NRMSE of q before and after over the predict tests that ran on both sides (the same
// tests on both, so a failed run cannot make either side look better); NaN when none did.
struct PredictError {
  double before = std::numeric_limits<double>::quiet_NaN();
  double after = std::numeric_limits<double>::quiet_NaN();
  int tests = 0;  // predict tests that ran on both sides
};
PredictError predict_error(const std::vector<TestEvaluation>& before,
                           const std::vector<TestEvaluation>& after) {
  PredictError out;
  double sum_before = 0, sum_after = 0;
  for (std::size_t i = 0; i < before.size(); ++i) {
    if (before[i].test->role != TestRole::kPredict || !before[i].ok() || !after[i].ok()) continue;
    sum_before += before[i].errors.nrmse_q, sum_after += after[i].errors.nrmse_q, ++out.tests;
  }
  if (out.tests) out.before = sum_before / out.tests, out.after = sum_after / out.tests;
  return out;
}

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

// The overlap ratio that carries the load in the calibrated model at the start of shear of the
// calibrate tests (their mean).
double calibration_overlap_ratio(const std::vector<TestEvaluation>& evs) {
  double sum = 0;
  int n = 0;
  for (const auto& e : evs)
    if (e.test->role == TestRole::kCalibrate && e.ok()) sum += e.simulated.loaded_overlap_ratio, ++n;
  return n ? sum / n : 1e-3;
}

// One candidate's search on the diagnose tests.
struct CandidateScore {
  std::string effect;
  double best_value = 0;
  double explained = 0;  // 1 - held-out cost / base cost
  bool judged = true;    // some value ran on every diagnose test
  bool identifiable = true;
  std::string evidence;
  std::vector<std::vector<double>> cost;  // [value][diagnose test]
  std::vector<std::map<std::string, double>> parameters;  // [value]: the base, recalibrated
  std::map<std::string, double> best_parameters;
};

// How the effect at `value` changes the response at each diagnose test: ln of the E and q_peak
// ratios, and the psi shift in radians. Equal changes at every confinement are what the base
// parameters can also produce (E ~ K^n, strength ~ mu, beta_r, eta_r, all at every p alike).
bool changes_like_base(const std::vector<std::map<std::string, double>>& base,
                       const std::vector<std::map<std::string, double>>& with_effect, double tol,
                       std::string& evidence) {
  std::ostringstream ev;
  bool alike = true;
  for (const char* p : {"E_MPa", "q_peak_kPa", "psi_deg"}) {
    std::vector<double> change;
    for (std::size_t i = 0; i < base.size(); ++i) {
      const double b = base[i].at(p), w = with_effect[i].at(p);
      change.push_back(std::string(p) == "psi_deg" ? (w - b) * std::numbers::pi / 180 : std::log(w / b));
    }
    const auto [lo, hi] = std::minmax_element(change.begin(), change.end());
    const double size = std::max(std::abs(*lo), std::abs(*hi));
    const double spread = *hi - *lo;
    // Changes below 2 % are noise at these sizes: they say nothing either way.
    const bool differs = size > 0.02 && spread > tol * size;
    ev << p << " change " << formatted(*lo, "%+.3f") << ".." << formatted(*hi, "%+.3f") << "; ";
    if (differs) alike = false;
  }
  evidence += ev.str();
  return alike;
}

using Recalibration =
    std::function<std::map<std::string, double>(const std::vector<std::string>& overrides)>;

// Where independent DEM runs of the loop go: how many at once, with how many threads each.
struct RunsSideBySide {
  std::size_t at_once = 1;
  int omp_threads = 1;
};

// Every (value, diagnose test) run of a candidate, side by side: cost [value][test] (infinite
// for a failed run, said) and the macro properties (empty for a failed run).
struct CandidateRuns {
  std::vector<std::vector<double>> cost;
  std::vector<std::vector<std::map<std::string, double>>> macro;
};
CandidateRuns run_candidate_grid(const EffectCandidate& cand, const std::vector<const MeasuredTest*>& diag,
                                 const std::vector<std::map<std::string, double>>& parameters,
                                 const TestSimulator& simulate, double max_strain,
                                 const RunsSideBySide& runs,
                                 const std::function<void(const std::string&)>& say) {
  struct Run {
    double cost = std::numeric_limits<double>::infinity();
    std::map<std::string, double> macro;
    std::string error;
  };
  const std::size_t n_values = cand.values.size(), n_diag = diag.size();
  std::atomic<std::size_t> finished{0};
  const std::vector<Run> done = map_side_by_side<Run>(
      n_values * n_diag, runs.at_once, runs.omp_threads, [&](std::size_t job) {
        const std::size_t v = job / n_diag;
        const MeasuredTest* t = diag[job % n_diag];
        const auto t0 = std::chrono::steady_clock::now();
        Run r;
        try {
          if (parameters[v].empty()) throw std::runtime_error("its recalibration failed");
          const SimulatedTest sim = simulate(parameters[v], *t, cand.overrides(cand.values[v]));
          r.cost = evaluate_test(*t, sim, max_strain).cost();
          r.macro = sim.macro;
        } catch (const std::exception& ex) {
          r.error = ex.what();
        }
        say("[" + std::to_string(++finished) + "/" + std::to_string(n_values * n_diag) + "] " +
            cand.name + " " + cand.parameter + " = " + formatted(cand.values[v]) + " at " +
            formatted(t->confinement_kPa) + " kPa: " + (r.error.empty() ? "cost " + formatted(r.cost, "%.4f") : "failed: " + r.error) +
            " (" + formatted(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), "%.0f") + " s)");
        return r;
      });
  CandidateRuns out;
  for (std::size_t v = 0; v < n_values; ++v) {
    out.cost.emplace_back();
    out.macro.emplace_back();
    for (std::size_t k = 0; k < n_diag; ++k) {
      const Run& r = done[v * n_diag + k];
      out.cost.back().push_back(r.cost);
      out.macro.back().push_back(r.macro);
    }
    say(cand.name + " " + cand.parameter + " = " + formatted(cand.values[v]) + ": diagnose cost " +
        formatted(std::accumulate(out.cost.back().begin(), out.cost.back().end(), 0.0)));
  }
  return out;
}

bool all_finite(const std::vector<double>& v) {
  return std::all_of(v.begin(), v.end(), [](double x) { return std::isfinite(x); });
}

// The value with the least cost summed over the diagnose tests but `left_out` (none: all), among
// the values that ran on every diagnose test; nullopt when none did.
std::optional<std::size_t> best_value_index(const std::vector<std::vector<double>>& cost,
                                            std::optional<std::size_t> left_out) {
  std::optional<std::size_t> best;
  double best_fit = std::numeric_limits<double>::infinity();
  for (std::size_t v = 0; v < cost.size(); ++v) {
    if (!all_finite(cost[v])) continue;
    double fit = 0;
    for (std::size_t k = 0; k < cost[v].size(); ++k)
      if (k != left_out || cost[v].size() == 1) fit += cost[v][k];
    if (!best || fit < best_fit) best_fit = fit, best = v;
  }
  return best;
}

CandidateScore score_candidate(const EffectCandidate& cand, const std::vector<const MeasuredTest*>& diag,
                               const std::vector<TestEvaluation>& base_evs,
                               const Recalibration& recalibrate,
                               const TestSimulator& simulate, double max_strain, double tol,
                               const RunsSideBySide& runs,
                               const std::function<void(const std::string&)>& say) {
  CandidateScore s;
  s.effect = cand.name;
  for (double value : cand.values) {
    std::map<std::string, double> params;
    try {
      params = recalibrate(cand.overrides(value));
    } catch (const std::exception& ex) {
      say(cand.name + " " + cand.parameter + "=" + formatted(value) + ": recalibration failed: " + ex.what());
    }
    s.parameters.push_back(params);
  }
  const CandidateRuns grid = run_candidate_grid(cand, diag, s.parameters, simulate, max_strain, runs, say);
  s.cost = grid.cost;
  const std::size_t n = diag.size();
  std::vector<std::map<std::string, double>> base_macro;
  double base_cost = 0;
  for (const MeasuredTest* t : diag)
    for (const auto& e : base_evs)
      if (e.test == t) base_cost += e.cost(), base_macro.push_back(e.simulated.macro);
  const std::optional<std::size_t> best = best_value_index(s.cost, std::nullopt);
  if (!best) {
    s.judged = false;
    s.identifiable = false;
    s.evidence = "not judged: no value of " + cand.parameter + " ran on every diagnose test";
    return s;
  }
  // Held out: the value chosen on the other diagnose tests, the error on this one.
  double held_out = 0;
  for (std::size_t i = 0; i < n; ++i) held_out += s.cost[*best_value_index(s.cost, i)][i];
  s.explained = base_cost > 0 ? 1 - held_out / base_cost : 0;
  if (!std::isfinite(s.explained)) s.explained = -1;
  s.best_value = cand.values[*best];
  s.best_parameters = s.parameters[*best];
  s.evidence = cand.parameter + " = " + formatted(s.best_value) + " explains " +
               formatted(100 * s.explained, "%.0f") + " % of the diagnose tests' error held out (" +
               (n > 1 ? "leave one test out" : "one diagnose test: in sample") + "); ";
  if (n >= 2) {
    s.identifiable = !changes_like_base(base_macro, grid.macro[*best], tol, s.evidence);
    if (!s.identifiable)
      s.evidence += "the same change at every confinement: not identifiable from these tests "
                    "(a recalibration of the base parameters gives it too)";
  } else {
    s.identifiable = false;
    s.evidence += "one confinement cannot tell it from a recalibration";
  }
  return s;
}

struct Plots {
  std::string dir;
  bool enabled;
  std::vector<std::string> made, problems;
  void xy(const std::string& name, const viz::XYPlot& p) {
    if (!enabled) return;
    std::string error;
    if (viz::write_xy_plot(dir + "/" + name, p, &error)) made.push_back(name);
    else problems.push_back(name + ": " + error);
  }
};

std::vector<double> percent(const std::vector<double>& v) {
  std::vector<double> out(v);
  for (double& x : out) x *= 100;
  return out;
}

void write_report(const std::string& dir, const json& doc, const std::vector<TestEvaluation>& before,
                  const std::vector<TestEvaluation>& after, double max_strain, bool plots_on) {
  const std::string report = dir + "/report";
  ensure_output_dir(report);
  Plots plots{report, plots_on, {}, {}};
  for (std::size_t i = 0; i < before.size(); ++i) {
    const MeasuredTest& t = *before[i].test;
    const dem::Curve m = measured_up_to(t.curve, max_strain);
    const std::string stem = "test_" + formatted(t.confinement_kPa, "%.0f") + "kPa_" + std::string(to_string(t.role));
    const std::string title = fs::path(t.file).filename().string() + ", " +
                              formatted(t.confinement_kPa, "%.0f") + " kPa (" +
                              std::string(to_string(t.role)) + ")";
    viz::XYPlot q{title, "axial strain [%]", "q [kPa]",
                  {{"measured", percent(m.axial_strain), m.q_kPa, viz::SeriesStyle::lines}}};
    viz::XYPlot v{title, "axial strain [%]", "volumetric strain [%] (contraction +)",
                  {{"measured", percent(m.axial_strain), percent(m.volumetric_strain),
                    viz::SeriesStyle::lines}}};
    for (const auto& [name, e] : {std::pair{"before", &before[i]}, std::pair{"after", &after[i]}}) {
      if (!e->ok()) continue;  // a failed run has no curve
      const dem::Curve& c = e->simulated.curve;
      q.series.push_back({name, percent(c.axial_strain), c.q_kPa, viz::SeriesStyle::lines});
      v.series.push_back({name, percent(c.axial_strain), percent(c.volumetric_strain),
                          viz::SeriesStyle::lines});
    }
    plots.xy(stem + "_q.png", q);
    plots.xy(stem + "_ev.png", v);
  }
  // The residual's structure that the diagnosis reads: simulated / measured against confinement,
  // each series over the tests that ran and whose measured curve resolves it.
  std::vector<std::pair<double, std::size_t>> order;
  for (std::size_t i = 0; i < before.size(); ++i)
    if (before[i].ok()) order.push_back({before[i].test->confinement_kPa, i});
  std::sort(order.begin(), order.end());
  auto ratio_series = [&](const char* name, const char* property) {
    viz::Series s{name, {}, {}, viz::SeriesStyle::linespoints};
    for (const auto& [conf, i] : order)
      if (before[i].macro_error.count(property))
        s.x.push_back(conf), s.y.push_back(1 + before[i].macro_error.at(property));
    return s;
  };
  viz::Series nq{"NRMSE of q", {}, {}, viz::SeriesStyle::linespoints};
  for (const auto& [conf, i] : order) nq.x.push_back(conf), nq.y.push_back(before[i].errors.nrmse_q);
  plots.xy("residual_vs_confinement.png",
           {"Base model (before): simulated / measured", "confinement [kPa]", "ratio [-]",
            {ratio_series("E50", "E_MPa"), ratio_series("q_peak", "q_peak_kPa"), nq}, true, false, false});

  std::ostringstream md;
  md << "# demcal loop: " << doc.value("measured_set", std::string()) << "\n\n";
  // A share as a percentage, or "failed" where a run gave none (null in loop.json).
  auto pct = [](const json& j) {
    return j.is_number() && std::isfinite(j.get<double>()) ? formatted(100 * j.get<double>(), "%.1f") + " %"
                                                           : std::string("failed");
  };
  md << "Chosen effect: **" << doc["diagnosis"]["chosen"].get<std::string>() << "**. Mean NRMSE "
     << "of q over the predict tests that ran (" << doc["predict_tests_judged"].get<int>() << "): **"
     << pct(doc["predict_error_before"]) << "** before, **" << pct(doc["predict_error_after"])
     << "** after.\n\n";
  if (!doc["not_judged"].empty()) {
    md << "## What this run could not judge\n\n";
    for (const auto& line : doc["not_judged"]) md << "- " << line.get<std::string>() << "\n";
    md << "\n";
  }
  md << "| test | kPa | role | use | NRMSE q before | after | NRMSE ev before | after |\n"
        "|---|---|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < before.size(); ++i) {
    const auto& b = doc["before"][i];
    const auto& a = doc["after"][i];
    md << "| " << fs::path(b["file"].get<std::string>()).filename().string() << " | "
       << formatted(b["confinement_kPa"].get<double>(), "%.0f") << " | " << b["role"].get<std::string>()
       << " | " << a["use"].get<std::string>() << " | " << pct(b["nrmse_q"]) << " | "
       << pct(a["nrmse_q"]) << " | " << pct(b["nrmse_ev"]) << " | " << pct(a["nrmse_ev"]) << " |\n";
  }
  const json& density = doc["initial_density"];
  md << "\n## Initial densities\n\n" << density["method"].get<std::string>() << ".\n\n"
     << "| test | e0 | I_D | DEM porosity target | reached | preparation friction [deg] |\n"
        "|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < density["samples"].size(); ++i) {
    const json& s = density["samples"][i];
    const json& b = doc["before"][i];
    auto cell = [&](const json& j, const char* key, const char* spec) {
      return j.contains(key) ? formatted(j[key].get<double>(), spec) : std::string("–");
    };
    md << "| " << fs::path(s["file"].get<std::string>()).filename().string() << " | "
       << cell(b, "initial_void_ratio", "%.3f") << " | " << cell(s, "relative_density", "%.3f")
       << " | " << cell(s, "target_porosity", "%.4f") << " | " << cell(s, "porosity", "%.4f")
       << " | " << cell(s, "preparation_mu_deg", "%.2f") << " |\n";
  }
  md << "\n## Diagnosis\n\n| effect | score | identifiable | evidence |\n|---|---|---|---|\n";
  for (const auto& r : doc["diagnosis"]["ranking"])
    md << "| " << r["effect"].get<std::string>() << " | " << formatted(r["score"].get<double>(), "%.3f")
       << " | " << (!r["judged"].get<bool>() ? "not judged" : r["identifiable"].get<bool>() ? "yes" : "no") << " | "
       << r["evidence"].get<std::string>() << " |\n";
  md << "\nScore: the share of the diagnose tests' error (NRMSE² of q and of ε_v) that the effect "
        "removes on a test its parameter was not chosen on (leave one test out).\n";
  if (!plots.made.empty()) {
    md << "\n## Plots\n\n";
    for (const auto& f : plots.made) md << "- [" << f << "](" << f << ")\n";
  }
  for (const auto& pr : plots.problems) md << "\n(plot skipped: " << pr << ")\n";
  viz::write_file_atomically(report + "/summary.md", md.str());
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
    out.targets.push_back({p, v, target_sd(p, v)});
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

TestSimulator dem_test_simulator(const RunConfig& run, SampleOf sample_of) {
  return [run, sample_of](const std::map<std::string, double>& parameters, const MeasuredTest& test,
                          const std::vector<std::string>& overrides) {
    RunConfig c = with_overrides(run, overrides);
    c.sample.load_from = sample_of(test);
    c.triaxial.confinement_kPa = test.confinement_kPa;
    for (const auto& [name, value] : parameters) set_local_parameter(c.material, name, value);
    SimulatedTest s;
    ShearHooks hooks;
    hooks.observer = [&s](const dem::Simulation& sim, const dem::Curve& curve, bool) {
      if (curve.size() == 1) s.loaded_overlap_ratio = dem::loaded_overlap_ratio(sim);
    };
    TriaxialRun tr = run_triaxial(c, hooks, /*quiet=*/true);
    s.macro = point_outputs(tr.result);
    s.curve = std::move(tr.result.curve);
    return s;
  };
}

namespace {

// What the stages of one loop share: the measured set and its targets, the calibration config
// the loop runs, where independent DEM runs go, and the count of DEM runs.
struct LoopRun {
  fs::path dir;
  const LoopHooks& hooks;
  MeasuredSet set;
  TargetSet targets;
  double max_strain = 0;
  CalibrationConfig cal;
  CalibrationHooks calibration_hooks;
  RunsSideBySide runs;
  RunConfig prep;  // how the loop prepares a sample: the calibration's run, on its own cloud
  int dem_runs = 0;
  json completed = json::object();  // what the stages have given so far (loop.json of a failure)
  std::vector<std::string> targets_left_out;  // properties the calibrate curves do not resolve
  json stages = json::array();  // wall time and DEM runs per stage, as loop.json lists them
  std::chrono::steady_clock::time_point lap_start = std::chrono::steady_clock::now();
  int lap_runs = 0;

  LoopRun(const std::string& manifest_path, const CalibrationConfig& config, const fs::path& d,
          const LoopHooks& h)
      : dir(d), hooks(h), set(read_manifest(manifest_path)) {
    targets = targets_from_measured(set, config.fit.properties, &targets_left_out);
    max_strain = config.run.triaxial.max_axial_strain;
    cal = config;
    cal.targets = targets;
    cal.run.triaxial.confinement_kPa = *targets.confinement_kPa;
    cal.predict_confinements_kPa.clear();  // the loop runs every test itself
    // One cloud in a fixed box, as the loop's predictions and diagnoses use: its replicates, a
    // refit baseline and a joint calibration are the loop's own next step (README beside this).
    cal.noise.replicates = 0;
    cal.verification.replicates = 1;
    cal.verification.follow_estimate = false;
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
          prepare_sample(c, report, /*quiet=*/true);
          return report.porosity;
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
    throw std::runtime_error("interrupted: rerun the same command to continue (finished DEM "
                             "points are kept in " + (run.dir / sub).string() + ")");
  run.dem_runs += out.document.value("dem_runs", 0);
  return out.document;
}

// Each test's sample (path, or why it could not be prepared), in the order of the set's tests.
struct TestSamples {
  std::vector<std::string> paths;
  std::vector<std::string> failures;  // "" where prepared
};

// Each test's sample: the calibration's where the density is the calibration's, else the same
// cloud prepared at the test's target porosity (side by side; kept for a rerun). A preparation
// that fails is recorded for its test; the others go on.
TestSamples prepare_test_samples(LoopRun& run, const std::vector<double>& porosity_targets) {
  const std::string calibration_sample = (run.dir / "calibrate-before" / "sample.h5").string();
  TestSamples out{std::vector<std::string>(run.set.tests.size(), calibration_sample),
                  std::vector<std::string>(run.set.tests.size())};
  std::vector<std::string>& sample_paths = out.paths;
  std::vector<std::size_t> to_prepare;
  for (std::size_t i = 0; i < porosity_targets.size(); ++i)
    if (std::abs(porosity_targets[i] - run.cal.run.sample.target_porosity) > 1e-12) {
      sample_paths[i] = (run.dir / "samples" / ("test" + std::to_string(i) + ".h5")).string();
      to_prepare.push_back(i);
    }
  auto prep_at = [&](std::size_t i) {
    RunConfig c = run.prep;
    c.sample.target_porosity = porosity_targets[i];
    return c;
  };
  std::vector<std::size_t> missing;  // a rerun checks and keeps the samples already made
  for (std::size_t i : to_prepare)
    if (fs::exists(sample_paths[i])) ensure_shared_sample(prep_at(i), sample_paths[i], true);
    else missing.push_back(i);
  if (!missing.empty()) {
    ensure_output_dir((run.dir / "samples").string());
    run.say("preparing " + std::to_string(missing.size()) + " samples at the tests' densities");
    // Prepared side by side, saved by this thread only (as every file of the loop).
    using Prepared = std::shared_ptr<dem::Simulation>;
    run_side_by_side<Prepared>(
        missing, run.runs.at_once, run.runs.omp_threads, nullptr,
        [&](std::size_t i) -> Prepared {
          try {
            PreparationReport report;
            return std::make_shared<dem::Simulation>(prepare_sample(prep_at(i), report, true));
          } catch (const std::exception& e) {
            out.failures[i] = std::string("its sample could not be prepared: ") + e.what();
            return nullptr;
          }
        },
        [&](std::size_t i, Prepared sim) {
          if (sim) save_sample(sample_paths[i], *sim, prep_at(i));
        });
  }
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
    json j = {{"file", test.file},
              {"sample", fs::relative(sample_paths[i], run.dir).string()},
              {"porosity", dem::porosity(sim)},
              {"preparation_mu_deg", sim.law().material().mu_deg}};
    if (!porosity_targets.empty()) {
      j["relative_density"] = relative_density(*test.initial_void_ratio, *run.set.e_min, *run.set.e_max);
      j["target_porosity"] = porosity_targets[i];
      // Small clouds' porosity jumps with the friction by more than the tolerance at times.
      j["within_tolerance"] = std::abs(dem::porosity(sim) - porosity_targets[i]) <=
                              run.prep.sample.porosity_tolerance;
      run.say(fs::path(test.file).filename().string() + ": I_D " +
              formatted(j["relative_density"].get<double>(), "%.3f") + ", DEM porosity " +
              formatted(dem::porosity(sim), "%.4f") + " (target " + formatted(porosity_targets[i], "%.4f") + ")");
    }
    samples.push_back(j);
  }
  return samples;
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
    TestEvaluation e;
    try {
      e = evaluate_test(t, simulate(params, t, overrides), run.max_strain);
    } catch (const std::exception& ex) {
      e = failed_test(t, ex.what());
    }
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    run.say("[" + std::to_string(++done) + "/" + std::to_string(n) + "] " +
            fs::path(t.file).filename().string() + " at " + formatted(t.confinement_kPa) + " kPa: " +
            (e.ok() ? "NRMSE q " + formatted(e.errors.nrmse_q, "%.3f") : "failed: " + e.failure) + " (" +
            formatted(wall, "%.0f") + " s)");
    return e;
  });
}

// Each candidate value comes with the base parameters recalibrated for it: the effect's shift
// of the calibrate tests' properties (DEM with minus without, at the base estimate) is taken off
// the targets and the base surrogates are inverted again. One DEM run per value, and the
// candidate is judged as "effect + recalibration", not as the effect on top of parameters that
// already absorbed part of it.
Recalibration shifted_target_recalibration(LoopRun& run, const TestSimulator& simulate,
                                           const std::map<std::string, double>& params_before,
                                           const std::vector<TestEvaluation>& before) {
  auto base_surrogates = std::make_shared<SurrogateSet>(
      load_surrogates((run.dir / "calibrate-before" / "surrogates.json").string()));
  const TestEvaluation* calibrate_eval = nullptr;
  for (const auto& e : before)
    if (e.test->role == TestRole::kCalibrate && e.ok()) calibrate_eval = &e;
  return [&run, simulate, params_before, calibrate_eval,
          base_surrogates](const std::vector<std::string>& overrides) {
    if (!calibrate_eval)
      throw std::runtime_error("every calibrate test's base run failed: nothing to shift the targets by");
    const SimulatedTest with_effect = simulate(params_before, *calibrate_eval->test, overrides);
    ++run.dem_runs;
    std::vector<surrogate::Target> shifted = run.targets.targets;
    for (auto& t : shifted)
      t.value -= with_effect.macro.at(t.property) - calibrate_eval->simulated.macro.at(t.property);
    const InversionReport inv = invert_targets(*base_surrogates, shifted, run.cal.inversion_starts);
    std::map<std::string, double> p = params_before;
    for (std::size_t i = 0; i < inv.space.size(); ++i)
      p[inv.space[i].name] = inv.result.parameters_physical[i];
    return p;
  };
}

struct Diagnosis {
  std::vector<EffectCandidate> candidates;
  std::vector<CandidateScore> scores;  // identifiable first, then by score
  const CandidateScore* chosen = nullptr;
  const EffectCandidate& candidate(const std::string& name) const {
    return *std::find_if(candidates.begin(), candidates.end(),
                         [&](const EffectCandidate& c) { return c.name == name; });
  }
};

// Step 3: every candidate scored on the diagnose tests; the best identifiable one that
// explains enough is chosen.
void diagnose(LoopRun& run, const LoopSettings& settings, const std::vector<TestEvaluation>& before,
              const Recalibration& recalibrate, const TestSimulator& simulate, Diagnosis& d) {
  std::vector<const MeasuredTest*> diag;  // those whose base run ran: the others give no baseline
  for (const auto& e : before)
    if (e.test->role == TestRole::kDiagnose && e.ok()) diag.push_back(e.test);
  d.candidates = settings.candidates.empty()
                     ? default_candidates(*run.targets.confinement_kPa,
                                          calibration_overlap_ratio(before))
                     : settings.candidates;
  const auto say = [&run](const std::string& text) { run.say(text); };
  if (!diag.empty())
    for (const auto& cand : d.candidates) {
      d.scores.push_back(score_candidate(cand, diag, before, recalibrate, simulate, run.max_strain,
                                         settings.identifiability_tol, run.runs, say));
      run.dem_runs += int(cand.values.size() * diag.size());
    }
  std::sort(d.scores.begin(), d.scores.end(), [](const CandidateScore& a, const CandidateScore& b) {
    // Judged and identifiable effects first: the others cannot be told from a recalibration.
    if (a.judged != b.judged) return a.judged;
    if (a.identifiable != b.identifiable) return a.identifiable;
    return a.explained > b.explained;
  });
  for (const auto& s : d.scores)
    if (s.judged && s.identifiable && s.explained >= settings.choose_min_explained) {
      d.chosen = &s;
      break;
    }
  run.say("chosen: " + std::string(d.chosen ? d.chosen->effect : "none"));
}

json ranking_json(const Diagnosis& d) {
  json ranking = json::array();
  for (const auto& s : d.scores)
    ranking.push_back({{"effect", s.effect},
                       {"overrides", d.candidate(s.effect).overrides(s.best_value)},
                       {"score", s.explained},
                       {"judged", s.judged},
                       {"identifiable", s.identifiable},
                       {"value", s.best_value},
                       {"evidence", s.evidence}});
  return ranking;
}

// What loop.json reports, gathered from the stages of run_loop.
struct LoopOutcome {
  const InitialDensity& density;
  const Diagnosis& diagnosis;
  const std::vector<TestEvaluation>& before;
  const std::vector<TestEvaluation>& after;
  const std::map<std::string, double>& params_before;
  const std::map<std::string, double>& params_after;
  const std::vector<std::string>& effect_overrides;
};

// What this run could not judge, in words: failed runs, missing roles, unjudged candidates.
std::vector<std::string> not_judged(const LoopRun& run, const LoopOutcome& o, const PredictError& predict) {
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
    if (!o.after[i].ok())
      out.push_back(where(t) + ": the run with the effect failed (" + o.after[i].failure + ")");
  }
  if (!o.density.document["used"].get<bool>())
    out.push_back("the tests' own densities: " + o.density.document["method"].get<std::string>());
  if (diagnose_set == 0)
    out.push_back("which effect is missing: the set has no diagnose test, so none is chosen");
  else if (diagnose_ran == 0)
    out.push_back("which effect is missing: no diagnose test's base run ran, so none is chosen");
  else if (diagnose_ran == 1)
    out.push_back("whether an effect differs from a recalibration: one diagnose test is one "
                  "confinement, so its score is in sample and no effect is chosen (two are needed)");
  for (const auto& sc : o.diagnosis.scores)
    if (!sc.judged) out.push_back(sc.effect + ": " + sc.evidence);
  if (predict_set == 0)
    out.push_back("the prediction error: the set has no predict test");
  else if (predict.tests == 0)
    out.push_back("the prediction error: no predict test ran both before and after");
  return out;
}

json loop_document(const LoopRun& run, const std::string& manifest_path, const LoopOutcome& o) {
  const CandidateScore* chosen = o.diagnosis.chosen;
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
  doc["after"] = evaluations_json(o.after, chosen != nullptr);
  doc["diagnosis"] = {{"ranking", ranking_json(o.diagnosis)},
                      {"chosen", chosen ? chosen->effect : "none"},
                      {"method", "held-out (leave one diagnose test out) share of NRMSE^2 "
                                 "removed; effects changing E, q_peak and psi alike at every "
                                 "confinement marked not identifiable"}};
  doc["effect_overrides"] = o.effect_overrides;
  doc["parameters_before"] = o.params_before;
  doc["parameters_after"] = o.params_after;
  const PredictError predict = predict_error(o.before, o.after);
  doc["status"] = "ok";
  doc["predict_error_before"] = predict.before;
  doc["predict_error_after"] = predict.after;
  doc["predict_tests_judged"] = predict.tests;
  doc["not_judged"] = not_judged(run, o, predict);
  doc["dem_runs"] = run.dem_runs;
  doc["provenance"] = {{"demcal_version", demcal_version()},
                       {"seed", run.cal.run.sample.seed},
                       {"config", to_json(run.cal.run)}};
  return doc;
}

// loop.json of a loop that could not finish: the reason and what the stages had given.
void write_failure_document(const LoopRun& run, const std::string& manifest_path,
                            const std::string& reason) {
  json doc = {{"format", "demcal.loop"},
              {"version", 1},
              {"status", "failed"},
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
  TestSimulator simulate_before =
      dem_test_simulator(run.cal.run, [&set, samples](const MeasuredTest& t) {
        const auto i = std::size_t(&t - set.tests.data());
        if (i >= samples.paths.size()) throw std::logic_error("loop: a test not of the measured set");
        if (!samples.failures[i].empty()) throw std::runtime_error(samples.failures[i]);
        return samples.paths[i];
      });
  if (hooks.decorate_simulator) simulate_before = hooks.decorate_simulator(simulate_before);
  const std::vector<TestEvaluation> before = evaluate_all(run, simulate_before, params_before, {});
  run.completed["before"] = evaluations_json(before, false);
  run.lap("every test (before)");

  // ---- 3: diagnosis on the diagnose tests ----
  Diagnosis diagnosis;
  diagnose(run, settings, before,
           shifted_target_recalibration(run, simulate_before, params_before, before),
           simulate_before, diagnosis);
  run.lap("diagnosis");
  const CandidateScore* chosen = diagnosis.chosen;

  // ---- 4: the chosen effect added, recalibrated, predicting again ----
  std::vector<TestEvaluation> after = before;
  std::map<std::string, double> params_after = params_before;
  std::vector<std::string> effect_overrides;
  if (chosen) {
    // The base parameters as recalibrated for the chosen value (see `recalibrate`), the effect's
    // parameter as chosen on the diagnose tests; every test is predicted again, the calibrate
    // tests included, so their error says whether the recalibration holds in the DEM.
    effect_overrides = diagnosis.candidate(chosen->effect).overrides(chosen->best_value);
    params_after = chosen->best_parameters;
    after = evaluate_all(run, simulate_before, params_after, effect_overrides);
    run.lap("every test (after)");
  }

  // ---- 5: loop.json and the report ----
  const LoopOutcome outcome{density,       diagnosis,    before,          after,
                            params_before, params_after, effect_overrides};
  json doc = loop_document(run, manifest_path, outcome);
  write_report(run.dir.string(), doc, before, after, run.max_strain, hooks.plots);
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
  ensure_output_dir(dir_text);
  LoopRun run(manifest_path, config, fs::path(dir_text), hooks);
  try {
    return loop_stages(run, manifest_path, settings, t0);
  } catch (const std::exception& e) {
    // Whatever was computed is on disk before the error leaves (its stores and samples too).
    write_failure_document(run, manifest_path, e.what());
    throw;
  }
}

}  // namespace workflows
