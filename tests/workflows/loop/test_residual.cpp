// The residual's features on hand examples: errors in repeatability sds and trends with
// confinement (the exponent of E50 against sigma3, the angles' change per decade).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <vector>

#include "workflows/lab/macro_properties.hpp"
#include "workflows/loop/residual.hpp"

namespace {

using namespace workflows;

TEST(Residual, ErrorsAreInTheLabsRepeatabilitySdsAtTheMeasuredValue) {
  Repeatability r;
  r.E_relative = 0.1;
  // 90 against 100 MPa: the sd is 10 % of the measured 100, so -1 sd.
  EXPECT_DOUBLE_EQ(error_in_sd_units(r, "E_MPa", 90, 100), -1.0);
  EXPECT_DOUBLE_EQ(error_in_sd_units(r, "phi_peak_deg", 41.5, 40), 2.0);  // 0.75 deg default
  EXPECT_THROW(error_in_sd_units(r, "coordination", 4, 5), std::invalid_argument);
}

TEST(Residual, TheExponentOfE50AgainstConfinementIsRecovered) {
  const std::vector<double> sigma3 = {50, 100, 200, 400};
  std::vector<double> e50;
  for (double s : sigma3) e50.push_back(30 * std::pow(s / 100, 0.55));
  const auto n = trend_slope(sigma3, e50, /*log_value=*/true);
  ASSERT_TRUE(n);
  EXPECT_NEAR(*n, 0.55, 1e-12);
}

TEST(Residual, AnAngleLosesItsDegreesPerDecadeOfConfinement) {
  // phi = 42 - 3 log10(sigma3 / 100), with noise of +-0.2 deg that cancels in pairs.
  const std::vector<double> sigma3 = {50, 50, 400, 400};
  const std::vector<double> phi = {42 + 3 * std::log10(2.0) + 0.2, 42 + 3 * std::log10(2.0) - 0.2,
                                   42 - 3 * std::log10(4.0) + 0.2, 42 - 3 * std::log10(4.0) - 0.2};
  const auto slope = trend_slope(sigma3, phi, /*log_value=*/false);
  ASSERT_TRUE(slope);
  EXPECT_NEAR(*slope, -3.0, 1e-12);
}

TEST(Residual, NoTrendFromOneConfinementOrFromValuesItCannotLog) {
  EXPECT_FALSE(trend_slope({100}, {30}, true));
  EXPECT_FALSE(trend_slope({100, 100}, {30, 35}, true)) << "one confinement twice";
  EXPECT_FALSE(trend_slope({100, 200}, {30, -1}, true)) << "log of a negative E50";
  EXPECT_TRUE(trend_slope({100, 200}, {30, -1}, false));
  EXPECT_THROW(trend_slope({100, 200}, {30}, true), std::invalid_argument);
}

TEST(Residual, ATrendsStandardErrorComesFromEachPointsScatter) {
  // Two angles a decade apart, each +-1 deg: the slope is their difference, sd sqrt(2).
  const auto angle = trend_slope_se({100, 1000}, {40, 37}, {1, 1}, /*log_value=*/false);
  ASSERT_TRUE(angle);
  EXPECT_NEAR(*angle, std::sqrt(2.0), 1e-12);
  // E50 at 50 and 100 kPa, each 10 % (log10 sd 0.1 / ln 10): the exponent's sd over log10(2).
  const auto exponent = trend_slope_se({50, 100}, {30, 40}, {3, 4}, /*log_value=*/true);
  ASSERT_TRUE(exponent);
  EXPECT_NEAR(*exponent, std::sqrt(2.0) * 0.1 / std::log(10.0) / std::log10(2.0), 1e-12);
  // Four points at 50, 100, 200, 400 kPa: the slope's sd falls as 1/sqrt(Sxx).
  const std::vector<double> s4 = {50, 100, 200, 400};
  const auto four = trend_slope_se(s4, {38, 37, 36, 35}, {1, 1, 1, 1}, false);
  double mx = 0, sxx = 0;
  for (double s : s4) mx += std::log10(s) / 4;
  for (double s : s4) sxx += std::pow(std::log10(s) - mx, 2);
  ASSERT_TRUE(four);
  EXPECT_NEAR(*four, 1 / std::sqrt(sxx), 1e-12);
  EXPECT_FALSE(trend_slope_se({100, 100}, {30, 35}, {1, 1}, false)) << "no trend, no se";
  EXPECT_FALSE(trend_slope_se({100, 200}, {30, 35}, {1, NAN}, false));
  EXPECT_THROW(trend_slope_se({100, 200}, {30, 35}, {1}, false), std::invalid_argument);
}

// The trend on data of another code (YADE, Hertz-Mindlin; data/yade-hertz/README.md), read and
// extracted as the loop does: its E50 grows with confinement as sigma3^n with n between 0.3 and
// 0.6 (a Hertz contact's stiffness grows as its force^(1/3); packings add to that).
TEST(Residual, HertzMindlinDataOfAnotherCodeShowTheirStiffnessExponent) {
  const MeasuredSet set =
      read_manifest(std::filesystem::path(DEMCAL_SOURCE_DIR) / "data/yade-hertz/manifest.toml");
  std::vector<double> sigma3, e50;
  for (const MeasuredTest& t : set.tests) {
    MacroOptions o;
    o.confinement_kPa = t.confinement_kPa;
    const MacroProperties m = extract_macro_properties(t.curve, o);
    ASSERT_FALSE(m.unresolved.count("E_MPa")) << t.file;
    sigma3.push_back(t.confinement_kPa), e50.push_back(m.E_MPa);
  }
  ASSERT_EQ(sigma3.size(), 4u);
  const auto n = trend_slope(sigma3, e50, /*log_value=*/true);
  ASSERT_TRUE(n);
  EXPECT_GT(*n, 0.3);
  EXPECT_LT(*n, 0.6);
}

}  // namespace
