#include "surrogate/fit.hpp"

#include <ceres/ceres.h>

#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <optional>
#include <stdexcept>

namespace surrogate {
namespace {

constexpr double kMadToSigma = 1.4826;  // sigma of a Gaussian per median absolute deviation
constexpr double kHuberK = 1.345;       // 95% efficiency at the Gaussian (Huber 1981)
constexpr double kCauchyK = 2.385;      // same for the Cauchy loss (Holland & Welsch 1977)
constexpr int kJetStride = 8;
constexpr int kMaxScalePasses = 20;     // robust fits at most, when the loss scale is automatic
constexpr double kScaleSettled = 0.01;  // relative change of the scale that ends the passes

// Training data in fit space: scaled inputs and transformed outputs.
struct Samples {
  std::vector<std::vector<double>> z;
  std::vector<double> g;
};

// r_i = g(y_i) - g_hat(c; z_i): the shared expression, differentiated in c.
struct PointResidual {
  PolynomialBasis basis;
  std::vector<double> z;
  double g = 0.0;

  template <typename T>
  bool operator()(T const* const* parameters, T* residual) const {
    const std::vector<T> z_t(z.begin(), z.end());
    residual[0] = T(g) - basis.evaluate(parameters[0], z_t.data());
    return true;
  }
};

ceres::LossFunction* make_loss(RobustLoss loss, double scale) {
  switch (loss) {
    case RobustLoss::kNone:
      return nullptr;
    case RobustLoss::kHuber:
      return new ceres::HuberLoss(scale);
    case RobustLoss::kCauchy:
      return new ceres::CauchyLoss(scale);
  }
  return nullptr;
}

struct Solution {
  std::vector<double> coefficients;
  double cost = 0.0;                                   // Ceres cost, 1/2 sum_i rho(r_i^2)
  std::optional<Eigen::MatrixXd> unscaled_covariance;  // (J^T J)^-1, when asked and computable
};

Solution solve(const PolynomialBasis& basis, const Samples& samples,
               std::optional<std::size_t> skip, std::vector<double> start, RobustLoss loss,
               double scale, int max_iterations, bool want_covariance) {
  Solution solution{std::move(start), 0.0, std::nullopt};
  double* c = solution.coefficients.data();
  const int n_terms = static_cast<int>(basis.n_terms());

  ceres::Problem problem;
  problem.AddParameterBlock(c, n_terms);
  ceres::LossFunction* loss_function = make_loss(loss, scale);  // shared, owned by the problem
  for (std::size_t i = 0; i < samples.z.size(); ++i) {
    if (skip && *skip == i) continue;
    auto* cost = new ceres::DynamicAutoDiffCostFunction<PointResidual, kJetStride>(
        new PointResidual{basis, samples.z[i], samples.g[i]});
    cost->AddParameterBlock(n_terms);
    cost->SetNumResiduals(1);
    problem.AddResidualBlock(cost, loss_function, c);
  }

  ceres::Solver::Options options;
  options.linear_solver_type = ceres::DENSE_QR;
  options.max_num_iterations = max_iterations;
  options.function_tolerance = 1e-15;
  options.gradient_tolerance = 1e-15;
  options.parameter_tolerance = 1e-14;
  options.logging_type = ceres::SILENT;
  options.num_threads = 1;
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  solution.cost = summary.final_cost;

  if (want_covariance) {
    ceres::Covariance::Options covariance_options;
    covariance_options.algorithm_type = ceres::DENSE_SVD;  // a few dozen coefficients at most
    ceres::Covariance covariance(covariance_options);
    const std::vector<std::pair<const double*, const double*>> blocks{{c, c}};
    if (covariance.Compute(blocks, &problem)) {
      Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> block(n_terms,
                                                                                   n_terms);
      covariance.GetCovarianceBlock(c, c, block.data());
      solution.unscaled_covariance = Eigen::MatrixXd(block);
    }
  }
  return solution;
}

double residual(const PolynomialBasis& basis, const std::vector<double>& c, const Samples& samples,
                std::size_t i) {
  return samples.g[i] - basis.evaluate(c.data(), samples.z[i].data());
}

double median_abs(std::vector<double> values) {
  for (double& v : values) v = std::abs(v);
  const auto middle = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), middle, values.end());
  if (values.size() % 2 == 1) return *middle;
  return 0.5 * (*middle + *std::max_element(values.begin(), middle));
}

void check_data(const ParameterSpace& space, const TrainingSet& data, const FitOptions& options,
                std::size_t n_terms, const std::string& who) {
  if (auto error = options.validate()) throw std::invalid_argument(who + *error);
  if (auto error = space.validate()) throw std::invalid_argument(who + *error);
  if (data.inputs_physical.size() != data.outputs.size()) {
    throw std::invalid_argument(who + std::to_string(data.inputs_physical.size()) +
                                " input rows but " + std::to_string(data.outputs.size()) +
                                " outputs");
  }
  if (data.outputs.size() < n_terms) {
    throw std::invalid_argument(who + std::to_string(data.outputs.size()) + " runs for " +
                                std::to_string(n_terms) + " coefficients");
  }
  for (std::size_t i = 0; i < data.outputs.size(); ++i) {
    if (data.inputs_physical[i].size() != space.size()) {
      throw std::invalid_argument(who + "run " + std::to_string(i) + " has " +
                                  std::to_string(data.inputs_physical[i].size()) +
                                  " inputs, the space has " + std::to_string(space.size()));
    }
    const double y = data.outputs[i];
    if (!std::isfinite(y) || (options.transform == OutputTransform::kLog && y <= 0.0)) {
      throw std::invalid_argument(who + "run " + std::to_string(i) + " has output " +
                                  std::to_string(y) + ", not usable with the " +
                                  std::string(to_string(options.transform)) + " transform");
    }
  }
}

}  // namespace

std::optional<std::string> FitOptions::validate() const {
  if (degree != 1 && degree != 2) return "degree must be 1 or 2, got " + std::to_string(degree);
  if (!std::isfinite(loss_scale)) return "loss_scale must be finite";
  if (max_iterations < 1) return "max_iterations must be >= 1";
  return std::nullopt;
}

ResponseSurface fit(const Property& property, const ParameterSpace& space, const TrainingSet& data,
                    const FitOptions& options) {
  ResponseSurface surface = make_surface(property, space, options.degree, options.transform);
  const PolynomialBasis& basis = surface.basis;
  const std::size_t n = data.outputs.size();
  const std::size_t p = basis.n_terms();
  const std::string who = "fit of '" + property.name + "': ";
  check_data(space, data, options, p, who);

  Samples samples;
  Eigen::MatrixXd design(n, p);
  Eigen::VectorXd g(n);
  for (std::size_t i = 0; i < n; ++i) {
    samples.z.push_back(surface.scaled_inputs(data.inputs_physical[i]));
    const double y = data.outputs[i];
    samples.g.push_back(options.transform == OutputTransform::kLog ? std::log(y) : y);
    const std::vector<double> row = basis.terms(samples.z[i].data());
    for (std::size_t k = 0; k < p; ++k) design(i, k) = row[k];
    g(i) = samples.g[i];
  }

  // Ordinary least squares: the start of the Ceres solve and the source of the loss scale.
  const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(design);
  if (static_cast<std::size_t>(qr.rank()) < p) {
    throw std::invalid_argument(who + "rank-deficient design: " + std::to_string(n) +
                                " runs determine only " + std::to_string(qr.rank()) + " of " +
                                std::to_string(p) + " coefficients");
  }
  const Eigen::VectorXd ols = qr.solve(g);
  std::vector<double> start(ols.data(), ols.data() + p);

  // Automatic scale: from the least-squares residuals, then re-estimated from each robust fit's
  // residuals until it settles, since an outlier inflates the least-squares residuals of every
  // point (and so their median) before the loss can discount it.
  const bool auto_scale = options.loss != RobustLoss::kNone && options.loss_scale <= 0.0;
  const auto scale_from = [&](const std::vector<double>& c) {
    std::vector<double> r(n);
    double max_abs_g = 1.0;
    for (std::size_t i = 0; i < n; ++i) {
      r[i] = residual(basis, c, samples, i);
      max_abs_g = std::max(max_abs_g, std::abs(samples.g[i]));
    }
    const double sigma = std::max(kMadToSigma * median_abs(r), 1e-9 * max_abs_g);
    return (options.loss == RobustLoss::kHuber ? kHuberK : kCauchyK) * sigma;
  };
  double scale = auto_scale ? scale_from(start) : options.loss_scale;
  Solution solution =
      solve(basis, samples, std::nullopt, start, options.loss, scale, options.max_iterations, true);
  for (int pass = 1; auto_scale && pass < kMaxScalePasses; ++pass) {
    const double next = scale_from(solution.coefficients);
    if (std::abs(next - scale) <= kScaleSettled * scale) break;
    scale = next;
    solution = solve(basis, samples, std::nullopt, solution.coefficients, options.loss, scale,
                     options.max_iterations, true);
  }
  surface.coefficients = solution.coefficients;

  FitSummary& summary = surface.fit;
  summary.n_points = n;
  summary.loss = options.loss;
  summary.loss_scale = options.loss == RobustLoss::kNone ? 0.0 : scale;
  double sum_squared = 0.0;
  double sum_squared_output = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const double r = residual(basis, surface.coefficients, samples, i);
    sum_squared += r * r;
    const double r_output = data.outputs[i] - surface.predict_scaled(samples.z[i]);
    sum_squared_output += r_output * r_output;
  }
  summary.rmse = std::sqrt(sum_squared / static_cast<double>(n));
  summary.rmse_output = std::sqrt(sum_squared_output / static_cast<double>(n));
  summary.output_min = *std::min_element(data.outputs.begin(), data.outputs.end());
  summary.output_max = *std::max_element(data.outputs.begin(), data.outputs.end());

  if (n > p) summary.residual_variance = 2.0 * solution.cost / static_cast<double>(n - p);
  if (solution.unscaled_covariance && n > p) {
    summary.covariance = summary.residual_variance * *solution.unscaled_covariance;
  } else {
    summary.covariance = Eigen::MatrixXd::Constant(p, p, FitSummary::kNaN);
  }
  summary.standard_errors = summary.covariance.diagonal().cwiseSqrt();

  if (options.compute_loo && n > p) {
    const double mean_g = g.mean();
    const double total = (g.array() - mean_g).square().sum();
    double press = 0.0;
    if (options.loss == RobustLoss::kNone && !options.loo_by_refit) {
      // h_ii = ||row i of Q||^2 for the thin Q of X = QR: the leverage of run i.
      const Eigen::MatrixXd q = qr.householderQ() * Eigen::MatrixXd::Identity(n, p);
      summary.loo_method = LooMethod::kHatMatrix;
      for (std::size_t i = 0; i < n; ++i) {
        const double h = q.row(static_cast<Eigen::Index>(i)).squaredNorm();
        const double e = residual(basis, surface.coefficients, samples, i) / (1.0 - h);
        press += e * e;
      }
    } else {
      summary.loo_method = LooMethod::kRefit;
      for (std::size_t i = 0; i < n; ++i) {
        const Solution without = solve(basis, samples, i, surface.coefficients, options.loss, scale,
                                       options.max_iterations, false);
        const double e = residual(basis, without.coefficients, samples, i);
        press += e * e;
      }
    }
    // A leverage of 1 gives an infinite PRESS; constant outputs leave Q2 undefined (NaN).
    summary.q2_loo = total > 0.0 && std::isfinite(press) ? 1.0 - press / total : FitSummary::kNaN;
  }
  return surface;
}

}  // namespace surrogate
