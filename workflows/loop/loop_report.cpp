#include "workflows/loop/loop_report.hpp"

#include <algorithm>
#include <filesystem>
#include <sstream>

#include "viz/files.hpp"
#include "viz/plot.hpp"
#include "workflows/io/format.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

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

// A joint fit's parameters on its box's bound and targets outside its surfaces' range.
std::string box_limits_text(const json& f) {
  std::string bound, outside;
  for (const auto& p : f["at_bound"]) bound += (bound.empty() ? "" : ", ") + p.get<std::string>();
  for (const auto& t : f["targets_outside_training"])
    outside += (outside.empty() ? "" : ", ") + t.get<std::string>();
  return "on the bound " + bound + "; outside its surfaces' range " + outside;
}

// The confirmation's table: each model's held-out cost (DEM, per seed), the gain over
// base_refit with its standard error, the surrogates' degree.
std::string confirmation_markdown(const json& c) {
  std::ostringstream md;
  md << "\n## Confirmation: joint calibrations on the same tests\n\n" << c["method"].get<std::string>()
     << ".\n\n";
  if (c["base_refit"].is_null()) return md.str() + "No base_refit: " + c["why_none"].get<std::string>() + "\n";
  md << "| model | surrogate degree | points | held-out cost per seed (sd units²) | gain over "
        "base_refit ± se | confirmed | box |\n"
        "|---|---|---|---|---|---|---|\n";
  std::vector<std::string> boxed_out;
  auto row = [&](const json& f, const std::string& gain, const std::string& confirmed) {
    std::string totals;
    for (const auto& s : f["held_out_dem"])
      totals += (totals.empty() ? "" : ", ") + cell(s["total"], "%.2f");
    const bool holds = f.value("box_holds_fit", true);
    if (!holds) boxed_out.push_back(f["model"].get<std::string>());
    md << "| " << f["model"].get<std::string>() << " | " << f["surrogate_degree"].get<int>()
       << " | " << f["points"].get<std::size_t>() << " | " << totals << " | " << gain << " | "
       << confirmed << " | "
       << (holds ? "holds the fit" : "**does not reach the data**: " + box_limits_text(f))
       << " |\n";
  };
  row(c["base_refit"], "–", "–");
  for (const auto& e : c["effects"])
    row(e, cell(e["held_out_gain"], "%.2f") + " ± " + cell(e["held_out_gain_se"], "%.2f"),
        e["confirmed"].get<bool>() ? "yes" : "no");
  if (!boxed_out.empty()) {
    std::string models;
    for (const auto& m : boxed_out) models += (models.empty() ? "" : ", ") + m;
    md << "\nOn its box's bound, with targets outside what its design reached: " << models
       << ". Such a model was not calibrated inside its box, and its held-out cost is that of the "
          "box's edge. Where that edge is not a physical limit, a box around its own estimate "
          "might fit it better, so a loss there is weak evidence against it. Every model's box "
          "is centred on the base calibration, which may have taken a missing effect into a base "
          "parameter.\n";
  }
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
    viz::XYPlot plot{"Macro errors of " + m.name + " in repeatability sds",
                     "confinement [kPa]", "(simulated - measured) / sd [-]", {}, true, false, false};
    for (const char* property : {"E_MPa", "phi_peak_deg", "psi_deg", "q_residual_kPa"}) {
      viz::Series s{property, {}, {}, viz::SeriesStyle::linespoints};
      for (const auto& [conf, i] : order)
        if ((*m.evaluations)[i].macro_error_sd.count(property))
          s.x.push_back(conf), s.y.push_back((*m.evaluations)[i].macro_error_sd.at(property));
      if (!s.x.empty()) plot.series.push_back(s);
    }
    plots.xy("residual_" + m.name + ".png", plot);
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
        "every model ran: the exponent of E50 ~ sigma3^n, and the angles' change per decade. "
        "measured: ± its se from the repeatability; seeds' se: the scatter of a simulated slope "
        "between cloud seeds (one run per test, the confirmation's held-out runs); then each "
        "confirmed effect at its joint estimate.\n\n";
  std::vector<std::string> effects;
  if (!doc["trends"].empty())
    for (const auto& [name, slope] : doc["trends"][0]["effects"].items()) effects.push_back(name);
  md << "| feature | tests [kPa] | measured | seeds' se | before | base_refit | after |";
  for (const auto& e : effects) md << " " << e << " |";
  md << "\n|---|---|---|---|---|---|---|";
  for (std::size_t k = 0; k < effects.size(); ++k) md << "---|";
  md << "\n";
  for (const json& t : doc["trends"]) {
    std::string tests;
    for (const auto& c : t["confinements_kPa"]) tests += (tests.empty() ? "" : ", ") + formatted(c.get<double>(), "%.0f");
    md << "| " << t["feature"].get<std::string>() << " | " << tests << " | " << cell(t["measured"], "%.3f")
       << " ± " << cell(t["measured_se"], "%.3f") << " | " << cell(t["seed_se"], "%.3f") << " | "
       << cell(t["before"], "%.3f") << " | " << cell(t["base_refit"], "%.3f") << " | "
       << cell(t["after"], "%.3f") << " |";
    for (const auto& e : effects) md << " " << cell(t["effects"][e], "%.3f") << " |";
    md << "\n";
  }
  return md.str();
}

// A share as a percentage, or `none` where loop.json has null.
std::string share(const json& j, const char* none) {
  return j.is_number() && std::isfinite(j.get<double>())
             ? formatted(100 * j.get<double>(), "%.1f") + " %"
             : std::string(none);
}

// The predict error over the seeds' clouds: each model's mean ± se, after's gain over
// base_refit, and the tests judged on part of their range.
std::string predict_summary(const json& p) {
  auto pct = [](const json& j) { return share(j, "–"); };  // "–": nothing judged
  std::ostringstream md;
  const json& over = p["over_seeds"];
  md << "Mean NRMSE of q over the predict tests, mean ± se over " << p["seeds_judged"].get<int>()
     << " seeds' clouds (predict tests judged per seed:";
  for (const auto& n : p["tests_judged"]) md << " " << n.get<int>();
  md << "): **" << pct(over["before"]["mean"]) << " ± " << pct(over["before"]["se"])
     << "** before, **" << pct(over["base_refit"]["mean"]) << " ± " << pct(over["base_refit"]["se"])
     << "** with the base model refitted on the same tests as the effect, **"
     << pct(over["after"]["mean"]) << " ± " << pct(over["after"]["se"])
     << "** after. After's gain over base_refit, paired by seed: **"
     << pct(p["gain_over_base_refit"]["after"]["mean"]) << " ± "
     << pct(p["gain_over_base_refit"]["after"]["se"])
     << "**; a gain below about twice its se is not a finding.\n\n";
  if (p.contains("cloud_scatter") && p["cloud_scatter"].contains("after"))
    md << "One cloud's realisation: the curves of one model on two clouds differ by an NRMSE of "
          "q of √2 × **"
       << pct(p["cloud_scatter"]["after"]) << "** (after) and √2 × **"
       << pct(p["cloud_scatter"]["base_refit"])
       << "** (base_refit) at this sample size. That is about what a model whose mean curve is "
          "the measured one still scores on one cloud: a predict error near it is the floor, and "
          "a criterion below it cannot be met at this size.\n\n";
  for (const auto& line : p["partial"]) md << "- " << line.get<std::string>() << "\n";
  if (!p["partial"].empty()) md << "\n";
  return md.str();
}

}  // namespace

void write_report(const std::string& dir, const json& doc, const std::vector<TestEvaluation>& before,
                  const std::vector<TestEvaluation>& base_refit,
                  const std::vector<TestEvaluation>& after, double max_strain, bool plots_on) {
  const std::string report = dir + "/report";
  ensure_output_dir(report);
  Plots plots{report, plots_on, {}, {}};
  for (std::size_t i = 0; i < before.size(); ++i) {
    const MeasuredTest& t = *before[i].test;
    const dem::Curve m = curve_up_to(t.curve, max_strain);
    const std::string stem = "test_" + formatted(t.confinement_kPa, "%.0f") + "kPa_" + std::string(to_string(t.role));
    const std::string title = fs::path(t.file).filename().string() + ", " +
                              formatted(t.confinement_kPa, "%.0f") + " kPa (" +
                              std::string(to_string(t.role)) + ")";
    viz::XYPlot q{title, "axial strain [%]", "q [kPa]",
                  {{"measured", percent(m.axial_strain), m.q_kPa, viz::SeriesStyle::lines}}};
    viz::XYPlot v{title, "axial strain [%]", "volumetric strain [%] (contraction +)",
                  {{"measured", percent(m.axial_strain), percent(m.volumetric_strain),
                    viz::SeriesStyle::lines}}};
    for (const auto& [name, e] :
         {std::pair{"before", &before[i]}, std::pair{"base_refit", &base_refit[i]},
          std::pair{"after", &after[i]}}) {
      const dem::Curve& c = e->simulated.curve;
      if (c.size() < 2) continue;  // a failed run has no curve, a stopped shear part of one
      const std::string label = e->ok() ? std::string(name) : std::string(name) + " (stopped)";
      q.series.push_back({label, percent(c.axial_strain), c.q_kPa, viz::SeriesStyle::lines});
      v.series.push_back(
          {label, percent(c.axial_strain), percent(c.volumetric_strain), viz::SeriesStyle::lines});
    }
    plots.xy(stem + "_q.png", q);
    plots.xy(stem + "_ev.png", v);
  }
  residual_plots(plots, {{"before", &before}, {"base_refit", &base_refit}, {"after", &after}});

  std::ostringstream md;
  md << "# demcal loop: " << doc.value("measured_set", std::string()) << "\n\n";
  auto pct = [](const json& j) { return share(j, "failed"); };  // a run that gave none
  md << "Chosen effect: **" << doc["diagnosis"]["chosen"].get<std::string>() << "**.\n\n"
     << predict_summary(doc["predict_error_seeds"]);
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

}  // namespace workflows
