#include "workflows/loop/loop.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <memory>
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
#include "workflows/loop/joint_fit.hpp"
#include "workflows/loop/residual.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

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
  MacroProperties measured;                   // of the measured curve
  std::map<std::string, double> macro_error;  // relative (E, q) or absolute (deg, nu)
  std::map<std::string, double> macro_error_sd;  // (simulated - measured) / repeatability sd
  std::string failure;                        // why the DEM run failed; empty when it ran
  bool ok() const { return failure.empty(); }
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

TestEvaluation evaluate_test(const MeasuredTest& t, const SimulatedTest& s, double max_strain,
                             const Repeatability& repeatability) {
  TestEvaluation e;
  e.test = &t;
  e.simulated = s;
  e.errors = compare_curves(s.curve, measured_up_to(t.curve, max_strain));
  e.measured = measured_macro(t);
  // Errors of properties the measured curve resolves only (MacroProperties::unresolved).
  // A stiffness or a strength errs relative to its value; a ratio or an angle in its own unit.
  const std::pair<const char*, bool> properties[] = {
      {"E_MPa", true},   {"nu", false},         {"phi_peak_deg", false},
      {"psi_deg", false}, {"q_peak_kPa", true}, {"q_residual_kPa", true}};
  for (const auto& [p, relative] : properties) {
    if (!s.macro.count(p) || e.measured.unresolved.count(p)) continue;
    const double measured = macro_value(e.measured, p), simulated = s.macro.at(p);
    e.macro_error[p] = relative ? simulated / measured - 1 : simulated - measured;
    e.macro_error_sd[p] = error_in_sd_units(repeatability, p, simulated, measured);
  }
  return e;
}

// What a test was used for by a model: `refit` for base_refit and after (calibrated on the
// calibrate and diagnose tests together).
std::string role_use(TestRole role, bool refit) {
  switch (role) {
    case TestRole::kCalibrate: return "fitted: the base parameters' targets";
    case TestRole::kDiagnose:
      return refit ? "fitted: the joint calibration's targets" : "diagnosis: not fitted by this model";
    case TestRole::kPredict: return "held out: fitted to nothing";
  }
  return "";
}

json evaluations_json(const std::vector<TestEvaluation>& evs, bool refit) {
  json out = json::array();
  for (const auto& e : evs) {
    json m = json::object(), m_sd = json::object();
    for (const auto& [k, v] : e.macro_error) m[k] = v;
    for (const auto& [k, v] : e.macro_error_sd) m_sd[k] = v;
    json j = {{"file", e.test->file},
              {"confinement_kPa", e.test->confinement_kPa},
              {"role", std::string(to_string(e.test->role))},
              {"use", role_use(e.test->role, refit)},
              {"status", e.ok() ? "ok" : "failed"},
              {"nrmse_q", e.errors.nrmse_q},
              {"nrmse_ev", e.errors.nrmse_ev},
              {"axial_strain_range", {e.errors.axial_strain_from, e.errors.axial_strain_to}},
              {"macro_errors", m},
              {"macro_errors_sd_units", m_sd},
              {"simulated_macro", e.simulated.macro}};
    if (e.test->initial_void_ratio) j["initial_void_ratio"] = *e.test->initial_void_ratio;
    if (!e.ok()) j["reason"] = e.failure;
    out.push_back(j);
  }
  return out;
}

// A model's evaluations, named as loop.json names them.
struct NamedModel {
  const char* name;
  const std::vector<TestEvaluation>* evaluations;
};

// Each trend feature (residual.hpp), measured and per model, over the same tests: those every
// model ran and whose measured curve resolves the property.
json trends_json(const std::vector<NamedModel>& models) {
  json out = json::array();
  const std::vector<TestEvaluation>& first = *models.front().evaluations;
  for (const TrendFeature& f : kTrendFeatures) {
    std::vector<std::size_t> tests;
    for (std::size_t i = 0; i < first.size(); ++i)
      if (std::all_of(models.begin(), models.end(), [&](const NamedModel& m) {
            return (*m.evaluations)[i].macro_error.count(f.property) > 0;
          }))
        tests.push_back(i);
    std::vector<double> confinement, measured;
    for (std::size_t i : tests)
      confinement.push_back(first[i].test->confinement_kPa),
          measured.push_back(macro_value(first[i].measured, f.property));
    auto value = [](const std::optional<double>& v) { return v ? json(*v) : json(nullptr); };
    json j = {{"feature", f.name}, {"property", f.property}, {"unit", f.unit},
              {"confinements_kPa", confinement}, {"measured", value(trend_slope(confinement, measured, f.log_value))}};
    for (const NamedModel& m : models) {
      std::vector<double> simulated;
      for (std::size_t i : tests) simulated.push_back((*m.evaluations)[i].simulated.macro.at(f.property));
      j[m.name] = value(trend_slope(confinement, simulated, f.log_value));
    }
    out.push_back(j);
  }
  return out;
}

// The mean NRMSE of q of each model (before, base_refit, after) over the predict tests that ran
// for every model (the same tests for all, so a failed run cannot make one look better); NaN
// when none did.
struct PredictError {
  std::vector<double> mean;  // per model, in the order given
  int tests = 0;             // predict tests that ran for every model
};
PredictError predict_error(const std::vector<const std::vector<TestEvaluation>*>& models) {
  PredictError out{std::vector<double>(models.size(), 0.0), 0};
  for (std::size_t i = 0; i < models[0]->size(); ++i) {
    if ((*models[0])[i].test->role != TestRole::kPredict) continue;
    if (!std::all_of(models.begin(), models.end(), [i](auto* m) { return (*m)[i].ok(); })) continue;
    for (std::size_t k = 0; k < models.size(); ++k) out.mean[k] += (*models[k])[i].errors.nrmse_q;
    ++out.tests;
  }
  for (double& m : out.mean) m = out.tests ? m / out.tests : std::numeric_limits<double>::quiet_NaN();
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

// Where independent DEM runs of the loop go: how many at once, with how many threads each.
struct RunsSideBySide {
  std::size_t at_once = 1;
  int omp_threads = 1;
};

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

// A number of loop.json, or "–" where it is null.
std::string cell(const json& j, const char* spec) {
  return j.is_number() ? formatted(j.get<double>(), spec) : std::string("–");
}

// The confirmation's table: each model's held-out cost (DEM, per seed), the gain over
// base_refit with its standard error, the surrogates' degree.
std::string confirmation_markdown(const json& c) {
  std::ostringstream md;
  md << "\n## Confirmation: joint calibrations on the same tests\n\n" << c["method"].get<std::string>()
     << ".\n\n";
  if (c["base_refit"].is_null()) return md.str() + "No base_refit: " + c["why_none"].get<std::string>() + "\n";
  md << "| model | surrogate degree | points | held-out cost per seed (sd units²) | gain over base_refit ± se | confirmed |\n"
        "|---|---|---|---|---|---|\n";
  auto row = [&md](const json& f, const std::string& gain, const std::string& confirmed) {
    std::string totals;
    for (const auto& s : f["held_out_dem"]) totals += (totals.empty() ? "" : ", ") + cell(s["total"], "%.2f");
    md << "| " << f["model"].get<std::string>() << " | " << f["surrogate_degree"].get<int>() << " | "
       << f["points"].get<std::size_t>() << " | " << totals << " | " << gain << " | " << confirmed << " |\n";
  };
  row(c["base_refit"], "–", "–");
  for (const auto& e : c["effects"])
    row(e, cell(e["held_out_gain"], "%.2f") + " ± " + cell(e["held_out_gain_se"], "%.2f"),
        e["confirmed"].get<bool>() ? "yes" : "no");
  if (!c["why_none"].get<std::string>().empty()) md << "\nNone chosen: " << c["why_none"].get<std::string>() << ".\n";
  return md.str();
}

std::vector<double> percent(const std::vector<double>& v) {
  std::vector<double> out(v);
  for (double& x : out) x *= 100;
  return out;
}

// The residual in the units the choice is made in: each model's macro errors over the lab's
// repeatability sd against confinement, one series per property, over the tests that ran.
void residual_plots(Plots& plots, const std::vector<NamedModel>& models) {
  for (const NamedModel& m : models) {
    std::vector<std::pair<double, std::size_t>> order;
    for (std::size_t i = 0; i < m.evaluations->size(); ++i)
      if ((*m.evaluations)[i].ok()) order.push_back({(*m.evaluations)[i].test->confinement_kPa, i});
    std::sort(order.begin(), order.end());
    viz::XYPlot plot{std::string("Macro errors of ") + m.name + " in repeatability sds",
                     "confinement [kPa]", "(simulated - measured) / sd [-]", {}, true, false, false};
    for (const char* property : {"E_MPa", "phi_peak_deg", "psi_deg", "q_residual_kPa"}) {
      viz::Series s{property, {}, {}, viz::SeriesStyle::linespoints};
      for (const auto& [conf, i] : order)
        if ((*m.evaluations)[i].macro_error_sd.count(property))
          s.x.push_back(conf), s.y.push_back((*m.evaluations)[i].macro_error_sd.at(property));
      if (!s.x.empty()) plot.series.push_back(s);
    }
    plots.xy(std::string("residual_") + m.name + ".png", plot);
  }
}

// Per test, each model's macro errors in repeatability sds; then the trends with confinement.
std::string residual_markdown(const json& doc) {
  std::ostringstream md;
  const json& rep = doc["repeatability"];
  md << "\n## Macro errors in repeatability sds\n\n(simulated - measured) / sd, sd from the "
        "manifest's [repeatability]: E50 " << cell(rep["E_relative"], "%.3g") << " and q_residual "
     << cell(rep["q_residual_relative"], "%.3g") << " of the measured value, phi_peak "
     << cell(rep["phi_peak_deg"], "%.3g") << " deg, psi " << cell(rep["psi_deg"], "%.3g")
     << " deg. Each cell: before / base_refit / after.\n\n"
        "| test | kPa | role | E50 | nu | phi_peak | psi | q_residual |\n|---|---|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < doc["before"].size(); ++i) {
    const json& b = doc["before"][i];
    md << "| " << fs::path(b["file"].get<std::string>()).filename().string() << " | "
       << formatted(b["confinement_kPa"].get<double>(), "%.0f") << " | " << b["role"].get<std::string>();
    for (const char* p : {"E_MPa", "nu", "phi_peak_deg", "psi_deg", "q_residual_kPa"}) {
      const char* separator = " | ";
      for (const char* model : {"before", "base_refit", "after"}) {
        const json& errors = doc[model][i]["macro_errors_sd_units"];
        md << separator << (errors.contains(p) ? cell(errors[p], "%+.1f") : std::string("–"));
        separator = " / ";
      }
    }
    md << " |\n";
  }
  md << "\n## Trends with confinement\n\nLeast-squares slopes against log10(sigma3) over the tests "
        "every model ran: the exponent of E50 ~ sigma3^n, and the angles' change per decade.\n\n"
        "| feature | tests [kPa] | measured | before | base_refit | after |\n|---|---|---|---|---|---|\n";
  for (const json& t : doc["trends"]) {
    std::string tests;
    for (const auto& c : t["confinements_kPa"]) tests += (tests.empty() ? "" : ", ") + formatted(c.get<double>(), "%.0f");
    md << "| " << t["feature"].get<std::string>() << " | " << tests << " | " << cell(t["measured"], "%.3f")
       << " | " << cell(t["before"], "%.3f") << " | " << cell(t["base_refit"], "%.3f") << " | "
       << cell(t["after"], "%.3f") << " |\n";
  }
  return md.str();
}

void write_report(const std::string& dir, const json& doc, const std::vector<TestEvaluation>& before,
                  const std::vector<TestEvaluation>& base_refit,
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
    for (const auto& [name, e] : {std::pair{"before", &before[i]}, std::pair{"base_refit", &base_refit[i]},
                                  std::pair{"after", &after[i]}}) {
      if (!e->ok()) continue;  // a failed run has no curve
      const dem::Curve& c = e->simulated.curve;
      q.series.push_back({name, percent(c.axial_strain), c.q_kPa, viz::SeriesStyle::lines});
      v.series.push_back({name, percent(c.axial_strain), percent(c.volumetric_strain),
                          viz::SeriesStyle::lines});
    }
    plots.xy(stem + "_q.png", q);
    plots.xy(stem + "_ev.png", v);
  }
  residual_plots(plots, {{"before", &before}, {"base_refit", &base_refit}, {"after", &after}});

  std::ostringstream md;
  md << "# demcal loop: " << doc.value("measured_set", std::string()) << "\n\n";
  // A share as a percentage, or "failed" where a run gave none (null in loop.json).
  auto pct = [](const json& j) {
    return j.is_number() && std::isfinite(j.get<double>()) ? formatted(100 * j.get<double>(), "%.1f") + " %"
                                                           : std::string("failed");
  };
  md << "Chosen effect: **" << doc["diagnosis"]["chosen"].get<std::string>() << "**. Mean NRMSE "
     << "of q over the predict tests that ran (" << doc["predict_tests_judged"].get<int>() << "): **"
     << pct(doc["predict_error_before"]) << "** before, **" << pct(doc["predict_error_base_refit"])
     << "** with the base model refitted on the same tests as the effect, **"
     << pct(doc["predict_error_after"]) << "** after.\n\n";
  if (!doc["not_judged"].empty()) {
    md << "## What this run could not judge\n\n";
    for (const auto& line : doc["not_judged"]) md << "- " << line.get<std::string>() << "\n";
    md << "\n";
  }
  md << "| test | kPa | role | use | NRMSE q before | base_refit | after | NRMSE ev before | "
        "base_refit | after |\n|---|---|---|---|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < before.size(); ++i) {
    const auto& b = doc["before"][i];
    const auto& r = doc["base_refit"][i];
    const auto& a = doc["after"][i];
    md << "| " << fs::path(b["file"].get<std::string>()).filename().string() << " | "
       << formatted(b["confinement_kPa"].get<double>(), "%.0f") << " | " << b["role"].get<std::string>()
       << " | " << a["use"].get<std::string>() << " | " << pct(b["nrmse_q"]) << " | "
       << pct(r["nrmse_q"]) << " | " << pct(a["nrmse_q"]) << " | " << pct(b["nrmse_ev"]) << " | "
       << pct(r["nrmse_ev"]) << " | " << pct(a["nrmse_ev"]) << " |\n";
  }
  const json& density = doc["initial_density"];
  md << "\n## Initial densities\n\n" << density["method"].get<std::string>() << ".\n\n"
     << "| test | e0 | I_D | DEM porosity target | reached | preparation friction [deg] |\n"
        "|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < density["samples"].size(); ++i) {
    const json& s = density["samples"][i];
    const json& b = doc["before"][i];
    auto field = [&](const json& j, const char* key, const char* spec) {
      return j.contains(key) ? formatted(j[key].get<double>(), spec) : std::string("–");
    };
    md << "| " << fs::path(s["file"].get<std::string>()).filename().string() << " | "
       << field(b, "initial_void_ratio", "%.3f") << " | " << field(s, "relative_density", "%.3f")
       << " | " << field(s, "target_porosity", "%.4f") << " | " << field(s, "porosity", "%.4f")
       << " | " << field(s, "preparation_mu_deg", "%.2f") << " |\n";
  }
  md << residual_markdown(doc);
  md << confirmation_markdown(doc["confirmation"]);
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

// The loop's DEM simulator of a test on the sample `sample_of` gives, as the tests' hook
// decorates it.
TestSimulator loop_simulator(const LoopRun& run, SampleOf sample_of) {
  TestSimulator sim = dem_test_simulator(run.cal.run, std::move(sample_of));
  return run.hooks.decorate_simulator ? run.hooks.decorate_simulator(sim) : sim;
}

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

// Samples of the loop's cloud(s), prepared side by side where missing (kept for a rerun; an
// existing file is checked against its config): `failures[j]` says why job j's could not be
// prepared, "" where it was.
struct SampleJob {
  std::string path;
  RunConfig config;
};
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
          return std::make_shared<dem::Simulation>(prepare_sample(jobs[j].config, report, true));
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

// The preparation of test i on the cloud of the loop's seed + `seed_offset`: compacted at the
// calibration's confinement (where the density map's ends are measured), to the test's target
// porosity where densities map, else to the calibration's; run_triaxial then ramps it to the
// test's confinement.
RunConfig test_preparation(const LoopRun& run, const std::vector<double>& porosity_targets,
                           std::size_t i, std::uint64_t seed_offset) {
  RunConfig c = run.prep;
  c.sample.seed += seed_offset;
  if (i < porosity_targets.size()) c.sample.target_porosity = porosity_targets[i];
  else c.sample.target_porosity = run.cal.run.sample.target_porosity;
  return c;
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
      e = evaluate_test(t, simulate(params, t, overrides), run.max_strain, run.set.repeatability);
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

// ---- confirmation: base_refit and every candidate effect, calibrated jointly ----

// The calibrate and diagnose tests whose base run ran, with the calibration's target properties
// their curves resolve (sds: the manifest's repeatability).
std::vector<FittingTest> fitting_tests(const LoopRun& run, const std::vector<TestEvaluation>& before) {
  std::vector<FittingTest> out;
  for (const auto& e : before) {
    if (e.test->role == TestRole::kPredict || !e.ok()) continue;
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

// The fitting tests' samples on the clouds of the loop's seed + s, s = 0..R-1: s = 0 is the
// loop's own, the others are prepared at each test's density. [s][k]: the path, or why not.
struct SeedSamples {
  std::vector<std::uint64_t> seed;
  std::vector<std::vector<std::string>> path, failure;
};
SeedSamples seed_samples(LoopRun& run, const std::vector<FittingTest>& fit,
                         const std::vector<double>& porosity_targets, const TestSamples& own,
                         std::size_t replicates) {
  SeedSamples out;
  std::vector<SampleJob> jobs;
  for (std::uint64_t s = 0; s < std::max<std::size_t>(replicates, 1); ++s) {
    out.seed.push_back(run.prep.sample.seed + s);
    out.path.emplace_back(), out.failure.emplace_back();
    for (const auto& f : fit) {
      const std::size_t i = std::size_t(f.test - run.set.tests.data());
      if (s == 0) {
        out.path[0].push_back(own.paths[i]), out.failure[0].push_back(own.failures[i]);
        continue;
      }
      const RunConfig c = test_preparation(run, porosity_targets, i, s);
      out.path[s].push_back((run.dir / "samples" / ("seed" + std::to_string(c.sample.seed)) /
                             ("test" + std::to_string(i) + ".h5")).string());
      jobs.push_back({out.path[s].back(), c});
    }
  }
  const std::vector<std::string> failures = prepare_samples(run, jobs);
  for (std::size_t j = 0; j < jobs.size(); ++j) out.failure[1 + j / fit.size()].push_back(failures[j]);
  return out;
}

// One model run by DEM at each fitting test's held-out estimate, on the cloud of every seed:
// cost[s][k] (target_cost; NaN for a failed run) and the outputs (empty for a failed run).
struct HeldOutRuns {
  std::vector<std::vector<double>> cost;
  std::vector<std::vector<std::map<std::string, double>>> outputs;
};
HeldOutRuns held_out_runs(LoopRun& run, const JointFit& model, const std::vector<FittingTest>& fit,
                          const SeedSamples& seeds) {
  using Outputs = std::map<std::string, double>;
  const std::size_t n_seeds = seeds.seed.size(), n = fit.size();
  HeldOutRuns out{std::vector<std::vector<double>>(n_seeds, std::vector<double>(n, std::nan(""))),
                  std::vector<std::vector<Outputs>>(n_seeds, std::vector<Outputs>(n))};
  if (model.held_out_parameters.size() != n) return out;  // fewer than 2 fitting tests
  std::atomic<std::size_t> done{0};
  const auto runs = map_side_by_side<Outputs>(
      n_seeds * n, run.runs.at_once, run.runs.omp_threads, [&](std::size_t j) {
        const std::size_t s = j / n, k = j % n;
        std::string outcome = seeds.failure[s][k];
        Outputs macro;
        if (outcome.empty()) try {
            const std::string path = seeds.path[s][k];
            const TestSimulator sim = loop_simulator(run, [path](const MeasuredTest&) { return path; });
            macro = sim(model.held_out_parameters[k], *fit[k].test, model.held_out_overrides[k]).macro;
            outcome = "cost " + formatted(target_cost(fit[k], macro), "%.2f");
          } catch (const std::exception& e) {
            outcome = std::string("failed: ") + e.what();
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

// Held-out cost summed over the fitting tests, per seed (NaN where a test's run failed).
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

// One effect's joint fit against base_refit: its held-out gain and that gain's standard error.
struct Confirmed {
  JointFit fit;
  HeldOutRuns held_out;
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
};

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
  const std::size_t d = free_base + 1;  // the effect's parameter too: both models get this many
  js.points = settings.joint_points ? settings.joint_points : (d + 1) * (d + 2) / 2 + 2;
  js.seed = run.cal.design.seed;
  js.degree = run.cal.fit.degree;
  for (const auto& t : run.targets.targets) js.properties.push_back(t.property);
  js.inversion_starts = run.cal.inversion_starts;
  js.at_once = run.runs.at_once;
  js.omp_threads = run.runs.omp_threads;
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
          std::to_string(setup.settings.points) + " points each");
  try {
    c.base_refit = joint_fit("base_refit", setup.box, std::nullopt, c.tests, setup.settings, simulate,
                             [&run](const std::string& text) { run.say(text); }, run.dem_runs);
  } catch (const std::exception& e) {
    c.why_none = std::string("the base model's refit failed, so no effect can be credited: ") + e.what();
    run.say(c.why_none);
    return false;
  }
  c.base_refit_evs = evaluate_all(run, simulate, c.base_refit->parameters, {});
  return true;
}

// One effect calibrated jointly with the base parameters and judged against base_refit on the
// same held-out runs (same tests, same clouds); nullopt when its fit failed.
std::optional<Confirmed> confirm_effect(LoopRun& run, const JointSetup& setup, const EffectCandidate& cand,
                                        const TestSimulator& simulate, const Confirmation& c,
                                        double min_se) {
  run.say("confirming " + cand.name + ": calibrated jointly with the base parameters");
  Confirmed e;
  try {
    e.fit = joint_fit(cand.name, setup.box, joint_effect(cand), c.tests, setup.settings, simulate,
                      [&run](const std::string& text) { run.say(text); }, run.dem_runs);
  } catch (const std::exception& ex) {
    run.say(cand.name + ": its joint fit failed: " + ex.what());
    return std::nullopt;
  }
  e.held_out = held_out_runs(run, e.fit, c.tests, c.seeds);
  const PairedDifference gain =
      paired_difference(held_out_totals(c.base_held_out), held_out_totals(e.held_out));
  e.gain = gain.mean, e.se = gain.se;
  e.confirmed = std::isfinite(e.se) && e.gain > min_se * e.se;
  run.say(cand.name + ": held-out gain over base_refit " + formatted(e.gain, "%.2f") + " +- " +
          formatted(e.se, "%.2f") + " (sd units squared; " +
          (e.confirmed ? "confirmed)" : "not above the noise)"));
  return e;
}

// Step 3: base_refit and every candidate effect calibrated jointly on the calibrate and
// diagnose tests; the effect with the largest held-out gain above `confirm_min_se` standard
// errors is chosen.
void confirm(LoopRun& run, const LoopSettings& settings, const std::vector<TestEvaluation>& before,
             const std::vector<double>& porosity_targets, const TestSamples& samples,
             const std::map<std::string, double>& params_before, const TestSimulator& simulate,
             Confirmation& c) {
  c.tests = fitting_tests(run, before);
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
      if (auto e = confirm_effect(run, setup, cand, simulate, c, settings.confirm_min_se))
        c.effects.push_back(std::move(*e));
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

json held_out_json(const HeldOutRuns& h, const SeedSamples& seeds) {
  json per_seed = json::array();
  const std::vector<double> totals = held_out_totals(h);
  for (std::size_t s = 0; s < h.cost.size(); ++s) {
    json costs = json::array();
    for (double x : h.cost[s]) costs.push_back(std::isfinite(x) ? json(x) : json(nullptr));
    per_seed.push_back({{"seed", seeds.seed[s]},
                        {"cost_per_test", costs},
                        {"total", std::isfinite(totals[s]) ? json(totals[s]) : json(nullptr)}});
  }
  return per_seed;
}

// The candidates by held-out gain over base_refit, each with its standard error.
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
               "over the fitting tests; gain: base_refit minus the effect, paired by seed, mean "
               "and standard error over the seeds; confirmed when the gain exceeds " +
               formatted(settings.confirm_min_se, "%g") + " standard errors"},
          {"fitting_tests", tests},
          {"seeds", c.seeds.seed},
          {"noise_sd_units", c.noise.sd_units},
          {"noise_dof", c.noise.dof},
          {"base_refit", base},
          {"effects", effects},
          {"chosen", c.chosen ? c.effects[*c.chosen].fit.model : "none"},
          {"undistinguished", undistinguished_json(c)},
          {"why_none", c.why_none}};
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
    if (!o.base_refit[i].ok())
      out.push_back(where(t) + ": the refitted base model's run failed (" + o.base_refit[i].failure + ")");
    if (o.confirmation.chosen && !o.after[i].ok())
      out.push_back(where(t) + ": the run with the effect failed (" + o.after[i].failure + ")");
  }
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
  else if (predict.tests == 0)
    out.push_back("the prediction error: no predict test ran before, refitted and after");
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
  doc["repeatability"] = {{"E_relative", run.set.repeatability.E_relative},
                          {"q_peak_relative", run.set.repeatability.q_peak_relative},
                          {"q_residual_relative", run.set.repeatability.q_residual_relative},
                          {"nu", run.set.repeatability.nu},
                          {"phi_peak_deg", run.set.repeatability.phi_peak_deg},
                          {"psi_deg", run.set.repeatability.psi_deg}};
  doc["trends"] = trends_json({{"before", &o.before}, {"base_refit", &o.base_refit}, {"after", &o.after}});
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
  const PredictError predict = predict_error({&o.before, &o.base_refit, &o.after});
  doc["status"] = "ok";
  doc["predict_error_before"] = predict.mean[0];
  doc["predict_error_base_refit"] = predict.mean[1];
  doc["predict_error_after"] = predict.mean[2];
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
  const TestSimulator simulate_before = loop_simulator(run, [&set, samples](const MeasuredTest& t) {
    const auto i = std::size_t(&t - set.tests.data());
    if (i >= samples.paths.size()) throw std::logic_error("loop: a test not of the measured set");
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

  // ---- 4: the chosen effect's joint estimate predicting every test ----
  std::vector<TestEvaluation> after = base_refit;
  std::map<std::string, double> params_after =
      confirmation.base_refit ? confirmation.base_refit->parameters : params_before;
  std::vector<std::string> effect_overrides;
  if (confirmation.chosen) {
    const JointFit& fit = confirmation.effects[*confirmation.chosen].fit;
    effect_overrides = fit.effect_overrides;
    params_after = fit.parameters;
    after = evaluate_all(run, simulate_before, params_after, effect_overrides);
    run.lap("every test (after)");
  }

  // ---- 5: loop.json and the report ----
  const LoopOutcome outcome{density,       confirmation, before,           base_refit, after,
                            params_before, params_after, effect_overrides, settings};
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
