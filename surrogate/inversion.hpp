#pragma once
// Inversion of response surfaces: the parameters that reproduce measured properties.
//   min_u  1/2 sum_k r_k(u)^2,   r_k = (s_k(x(u)) - t_k) / sd_k,   u in [0, 1]^n_free
// s_k is the surface of target k's property, evaluated through the same templated expression the
// fit used (here differentiated in u); x(u) maps the inversion's unit cube to physical values and
// then to each surface's own scaled inputs, so surfaces trained on other bounds still compose.
// Bounds via Ceres box constraints; multi-start from Sobol points (the first is the centre), the
// lowest cost kept. Covariance (flat prior, Gauss-Newton): C_u = (J^T J)^-1 from ceres::Covariance,
// not rescaled since the residuals are already divided by the targets' sd; physical:
// C_x = D C_u D, D = diag(dx/du) = (high - low) or x ln(high/low) for log dimensions.
//
// Warnings (plain sentences, each naming the parameter, property or target):
//  - not identifiable, structurally: max over all starts and the solution of |d r_k / d u_j| is
//    below min_sensitivity for every target k: no target depends on parameter j;
//  - not identifiable, jointly: J^T J at the solution is singular once those are removed
//    (sigma_min / sigma_max < 1e-7 on J); the parameters carrying the null vector are named;
//  - poorly identified: sqrt(C_u,jj) > max_unit_std_dev (default 1/sqrt(12), the std dev of a
//    uniform over the range: the targets constrain the parameter no better than its bounds);
//  - a target outside the training output range of its surface; a solution at a bound; an
//    inversion range outside a surface's training bounds; several starts reaching the same cost
//    at different points (the targets admit several parameter sets).
#include <Eigen/Core>
#include <cstddef>
#include <optional>
#include <string>
#include <vector>

#include "surrogate/parameter_space.hpp"
#include "surrogate/response_surface.hpp"

namespace surrogate {

struct Target {
  std::string property;             // ResponseSurface::property.name
  double value = 0.0;               // property units
  double standard_deviation = 1.0;  // property units, > 0
};

struct InversionOptions {
  std::size_t n_starts = 16;      // Sobol starts in the free unit cube, >= 1
  int max_iterations = 200;       // Levenberg-Marquardt iterations per start
  double min_sensitivity = 1e-6;  // |d r_k / d u_j| (sd per full range) below: no dependence
  double max_unit_std_dev = 0.28867513459481287;  // 1/sqrt(12), in unit coordinates
  double bound_tolerance = 1e-6;  // unit distance from a bound counted as "at the bound"
  // Another start reaching cost <= best + equal_cost_tolerance * max(best, 1) at a point farther
  // than distinct_solution_distance (unit coordinates, identifiable parameters) is a second
  // solution.
  double equal_cost_tolerance = 1e-6;
  double distinct_solution_distance = 0.05;

  std::optional<std::string> validate() const;
};

struct InversionResult {
  // Full length, in space order; fixed dimensions at their values.
  std::vector<double> parameters_physical;
  std::vector<double> parameters_unit;
  // Full-length square matrices; rows and columns of fixed dimensions are 0, those of
  // non-identifiable ones NaN (undetermined).
  Eigen::MatrixXd covariance_unit;
  Eigen::MatrixXd covariance_physical;
  Eigen::VectorXd standard_deviation_physical;  // sqrt(diag(covariance_physical))
  std::vector<double> predictions;              // s_k at the solution, per target, property units
  std::vector<double> normalised_residuals;     // r_k at the solution
  double cost = 0.0;                            // 1/2 sum_k r_k^2
  std::size_t best_start = 0;                   // index of the start that produced the solution
  std::vector<std::string> not_identifiable;    // parameter names (structural, joint or poor)
  std::vector<std::string> warnings;
};

// Throws std::invalid_argument for an invalid space or options, no free dimension, a target
// without a surface (or with sd <= 0), two surfaces of one property, or a surface input missing
// from the space.
InversionResult invert(const std::vector<ResponseSurface>& surfaces,
                       const std::vector<Target>& targets, const ParameterSpace& space,
                       const InversionOptions& options = {});

}  // namespace surrogate
