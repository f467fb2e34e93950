#include "workflows/loop/evaluation.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <optional>

#include "workflows/io/format.hpp"
#include "workflows/loop/residual.hpp"

namespace workflows {

using nlohmann::json;

namespace {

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

// The feature's slope of `m`'s simulated values over `tests`; empty where one did not resolve.
std::optional<double> simulated_trend(const TrendFeature& f, const NamedModel& m,
                                      const std::vector<std::size_t>& tests,
                                      const std::vector<double>& confinement) {
  std::vector<double> simulated;
  for (std::size_t i : tests) {
    const TestEvaluation& e = (*m.evaluations)[i];
    if (!e.macro_error.count(f.property)) return std::nullopt;
    simulated.push_back(e.simulated.macro.at(f.property));
  }
  return trend_slope(confinement, simulated, f.log_value);
}

// Test i's NRMSE of q per model, as PredictError says; nullopt when it is not judged. A test
// judged on part of its range adds its line to `partial`.
std::optional<std::vector<double>> predict_errors(const std::vector<NamedModel>& models,
                                                  std::size_t i,
                                                  std::vector<std::string>& partial) {
  std::vector<double> out;
  auto ran = [i](const NamedModel& m) { return (*m.evaluations)[i].ok(); };
  if (std::all_of(models.begin(), models.end(), ran)) {
    for (const NamedModel& m : models) out.push_back((*m.evaluations)[i].errors.nrmse_q);
    return out;
  }
  const TestEvaluation& first = (*models[0].evaluations)[i];
  double common = std::numeric_limits<double>::infinity();
  std::string stopped;
  for (const NamedModel& m : models) {
    const dem::Curve& c = (*m.evaluations)[i].simulated.curve;
    if (c.size() < 2) return std::nullopt;  // failed before its shear: nothing to compare
    common = std::min(common, c.axial_strain.back());
    if (!ran(m)) stopped += (stopped.empty() ? "" : ", ") + m.name;
  }
  if (!(first.measured.q_peak_kPa > 0 && common > first.measured.axial_strain_at_peak))
    return std::nullopt;
  const dem::Curve measured = curve_up_to(first.test->curve, common);
  for (const NamedModel& m : models)
    out.push_back(
        compare_curves(curve_up_to((*m.evaluations)[i].simulated.curve, common), measured).nrmse_q);
  partial.push_back(std::filesystem::path(first.test->file).filename().string() + " (" +
                    formatted(first.test->confinement_kPa) +
                    " kPa): every model compared up to axial strain " + formatted(common, "%.4f") +
                    ", where the shear of " + stopped + " stopped (the measured peak is at " +
                    formatted(first.measured.axial_strain_at_peak, "%.4f") + ")");
  return out;
}

}  // namespace

MacroProperties measured_macro(const MeasuredTest& t) {
  MacroOptions o;
  o.confinement_kPa = t.confinement_kPa;
  return extract_macro_properties(t.curve, o);
}

json to_json(const Repeatability& r) {
  json j = json::object();
  for (const RepeatabilityKey& k : kRepeatabilityKeys) j[k.key] = r.*k.sd;
  return j;
}

TestEvaluation failed_test(const MeasuredTest& t, const std::string& why, dem::Curve so_far) {
  TestEvaluation e;
  e.test = &t;
  e.failure = why.empty() ? "failed without a reason" : why;
  e.simulated.curve = std::move(so_far);
  e.errors.nrmse_q = e.errors.nrmse_ev = std::numeric_limits<double>::quiet_NaN();
  try {
    e.measured = measured_macro(t);
  } catch (const std::exception& x) {
    for (const RepeatabilityKey& k : kRepeatabilityKeys)
      e.measured.unresolved[k.property] = std::string("the measured curve: ") + x.what();
  }
  return e;
}

dem::Curve curve_up_to(const dem::Curve& c, double max_strain) {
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
  e.errors = compare_curves(s.curve, curve_up_to(t.curve, max_strain));
  e.measured = measured_macro(t);
  // Errors of properties the measured curve resolves only (MacroProperties::unresolved), each
  // relative or in its own unit as its repeatability is (kRepeatabilityKeys).
  for (const RepeatabilityKey& k : kRepeatabilityKeys) {
    const std::string p = k.property;
    if (!s.macro.count(p) || e.measured.unresolved.count(p)) continue;
    const double measured = macro_value(e.measured, p), simulated = s.macro.at(p);
    e.macro_error[p] = k.relative ? simulated / measured - 1 : simulated - measured;
    e.macro_error_sd[p] = error_in_sd_units(repeatability, p, simulated, measured);
  }
  return e;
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
    if (!e.ok() && e.simulated.curve.size() > 1)
      j["shear_stopped_at_axial_strain"] = e.simulated.curve.axial_strain.back();
    out.push_back(j);
  }
  return out;
}

json trends_json(const TrendInputs& in) {
  json out = json::array();
  const std::vector<TestEvaluation>& first = *in.models.front().evaluations;
  auto value = [](const std::optional<double>& v) { return v ? json(*v) : json(nullptr); };
  for (const TrendFeature& f : kTrendFeatures) {
    std::vector<std::size_t> tests;
    for (std::size_t i = 0; i < first.size(); ++i)
      if (std::all_of(in.models.begin(), in.models.end(), [&](const NamedModel& m) {
            return (*m.evaluations)[i].macro_error.count(f.property) > 0;
          }))
        tests.push_back(i);
    const auto noise = in.seed_sd_units.find(f.property);
    std::vector<double> confinement, measured, lab_sd, seed_sd;
    for (std::size_t i : tests) {
      confinement.push_back(first[i].test->confinement_kPa);
      measured.push_back(macro_value(first[i].measured, f.property));
      lab_sd.push_back(in.repeatability.sd(f.property, measured.back()));
      seed_sd.push_back(noise == in.seed_sd_units.end() ? std::nan("") : noise->second * lab_sd.back());
    }
    json j = {{"feature", f.name},
              {"property", f.property},
              {"unit", f.unit},
              {"confinements_kPa", confinement},
              {"measured", value(trend_slope(confinement, measured, f.log_value))},
              {"measured_se", value(trend_slope_se(confinement, measured, lab_sd, f.log_value))},
              {"seed_se", value(trend_slope_se(confinement, measured, seed_sd, f.log_value))}};
    for (const NamedModel& m : in.models) j[m.name] = value(simulated_trend(f, m, tests, confinement));
    j["effects"] = json::object();
    for (const NamedModel& m : in.effects) j["effects"][m.name] = value(simulated_trend(f, m, tests, confinement));
    out.push_back(j);
  }
  return out;
}

PredictError predict_error(const std::vector<NamedModel>& models) {
  PredictError out{std::vector<double>(models.size(), 0.0), 0, {}};
  const std::vector<TestEvaluation>& first = *models[0].evaluations;
  for (std::size_t i = 0; i < first.size(); ++i) {
    if (first[i].test->role != TestRole::kPredict) continue;
    const std::optional<std::vector<double>> errors = predict_errors(models, i, out.partial);
    if (!errors) continue;
    for (std::size_t k = 0; k < models.size(); ++k) out.mean[k] += (*errors)[k];
    ++out.tests;
  }
  for (double& m : out.mean) m = out.tests ? m / out.tests : std::numeric_limits<double>::quiet_NaN();
  return out;
}

}  // namespace workflows
