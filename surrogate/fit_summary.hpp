#pragma once
// What a response-surface fit reports, and what a saved surrogate carries with it.
//   rmse  = sqrt(mean_i r_i^2),  r_i = g(y_i) - g_hat(x_i)       (g the output transform)
//   Q2    = 1 - PRESS / sum_i (g(y_i) - mean g)^2,   PRESS = sum_i (g(y_i) - g_hat_{-i}(x_i))^2
// where g_hat_{-i} is the surface fitted without point i (leave-one-out).
#include <Eigen/Core>
#include <cstddef>
#include <limits>
#include <string>
#include <string_view>

namespace surrogate {

enum class RobustLoss { kNone, kHuber, kCauchy };
std::string_view to_string(RobustLoss loss);
RobustLoss parse_robust_loss(std::string_view text);  // throws std::invalid_argument

// How PRESS was obtained. kHatMatrix: e_i / (1 - h_ii) with H = X (X^T X)^-1 X^T, exact for the
// unweighted least-squares fit. kRefit: the fit repeated without each point (any loss).
enum class LooMethod { kNotComputed, kHatMatrix, kRefit };
std::string_view to_string(LooMethod method);
LooMethod parse_loo_method(std::string_view text);  // throws std::invalid_argument

struct FitSummary {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

  std::size_t n_points = 0;
  double rmse = kNaN;         // fit space: log units of the property under a log transform
  double rmse_output = kNaN;  // same residuals back in property units, y_i - s(x_i)
  double q2_loo = kNaN;       // NaN when not computed or undefined (a point with h_ii = 1)
  LooMethod loo_method = LooMethod::kNotComputed;
  RobustLoss loss = RobustLoss::kNone;
  double loss_scale = 0.0;  // fit-space residual at which the loss leaves the quadratic
  // s^2 = sum_i rho(r_i^2) / (n - p): the residual variance scaling (J^T J)^-1; rho(s) = s
  // without a loss, so this is the usual RSS / (n - p).
  double residual_variance = kNaN;
  Eigen::MatrixXd covariance;       // of the coefficients, s^2 (J^T J)^-1, basis order
  Eigen::VectorXd standard_errors;  // sqrt(diag(covariance))
  double output_min = kNaN;         // training outputs in property units: the inversion warns
  double output_max = kNaN;         // when a target lies outside [output_min, output_max]

  // One line, e.g. "n=40 rmse=0.012 Q2_LOO=0.991 (hat matrix) loss=huber(0.02)".
  std::string brief_report() const;
};

}  // namespace surrogate
