#pragma once
// Fit of a response surface to training runs with Ceres:
//   min_c  sum_i rho( (g(y_i) - g_hat(c; z_i))^2 )
// rho = identity (plain least squares), Huber or Cauchy (ceres::HuberLoss / CauchyLoss with
// scale a). Started from the ordinary least-squares solution (column-pivoted QR), which is also
// where the automatic loss scale comes from. Covariance: s^2 (J^T J)^-1 at the solution from
// ceres::Covariance, s^2 as in FitSummary. Leave-one-out Q2: hat matrix without a loss (exact for
// least squares), refitting without each point with a loss (see FitOptions::loo_by_refit).
#include <optional>
#include <string>
#include <vector>

#include "surrogate/fit_summary.hpp"
#include "surrogate/parameter_space.hpp"
#include "surrogate/response_surface.hpp"

namespace surrogate {

struct TrainingSet {
  std::vector<std::vector<double>> inputs_physical;  // one full-length row per run, space order
  std::vector<double> outputs;                       // the property per run, property units
};

struct FitOptions {
  int degree = 2;  // 1: linear; 2: quadratic with all pairwise interactions
  OutputTransform transform = OutputTransform::kIdentity;  // kLog needs every output > 0
  // Default Huber: DEM outputs carry the odd failed or unconverged run; Huber keeps the
  // least-squares answer for well-behaved data and bounds an outlier's pull.
  RobustLoss loss = RobustLoss::kHuber;
  // Loss scale a in fit-space residual units (log units under kLog). <= 0 means automatic:
  // a = k * sigma_hat, sigma_hat = 1.4826 * median_i |r_i| of the residuals (of least squares
  // first, then of each robust fit until a changes by < 1%, at most 20 fits); k = 1.345 (Huber)
  // or 2.385 (Cauchy), the 95%-Gaussian-efficiency constants. sigma_hat is floored at
  // 1e-9 * max(1, max_i |g(y_i)|) so noise-free data still get a positive scale.
  double loss_scale = 0.0;
  bool compute_loo = true;    // leave-one-out Q2
  bool loo_by_refit = false;  // also refit per point without a loss (the hat matrix is exact
                              // there; this exists to check it)
  int max_iterations = 100;   // Ceres Levenberg-Marquardt iterations per solve

  std::optional<std::string> validate() const;
};

// Throws std::invalid_argument for invalid options or space, mismatched lengths, fewer runs
// than coefficients, a rank-deficient design, or a non-positive output under kLog.
ResponseSurface fit(const Property& property, const ParameterSpace& space, const TrainingSet& data,
                    const FitOptions& options = {});

}  // namespace surrogate
