// Inversion: identity maps (exact answers and covariances by hand), design -> fit -> invert on a
// sand-like analytic map, and the warnings: not identifiable, outside the training range, at a
// bound, not unique.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>

#include "surrogate/design.hpp"
#include "surrogate/fit.hpp"
#include "surrogate/inversion.hpp"

namespace surrogate {
namespace {

bool any_warning_contains(const InversionResult& result, const std::vector<std::string>& parts) {
  return std::any_of(result.warnings.begin(), result.warnings.end(), [&](const std::string& w) {
    return std::all_of(parts.begin(), parts.end(),
                       [&](const std::string& p) { return w.find(p) != std::string::npos; });
  });
}

std::string all_warnings(const InversionResult& result) {
  std::string text;
  for (const std::string& w : result.warnings) text += "\n  " + w;
  return text.empty() ? " (none)" : text;
}

using Law = std::function<double(const std::vector<double>&)>;

ResponseSurface fit_law(const std::string& name, const Law& law, const ParameterSpace& space,
                        std::size_t n_points, int degree, OutputTransform transform) {
  LatinHypercubeOptions design;
  design.n_points = n_points;
  TrainingSet data;
  data.inputs_physical = to_physical(space, latin_hypercube(space, design));
  for (const auto& x : data.inputs_physical) data.outputs.push_back(law(x));
  FitOptions options;
  options.degree = degree;
  options.transform = transform;
  return fit({name, "1"}, space, data, options);
}

// The "identity simulator": X = x, Y = y, so the answer and its uncertainty are known exactly.
struct IdentityCase {
  ParameterSpace space{{{"x", 0.0, 10.0, Scale::kLinear, std::nullopt},
                        {"y", 1.0, 100.0, Scale::kLog, std::nullopt}}};
  std::vector<ResponseSurface> surfaces{fit_law(
                                            "X", [](const std::vector<double>& p) { return p[0]; },
                                            space, 8, 1, OutputTransform::kIdentity),
                                        fit_law(
                                            "Y", [](const std::vector<double>& p) { return p[1]; },
                                            space, 8, 1, OutputTransform::kLog)};
};

TEST(Inversion, IdentityMapIsRecoveredWithItsTargetUncertainty) {
  const IdentityCase c;
  const InversionResult result = invert(c.surfaces, {{"X", 3.7, 0.1}, {"Y", 42.0, 0.5}}, c.space);
  EXPECT_NEAR(result.parameters_physical[0], 3.7, 1e-7) << "x";
  EXPECT_NEAR(result.parameters_physical[1], 42.0, 1e-6) << "y";
  EXPECT_NEAR(result.cost, 0.0, 1e-12);
  // dX/dx = 1 and dY/dy = 1, so sd(x) = sd(X) and sd(y) = sd(Y); for the log dimension this
  // passes through u = ln(y) / ln(100) and back by the chain rule.
  EXPECT_NEAR(result.standard_deviation_physical(0), 0.1, 1e-6)
      << "got " << result.standard_deviation_physical(0);
  EXPECT_NEAR(result.standard_deviation_physical(1), 0.5, 1e-5)
      << "got " << result.standard_deviation_physical(1);
  EXPECT_NEAR(result.covariance_physical(0, 1), 0.0, 1e-10) << "independent targets";
  EXPECT_NEAR(result.covariance_unit(0, 0), std::pow(0.1 / 10.0, 2), 1e-12);
  EXPECT_TRUE(result.warnings.empty()) << all_warnings(result);
  EXPECT_TRUE(result.not_identifiable.empty());
}

TEST(Inversion, WarnsWhenATargetLeavesTheTrainingRange) {
  const IdentityCase c;
  // Y = 150 lies above every training output (at most 100): the solution also sits at y's bound.
  const InversionResult result = invert(c.surfaces, {{"X", 3.7, 0.1}, {"Y", 150.0, 1.0}}, c.space);
  EXPECT_TRUE(any_warning_contains(result, {"target 'Y'", "outside the training range"}))
      << all_warnings(result);
  EXPECT_TRUE(any_warning_contains(result, {"'y'", "upper bound"})) << all_warnings(result);
  EXPECT_NEAR(result.parameters_physical[1], 100.0, 1e-6) << "clamped at the bound";
  EXPECT_FALSE(any_warning_contains(result, {"target 'X'"})) << all_warnings(result);
}

// A sand-like map: E from K^n (with a little alpha), nu from alpha, psi from mu with coupling.
// None is exactly quadratic, so the recovery is as good as the surfaces, not exact.
double e_mpa(const std::vector<double>& x) {
  return 1e-5 * std::pow(x[0], 0.95) * (1 + 0.4 * x[1]);
}
double nu(const std::vector<double>& x) {
  return 0.35 - 0.2 * std::pow(x[1], 1.2) + 0.0005 * x[2];
}
double psi_deg(const std::vector<double>& x) {
  return 2.0 + 0.6 * (x[2] - 10.0) * (1.0 - 0.1 * x[1]);
}

struct SandCase {
  ParameterSpace space;
  std::vector<ResponseSurface> surfaces;
  std::vector<double> truth;
  std::vector<Target> targets;

  explicit SandCase(ParameterSpace s, std::vector<double> hidden)
      : space(std::move(s)), truth(std::move(hidden)) {
    surfaces.push_back(fit_law("E", e_mpa, space, 30, 2, OutputTransform::kLog));
    surfaces.push_back(fit_law("nu", nu, space, 30, 2, OutputTransform::kIdentity));
    surfaces.push_back(fit_law("psi", psi_deg, space, 30, 2, OutputTransform::kIdentity));
    targets = {{"E", e_mpa(truth), 0.01 * e_mpa(truth)},
               {"nu", nu(truth), 0.005},
               {"psi", psi_deg(truth), 0.3}};
  }
};

ParameterSpace sand_space() {
  return ParameterSpace{{{"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt},
                         {"alpha", 0.1, 0.9, Scale::kLinear, std::nullopt},
                         {"mu_deg", 10.0, 40.0, Scale::kLinear, std::nullopt}}};
}

TEST(Inversion, DesignFitInvertRecoversHiddenParameters) {
  const SandCase c(sand_space(), {2.5e7, 0.35, 27.0});
  const InversionResult result = invert(c.surfaces, c.targets, c.space);
  const std::vector<double>& x = result.parameters_physical;
  EXPECT_NEAR(x[0] / c.truth[0], 1.0, 0.02) << "kn_Pa: expected 2.5e7, got " << x[0];
  EXPECT_NEAR(x[1], c.truth[1], 0.01) << "alpha: expected 0.35, got " << x[1];
  EXPECT_NEAR(x[2], c.truth[2], 0.2) << "mu_deg: expected 27, got " << x[2];
  for (Eigen::Index i = 0; i < 3; ++i) {
    const double sd = result.standard_deviation_physical(i);
    EXPECT_TRUE(std::isfinite(sd) && sd > 0.0) << "sd of parameter " << i << ": " << sd;
  }
  // Linear propagation by hand. nu pins alpha: sd(alpha) = 0.005 / |d nu / d alpha|, with
  // d nu / d alpha = 0.24 alpha^0.2. ln E = 0.95 ln kn + ln(1 + 0.4 alpha) + const, so
  // sd(ln kn) = sqrt(0.01^2 + (0.4 / (1 + 0.4 alpha) sd(alpha))^2) / 0.95 (~1.42%).
  const double sd_alpha = 0.005 / (0.24 * std::pow(0.35, 0.2));
  const double sd_ln_kn = std::hypot(0.01, 0.4 / (1.0 + 0.4 * 0.35) * sd_alpha) / 0.95;
  EXPECT_NEAR(result.standard_deviation_physical(1), sd_alpha, 0.1 * sd_alpha) << "sd of alpha";
  EXPECT_NEAR(result.standard_deviation_physical(0) / x[0], sd_ln_kn, 0.07 * sd_ln_kn)
      << "relative sd of kn_Pa";
  // psi = 2 + 0.6 (mu - 10)(1 - 0.1 alpha): sd(mu) ~ 0.3 / (0.6 * 0.965).
  EXPECT_NEAR(result.standard_deviation_physical(2), 0.3 / (0.6 * 0.965), 0.05) << "sd of mu_deg";
  EXPECT_TRUE(result.warnings.empty()) << all_warnings(result);
  for (std::size_t k = 0; k < 3; ++k) {
    EXPECT_LT(std::abs(result.normalised_residuals[k]), 0.5) << "target " << k;
  }
}

TEST(Inversion, ParameterNoTargetDependsOnIsNamed) {
  // beta_r is swept in the design but no property depends on it.
  ParameterSpace space = sand_space();
  space.dimensions.push_back({"beta_r", 0.0, 0.5, Scale::kLinear, std::nullopt});
  const SandCase c(space, {2.5e7, 0.35, 27.0, 0.2});
  const InversionResult result = invert(c.surfaces, c.targets, c.space);
  EXPECT_TRUE(any_warning_contains(result, {"'beta_r'", "identifi"})) << all_warnings(result);
  EXPECT_EQ(result.not_identifiable, std::vector<std::string>{"beta_r"});
  EXPECT_TRUE(std::isnan(result.standard_deviation_physical(3))) << "beta_r is undetermined";
  EXPECT_FALSE(any_warning_contains(result, {"'alpha'"})) << all_warnings(result);
  EXPECT_NEAR(result.parameters_physical[0] / 2.5e7, 1.0, 0.02);
  EXPECT_NEAR(result.parameters_physical[1], 0.35, 0.01);
  EXPECT_NEAR(result.parameters_physical[2], 27.0, 0.2);
  for (Eigen::Index i = 0; i < 3; ++i) {
    EXPECT_TRUE(std::isfinite(result.standard_deviation_physical(i))) << "parameter " << i;
  }
}

TEST(Inversion, ParameterOutsideEverySurfaceIsStructurallyNotIdentifiable) {
  // Surfaces trained with beta_r fixed cannot see it; the inversion frees it.
  ParameterSpace trained = sand_space();
  trained.dimensions.push_back({"beta_r", 0.0, 0.5, Scale::kLinear, 0.2});
  const SandCase c(trained, {2.5e7, 0.35, 27.0, 0.2});
  ParameterSpace inversion_space = trained;
  inversion_space.dimensions[3].fixed_value.reset();
  const InversionResult result = invert(c.surfaces, c.targets, inversion_space);
  EXPECT_TRUE(any_warning_contains(result, {"'beta_r' is not identifiable", "no target depends"}))
      << all_warnings(result);
  EXPECT_TRUE(std::isnan(result.standard_deviation_physical(3)))
      << "undetermined: expected NaN, got " << result.standard_deviation_physical(3);
  EXPECT_TRUE(std::isfinite(result.standard_deviation_physical(0)));
  EXPECT_NEAR(result.parameters_physical[1], 0.35, 0.01);
}

TEST(Inversion, CombinationOnlyAndNonUniqueAnswersAreReported) {
  const ParameterSpace space{{{"a", -1.0, 1.0, Scale::kLinear, std::nullopt},
                              {"b", -1.0, 1.0, Scale::kLinear, std::nullopt}}};
  // Only a + b is measured: a line of solutions.
  const std::vector<ResponseSurface> sum{fit_law(
      "S", [](const std::vector<double>& x) { return x[0] + x[1]; }, space, 6, 1,
      OutputTransform::kIdentity)};
  const InversionResult line = invert(sum, {{"S", 0.4, 0.01}}, space);
  EXPECT_TRUE(any_warning_contains(line, {"'a'", "'b'", "combination"})) << all_warnings(line);
  EXPECT_NEAR(line.parameters_physical[0] + line.parameters_physical[1], 0.4, 1e-6);

  // a^2 = 0.25 (b measured directly): a = +-0.5, two equally good answers.
  const std::vector<ResponseSurface> square{
      fit_law(
          "Q", [](const std::vector<double>& x) { return x[0] * x[0]; }, space, 12, 2,
          OutputTransform::kIdentity),
      fit_law(
          "B", [](const std::vector<double>& x) { return x[1]; }, space, 12, 1,
          OutputTransform::kIdentity)};
  const InversionResult two = invert(square, {{"Q", 0.25, 0.01}, {"B", 0.1, 0.01}}, space);
  EXPECT_NEAR(std::abs(two.parameters_physical[0]), 0.5, 1e-6);
  EXPECT_TRUE(any_warning_contains(two, {"not unique"})) << all_warnings(two);
}

TEST(Inversion, RejectsTargetsWithoutSurfaces) {
  const IdentityCase c;
  EXPECT_THROW(invert(c.surfaces, {{"Z", 1.0, 0.1}}, c.space), std::invalid_argument);
  EXPECT_THROW(invert(c.surfaces, {{"X", 1.0, 0.0}}, c.space), std::invalid_argument);
  ParameterSpace other{{{"x", 0.0, 10.0, Scale::kLinear, std::nullopt}}};
  EXPECT_THROW(invert(c.surfaces, {{"X", 1.0, 0.1}}, other), std::invalid_argument)
      << "the surfaces need 'y', absent from the space";
}

}  // namespace
}  // namespace surrogate
