#include "workflows/calibration/calibration_report.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "viz/files.hpp"
#include "viz/plot.hpp"
#include "workflows/io/format.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {
namespace {

// A table cell: "–" where there is no number.
std::string fmt(double x, const char* spec = "%.4g") { return std::isfinite(x) ? formatted(x, spec) : "–"; }

std::string value_of(const std::map<std::string, double>& m, const std::string& key,
                     const char* spec = "%.4g") {
  auto it = m.find(key);
  return it == m.end() ? "–" : fmt(it->second, spec);
}

bool inside(const surrogate::ParameterSpace& box, const std::vector<double>& physical) {
  for (std::size_t i : box.free_indices()) {
    const double u = box[i].to_unit(physical[i]);
    if (u < -1e-9 || u > 1 + 1e-9) return false;
  }
  return true;
}

struct Plotter {
  std::string dir;
  bool enabled;
  std::vector<std::string> made, problems;
  void add(const std::string& name, bool ok, const std::string& error) {
    if (ok) made.push_back(name);
    else problems.push_back(name + ": " + error);
  }
  void xy(const std::string& name, const viz::XYPlot& plot) {
    if (!enabled) return;
    std::string error;
    add(name, viz::write_xy_plot(dir + "/" + name, plot, &error), error);
  }
  void curve(const std::string& name, const dem::Curve& c, const viz::PlotMarks& marks) {
    if (!enabled) return;
    std::string error;
    add(name, viz::write_curve_plot(dir + "/" + name, c, marks, &error), error);
  }
};

viz::PlotMarks marks_of(const StoredPoint& p, const std::string& title) {
  viz::PlotMarks m;
  m.title = title;
  auto get = [&](const char* key) -> std::optional<double> {
    auto it = p.outputs.find(key);
    if (it == p.outputs.end() || !std::isfinite(it->second)) return std::nullopt;
    return it->second;
  };
  m.E50_MPa = get("E_MPa");
  m.q_peak_kPa = get("q_peak_kPa");
  m.axial_strain_at_peak = get("axial_strain_at_peak");
  m.q_residual_kPa = get("q_residual_kPa");
  m.psi_deg = get("psi_deg");
  return m;
}

// Pearson correlation of two properties over the points that have both; 0 below three points
// or without spread.
double correlation_over(const std::vector<StoredPoint>& points, const std::string& a, const std::string& b) {
  std::vector<std::pair<double, double>> xy;
  for (const auto& p : points)
    if (p.outputs.count(a) && p.outputs.count(b)) xy.emplace_back(p.outputs.at(a), p.outputs.at(b));
  if (xy.size() < 3) return 0;
  double mx = 0, my = 0;
  for (const auto& [x, y] : xy) mx += x, my += y;
  mx /= double(xy.size()), my /= double(xy.size());
  double sxy = 0, sxx = 0, syy = 0;
  for (const auto& [x, y] : xy) sxy += (x - mx) * (y - my), sxx += (x - mx) * (x - mx), syy += (y - my) * (y - my);
  return sxx > 0 && syy > 0 ? sxy / std::sqrt(sxx * syy) : 0;
}

// Every DEM point in the plane of target_plane_axes, with the target marked: where the law
// reaches at this sample density, and whether the target lies inside it.
void target_plane_plot(Plotter& plot, const ReportData& data) {
  const auto& targets = data.config->targets.targets;
  const auto axes = target_plane_axes(targets, data.rounds[data.best].max_error_property, data.training);
  if (!axes) return;
  const surrogate::Target& tx = targets[axes->first];
  const surrogate::Target& ty = targets[axes->second];
  const std::string& px = tx.property;
  const std::string& py = ty.property;
  std::vector<double> x, y, mx, my;
  for (const auto& p : data.training)
    if (p.outputs.count(px) && p.outputs.count(py)) {
      x.push_back(p.outputs.at(px));
      y.push_back(p.outputs.at(py));
    }
  for (const auto& r : data.rounds)
    if (r.replicates.mean.count(px) && r.replicates.mean.count(py)) {
      mx.push_back(r.replicates.mean.at(px));
      my.push_back(r.replicates.mean.at(py));
    }
  viz::XYPlot p{"DEM points and the target (" + px + ", " + py + ")", px, py,
                {{"DEM points (design cloud)", x, y, viz::SeriesStyle::points},
                 {"verification means", mx, my, viz::SeriesStyle::points},
                 {"target", {tx.value}, {ty.value}, viz::SeriesStyle::points}},
                false, false, false};
  plot.xy("target_plane.png", p);
}

void make_plots(Plotter& plot, const ReportData& data) {
  const RoundRecord& chosen = data.rounds[data.best];
  // Curves at every confinement, the calibration's and the predictions (the first cloud seed's).
  std::vector<StoredPoint> curves = {chosen.replicates.runs.empty() ? chosen.verification
                                                                    : chosen.replicates.runs.front()};
  for (const auto& p : data.predictions)
    if (!p.runs.empty()) curves.push_back(p.runs.front());
  viz::XYPlot q{"deviator at every confinement (DEM, calibrated parameters)", "axial strain [%]",
                "q [kPa]", {}, false, false, false};
  viz::XYPlot v{"volumetric strain at every confinement", "axial strain [%]",
                "volumetric strain [%] (contraction +)", {}, false, false, false};
  for (const StoredPoint& p : curves) {
    if (p.status != PointStatus::kOk || p.curve.size() < 2) continue;
    const std::string label = fmt(p.confinement_kPa, "%.0f") + " kPa";
    std::vector<double> ea = p.curve.axial_strain, ev = p.curve.volumetric_strain;
    for (double& x : ea) x *= 100;
    for (double& x : ev) x *= 100;
    q.series.push_back({label, ea, p.curve.q_kPa, viz::SeriesStyle::lines});
    if (ev.size() == ea.size()) v.series.push_back({label, ea, ev, viz::SeriesStyle::lines});
    plot.curve("curve_" + fmt(p.confinement_kPa, "%.0f") + "kPa.png", p.curve,
               marks_of(p, "DEM at " + label));
  }
  if (!q.series.empty()) plot.xy("curves_q.png", q);
  if (!v.series.empty()) plot.xy("curves_volumetric.png", v);

  // Parity: the reported surrogates against every DEM point in their box, the points they were
  // fitted to apart from those run later (out of sample).
  for (const auto& s : chosen.surrogates.surfaces) {
    std::vector<double> dem[2], fitted[2];
    double lo = INFINITY, hi = -INFINITY;
    for (std::size_t k = 0; k < data.training.size(); ++k) {
      const StoredPoint& p = data.training[k];
      auto it = p.outputs.find(s.property.name);
      if (it == p.outputs.end() || !std::isfinite(it->second) || !inside(chosen.box, p.physical))
        continue;
      const int later = k >= chosen.pool_size_at_fit ? 1 : 0;
      const double y = s.predict(p.physical);
      dem[later].push_back(it->second);
      fitted[later].push_back(y);
      lo = std::min({lo, it->second, y});
      hi = std::max({hi, it->second, y});
    }
    if (!(hi >= lo)) continue;
    const std::string unit = s.property.unit.empty() || s.property.unit == "1"
                                 ? ""
                                 : " [" + s.property.unit + "]";
    viz::XYPlot p{s.property.name + ": surrogate vs DEM (round " + std::to_string(chosen.index) +
                      ", Q2_LOO " + fmt(s.fit.q2_loo, "%.3f") + ")",
                  "DEM " + s.property.name + unit, "surrogate " + s.property.name + unit,
                  {{"DEM points of the fit", dem[0], fitted[0], viz::SeriesStyle::points},
                   {"DEM points run later (out of sample)", dem[1], fitted[1],
                    viz::SeriesStyle::points},
                   {"y = x", {lo, hi}, {lo, hi}, viz::SeriesStyle::lines}},
                  false, false, true};
    plot.xy("parity_" + s.property.name + ".png", p);
  }

  target_plane_plot(plot, data);

  // Sensitivities of the global surrogates: each parameter across its range, others centred.
  for (const auto& s : data.global.surfaces) {
    viz::XYPlot p{s.property.name + " against each parameter (global surrogate, others at the "
                                    "centre)",
                  "position in the parameter's range (0 = low, 1 = high; log for log scales)",
                  s.property.name, {}, false, false, false};
    for (std::size_t i : s.space.free_indices()) {
      const auto& d = s.space[i];
      const surrogate::Sweep sw = surrogate::sweep(s, d.name, 21);
      std::vector<double> u;
      for (double x : sw.input_physical) u.push_back(d.to_unit(x));
      p.series.push_back({d.name, u, sw.output, viz::SeriesStyle::lines});
    }
    plot.xy("sensitivity_" + s.property.name + ".png", p);
  }
}

// The free dimensions of a box, "name [low, high]".
std::string box_text(const surrogate::ParameterSpace& box) {
  std::string out;
  for (std::size_t i : box.free_indices())
    out += (out.empty() ? "" : ", ") + box[i].name + " [" + fmt(box[i].low, "%.3g") + ", " +
           fmt(box[i].high, "%.3g") + "]";
  return out;
}

}  // namespace

std::optional<std::pair<std::size_t, std::size_t>> target_plane_axes(
    const std::vector<surrogate::Target>& targets, const std::string& worst,
    const std::vector<StoredPoint>& points) {
  if (targets.size() < 2) return std::nullopt;
  std::size_t y = 0;
  for (std::size_t k = 0; k < targets.size(); ++k)
    if (targets[k].property == worst) y = k;
  std::size_t x = y == 0 ? 1 : 0;
  double best = -1;
  for (std::size_t k = 0; k < targets.size(); ++k) {
    if (k == y) continue;
    const double r = std::abs(correlation_over(points, targets[k].property, targets[y].property));
    if (r > best) best = r, x = k;
  }
  return std::make_pair(x, y);
}

void write_report(const std::string& dir, const ReportData& data, bool plots) {
  ensure_output_dir(dir);
  const CalibrationConfig& config = *data.config;
  const RoundRecord& chosen = data.rounds[data.best];
  const nlohmann::json& doc = *data.document;
  Plotter plot{dir, plots, {}, {}};
  if (plots) make_plots(plot, data);

  std::ostringstream md;
  const double conf = config.run.triaxial.confinement_kPa;
  md << "# demcal calibration: " << doc.value("verdict", std::string(chosen.verified ? "verified" : "NOT verified"))
     << "\n\n"
     << "Config `" << config.source << "`; " << config.run.sample.particles << " spheres; "
     << "calibration at " << fmt(conf, "%.0f") << " kPa against `" << config.targets.source
     << "`.\n\n"
     << "**" << (chosen.verified ? "Verified" : "Not verified") << "**: the DEM at the estimate "
     << (chosen.verified ? "matches every target within " : "misses a target by more than ")
     << fmt(config.verification.tolerance_sd) << " standard deviations (largest miss "
     << fmt(chosen.max_error_sd, "%.2f") << " sd, round " << chosen.index << " of "
     << data.rounds.size() << "). " << doc.value("dem_runs", 0) << " DEM runs ("
     << doc.value("dem_runs_failed", 0) << " failed), " << fmt(doc.value("dem_wall_s", 0.0), "%.0f")
     << " s of DEM time.\n\n";

  md << "## Parameters\n\n| parameter | value | std dev | range |\n|---|---|---|---|\n";
  const auto& space = chosen.inversion.space;
  const auto& not_id = chosen.inversion.result.not_identifiable;
  for (std::size_t i = 0; i < space.size(); ++i) {
    const auto& d = space[i];
    const double sd = chosen.inversion.result.standard_deviation_physical(static_cast<Eigen::Index>(i));
    const bool unidentified = std::find(not_id.begin(), not_id.end(), d.name) != not_id.end();
    md << "| " << d.name << " | " << fmt(chosen.estimate_physical[i]) << " | "
       << (d.is_fixed() ? "fixed" : std::isfinite(sd) ? fmt(sd, "%.3g") : "undetermined")
       << (unidentified ? " (not identifiable)" : "") << " | ";
    // The chosen round's design space: the config's box, or that box extended past a bound.
    const auto& now = chosen.space[i];
    const auto& first = config.space[i];
    if (d.is_fixed()) md << "–";
    else md << "[" << fmt(now.low) << ", " << fmt(now.high) << "]";
    if (!d.is_fixed() && (now.low != first.low || now.high != first.high))
      md << " (extended from [" << fmt(first.low) << ", " << fmt(first.high) << "])";
    md << " |\n";
  }

  const std::map<std::string, double>& mean = chosen.verification.outputs;
  const double n_ok = double(chosen.replicates.n_ok);
  auto se_of = [&](const std::string& name) {
    auto it = data.noise_at_estimates.find(name);
    return it == data.noise_at_estimates.end() || n_ok == 0 ? NAN : it->second.sd / std::sqrt(n_ok);
  };
  md << "\n## At the calibration confinement (" << fmt(conf, "%.0f") << " kPa)\n\n"
     << "DEM: the mean of " << chosen.replicates.n_ok << " runs on clouds of different seeds, "
     << "± its standard error (one run's noise / √n).\n\n"
     << "| property | target ± sd | DEM mean ± se | surrogate | (mean − target) / sd |\n"
        "|---|---|---|---|---|\n";
  std::vector<std::string> listed;
  for (const auto& t : config.targets.targets) {
    listed.push_back(t.property);
    auto it = mean.find(t.property);
    const double dem = it == mean.end() ? NAN : it->second;
    md << "| " << t.property << " | " << fmt(t.value) << " ± " << fmt(t.standard_deviation)
       << " | " << fmt(dem) << " ± " << fmt(se_of(t.property), "%.2g") << " | "
       << value_of(chosen.surrogate_at_estimate, t.property) << " | "
       << fmt((dem - t.value) / t.standard_deviation, "%+.2f") << " |\n";
  }
  for (const auto& [name, value] : mean) {
    if (std::find(listed.begin(), listed.end(), name) != listed.end()) continue;
    md << "| " << name << " | – | " << fmt(value) << " ± " << fmt(se_of(name), "%.2g") << " | "
       << value_of(chosen.surrogate_at_estimate, name) << " | – |\n";
  }
  if (chosen.verification.status != PointStatus::kOk)
    md << "\nEvery verification run failed: " << chosen.verification.reason << "\n";

  md << "\n## Noise floor\n\nOne DEM run's scatter between cloud seeds at "
     << config.run.sample.particles << " spheres, pooled over the replicate sets at "
     << fmt(conf, "%.0f") << " kPa (the design centre and every verification). A difference "
        "smaller than about twice this is not a finding.\n\n"
        "| property | sd of one run | replicates | dof | target sd | sd / target sd |\n"
        "|---|---|---|---|---|---|\n";
  for (const auto& [name, e] : data.noise) {
    double target_sd = NAN;
    for (const auto& t : config.targets.targets)
      if (t.property == name) target_sd = t.standard_deviation;
    md << "| " << name << " | " << fmt(e.sd, "%.3g") << " | " << e.replicates << " | " << e.dof
       << " | " << fmt(target_sd) << " | " << fmt(e.sd / target_sd, "%.2f") << " |\n";
  }

  if (!data.attainability.empty()) {
    md << "\n## Attainability\n\n";
    for (const auto& a : data.attainability)
      md << "- **" << a.property << "**: " << a.status
         << (a.note.empty() ? "" : " — " + a.note) << "\n";
  }

  if (!data.predictions.empty()) {
    md << "\n## Predictions (DEM with the calibrated parameters, mean ± sd of the seeds)\n\n"
          "| property | " << fmt(conf, "%.0f") << " kPa (calibration)";
    for (const auto& p : data.predictions)
      md << " | " << fmt(p.runs.empty() ? NAN : p.runs.front().confinement_kPa, "%.0f") << " kPa";
    md << " |\n|---|---";
    for (std::size_t i = 0; i < data.predictions.size(); ++i) md << "|---";
    md << "|\n";
    for (const char* key : {"E_MPa", "nu", "phi_peak_deg", "psi_deg", "q_peak_kPa",
                            "q_residual_kPa", "porosity"}) {
      md << "| " << key << " | " << value_of(mean, key) << " ± "
         << value_of(chosen.replicates.sd, key, "%.2g");
      for (const auto& p : data.predictions)
        md << " | "
           << (p.n_ok > 0 ? value_of(p.mean, key) + " ± " + value_of(p.sd, key, "%.2g") : "failed");
      md << " |\n";
    }
    md << "\nNo measured data at these confinements were given, so these are predictions "
          "only.\n";
  }

  md << "\n## Surrogates (round " << chosen.index << ")\n\n"
     << "| property | points | degree | fit of | Q² LOO | RMSE | one run's noise sd |\n"
        "|---|---|---|---|---|---|---|\n";
  for (const auto& s : chosen.surrogates.surfaces) {
    auto it = data.noise.find(s.property.name);
    md << "| " << s.property.name << " | " << s.fit.n_points << " | " << s.basis.degree << " | "
       << (s.transform == surrogate::OutputTransform::kLog ? "log" : "value") << " | "
       << fmt(s.fit.q2_loo, "%.3f") << " | " << fmt(s.fit.rmse_output, "%.3g") << " | "
       << (it == data.noise.end() ? "–" : fmt(it->second.sd, "%.3g")) << " |\n";
  }
  md << "\nRMSE in the property's units; a surrogate whose RMSE is near the noise cannot be "
        "improved by more points at this sample size, only by larger samples or replicates.\n";

  md << "\n## Rounds\n\n| round | fit box | points | max miss (sd) | verified | notes |\n"
        "|---|---|---|---|---|---|\n";
  for (const auto& r : data.rounds) {
    md << "| " << r.index << " | " << (r.local_fit ? "local: " : "whole: ") << box_text(r.box)
       << " | " << r.surrogates.surfaces.front().fit.n_points << " | "
       << fmt(r.max_error_sd, "%.2f") << " | " << (r.verified ? "yes" : "no") << " | ";
    for (const auto& n : r.notes) md << n << "; ";
    md << " |\n";
  }

  if (!data.warnings.empty()) {
    md << "\n## Warnings\n\n";
    for (const auto& w : data.warnings) md << "- " << w << "\n";
  }
  md << "\n## Files\n\n- `calibration.json` (everything above), `surrogates.json` (the reported "
        "surrogates), `round-R/` (each round's surrogates, inversion and DEM runs), `sweep/` "
        "(the designed sweep), `noise/` (the replicates at the design centre), `predict/`, "
        "`sample.h5` (the design's cloud; with `samples = \"shared\"` also `sample-seedS.h5`, the "
        "replicates' clouds)\n";
  for (const auto& name : plot.made) md << "- ![" << name << "](" << name << ")\n";
  if (!plots) md << "- plots were not requested\n";
  for (const auto& p : plot.problems) md << "- plot skipped: " << p << "\n";
  viz::write_file_atomically(dir + "/summary.md", md.str());
}

}  // namespace workflows
