#include "workflows/calibration/noise_by_size.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <stdexcept>

#include "viz/files.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/io/format.hpp"
#include "workflows/io/version.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// A property whose scatter is read relative to its mean (a stiffness, a strength).
bool relative_property(const std::string& p) {
  return p == "E_MPa" || p == "E0_MPa" || p == "q_peak_kPa" || p == "q_residual_kPa";
}

// sd / (share x target sd) per target; nullopt when a target's property has no sd at that size.
// A stiffness or strength scatters in proportion to its value, and the runs measured need not be
// at the target's value (Table B's E50 is a third of Table A's): it is compared relative, sd /
// mean against the target's sd / value.
std::optional<std::map<std::string, double>> target_ratios(const SizeNoise& s,
                                                           const std::vector<surrogate::Target>& targets,
                                                           double share) {
  std::map<std::string, double> out;
  for (const auto& t : targets) {
    const auto it = s.replicates.sd.find(t.property);
    if (it == s.replicates.sd.end()) return std::nullopt;
    const auto mean = s.replicates.mean.find(t.property);
    const bool relative = relative_property(t.property) && t.value != 0 &&
                          mean != s.replicates.mean.end() && mean->second != 0;
    out[t.property] = relative ? (it->second / std::abs(mean->second)) /
                                     (share * t.standard_deviation / std::abs(t.value))
                               : it->second / (share * t.standard_deviation);
  }
  return out;
}

std::string worst(const std::map<std::string, double>& ratios) {
  return std::max_element(ratios.begin(), ratios.end(),
                          [](const auto& a, const auto& b) { return a.second < b.second; })
      ->first;
}

SizeNoise run_size(const CalibrationConfig& config, const NoiseBySizeSettings& settings,
                   std::size_t particles, const fs::path& dir, const CalibrationHooks& hooks) {
  RunConfig run = config.run;
  run.sample.particles = std::int64_t(particles);
  const std::size_t r = settings.replicates;
  const std::string label = "noise " + std::to_string(particles) + " spheres";
  const SweepPlan plan =
      make_point_plan(config.space, std::vector<std::vector<double>>(r, base_point(config)),
                      std::vector<double>(r, run.triaxial.confinement_kPa), run, label,
                      replicate_seeds(run, r));
  const std::string sample_path = (dir / "sample.h5").string();
  SweepOptions options;
  options.quiet = hooks.quiet;
  options.stop_requested = hooks.stop_requested;
  options.label = label;
  options.side_by_side = hooks.evaluate ? 1 : hooks.side_by_side;
  if (!hooks.evaluate)
    options.before_first_evaluation = [&] { ensure_samples_of_plan(run, sample_path, plan, hooks.quiet); };
  const PointEvaluator evaluate = hooks.evaluate ? hooks.evaluate : dem_evaluator(run, sample_path);
  ensure_output_dir(dir.string());
  const SweepSummary summary = run_sweep((dir / "runs").string(), plan, run, evaluate, options);
  if (summary.interrupted)
    throw std::runtime_error("interrupted: rerun the same command to go on (finished runs are kept in " +
                             dir.string() + ")");
  SizeNoise s;
  s.particles = particles;
  s.replicates = summarise_replicates(read_sweep_store((dir / "runs").string(), false).points);
  for (const auto& p : s.replicates.runs) s.dem_wall_s += p.wall_s;
  return s;
}

json size_json(const SizeNoise& s) {
  json props = json::object();
  for (const auto& [name, mean] : s.replicates.mean) {
    json j = {{"mean", mean}, {"unit", property_unit(name)}};
    if (s.replicates.sd.count(name)) {
      const double sd = s.replicates.sd.at(name);
      j["sd"] = sd;
      if (relative_property(name) && mean != 0) j["relative_sd"] = sd / std::abs(mean);
    }
    props[name] = j;
  }
  json failed = json::array();
  for (const auto& p : s.replicates.runs)
    if (p.status != PointStatus::kOk) failed.push_back({{"seed", p.seed}, {"reason", p.reason}});
  return {{"particles", s.particles},       {"replicates", s.replicates.runs.size()},
          {"ok", s.replicates.n_ok},        {"failed", failed},
          {"dem_wall_s", s.dem_wall_s},     {"properties", props}};
}

// Each target's shift (shift_between_sizes) from the largest size's mean; none for the largest.
std::map<std::string, SizeShift> shifts_from_largest(const SizeNoise& s, const std::vector<SizeNoise>& sizes,
                                                     const std::vector<surrogate::Target>& targets) {
  std::map<std::string, SizeShift> out;
  if (&s == &sizes.back()) return out;
  for (const auto& t : targets)
    if (const auto shift = shift_between_sizes(s, sizes.back(), t)) out[t.property] = *shift;
  return out;
}

// noise.md's second table: each target's mean per size and its shift from the largest size.
std::string means_table(const std::vector<SizeNoise>& sizes, const std::vector<surrogate::Target>& targets) {
  if (targets.empty() || sizes.size() < 2) return "";
  std::ostringstream o;
  o << "\nMeans, and their shift from " << sizes.back().particles
    << " spheres in target sds (+- its standard error):\n\n| spheres |";
  for (const auto& t : targets) o << " " << t.property << " |";
  o << "\n|---|";
  for (std::size_t i = 0; i < targets.size(); ++i) o << "---|";
  o << "\n";
  for (const auto& s : sizes) {
    o << "| " << s.particles << " |";
    const auto shifts = shifts_from_largest(s, sizes, targets);
    for (const auto& t : targets) {
      const auto mean = s.replicates.mean.find(t.property);
      o << " " << (mean == s.replicates.mean.end() ? "-" : formatted(mean->second, "%.4g"));
      if (const auto it = shifts.find(t.property); it != shifts.end())
        o << " (" << formatted(it->second.shift_sd, "%+.2f") << " +- " << formatted(it->second.se_sd, "%.2f") << ")";
      o << " |";
    }
    o << "\n";
  }
  return o.str();
}

// The table of noise.md: one row per size, one column per property.
std::string noise_table(const std::vector<SizeNoise>& sizes, const std::vector<surrogate::Target>& targets,
                        double share) {
  const std::vector<std::string> cols = {"E_MPa", "nu", "phi_peak_deg", "psi_deg", "q_peak_kPa",
                                         "q_residual_kPa", "porosity"};
  std::ostringstream o;
  o << "| spheres | runs ok | wall s per run |";
  for (const auto& c : cols) o << " sd " << c << " |";
  o << " mean E_MPa | mean porosity |\n|---|---|---|";
  for (std::size_t i = 0; i < cols.size() + 2; ++i) o << "---|";
  o << "\n";
  for (const auto& s : sizes) {
    const auto& r = s.replicates;
    o << "| " << s.particles << " | " << r.n_ok << " / " << r.runs.size() << " | "
      << formatted(r.n_ok ? s.dem_wall_s / double(r.runs.size()) : 0, "%.0f") << " |";
    for (const auto& c : cols) {
      if (!r.sd.count(c)) {
        o << " - |";
        continue;
      }
      o << " " << formatted(r.sd.at(c), "%.3g");
      if (relative_property(c) && r.mean.count(c) && r.mean.at(c) != 0)
        o << " (" << formatted(100 * r.sd.at(c) / std::abs(r.mean.at(c)), "%.1f") << " %)";
      o << " |";
    }
    o << " " << (r.mean.count("E_MPa") ? formatted(r.mean.at("E_MPa"), "%.1f") : "-") << " | "
      << (r.mean.count("porosity") ? formatted(r.mean.at("porosity"), "%.3f") : "-") << " |\n";
  }
  if (!targets.empty()) {
    o << "| " << formatted(share, "%.2g") << " x target sd | | |";
    for (const auto& c : cols) {
      const auto t = std::find_if(targets.begin(), targets.end(),
                                  [&](const surrogate::Target& x) { return x.property == c; });
      if (t == targets.end()) {
        o << "  |";
      } else if (relative_property(c) && t->value != 0) {
        o << " " << formatted(100 * share * t->standard_deviation / std::abs(t->value), "%.1f") << " % |";
      } else {
        o << " " << formatted(share * t->standard_deviation) << " |";
      }
    }
    o << " | |\n";
  }
  return o.str();
}

// The sentence QuietSize::bias: each target whose mean at `s` is off the largest size's.
std::string bias_sentence(const SizeNoise& s, const SizeNoise& largest,
                          const std::vector<surrogate::Target>& targets, double share) {
  std::vector<std::string> moved;
  for (const auto& t : targets) {
    const auto shift = shift_between_sizes(s, largest, t);
    if (shift && std::abs(shift->shift_sd) > std::max(2 * shift->se_sd, share))
      moved.push_back(t.property + " " + formatted(shift->shift_sd, "%+.2f") + " +- " +
                      formatted(shift->se_sd, "%.2f"));
  }
  if (moved.empty()) return "";
  std::string list;
  for (const auto& m : moved) list += (list.empty() ? "" : ", ") + m;
  return "the means at " + std::to_string(s.particles) + " spheres are not those at " +
         std::to_string(largest.particles) + " (in target sds, with the standard error: " + list +
         "): a size bias larger than the noise, which the noise rule does not judge";
}

}  // namespace

std::optional<SizeShift> shift_between_sizes(const SizeNoise& size, const SizeNoise& reference,
                                             const surrogate::Target& target) {
  const auto& a = size.replicates;
  const auto& b = reference.replicates;
  const std::string& p = target.property;
  if (!a.sd.count(p) || !b.sd.count(p) || a.n_ok < 2 || b.n_ok < 2 || target.standard_deviation <= 0)
    return std::nullopt;
  const double se = std::sqrt(a.sd.at(p) * a.sd.at(p) / double(a.n_ok) +
                              b.sd.at(p) * b.sd.at(p) / double(b.n_ok));
  const bool relative = relative_property(p) && target.value != 0 && b.mean.at(p) != 0;
  // In target sds: relative to the reference mean, against the target's relative sd.
  const double unit = relative ? std::abs(b.mean.at(p)) * target.standard_deviation / std::abs(target.value)
                               : target.standard_deviation;
  return SizeShift{(a.mean.at(p) - b.mean.at(p)) / unit, se / unit};
}

QuietSize smallest_quiet_size(const std::vector<SizeNoise>& sizes,
                              const std::vector<surrogate::Target>& targets, double share) {
  QuietSize q;
  if (targets.empty()) {
    q.why = "no targets: nothing to size the sample for";
    return q;
  }
  const SizeNoise* largest = nullptr;
  std::map<std::string, double> largest_ratios;
  for (const auto& s : sizes) {
    const auto ratios = target_ratios(s, targets, share);
    if (!ratios) continue;
    q.limiting_property = worst(*ratios);
    if (ratios->at(q.limiting_property) <= 1) {
      q.measured = s.particles;
      q.why = std::to_string(s.particles) + " spheres is the smallest measured size whose one-run "
              "scatter is at most " + formatted(share, "%.2g") + " of every target's sd (" +
              q.limiting_property + " at " + formatted(ratios->at(q.limiting_property), "%.2f") + " of it)";
      if (&s != &sizes.back()) q.bias = bias_sentence(s, sizes.back(), targets, share);
      return q;
    }
    largest = &s, largest_ratios = *ratios;
  }
  if (!largest) {
    q.why = "no size gave a scatter of every target's property (fewer than 2 ok runs)";
    return q;
  }
  // sd ~ N^-1/2: the largest size's worst ratio squared, rounded up to 500 spheres.
  const double ratio = largest_ratios.at(q.limiting_property);
  q.extrapolated = std::size_t(std::ceil(double(largest->particles) * ratio * ratio / 500.0) * 500);
  q.why = "no measured size meets every target: at " + std::to_string(largest->particles) +
          " spheres " + q.limiting_property + " scatters by " + formatted(ratio, "%.2f") + " x " +
          formatted(share, "%.2g") + " of its target's sd; with sd ~ 1/sqrt(N), about " +
          std::to_string(*q.extrapolated) + " spheres would (extrapolated, not measured)";
  if (sizes.size() >= 2) q.bias = bias_sentence(sizes[sizes.size() - 2], sizes.back(), targets, share);
  return q;
}

json measure_noise_by_size(const CalibrationConfig& config, const NoiseBySizeSettings& settings,
                           const std::string& dir_text, const CalibrationHooks& hooks) {
  if (settings.replicates < 2)
    throw std::invalid_argument("noise: --replicates must be at least 2 (given " +
                                std::to_string(settings.replicates) + ")");
  if (settings.particles.empty()) throw std::invalid_argument("noise: no sample size given");
  std::vector<std::size_t> particles = settings.particles;
  std::sort(particles.begin(), particles.end());
  const fs::path dir(dir_text);
  ensure_output_dir(dir_text);
  std::vector<SizeNoise> sizes;
  for (std::size_t n : particles) {
    sizes.push_back(run_size(config, settings, n, dir / ("n" + std::to_string(n)), hooks));
    if (!hooks.quiet)
      std::fprintf(stderr, "noise: %zu spheres: %zu of %zu runs ok, %.0f s of DEM\n", n,
                   sizes.back().replicates.n_ok, settings.replicates, sizes.back().dem_wall_s);
  }
  const auto& targets = config.targets.targets;
  const QuietSize q = smallest_quiet_size(sizes, targets, settings.share);
  json doc = {{"format", "demcal.noise_by_size"},
              {"version", 1},
              {"method", "replicate runs of the base run's parameters, one per cloud seed (seeds " +
                             std::to_string(config.run.sample.seed) + ".." +
                             std::to_string(config.run.sample.seed + settings.replicates - 1) +
                             "), at each size; sd with n - 1"},
              {"confinement_kPa", config.run.triaxial.confinement_kPa},
              {"max_axial_strain", config.run.triaxial.max_axial_strain},
              {"share_of_target_sd", settings.share},
              {"sizes", json::array()},
              {"targets", json::array()}};
  for (const auto& s : sizes) {
    json j = size_json(s);
    json shifts = json::object();
    for (const auto& [property, shift] : shifts_from_largest(s, sizes, targets))
      shifts[property] = {{"shift_sd", shift.shift_sd}, {"se_sd", shift.se_sd}};
    j["mean_shift_from_largest_in_target_sd"] = shifts;
    doc["sizes"].push_back(j);
  }
  for (const auto& t : targets)
    doc["targets"].push_back({{"property", t.property}, {"value", t.value}, {"sd", t.standard_deviation}});
  json quiet = {{"limiting_property", q.limiting_property}, {"why", q.why}, {"size_bias", q.bias}};
  quiet["measured_particles"] = q.measured ? json(*q.measured) : json(nullptr);
  quiet["extrapolated_particles"] = q.extrapolated ? json(*q.extrapolated) : json(nullptr);
  doc["quiet_size"] = quiet;
  doc["provenance"] = {{"demcal_version", demcal_version()},
                       {"config", config.source},
                       {"run_config", to_json(config.run)}};
  viz::write_file_atomically((dir / "noise.json").string(), doc.dump(2) + "\n");
  viz::write_file_atomically(
      (dir / "noise.md").string(),
      "# One DEM run's scatter between cloud seeds against the sample size\n\n" +
          std::to_string(settings.replicates) + " cloud seeds per size, the base run's parameters at " +
          formatted(config.run.triaxial.confinement_kPa, "%g") + " kPa, sheared to " +
          formatted(100 * config.run.triaxial.max_axial_strain, "%g") + " % (" + config.source + ").\n\n" +
          noise_table(sizes, targets, settings.share) + "\n" + q.why + ".\n" +
          means_table(sizes, targets) + (q.bias.empty() ? "" : "\nNote: " + q.bias + ".\n"));
  return doc;
}

}  // namespace workflows
