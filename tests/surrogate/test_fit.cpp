// Response-surface fits: exact recovery, standard errors, leave-one-out Q2 by hand, robust loss,
// log transform.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "surrogate/design.hpp"
#include "surrogate/fit.hpp"
#include "surrogate/random.hpp"

namespace surrogate {
namespace {

ParameterSpace three_parameters() {
  return ParameterSpace{{
      {"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt},
      {"alpha", 0.1, 0.9, Scale::kLinear, std::nullopt},
      {"mu_deg", 10.0, 40.0, Scale::kLinear, std::nullopt},
  }};
}

// c_0; c_kn, c_alpha, c_mu; c_kn.kn, c_kn.alpha, c_kn.mu, c_alpha.alpha, c_alpha.mu, c_mu.mu
const std::vector<double> kTrueCoefficients{2.0, 0.5, -0.3, 0.8, 0.1, -0.2, 0.05, 0.3, 0.15, -0.4};

std::vector<std::vector<double>> design_points(const ParameterSpace& space, std::size_t n,
                                               std::uint64_t seed) {
  LatinHypercubeOptions options;
  options.n_points = n;
  options.seed = seed;
  return to_physical(space, latin_hypercube(space, options));
}

// The known polynomial, evaluated through the same basis (z from the surface's own scaling).
TrainingSet polynomial_data(const ParameterSpace& space, std::size_t n, double noise_sd,
                            std::uint64_t seed) {
  const ResponseSurface truth = [&] {
    ResponseSurface s = make_surface({"y", "1"}, space, 2, OutputTransform::kIdentity);
    s.coefficients = kTrueCoefficients;
    return s;
  }();
  TrainingSet data;
  data.inputs_physical = design_points(space, n, seed);
  Rng rng(seed + 1000);
  for (const auto& x : data.inputs_physical) {
    // Box-Muller from our portable uniform.
    const double u1 = 1.0 - uniform01(rng);
    const double u2 = uniform01(rng);
    const double gaussian = std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
    data.outputs.push_back(truth.predict(x) + noise_sd * gaussian);
  }
  return data;
}

TEST(Fit, RecoversAKnownQuadraticExactlyWithoutNoise) {
  const ParameterSpace space = three_parameters();
  const TrainingSet data = polynomial_data(space, 30, 0.0, 7);
  for (RobustLoss loss : {RobustLoss::kNone, RobustLoss::kHuber, RobustLoss::kCauchy}) {
    FitOptions options;
    options.loss = loss;
    const ResponseSurface surface = fit({"y", "1"}, space, data, options);
    ASSERT_EQ(surface.coefficients.size(), kTrueCoefficients.size());
    for (std::size_t k = 0; k < kTrueCoefficients.size(); ++k) {
      EXPECT_NEAR(surface.coefficients[k], kTrueCoefficients[k], 1e-8)
          << "loss " << to_string(loss) << ", coefficient " << k << ": expected "
          << kTrueCoefficients[k] << ", got " << surface.coefficients[k];
    }
    EXPECT_LT(surface.fit.rmse, 1e-10) << "rmse of an exact fit, got " << surface.fit.rmse;
    EXPECT_NEAR(surface.fit.q2_loo, 1.0, 1e-10) << "Q2 of an exact fit, got " << surface.fit.q2_loo;
    EXPECT_EQ(surface.fit.n_points, 30u);
  }
}

TEST(Fit, NoisyCoefficientsLieWithinThreeStandardErrors) {
  const ParameterSpace space = three_parameters();
  const double sigma = 0.05;
  const TrainingSet data = polynomial_data(space, 60, sigma, 11);
  FitOptions options;
  options.loss = RobustLoss::kNone;
  const ResponseSurface surface = fit({"y", "1"}, space, data, options);
  const Eigen::VectorXd& se = surface.fit.standard_errors;
  ASSERT_EQ(se.size(), 10);
  for (std::size_t k = 0; k < kTrueCoefficients.size(); ++k) {
    const double error = surface.coefficients[k] - kTrueCoefficients[k];
    const double s = se(static_cast<Eigen::Index>(k));
    EXPECT_GT(s, 0.0);
    EXPECT_LT(s, 0.1) << "standard error of coefficient " << k << " implausibly large: " << s;
    EXPECT_LT(std::abs(error), 3.0 * s)
        << "coefficient " << k << ": error " << error << " exceeds 3 standard errors (" << s << ")";
  }
  // s^2 = RSS / (n - p) estimates sigma^2.
  EXPECT_NEAR(std::sqrt(surface.fit.residual_variance), sigma, 0.3 * sigma)
      << "expected s ~ " << sigma << ", got " << std::sqrt(surface.fit.residual_variance);
  EXPECT_GT(surface.fit.q2_loo, 0.95) << "Q2 of a well-sampled noisy quadratic";
  EXPECT_LT(surface.fit.q2_loo, 1.0);
}

TEST(Fit, LeaveOneOutQ2MatchesAHandComputation) {
  // x = 0..4 on [0, 4] gives z = -1, -0.5, 0, 0.5, 1; a line through y = 1, 2, 2, 4, 5.
  const ParameterSpace space{{{"x", 0.0, 4.0, Scale::kLinear, std::nullopt}}};
  const std::vector<double> z{-1.0, -0.5, 0.0, 0.5, 1.0};
  const std::vector<double> y{1.0, 2.0, 2.0, 4.0, 5.0};
  TrainingSet data;
  for (int i = 0; i < 5; ++i) data.inputs_physical.push_back({static_cast<double>(i)});
  data.outputs = y;

  // By hand: the least-squares line through the other four points, evaluated at the fifth.
  double press = 0.0;
  for (std::size_t i = 0; i < 5; ++i) {
    double mz = 0.0, my = 0.0;
    for (std::size_t k = 0; k < 5; ++k) {
      if (k != i) mz += z[k] / 4.0, my += y[k] / 4.0;
    }
    double szy = 0.0, szz = 0.0;
    for (std::size_t k = 0; k < 5; ++k) {
      if (k != i) szy += (z[k] - mz) * (y[k] - my), szz += (z[k] - mz) * (z[k] - mz);
    }
    const double e = y[i] - (my + szy / szz * (z[i] - mz));
    press += e * e;
  }
  const double mean = (1.0 + 2.0 + 2.0 + 4.0 + 5.0) / 5.0;
  double total = 0.0;
  for (double v : y) total += (v - mean) * (v - mean);
  const double expected = 1.0 - press / total;
  // LOO errors 0.5, 2/7, -1, 2/7, 0.5: PRESS = 163/98, SS_tot = 10.8, Q2 = 1 - 815/5292.
  ASSERT_NEAR(expected, 1.0 - 815.0 / 5292.0, 1e-14);

  FitOptions options;
  options.degree = 1;
  options.loss = RobustLoss::kNone;
  const ResponseSurface by_hat = fit({"y", "1"}, space, data, options);
  EXPECT_EQ(by_hat.fit.loo_method, LooMethod::kHatMatrix);
  EXPECT_NEAR(by_hat.fit.q2_loo, expected, 1e-12)
      << "hat matrix: expected Q2 " << expected << ", got " << by_hat.fit.q2_loo;
  options.loo_by_refit = true;
  const ResponseSurface by_refit = fit({"y", "1"}, space, data, options);
  EXPECT_EQ(by_refit.fit.loo_method, LooMethod::kRefit);
  EXPECT_NEAR(by_refit.fit.q2_loo, expected, 1e-9)
      << "refit: expected Q2 " << expected << ", got " << by_refit.fit.q2_loo;
  // Full fit: slope 2 per half range, intercept 2.8; residuals 0.2, 0.2, -0.8, 0.2, 0.2.
  EXPECT_NEAR(by_hat.coefficients[0], 2.8, 1e-12);
  EXPECT_NEAR(by_hat.coefficients[1], 2.0, 1e-12);
  EXPECT_NEAR(by_hat.fit.rmse, std::sqrt(0.8 / 5.0), 1e-12);
}

TEST(Fit, HuberLossShrugsOffOneGrossOutlier) {
  const ParameterSpace space{{{"a", 0.0, 1.0, Scale::kLinear, std::nullopt},
                              {"b", 0.0, 1.0, Scale::kLinear, std::nullopt}}};
  TrainingSet data;
  data.inputs_physical = design_points(space, 25, 3);
  Rng rng(5);
  for (const auto& x : data.inputs_physical) {
    const double za = 2.0 * x[0] - 1.0, zb = 2.0 * x[1] - 1.0;
    data.outputs.push_back(1.0 + 2.0 * za - zb + 0.01 * (uniform01(rng) - 0.5));
  }
  data.outputs[7] += 10.0;  // a failed run

  FitOptions options;
  options.degree = 1;
  const std::vector<double> truth{1.0, 2.0, -1.0};
  options.loss = RobustLoss::kHuber;
  const ResponseSurface huber = fit({"y", "1"}, space, data, options);
  options.loss = RobustLoss::kNone;
  const ResponseSurface plain = fit({"y", "1"}, space, data, options);
  double huber_shift = 0.0, plain_shift = 0.0;
  for (std::size_t k = 0; k < 3; ++k) {
    huber_shift = std::max(huber_shift, std::abs(huber.coefficients[k] - truth[k]));
    plain_shift = std::max(plain_shift, std::abs(plain.coefficients[k] - truth[k]));
  }
  EXPECT_LT(huber_shift, 0.02) << "Huber: largest coefficient error " << huber_shift;
  EXPECT_GT(plain_shift, 0.2) << "least squares should be dragged by 10/25, got " << plain_shift;
  EXPECT_EQ(huber.fit.loss, RobustLoss::kHuber);
  EXPECT_GT(huber.fit.loss_scale, 0.0);
  EXPECT_LT(huber.fit.loss_scale, 0.05) << "automatic scale ~1.345 sigma of uniform(0.01) noise";
  EXPECT_EQ(huber.fit.loo_method, LooMethod::kRefit);
}

TEST(Fit, LogTransformFitsAPowerLawExactly) {
  // y = c kn^1 alpha^0.2 is linear in (ln kn, ln alpha): exact in log space on log dimensions.
  const ParameterSpace space{{{"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt},
                              {"alpha", 0.1, 1.0, Scale::kLog, std::nullopt}}};
  const double c = 2e-6;
  const auto law = [&](const std::vector<double>& x) { return c * x[0] * std::pow(x[1], 0.2); };
  TrainingSet data;
  data.inputs_physical = design_points(space, 15, 9);
  for (const auto& x : data.inputs_physical) data.outputs.push_back(law(x));

  FitOptions options;
  options.transform = OutputTransform::kLog;
  const ResponseSurface surface = fit({"E", "MPa"}, space, data, options);
  // ln y = ln c + ln kn + 0.2 ln alpha, ln kn = ln 1e7 + z_kn ln(100) / 2, likewise alpha.
  const double c0 = std::log(c) + std::log(1e7) + 0.2 * std::log(std::sqrt(0.1));
  const std::vector<double> expected{
      c0, std::log(100.0) / 2.0, 0.2 * std::log(10.0) / 2.0, 0.0, 0.0, 0.0};
  for (std::size_t k = 0; k < expected.size(); ++k) {
    EXPECT_NEAR(surface.coefficients[k], expected[k], 1e-9)
        << "coefficient " << k << ": expected " << expected[k] << ", got "
        << surface.coefficients[k];
  }
  for (const auto& x : design_points(space, 10, 99)) {
    EXPECT_NEAR(surface.predict(x) / law(x), 1.0, 1e-10) << "at kn " << x[0] << ", alpha " << x[1];
  }
  EXPECT_DOUBLE_EQ(surface.fit.output_min,
                   *std::min_element(data.outputs.begin(), data.outputs.end()));
}

TEST(Fit, RejectsUnusableInputs) {
  const ParameterSpace space = three_parameters();
  TrainingSet data = polynomial_data(space, 30, 0.0, 7);
  FitOptions options;
  options.transform = OutputTransform::kLog;
  data.outputs[3] = -1.0;
  EXPECT_THROW(fit({"y", "1"}, space, data, options), std::invalid_argument);
  TrainingSet few = polynomial_data(space, 30, 0.0, 7);
  few.inputs_physical.resize(9);
  few.outputs.resize(9);
  try {
    fit({"y", "1"}, space, few, FitOptions{});
    FAIL() << "9 runs for 10 coefficients must be rejected";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("9 runs for 10 coefficients"), std::string::npos)
        << error.what();
  }
  FitOptions bad;
  bad.degree = 3;
  EXPECT_THROW(fit({"y", "1"}, space, polynomial_data(space, 30, 0.0, 7), bad),
               std::invalid_argument);
}

}  // namespace
}  // namespace surrogate
