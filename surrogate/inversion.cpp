#include "surrogate/inversion.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <Eigen/SVD>
#include <ceres/ceres.h>

#include "surrogate/design.hpp"

namespace surrogate {
namespace {

constexpr int kJetStride = 4;
// sigma_min / sigma_max of J below this counts as singular: sqrt of Ceres' default
// min_reciprocal_condition_number (1e-14) for DENSE_SVD, so we stop where Compute would fail.
constexpr double kSingularRatio = 1e-7;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// How one surface input follows the unknowns: u -> physical (inversion bounds) -> z (surface's).
struct InputLink {
  int free_slot = -1;  // index into the unknowns; -1 when the inversion fixes this dimension
  double constant_z = 0.0;
  Dimension inversion;
  Dimension surface;
};

// r_k = (s_k(x(u)) - t_k) / sd_k: the surface's expression, differentiated in u.
struct TargetResidual {
  const ResponseSurface* surface = nullptr;
  std::vector<InputLink> links;
  double value = 0.0;
  double standard_deviation = 1.0;

  template <typename T>
  bool operator()(T const* const* u, T* residual) const {
    std::vector<T> z;
    z.reserve(links.size());
    for (const InputLink& link : links) {
      if (link.free_slot < 0) {
        z.push_back(T(link.constant_z));
      } else {
        const T physical = link.inversion.to_physical(u[link.free_slot][0]);
        z.push_back(T(2.0) * link.surface.to_unit(physical) - T(1.0));
      }
    }
    const std::vector<T> c(surface->coefficients.begin(), surface->coefficients.end());
    residual[0] = (surface->output(c.data(), z.data()) - T(value)) / T(standard_deviation);
    return true;
  }
};

std::string format_number(double value) {
  std::ostringstream out;
  out.precision(4);
  out << value;
  return out.str();
}

std::string format_range(double low, double high) {
  std::ostringstream out;  // not "[" + std::string: GCC 12 raises a false -Wrestrict there
  out.precision(4);
  out << '[' << low << ", " << high << ']';
  return out.str();
}

void check_inputs(const std::vector<ResponseSurface>& surfaces,
                  const std::vector<Target>& targets, const ParameterSpace& space,
                  const InversionOptions& options) {
  if (auto error = options.validate()) throw std::invalid_argument("invert: " + *error);
  if (auto error = space.validate()) throw std::invalid_argument("invert: " + *error);
  if (space.free_count() == 0) throw std::invalid_argument("invert: no free parameter");
  if (targets.empty()) throw std::invalid_argument("invert: no target");
  std::map<std::string, int> seen;
  for (const ResponseSurface& surface : surfaces) {
    if (auto error = surface.validate()) throw std::invalid_argument("invert: " + *error);
    if (++seen[surface.property.name] > 1) {
      throw std::invalid_argument("invert: two surfaces for property '" + surface.property.name +
                                  "'");
    }
  }
  for (const Target& target : targets) {
    if (!seen.count(target.property)) {
      throw std::invalid_argument("invert: no surface for target property '" + target.property +
                                  "'");
    }
    if (!std::isfinite(target.value) || !(target.standard_deviation > 0.0) ||
        !std::isfinite(target.standard_deviation)) {
      throw std::invalid_argument("invert: target '" + target.property +
                                  "' needs a finite value and a standard deviation > 0");
    }
  }
}

// Links of one surface's inputs to the inversion's unknowns, with the warnings they raise.
std::vector<InputLink> link_inputs(const ResponseSurface& surface, const ParameterSpace& space,
                                   const std::vector<int>& free_slot,
                                   std::vector<std::string>& warnings) {
  const std::string& property = surface.property.name;
  std::vector<InputLink> links;
  for (std::size_t i : surface.space.free_indices()) {
    const Dimension& trained = surface.space[i];
    const auto index = space.index_of(trained.name);
    if (!index) {
      throw std::invalid_argument("invert: surface '" + property + "' has input '" +
                                  trained.name + "', absent from the parameter space");
    }
    const Dimension& dimension = space[*index];
    InputLink link{free_slot[*index], 0.0, dimension, trained};
    if (dimension.is_fixed()) {
      link.constant_z = 2.0 * trained.to_unit(*dimension.fixed_value) - 1.0;
      if (*dimension.fixed_value < trained.low || *dimension.fixed_value > trained.high) {
        warnings.push_back("parameter '" + dimension.name + "': fixed value " +
                           format_number(*dimension.fixed_value) + " is outside the range " +
                           format_range(trained.low, trained.high) + " surface '" + property +
                           "' was trained on: it extrapolates");
      }
    } else if (dimension.low < trained.low || dimension.high > trained.high) {
      warnings.push_back("parameter '" + dimension.name + "': inversion range " +
                         format_range(dimension.low, dimension.high) + " exceeds the range " +
                         format_range(trained.low, trained.high) + " surface '" + property +
                         "' was trained on: it extrapolates");
    }
    links.push_back(std::move(link));
  }
  // A free inversion parameter the surface held fixed in training: the surface cannot see it.
  for (const Dimension& trained : surface.space.dimensions) {
    const auto index = space.index_of(trained.name);
    if (trained.is_fixed() && index && !space[*index].is_fixed()) {
      warnings.push_back("surface '" + property + "' was trained with '" + trained.name +
                         "' fixed at " + format_number(*trained.fixed_value) +
                         ": it ignores that parameter");
    }
  }
  return links;
}

// d r_k / d u_j at u, by the cost functions' own autodiff.
Eigen::MatrixXd jacobian(const std::vector<ceres::CostFunction*>& costs,
                         const std::vector<double>& u) {
  const std::size_t n = u.size();
  Eigen::MatrixXd j(costs.size(), n);
  std::vector<const double*> parameters(n);
  for (std::size_t i = 0; i < n; ++i) parameters[i] = &u[i];
  std::vector<double> row(n);
  std::vector<double*> blocks(n);
  for (std::size_t i = 0; i < n; ++i) blocks[i] = &row[i];
  for (std::size_t k = 0; k < costs.size(); ++k) {
    double residual = 0.0;
    costs[k]->Evaluate(parameters.data(), &residual, blocks.data());
    for (std::size_t i = 0; i < n; ++i) j(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(i)) = row[i];
  }
  return j;
}

// Among `candidates` (free slots), those spanning the null space of J's columns, if any.
std::vector<std::size_t> null_space_slots(const Eigen::MatrixXd& j,
                                          const std::vector<std::size_t>& candidates) {
  if (candidates.empty()) return {};
  Eigen::MatrixXd sub(j.rows(), static_cast<Eigen::Index>(candidates.size()));
  for (std::size_t c = 0; c < candidates.size(); ++c) {
    sub.col(static_cast<Eigen::Index>(c)) = j.col(static_cast<Eigen::Index>(candidates[c]));
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(sub, Eigen::ComputeFullV);
  const Eigen::VectorXd& sigma = svd.singularValues();
  const double sigma_max = sigma.size() > 0 ? sigma(0) : 0.0;
  // Columns beyond the rank (more unknowns than targets) have no singular value: null too.
  Eigen::VectorXd weight = Eigen::VectorXd::Zero(sub.cols());
  for (Eigen::Index v = 0; v < sub.cols(); ++v) {
    const bool null = v >= sigma.size() || sigma(v) <= kSingularRatio * sigma_max;
    if (null) weight += svd.matrixV().col(v).cwiseAbs2();
  }
  std::vector<std::size_t> slots;
  for (std::size_t c = 0; c < candidates.size(); ++c) {
    if (weight(static_cast<Eigen::Index>(c)) > 0.01) slots.push_back(candidates[c]);
  }
  return slots;
}

}  // namespace

std::optional<std::string> InversionOptions::validate() const {
  if (n_starts < 1) return "n_starts must be >= 1";
  if (max_iterations < 1) return "max_iterations must be >= 1";
  if (!(min_sensitivity >= 0.0)) return "min_sensitivity must be >= 0";
  if (!(max_unit_std_dev > 0.0)) return "max_unit_std_dev must be > 0";
  if (!(bound_tolerance >= 0.0)) return "bound_tolerance must be >= 0";
  if (!(equal_cost_tolerance >= 0.0)) return "equal_cost_tolerance must be >= 0";
  if (!(distinct_solution_distance > 0.0)) return "distinct_solution_distance must be > 0";
  return std::nullopt;
}

InversionResult invert(const std::vector<ResponseSurface>& surfaces,
                       const std::vector<Target>& targets, const ParameterSpace& space,
                       const InversionOptions& options) {
  check_inputs(surfaces, targets, space, options);
  InversionResult result;
  std::vector<std::string>& warnings = result.warnings;

  const std::vector<std::size_t> free = space.free_indices();
  const std::size_t n_free = free.size();
  std::vector<int> free_slot(space.size(), -1);
  for (std::size_t s = 0; s < n_free; ++s) free_slot[free[s]] = static_cast<int>(s);

  // The problem: one size-1 block per free parameter, so bounds and "held constant for the
  // covariance" act per parameter.
  std::vector<double> u(n_free, 0.5);
  ceres::Problem problem;
  std::vector<double*> blocks;
  for (double& value : u) {
    problem.AddParameterBlock(&value, 1);
    problem.SetParameterLowerBound(&value, 0, 0.0);
    problem.SetParameterUpperBound(&value, 0, 1.0);
    blocks.push_back(&value);
  }
  std::vector<ceres::CostFunction*> costs;  // owned by the problem
  for (const Target& target : targets) {
    const ResponseSurface& surface = *std::find_if(
        surfaces.begin(), surfaces.end(),
        [&](const ResponseSurface& s) { return s.property.name == target.property; });
    auto* residual = new TargetResidual{&surface, link_inputs(surface, space, free_slot, warnings),
                                        target.value, target.standard_deviation};
    auto* cost = new ceres::DynamicAutoDiffCostFunction<TargetResidual, kJetStride>(residual);
    for (std::size_t s = 0; s < n_free; ++s) cost->AddParameterBlock(1);
    cost->SetNumResiduals(1);
    problem.AddResidualBlock(cost, nullptr, blocks);
    costs.push_back(cost);

    const double low = surface.fit.output_min;
    const double high = surface.fit.output_max;
    if (std::isfinite(low) && std::isfinite(high) && (target.value < low || target.value > high)) {
      warnings.push_back("target '" + target.property + "' = " + format_number(target.value) +
                         " " + surface.property.unit + " is outside the training range " +
                         format_range(low, high) + " of its surface: the match extrapolates");
    }
  }
  // Surfaces shared by several targets would repeat the warnings above.
  std::sort(warnings.begin(), warnings.end());
  warnings.erase(std::unique(warnings.begin(), warnings.end()), warnings.end());

  ceres::Solver::Options solver_options;
  solver_options.linear_solver_type = ceres::DENSE_QR;
  solver_options.max_num_iterations = options.max_iterations;
  solver_options.function_tolerance = 1e-14;
  solver_options.gradient_tolerance = 1e-14;
  solver_options.parameter_tolerance = 1e-12;
  solver_options.logging_type = ceres::SILENT;
  solver_options.num_threads = 1;

  std::vector<std::vector<double>> starts;
  for (const UnitPoint& point : sobol(space, options.n_starts)) {
    std::vector<double> start(n_free);
    for (std::size_t s = 0; s < n_free; ++s) start[s] = point[free[s]];
    starts.push_back(std::move(start));
  }
  std::vector<std::vector<double>> solutions;
  std::vector<double> start_costs;
  Eigen::VectorXd max_sensitivity = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(n_free));
  for (const std::vector<double>& start : starts) {
    max_sensitivity = max_sensitivity.cwiseMax(jacobian(costs, start).cwiseAbs().colwise().maxCoeff().transpose());
    u = start;
    ceres::Solver::Summary summary;
    ceres::Solve(solver_options, &problem, &summary);
    solutions.push_back(u);
    start_costs.push_back(summary.final_cost);
  }
  result.best_start = static_cast<std::size_t>(
      std::min_element(start_costs.begin(), start_costs.end()) - start_costs.begin());
  u = solutions[result.best_start];
  result.cost = start_costs[result.best_start];
  const Eigen::MatrixXd j = jacobian(costs, u);
  max_sensitivity = max_sensitivity.cwiseMax(j.cwiseAbs().colwise().maxCoeff().transpose());

  // Identifiability, structural first: no target moves with the parameter anywhere we looked.
  std::vector<bool> identifiable(n_free, true);
  for (std::size_t s = 0; s < n_free; ++s) {
    if (max_sensitivity(static_cast<Eigen::Index>(s)) < options.min_sensitivity) {
      identifiable[s] = false;
      result.not_identifiable.push_back(space[free[s]].name);
      warnings.push_back("parameter '" + space[free[s]].name +
                         "' is not identifiable: no target depends on it (max |d r / d u| = " +
                         format_number(max_sensitivity(static_cast<Eigen::Index>(s))) + " over " +
                         std::to_string(starts.size() + 1) + " points)");
    }
  }
  // Then jointly: parameters whose combination the targets leave free at the solution.
  std::vector<std::size_t> candidates;
  for (std::size_t s = 0; s < n_free; ++s) {
    if (identifiable[s]) candidates.push_back(s);
  }
  const std::vector<std::size_t> joint = null_space_slots(j, candidates);
  if (!joint.empty()) {
    std::string names;
    for (std::size_t s : joint) {
      identifiable[s] = false;
      result.not_identifiable.push_back(space[free[s]].name);
      names += (names.empty() ? "'" : ", '") + space[free[s]].name + "'";
    }
    warnings.push_back("parameters " + names +
                       " are not identifiable: the targets constrain only a combination of them "
                       "(singular J^T J at the solution)");
  }

  // Covariance of the identifiable ones, the others held at their values.
  const Eigen::Index n_all = static_cast<Eigen::Index>(space.size());
  result.covariance_unit = Eigen::MatrixXd::Zero(n_all, n_all);
  std::vector<std::pair<const double*, const double*>> pairs;
  for (std::size_t a = 0; a < n_free; ++a) {
    if (!identifiable[a]) {
      problem.SetParameterBlockConstant(&u[a]);
      result.covariance_unit.row(static_cast<Eigen::Index>(free[a])).setConstant(kNaN);
      result.covariance_unit.col(static_cast<Eigen::Index>(free[a])).setConstant(kNaN);
      continue;
    }
    for (std::size_t b = a; b < n_free; ++b) {
      if (identifiable[b]) pairs.emplace_back(&u[a], &u[b]);
    }
  }
  if (!pairs.empty()) {
    ceres::Covariance::Options covariance_options;
    covariance_options.algorithm_type = ceres::DENSE_SVD;
    ceres::Covariance covariance(covariance_options);
    if (covariance.Compute(pairs, &problem)) {
      for (const auto& [pa, pb] : pairs) {
        double value = 0.0;
        covariance.GetCovarianceBlock(pa, pb, &value);
        const Eigen::Index ia = static_cast<Eigen::Index>(free[static_cast<std::size_t>(pa - u.data())]);
        const Eigen::Index ib = static_cast<Eigen::Index>(free[static_cast<std::size_t>(pb - u.data())]);
        result.covariance_unit(ia, ib) = value;
        result.covariance_unit(ib, ia) = value;
      }
    } else {
      warnings.push_back("the parameter covariance could not be computed (ceres::Covariance failed)");
      for (std::size_t s = 0; s < n_free; ++s) {
        result.covariance_unit.row(static_cast<Eigen::Index>(free[s])).setConstant(kNaN);
        result.covariance_unit.col(static_cast<Eigen::Index>(free[s])).setConstant(kNaN);
      }
    }
  }
  for (std::size_t s = 0; s < n_free; ++s) {
    const double sd_unit = std::sqrt(result.covariance_unit(static_cast<Eigen::Index>(free[s]),
                                                            static_cast<Eigen::Index>(free[s])));
    if (identifiable[s] && sd_unit > options.max_unit_std_dev) {
      result.not_identifiable.push_back(space[free[s]].name);
      warnings.push_back("parameter '" + space[free[s]].name +
                         "' is poorly identified: its std dev is " +
                         format_number(100.0 * sd_unit) + "% of its range (limit " +
                         format_number(100.0 * options.max_unit_std_dev) + "%)");
    }
  }

  // Solution in both coordinates, and the chain rule to physical covariance.
  result.parameters_unit = space.to_unit(space.centre_physical());
  for (std::size_t s = 0; s < n_free; ++s) result.parameters_unit[free[s]] = u[s];
  result.parameters_physical = space.to_physical(result.parameters_unit);
  Eigen::VectorXd d = Eigen::VectorXd::Zero(n_all);
  for (std::size_t s = 0; s < n_free; ++s) {
    d(static_cast<Eigen::Index>(free[s])) =
        space[free[s]].physical_per_unit(result.parameters_physical[free[s]]);
  }
  result.covariance_physical = d.asDiagonal() * result.covariance_unit * d.asDiagonal();
  // 0 * NaN is NaN, so undetermined rows stay undetermined; fixed rows are 0 by construction.
  result.standard_deviation_physical = result.covariance_physical.diagonal().cwiseSqrt();

  for (std::size_t k = 0; k < targets.size(); ++k) {
    double r = 0.0;
    std::vector<const double*> parameters(blocks.begin(), blocks.end());
    costs[k]->Evaluate(parameters.data(), &r, nullptr);
    result.normalised_residuals.push_back(r);
    result.predictions.push_back(targets[k].value + r * targets[k].standard_deviation);
  }

  for (std::size_t s = 0; s < n_free; ++s) {
    if (!identifiable[s]) continue;
    const Dimension& dimension = space[free[s]];
    if (u[s] <= options.bound_tolerance || u[s] >= 1.0 - options.bound_tolerance) {
      const bool low = u[s] <= options.bound_tolerance;
      warnings.push_back("parameter '" + dimension.name + "' is at its " +
                         (low ? "lower" : "upper") + " bound " +
                         format_number(low ? dimension.low : dimension.high) +
                         ": the best match may lie outside the range");
    }
  }

  // Other starts as good as the best but elsewhere: the targets admit several parameter sets.
  const double cost_limit = result.cost + options.equal_cost_tolerance * std::max(result.cost, 1.0);
  std::size_t n_other = 0;
  double farthest = 0.0;
  for (std::size_t i = 0; i < solutions.size(); ++i) {
    if (i == result.best_start || start_costs[i] > cost_limit) continue;
    double squared = 0.0;
    for (std::size_t s = 0; s < n_free; ++s) {
      if (identifiable[s]) squared += (solutions[i][s] - u[s]) * (solutions[i][s] - u[s]);
    }
    const double distance = std::sqrt(squared);
    if (distance > options.distinct_solution_distance) {
      ++n_other;
      farthest = std::max(farthest, distance);
    }
  }
  if (n_other > 0) {
    warnings.push_back(std::to_string(n_other) + " of " + std::to_string(solutions.size()) +
                       " starts reached the same cost at a different point (up to " +
                       format_number(farthest) +
                       " apart in unit coordinates): the solution is not unique");
  }
  return result;
}

}  // namespace surrogate
