#include "surrogate/inversion.hpp"

#include <ceres/ceres.h>

#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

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

void check_inputs(const std::vector<ResponseSurface>& surfaces, const std::vector<Target>& targets,
                  const ParameterSpace& space, const InversionOptions& options) {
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
      throw std::invalid_argument("invert: surface '" + property + "' has input '" + trained.name +
                                  "', absent from the parameter space");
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

// The least-squares problem: one size-1 block per free parameter (so bounds and "held constant
// for the covariance" act per parameter), one residual per target. Built in place: the blocks
// point into u, which never moves.
class InversionProblem {
 public:
  InversionProblem(const std::vector<ResponseSurface>& surfaces, const std::vector<Target>& targets,
                   const ParameterSpace& space, std::vector<std::string>& warnings)
      : u_(space.free_count(), 0.5) {
    std::vector<int> free_slot(space.size(), -1);
    const std::vector<std::size_t> free = space.free_indices();
    for (std::size_t s = 0; s < free.size(); ++s) free_slot[free[s]] = static_cast<int>(s);
    for (double& value : u_) {
      problem_.AddParameterBlock(&value, 1);
      problem_.SetParameterLowerBound(&value, 0, 0.0);
      problem_.SetParameterUpperBound(&value, 0, 1.0);
      blocks_.push_back(&value);
    }
    for (const Target& target : targets) {
      const ResponseSurface& surface = *std::find_if(
          surfaces.begin(), surfaces.end(),
          [&](const ResponseSurface& s) { return s.property.name == target.property; });
      auto* residual =
          new TargetResidual{&surface, link_inputs(surface, space, free_slot, warnings),
                             target.value, target.standard_deviation};
      auto* cost = new ceres::DynamicAutoDiffCostFunction<TargetResidual, kJetStride>(residual);
      for (std::size_t s = 0; s < u_.size(); ++s) cost->AddParameterBlock(1);
      cost->SetNumResiduals(1);
      problem_.AddResidualBlock(cost, nullptr, blocks_);
      costs_.push_back(cost);
    }
  }
  InversionProblem(const InversionProblem&) = delete;
  InversionProblem& operator=(const InversionProblem&) = delete;

  std::size_t n_free() const { return u_.size(); }
  const std::vector<double>& u() const { return u_; }

  // Same size, so the block pointers stay valid.
  void set_u(const std::vector<double>& u) { std::copy(u.begin(), u.end(), u_.begin()); }

  // Solves from `start`; returns the final cost 1/2 sum r^2 and leaves the solution in u().
  double solve_from(const std::vector<double>& start, int max_iterations) {
    set_u(start);
    ceres::Solver::Options options;
    options.linear_solver_type = ceres::DENSE_QR;
    options.max_num_iterations = max_iterations;
    options.function_tolerance = 1e-14;
    options.gradient_tolerance = 1e-14;
    options.parameter_tolerance = 1e-12;
    options.logging_type = ceres::SILENT;
    options.num_threads = 1;
    ceres::Solver::Summary summary;
    ceres::Solve(options, &problem_, &summary);
    return summary.final_cost;
  }

  // d r_k / d u_j at u, by the cost functions' own autodiff.
  Eigen::MatrixXd jacobian(const std::vector<double>& u) const {
    const std::size_t n = u.size();
    Eigen::MatrixXd j(static_cast<Eigen::Index>(costs_.size()), static_cast<Eigen::Index>(n));
    std::vector<const double*> parameters(n);
    std::vector<double> row(n);
    std::vector<double*> row_blocks(n);
    for (std::size_t i = 0; i < n; ++i) {
      parameters[i] = &u[i];
      row_blocks[i] = &row[i];
    }
    for (std::size_t k = 0; k < costs_.size(); ++k) {
      double residual = 0.0;
      costs_[k]->Evaluate(parameters.data(), &residual, row_blocks.data());
      j.row(static_cast<Eigen::Index>(k)) = Eigen::Map<const Eigen::RowVectorXd>(row.data(), n);
    }
    return j;
  }

  // r_k at the current u.
  std::vector<double> residuals() const {
    std::vector<const double*> parameters(blocks_.begin(), blocks_.end());
    std::vector<double> r(costs_.size());
    for (std::size_t k = 0; k < costs_.size(); ++k) {
      costs_[k]->Evaluate(parameters.data(), &r[k], nullptr);
    }
    return r;
  }

  // C_u = (J^T J)^-1 over the slots marked identifiable, at the current u, by ceres::Covariance
  // with the other blocks held constant; n_free x n_free, NaN outside those slots; nullopt when
  // Ceres cannot compute it.
  std::optional<Eigen::MatrixXd> covariance(const std::vector<bool>& identifiable) {
    const Eigen::Index n = static_cast<Eigen::Index>(u_.size());
    Eigen::MatrixXd c = Eigen::MatrixXd::Constant(n, n, kNaN);
    std::vector<std::pair<const double*, const double*>> pairs;
    for (std::size_t a = 0; a < u_.size(); ++a) {
      if (!identifiable[a]) {
        problem_.SetParameterBlockConstant(&u_[a]);
        continue;
      }
      for (std::size_t b = a; b < u_.size(); ++b) {
        if (identifiable[b]) pairs.emplace_back(&u_[a], &u_[b]);
      }
    }
    if (pairs.empty()) return c;
    ceres::Covariance::Options options;
    options.algorithm_type = ceres::DENSE_SVD;  // a handful of parameters
    ceres::Covariance covariance(options);
    if (!covariance.Compute(pairs, &problem_)) return std::nullopt;
    for (const auto& [pa, pb] : pairs) {
      double value = 0.0;
      covariance.GetCovarianceBlock(pa, pb, &value);
      const Eigen::Index a = pa - u_.data();
      const Eigen::Index b = pb - u_.data();
      c(a, b) = c(b, a) = value;
    }
    return c;
  }

 private:
  std::vector<double> u_;
  ceres::Problem problem_;  // owns the cost functions
  std::vector<double*> blocks_;
  std::vector<ceres::CostFunction*> costs_;
};

struct MultiStart {
  std::vector<std::vector<double>> solutions;  // per start, free slots
  std::vector<double> costs;                   // per start
  std::size_t best = 0;
  Eigen::VectorXd max_sensitivity;  // max_k |d r_k / d u_j| over the starts and the best solution
};

MultiStart solve_from_starts(InversionProblem& problem, const ParameterSpace& space,
                             const InversionOptions& options) {
  const std::vector<std::size_t> free = space.free_indices();
  MultiStart run;
  run.max_sensitivity = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(free.size()));
  const auto note_sensitivity = [&](const std::vector<double>& u) {
    run.max_sensitivity = run.max_sensitivity.cwiseMax(
        problem.jacobian(u).cwiseAbs().colwise().maxCoeff().transpose());
  };
  for (const UnitPoint& point : sobol(space, options.n_starts)) {
    std::vector<double> start(free.size());
    for (std::size_t s = 0; s < free.size(); ++s) start[s] = point[free[s]];
    note_sensitivity(start);
    run.costs.push_back(problem.solve_from(start, options.max_iterations));
    run.solutions.push_back(problem.u());
  }
  run.best = static_cast<std::size_t>(std::min_element(run.costs.begin(), run.costs.end()) -
                                      run.costs.begin());
  note_sensitivity(run.solutions[run.best]);
  return run;
}

// Structural then joint identifiability (see the header); returns the identifiable slots and
// records the others' names and warnings.
std::vector<bool> identifiable_slots(const MultiStart& run, const Eigen::MatrixXd& j,
                                     const std::vector<std::string>& names, std::size_t n_targets,
                                     const InversionOptions& options, InversionResult& result) {
  std::vector<bool> identifiable(names.size(), true);
  for (std::size_t s = 0; s < names.size(); ++s) {
    const double sensitivity = run.max_sensitivity(static_cast<Eigen::Index>(s));
    if (sensitivity < options.min_sensitivity) {
      identifiable[s] = false;
      result.not_identifiable.push_back(names[s]);
      std::ostringstream message;
      message << "parameter '" << names[s]
              << "' is not identifiable: no target depends on it (max |d r / d u| = "
              << format_number(sensitivity) << " over " << run.solutions.size() + 1 << " points)";
      result.warnings.push_back(message.str());
    }
  }
  std::vector<std::size_t> candidates;
  for (std::size_t s = 0; s < names.size(); ++s) {
    if (identifiable[s]) candidates.push_back(s);
  }
  const std::vector<std::size_t> joint = null_space_slots(j, candidates);
  if (joint.empty()) return identifiable;
  std::ostringstream message;  // a stream, not "(" + std::string: GCC 12 false -Wrestrict
  message << (joint.size() == 1 ? "parameter " : "parameters ");
  for (std::size_t k = 0; k < joint.size(); ++k) {
    identifiable[joint[k]] = false;
    result.not_identifiable.push_back(names[joint[k]]);
    message << (k == 0 ? "'" : ", '") << names[joint[k]] << "'";
  }
  message << (joint.size() == 1
                  ? " is not identifiable: J^T J at the solution is singular along it"
                  : " are not identifiable: the targets constrain only a combination of them, "
                    "J^T J at the solution is singular")
          << " (" << n_targets << " targets for " << candidates.size()
          << " parameters that affect them)";
  result.warnings.push_back(message.str());
  return identifiable;
}

// Other starts as good as the best but elsewhere (identifiable slots only): the targets admit
// several parameter sets.
void warn_if_not_unique(const MultiStart& run, const std::vector<bool>& identifiable,
                        const InversionOptions& options, std::vector<std::string>& warnings) {
  const std::vector<double>& best = run.solutions[run.best];
  const double best_cost = run.costs[run.best];
  const double cost_limit = best_cost + options.equal_cost_tolerance * std::max(best_cost, 1.0);
  std::size_t n_other = 0;
  double farthest = 0.0;
  for (std::size_t i = 0; i < run.solutions.size(); ++i) {
    if (i == run.best || run.costs[i] > cost_limit) continue;
    double squared = 0.0;
    for (std::size_t s = 0; s < best.size(); ++s) {
      const double delta = run.solutions[i][s] - best[s];
      if (identifiable[s]) squared += delta * delta;
    }
    if (std::sqrt(squared) > options.distinct_solution_distance) {
      ++n_other;
      farthest = std::max(farthest, std::sqrt(squared));
    }
  }
  if (n_other == 0) return;
  std::ostringstream message;
  message << n_other << " of " << run.solutions.size()
          << " starts reached the same cost at a different point (up to " << format_number(farthest)
          << " apart in unit coordinates): the solution is not unique";
  warnings.push_back(message.str());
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
  std::vector<std::string> names;
  for (std::size_t i : free) names.push_back(space[i].name);

  InversionProblem problem(surfaces, targets, space, warnings);
  for (const Target& target : targets) {
    const ResponseSurface& surface =
        *std::find_if(surfaces.begin(), surfaces.end(),
                      [&](const ResponseSurface& s) { return s.property.name == target.property; });
    const double low = surface.fit.output_min;
    const double high = surface.fit.output_max;
    if (std::isfinite(low) && std::isfinite(high) && (target.value < low || target.value > high)) {
      warnings.push_back("target '" + target.property + "' = " + format_number(target.value) + " " +
                         surface.property.unit + " is outside the training range " +
                         format_range(low, high) + " of its surface: the match extrapolates");
    }
  }
  // Surfaces shared by several targets repeat their link warnings.
  std::sort(warnings.begin(), warnings.end());
  warnings.erase(std::unique(warnings.begin(), warnings.end()), warnings.end());

  const MultiStart run = solve_from_starts(problem, space, options);
  result.best_start = run.best;
  result.cost = run.costs[run.best];
  problem.set_u(run.solutions[run.best]);
  const std::vector<double>& u = problem.u();
  const std::vector<bool> identifiable =
      identifiable_slots(run, problem.jacobian(u), names, targets.size(), options, result);

  std::optional<Eigen::MatrixXd> covariance = problem.covariance(identifiable);
  if (!covariance) {
    warnings.push_back("the parameter covariance could not be computed (ceres::Covariance failed)");
    covariance = Eigen::MatrixXd::Constant(static_cast<Eigen::Index>(free.size()),
                                           static_cast<Eigen::Index>(free.size()), kNaN);
  }
  for (std::size_t s = 0; s < free.size(); ++s) {
    const double sd_unit =
        std::sqrt((*covariance)(static_cast<Eigen::Index>(s), static_cast<Eigen::Index>(s)));
    if (identifiable[s] && sd_unit > options.max_unit_std_dev) {
      result.not_identifiable.push_back(names[s]);
      warnings.push_back("parameter '" + names[s] + "' is poorly identified: its std dev is " +
                         format_number(100.0 * sd_unit) + "% of its range (limit " +
                         format_number(100.0 * options.max_unit_std_dev) + "%)");
    }
  }

  // The solution in both coordinates, and the chain rule C_x = D C_u D to physical units.
  result.parameters_unit = space.to_unit(space.centre_physical());
  for (std::size_t s = 0; s < free.size(); ++s) result.parameters_unit[free[s]] = u[s];
  result.parameters_physical = space.to_physical(result.parameters_unit);
  const Eigen::Index n_all = static_cast<Eigen::Index>(space.size());
  result.covariance_unit = Eigen::MatrixXd::Zero(n_all, n_all);  // fixed rows stay 0
  Eigen::VectorXd d = Eigen::VectorXd::Zero(n_all);
  for (std::size_t a = 0; a < free.size(); ++a) {
    const Eigen::Index ia = static_cast<Eigen::Index>(free[a]);
    d(ia) = space[free[a]].physical_per_unit(result.parameters_physical[free[a]]);
    for (std::size_t b = 0; b < free.size(); ++b) {
      result.covariance_unit(ia, static_cast<Eigen::Index>(free[b])) =
          (*covariance)(static_cast<Eigen::Index>(a), static_cast<Eigen::Index>(b));
    }
  }
  result.covariance_physical = d.asDiagonal() * result.covariance_unit * d.asDiagonal();
  result.standard_deviation_physical = result.covariance_physical.diagonal().cwiseSqrt();

  result.normalised_residuals = problem.residuals();
  for (std::size_t k = 0; k < targets.size(); ++k) {
    result.predictions.push_back(targets[k].value +
                                 result.normalised_residuals[k] * targets[k].standard_deviation);
  }

  for (std::size_t s = 0; s < free.size(); ++s) {
    const bool at_low = u[s] <= options.bound_tolerance;
    if (!identifiable[s] || !(at_low || u[s] >= 1.0 - options.bound_tolerance)) continue;
    const Dimension& dimension = space[free[s]];
    warnings.push_back("parameter '" + dimension.name + "' is at its " +
                       (at_low ? "lower" : "upper") + " bound " +
                       format_number(at_low ? dimension.low : dimension.high) +
                       ": the best match may lie outside the range");
  }
  warn_if_not_unique(run, identifiable, options, warnings);
  return result;
}

}  // namespace surrogate
