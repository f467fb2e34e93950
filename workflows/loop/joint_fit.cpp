#include "workflows/loop/joint_fit.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <filesystem>
#include <stdexcept>

#include "surrogate/design.hpp"
#include "surrogate/response_surface.hpp"
#include "workflows/calibration/calibration.hpp"
#include "workflows/calibration/side_by_side.hpp"
#include "workflows/io/format.hpp"
#include "workflows/lab/triaxial.hpp"

namespace workflows {
namespace {

using nlohmann::json;

std::string surface_name(const std::string& property, std::size_t test) {
  return property + "@" + std::to_string(test);
}

std::string file_name(const MeasuredTest& t) {
  return std::filesystem::path(t.file).filename().string();
}

// The base parameters and the effect's overrides of one full-length physical point.
struct PointInputs {
  std::map<std::string, double> parameters;
  std::vector<std::string> overrides;
};
PointInputs inputs_of(const surrogate::ParameterSpace& space, const std::vector<double>& physical,
                      const std::optional<JointEffect>& effect,
                      const std::map<std::string, double>& base) {
  PointInputs in{base, {}};
  for (std::size_t d = 0; d < space.size(); ++d) {
    if (effect && space[d].name == effect->dimension.name)
      in.overrides = effect->candidate.overrides(physical[d]);
    else
      in.parameters[space[d].name] = physical[d];
  }
  return in;
}

// Every (point, test) run side by side: per test, the points as a sweep stores them.
std::vector<std::vector<StoredPoint>> run_design(
    const surrogate::ParameterSpace& space, const std::vector<std::vector<double>>& physical,
    const std::optional<JointEffect>& effect, const std::vector<FittingTest>& tests,
    const JointFitSettings& settings, const TestSimulator& simulate,
    const std::map<std::string, double>& base, const std::string& model,
    const std::function<void(const std::string&)>& say) {
  const std::size_t n_points = physical.size(), n_tests = tests.size();
  std::atomic<std::size_t> finished{0};
  const std::vector<StoredPoint> runs = map_side_by_side<StoredPoint>(
      n_points * n_tests, settings.at_once, settings.omp_threads, [&](std::size_t job) {
        const std::size_t i = job / n_tests, k = job % n_tests;
        StoredPoint p;
        p.index = i;
        p.physical = physical[i];
        p.unit = space.to_unit(physical[i]);
        p.confinement_kPa = tests[k].test->confinement_kPa;
        const auto t0 = std::chrono::steady_clock::now();
        // An interrupt stops the design (map_side_by_side rethrows it); finished runs are kept.
        const auto failure = failure_of([&] {
          const PointInputs in = inputs_of(space, physical[i], effect, base);
          p.outputs = simulate(in.parameters, *tests[k].test, in.overrides).macro;
        });
        p.status = failure ? PointStatus::kFailed : PointStatus::kOk;
        p.reason = failure.value_or("");
        p.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        say("[" + std::to_string(++finished) + "/" + std::to_string(n_points * n_tests) + "] " +
            model + " point " + std::to_string(i) + " on " + file_name(*tests[k].test) + ": " +
            (p.status == PointStatus::kOk ? "ok" : "failed: " + p.reason) + " (" +
            formatted(p.wall_s, "%.0f") + " s)");
        return p;
      });
  std::vector<std::vector<StoredPoint>> by_test(n_tests);
  for (std::size_t job = 0; job < runs.size(); ++job) by_test[job % n_tests].push_back(runs[job]);
  return by_test;
}

// The surfaces of every test, named "<property>@<k>", in one set.
SurrogateSet fit_every_test(const surrogate::ParameterSpace& space,
                            const std::vector<std::vector<StoredPoint>>& by_test,
                            const JointFitSettings& settings, JointFit& out,
                            const std::vector<FittingTest>& tests) {
  SurrogateSet all;
  all.space = space;
  FitSettings fs;
  fs.properties = settings.properties;
  fs.degree = settings.degree;
  out.degree = settings.degree;
  for (std::size_t k = 0; k < by_test.size(); ++k) {
    SurrogateSet one;
    try {
      one = fit_surrogates(space, by_test[k], fs);
    } catch (const std::invalid_argument& e) {
      // A test this model cannot run (every point failed) stays a fitting test: its targets
      // leave the inversion, and its held-out runs are charged as failures (confirmation.hpp).
      out.warnings.push_back(file_name(*tests[k].test) + ": " + e.what() +
                             "; its targets are left out of the inversion");
      continue;
    }
    for (const auto& w : one.warnings) out.warnings.push_back(file_name(*tests[k].test) + ": " + w);
    for (auto& s : one.surfaces) {
      out.degree = std::min(out.degree, s.basis.degree);
      out.q2[s.property.name + "@" + file_name(*tests[k].test)] = s.fit.q2_loo;
      s.property.name = surface_name(s.property.name, k);
      all.surfaces.push_back(std::move(s));
    }
  }
  return all;
}

const surrogate::ResponseSurface* surface_of(const SurrogateSet& set, const std::string& name) {
  for (const auto& s : set.surfaces)
    if (s.property.name == name) return &s;
  return nullptr;
}

// The targets of every test but `left_out` that have a surface (warnings say which have none).
std::vector<surrogate::Target> targets_of(const SurrogateSet& surfaces, const std::vector<FittingTest>& tests,
                                          std::optional<std::size_t> left_out) {
  std::vector<surrogate::Target> out;
  for (std::size_t k = 0; k < tests.size(); ++k)
    if (k != left_out)
      for (surrogate::Target t : tests[k].targets) {
        t.property = surface_name(t.property, k);
        if (surface_of(surfaces, t.property)) out.push_back(t);
      }
  return out;
}

// The same free dimensions with the same bounds.
bool same_bounds(const surrogate::ParameterSpace& a, const surrogate::ParameterSpace& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t d = 0; d < a.size(); ++d)
    if (a[d].low != b[d].low || a[d].high != b[d].high) return false;
  return true;
}

// JointFit::at_bound and targets_outside_training of the inversion `r` on every test's targets.
void box_limits(const surrogate::InversionResult& r, const SurrogateSet& surfaces,
                const std::vector<FittingTest>& tests, JointFit& out) {
  for (std::size_t d : surfaces.space.free_indices()) {
    const double u = r.parameters_unit[d];
    if (u < 1e-6 || u > 1 - 1e-6) out.at_bound.push_back(surfaces.space[d].name);
  }
  for (std::size_t k = 0; k < tests.size(); ++k)
    for (const surrogate::Target& t : tests[k].targets) {
      const surrogate::ResponseSurface* s = surface_of(surfaces, surface_name(t.property, k));
      if (s && (t.value < s->fit.output_min || t.value > s->fit.output_max))
        out.targets_outside_training.push_back(t.property + "@" + file_name(*tests[k].test));
    }
}

// Held out: the inversion on every test but k, where test k's surfaces predict it.
void held_out_estimates(const SurrogateSet& surfaces, const std::vector<FittingTest>& tests,
                        const JointFitSettings& settings, const std::optional<JointEffect>& effect,
                        const std::map<std::string, double>& base, JointFit& out) {
  if (tests.size() < 2) return;
  for (std::size_t k = 0; k < tests.size(); ++k) {
    const InversionReport inv = invert_targets(surfaces, targets_of(surfaces, tests, k),
                                               settings.inversion_starts, &surfaces.space);
    const auto& x = inv.result.parameters_physical;
    const PointInputs in = inputs_of(surfaces.space, x, effect, base);
    std::map<std::string, double> r;
    for (const auto& t : tests[k].targets)
      if (const auto* s = surface_of(surfaces, surface_name(t.property, k)))
        r[t.property] = (s->predict(x) - t.value) / t.standard_deviation;
    out.held_out_parameters.push_back(in.parameters);
    out.held_out_overrides.push_back(in.overrides);
    out.held_out_residual_surrogate.push_back(r);
  }
}

}  // namespace

JointEffect joint_effect(const EffectCandidate& candidate) {
  if (candidate.values.empty())
    throw std::invalid_argument("effect '" + candidate.name + "' has no values to search");
  const auto [lo, hi] = std::minmax_element(candidate.values.begin(), candidate.values.end());
  JointEffect e{candidate, {}};
  e.dimension.name = candidate.name + "." + candidate.parameter;
  e.dimension.low = *lo;
  e.dimension.high = *hi > *lo ? *hi : *lo * 2 + 1;
  e.dimension.scale = *lo > 0 && *hi >= 4 * *lo ? surrogate::Scale::kLog : surrogate::Scale::kLinear;
  return e;
}

surrogate::ParameterSpace box_around(const surrogate::ParameterSpace& space,
                                     const std::map<std::string, double>& estimate,
                                     double half_width) {
  if (!(half_width > 0 && half_width <= 0.5))
    throw std::invalid_argument("the joint fits' box half-width must be in (0, 0.5] (unit coordinates), not " +
                                formatted(half_width, "%g"));
  surrogate::ParameterSpace box = space;
  for (auto& d : box.dimensions) {
    if (d.is_fixed()) continue;
    const auto it = estimate.find(d.name);
    const double centre = it == estimate.end() ? 0.5 : d.to_unit(it->second);
    // The physical limits in the space's unit coordinates (a log scale never reaches 0).
    const auto [lo_limit, hi_limit] = physical_limits(d.name);
    const double inf = std::numeric_limits<double>::infinity();
    const double u_lo = lo_limit > 0 || d.scale == surrogate::Scale::kLinear ? d.to_unit(lo_limit) : -inf;
    const double u_hi = std::isfinite(hi_limit) ? d.to_unit(hi_limit) : inf;
    double lo = std::max(centre - half_width, u_lo);
    const double hi = std::min(lo + 2 * half_width, u_hi);
    lo = std::max(hi - 2 * half_width, u_lo);
    const double low = d.to_physical(lo), high = d.to_physical(hi);
    d.low = low, d.high = high;
  }
  return box;
}

double target_cost(const FittingTest& test, const std::map<std::string, double>& outputs) {
  double cost = 0;
  for (const auto& t : test.targets) {
    const auto it = outputs.find(t.property);
    if (it == outputs.end() || !std::isfinite(it->second)) return std::nan("");
    const double r = (it->second - t.value) / t.standard_deviation;
    cost += r * r;
  }
  return cost;
}

std::size_t points_for_model(std::size_t points, std::size_t points_free, std::size_t free, int degree) {
  if (degree == 2 && points < points_needed(points_free, 2)) degree = 1;  // as fit_surrogates lowers it
  if (points < points_needed(points_free, degree))
    throw std::invalid_argument(std::to_string(points) + " design points for " + std::to_string(points_free) +
                                " parameters leave fewer than 2 residual degrees of freedom");
  auto terms = [](std::size_t n, int d) { return surrogate::PolynomialBasis{n, d}.n_terms(); };
  return terms(free, degree) + (points - terms(points_free, degree));
}

std::size_t residual_dof(const JointFit& fit) {
  const std::size_t terms = surrogate::PolynomialBasis{fit.space.free_count(), fit.degree}.n_terms();
  return fit.points > terms ? fit.points - terms : 0;
}

namespace {

// One design in `base_box` (plus the effect's range), its surfaces, the inversion and the
// held-out estimates.
JointFit fit_in_box(const std::string& model, const surrogate::ParameterSpace& base_box,
                    const std::optional<JointEffect>& effect, const std::vector<FittingTest>& tests,
                    const JointFitSettings& settings, const TestSimulator& simulate,
                    const std::function<void(const std::string&)>& say, int& dem_runs) {
  if (tests.empty()) throw std::invalid_argument("a joint fit needs at least one fitting test");
  JointFit out;
  out.model = model;
  out.space = base_box;
  if (effect) out.space.dimensions.push_back(effect->dimension);
  const std::size_t free = out.space.free_count();
  out.points = settings.points_free ? points_for_model(settings.points, settings.points_free, free, settings.degree)
                                    : settings.points;
  std::map<std::string, double> base;  // fixed dimensions at their values
  for (const auto& d : out.space.dimensions)
    if (d.is_fixed()) base[d.name] = *d.fixed_value;
  surrogate::LatinHypercubeOptions lhs;
  lhs.n_points = out.points;
  lhs.seed = settings.seed;
  const auto physical = surrogate::to_physical(out.space, surrogate::latin_hypercube(out.space, lhs));
  const auto by_test = run_design(out.space, physical, effect, tests, settings, simulate, base, model, say);
  dem_runs += int(physical.size() * tests.size());
  for (const auto& runs : by_test)
    for (const auto& p : runs) out.failed_runs += p.status != PointStatus::kOk;
  const SurrogateSet surfaces = fit_every_test(out.space, by_test, settings, out, tests);
  const InversionReport inv = invert_targets(surfaces, targets_of(surfaces, tests, std::nullopt),
                                             settings.inversion_starts, &out.space);
  box_limits(inv.result, surfaces, tests, out);
  out.cost = 2 * inv.result.cost;
  const PointInputs estimate = inputs_of(out.space, inv.result.parameters_physical, effect, base);
  out.parameters = estimate.parameters;
  if (effect) {
    out.effect_value = inv.result.parameters_physical.back();
    out.effect_overrides = estimate.overrides;
  }
  for (const auto& w : inv.result.warnings) out.warnings.push_back("inversion: " + w);
  held_out_estimates(surfaces, tests, settings, effect, base, out);
  return out;
}

}  // namespace

JointFit joint_fit(const std::string& model, const surrogate::ParameterSpace& base_box,
                   const std::optional<JointEffect>& effect, const std::vector<FittingTest>& tests,
                   const JointFitSettings& settings, const TestSimulator& simulate,
                   const std::function<void(const std::string&)>& say, int& dem_runs) {
  JointFit fit = fit_in_box(model, base_box, effect, tests, settings, simulate, say, dem_runs);
  surrogate::ParameterSpace box = base_box;
  // Only a base parameter's bound can move; the effect's range is its grid's.
  auto follows = [&settings](const JointFit& f) {
    if (f.box_holds_fit()) return false;
    for (const std::string& name : f.at_bound)
      for (std::size_t d : settings.space.free_indices())
        if (settings.space[d].name == name) return true;
    return false;
  };
  for (std::size_t round = 1; round <= settings.follow_rounds && follows(fit); ++round) {
    const surrogate::ParameterSpace next =
        box_around(settings.space, fit.parameters, settings.half_width);
    if (same_bounds(next, box)) break;  // held at a physical limit: the box cannot move
    say(model + ": its estimate is on its box's bound with targets outside its design's range; " +
        "design " + std::to_string(round + 1) + " around that estimate");
    box = next;
    const std::size_t failed = fit.failed_runs, rounds = fit.rounds;
    fit = fit_in_box(model, box, effect, tests, settings, simulate, say, dem_runs);
    fit.failed_runs += failed, fit.rounds = rounds + 1;
  }
  return fit;
}

PairedDifference paired_difference(const std::vector<double>& a, const std::vector<double>& b) {
  std::vector<double> d;
  for (std::size_t s = 0; s < a.size() && s < b.size(); ++s)
    if (std::isfinite(a[s]) && std::isfinite(b[s])) d.push_back(a[s] - b[s]);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (d.empty()) return {nan, nan};
  double mean = 0;
  for (double x : d) mean += x / double(d.size());
  if (d.size() < 2) return {mean, nan};
  double ss = 0;
  for (double x : d) ss += (x - mean) * (x - mean);
  return {mean, std::sqrt(ss / double(d.size() - 1) / double(d.size()))};
}

EffectChoice choose_effect(const std::vector<EffectEvidence>& effects, double min_se) {
  EffectChoice out;
  for (std::size_t k = 0; k < effects.size(); ++k)
    if (effects[k].confirmed && (!out.best || effects[k].gain > effects[*out.best].gain)) out.best = k;
  if (!out.best) return out;
  for (std::size_t k = 0; k < effects.size(); ++k) {
    if (k == *out.best || !effects[k].confirmed) continue;
    const PairedDifference lead =
        paired_difference(effects[k].held_out_totals, effects[*out.best].held_out_totals);
    if (!(lead.mean > min_se * lead.se)) out.undistinguished.push_back({k, lead});
  }
  if (out.undistinguished.empty()) out.chosen = out.best;
  return out;
}

NoiseInSdUnits noise_in_sd_units(const std::vector<ReplicatesOfTest>& sets) {
  NoiseInSdUnits out;
  std::map<std::string, std::pair<double, std::size_t>> sum;  // sum (n-1) s^2 and sum (n-1)
  for (const auto& set : sets) {
    if (set.runs.size() >= 2) out.dof += set.runs.size() - 1;
    for (const auto& t : set.test->targets) {
      std::vector<double> v;
      for (const auto& r : set.runs)
        if (r.count(t.property) && std::isfinite(r.at(t.property))) v.push_back(r.at(t.property) / t.standard_deviation);
      if (v.size() < 2) continue;
      double mean = 0, ss = 0;
      for (double x : v) mean += x / double(v.size());
      for (double x : v) ss += (x - mean) * (x - mean);
      sum[t.property].first += ss;
      sum[t.property].second += v.size() - 1;
    }
  }
  for (const auto& [property, s] : sum) out.sd_units[property] = std::sqrt(s.first / double(s.second));
  return out;
}

json to_json(const JointFit& fit) {
  json space = json::array();
  for (const auto& d : fit.space.dimensions)
    space.push_back(d.is_fixed() ? json{{"name", d.name}, {"fixed", *d.fixed_value}}
                                 : json{{"name", d.name},
                                        {"low", d.low},
                                        {"high", d.high},
                                        {"scale", std::string(surrogate::to_string(d.scale))}});
  json q2 = json::object();
  for (const auto& [k, v] : fit.q2) q2[k] = std::isfinite(v) ? json(v) : json(nullptr);
  return {{"model", fit.model},
          {"parameters", fit.parameters},
          {"effect_value", fit.effect_value ? json(*fit.effect_value) : json(nullptr)},
          {"effect_overrides", fit.effect_overrides},
          {"design_space", space},
          {"points", fit.points},
          {"residual_dof", residual_dof(fit)},
          {"failed_runs", fit.failed_runs},
          {"surrogate_degree", fit.degree},
          {"design_rounds", fit.rounds},
          {"q2_loo", q2},
          {"cost_in_sample", fit.cost},
          {"at_bound", fit.at_bound},
          {"targets_outside_training", fit.targets_outside_training},
          {"box_holds_fit", fit.box_holds_fit()},
          {"held_out_parameters", fit.held_out_parameters},
          {"held_out_overrides", fit.held_out_overrides},
          {"held_out_residual_sd_units_surrogate", fit.held_out_residual_surrogate},
          {"warnings", fit.warnings}};
}

}  // namespace workflows
