// The loop's predict error (evaluation.hpp) on made-up curves: a test every model ran counts
// over its whole range; one where a model's shear stopped past the measured peak counts for
// every model up to that strain; one it stopped before the peak, or a run with no curve at all,
// is not judged.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "workflows/loop/evaluation.hpp"

namespace {

using namespace workflows;

// A dense sand's test: q peaks near 3 % strain and softens to a residual; the sample contracts,
// then dilates. `scale` multiplies q; rows every 0.1 % up to `to`.
dem::Curve sand(double scale, double to) {
  dem::Curve c;
  for (int i = 0; 1e-3 * i <= to + 1e-12; ++i) {
    const double eps = 1e-3 * i, x = eps / 0.03;
    c.axial_strain.push_back(eps);
    c.q_kPa.push_back(scale * (200 * (1 - std::exp(-eps / 0.01)) + 150 * x * std::exp(1 - x)));
    c.volumetric_strain.push_back(0.01 * (1 - std::exp(-eps / 0.005)) - 0.2 * eps);
    c.sigma3_kPa.push_back(100);
    c.sigma1_kPa.push_back(100 + c.q_kPa.back());
  }
  return c;
}

MeasuredTest predict_test() {
  MeasuredTest t;
  t.file = "dir/sand_100.csv";
  t.confinement_kPa = 100;
  t.role = TestRole::kPredict;
  t.curve = sand(1.0, 0.2);
  return t;
}

TestEvaluation ran(const MeasuredTest& t, double scale) {
  SimulatedTest s;
  s.curve = sand(scale, 0.2);
  return evaluate_test(t, s, 0.2, Repeatability{});
}

TEST(PredictError, EveryModelIsComparedUpToWhereAShearStoppedPastThePeak) {
  const MeasuredTest t = predict_test();
  ASSERT_LT(measured_macro(t).axial_strain_at_peak, 0.1);
  const std::vector<TestEvaluation> high = {ran(t, 1.1)}, exact = {ran(t, 1.0)},
                                    stopped = {failed_test(t, "an overlap reached 0.11", sand(0.9, 0.1))};
  const PredictError p = predict_error({{"high", &high}, {"stopped", &stopped}, {"exact", &exact}});
  ASSERT_EQ(p.tests, 1);
  // q 10 % high and 10 % low are equally wrong over the same range; over its whole range the
  // high one is not (the residual part weighs more there).
  EXPECT_NEAR(p.mean[0], p.mean[1], 1e-12);
  EXPECT_GT(std::abs(high[0].errors.nrmse_q - p.mean[0]), 1e-3);
  EXPECT_LT(p.mean[2], 1e-12);
  ASSERT_EQ(p.partial.size(), 1u);
  EXPECT_NE(p.partial[0].find("sand_100.csv"), std::string::npos) << p.partial[0];
  EXPECT_NE(p.partial[0].find("0.1000, where the shear of stopped stopped"), std::string::npos)
      << p.partial[0];
}

TEST(PredictError, EveryModelThatRanCountsOverTheWholeRange) {
  const MeasuredTest t = predict_test();
  const std::vector<TestEvaluation> high = {ran(t, 1.1)}, low = {ran(t, 0.8)};
  const PredictError p = predict_error({{"high", &high}, {"low", &low}});
  ASSERT_EQ(p.tests, 1);
  EXPECT_EQ(p.mean[0], high[0].errors.nrmse_q);
  EXPECT_EQ(p.mean[1], low[0].errors.nrmse_q);
  EXPECT_NEAR(p.mean[1], 2 * p.mean[0], 1e-12);
  EXPECT_TRUE(p.partial.empty());
}

TEST(PredictError, AShearStoppedBeforeThePeakOrARunWithoutACurveIsNotJudged) {
  const MeasuredTest t = predict_test();
  ASSERT_GT(measured_macro(t).axial_strain_at_peak, 0.01);
  const std::vector<TestEvaluation> high = {ran(t, 1.1)},
                                    early = {failed_test(t, "an overlap reached 0.11", sand(0.9, 0.01))},
                                    none = {failed_test(t, "its sample could not be prepared")};
  for (const auto* failed : {&early, &none}) {
    const PredictError p = predict_error({{"high", &high}, {"failed", failed}});
    EXPECT_EQ(p.tests, 0);
    EXPECT_TRUE(std::isnan(p.mean[0]) && std::isnan(p.mean[1]));
    EXPECT_TRUE(p.partial.empty());
  }
}

}  // namespace
