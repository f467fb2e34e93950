// The loop's predict error (evaluation.hpp) on made-up curves: a test every model ran counts
// over its whole range; one where a model's shear stopped past the measured peak counts for
// every model up to that strain; one it stopped before the peak, or a run with no curve at all,
// is not judged. And the predict error over several seeds' clouds (predict_seeds.hpp).
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "workflows/loop/evaluation.hpp"
#include "workflows/loop/predict_seeds.hpp"
#include "sand_curve.hpp"

namespace {

using namespace workflows;

MeasuredTest predict_test() {
  MeasuredTest t;
  t.file = "dir/sand_100.csv";
  t.confinement_kPa = 100;
  t.role = TestRole::kPredict;
  t.curve = sand_curve(1.0, 0.2);
  return t;
}

TestEvaluation ran(const MeasuredTest& t, double scale) {
  SimulatedTest s;
  s.curve = sand_curve(scale, 0.2);
  return evaluate_test(t, s, 0.2, Repeatability{});
}

TEST(PredictError, EveryModelIsComparedUpToWhereAShearStoppedPastThePeak) {
  const MeasuredTest t = predict_test();
  ASSERT_LT(measured_macro(t).axial_strain_at_peak, 0.1);
  const std::vector<TestEvaluation> high = {ran(t, 1.1)}, exact = {ran(t, 1.0)},
                                    stopped = {failed_test(t, "an overlap reached 0.11", sand_curve(0.9, 0.1))};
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
                                    early = {failed_test(t, "an overlap reached 0.11", sand_curve(0.9, 0.01))},
                                    none = {failed_test(t, "its sample could not be prepared")};
  for (const auto* failed : {&early, &none}) {
    const PredictError p = predict_error({{"high", &high}, {"failed", failed}});
    EXPECT_EQ(p.tests, 0);
    EXPECT_TRUE(std::isnan(p.mean[0]) && std::isnan(p.mean[1]));
    EXPECT_TRUE(p.partial.empty());
  }
}

}  // namespace

namespace {

workflows::PredictError seed_errors(std::vector<double> per_model, int tests) {
  return {std::move(per_model), tests, {}};
}

// Over the seeds' clouds: each model's mean and standard error, and the gain over the reference
// paired by seed (its scatter is the differences', smaller than the errors' when they move
// together); a seed where no predict test was judged counts for no model.
TEST(PredictOverSeeds, MeanSeAndTheGainPairedBySeed) {
  const double nan = std::nan("");
  const workflows::PredictOverSeeds p = workflows::predict_statistics(
      {7, 8, 9, 10}, {"base_refit", "after"},
      {seed_errors({0.10, 0.05}, 1), seed_errors({0.14, 0.08}, 1), seed_errors({nan, nan}, 0),
       seed_errors({0.12, 0.08}, 2)},
      0);
  EXPECT_EQ(p.seeds_judged, 3);
  EXPECT_NEAR(p.mean[0], 0.12, 1e-12);
  EXPECT_NEAR(p.se[0], 0.02 / std::sqrt(3.0), 1e-12);  // sd 0.02 of 0.10, 0.14, 0.12
  EXPECT_NEAR(p.mean[1], 0.07, 1e-12);
  EXPECT_NEAR(p.gain[1], 0.05, 1e-12);  // 0.05, 0.06, 0.04
  EXPECT_NEAR(p.gain_se[1], 0.01 / std::sqrt(3.0), 1e-12);
  EXPECT_LT(p.gain_se[1], p.se[0]) << "pairing by seed removes the clouds' common scatter";
  EXPECT_NEAR(p.gain[0], 0, 1e-15);
  const nlohmann::json j = workflows::to_json(p);
  EXPECT_EQ(j["tests_judged"], nlohmann::json::array({1, 1, 0, 2}));
  EXPECT_TRUE(j["by_seed"]["after"][2].is_null());
  EXPECT_NEAR(j["gain_over_base_refit"]["after"]["mean"].get<double>(), 0.05, 1e-12);
  EXPECT_FALSE(j["gain_over_base_refit"].contains("base_refit"));
}

TEST(PredictOverSeeds, OneSeedJudgedHasNoStandardError) {
  const workflows::PredictOverSeeds p =
      workflows::predict_statistics({1, 2}, {"a", "b"}, {seed_errors({0.1, 0.2}, 1), seed_errors({0, 0}, 0)}, 0);
  EXPECT_EQ(p.seeds_judged, 1);
  EXPECT_NEAR(p.mean[1], 0.2, 1e-15);
  EXPECT_TRUE(std::isnan(p.se[1]) && std::isnan(p.gain_se[1]));
  EXPECT_TRUE(workflows::to_json(p)["over_seeds"]["b"]["se"].is_null());
}

}  // namespace

namespace {

// Three clouds' curves at 0.9, 1 and 1.1 times one curve: each deviates from their mean by a
// scale of sd 0.1, and cloud_scatter is that sd times RMS(q) over the measured peak q (pairs
// differ by 0.1, 0.1 and 0.2: RMS over pairs sqrt(0.02), over sqrt 2, 0.1: the scales' sample sd).
// One curve: NaN.
TEST(CloudScatter, IsTheRmsOfOneCloudsDeviationFromTheModelsMeanCurve) {
  const dem::Curve low = sand_curve(0.9, 0.2), mid = sand_curve(1.0, 0.2),
                   high = sand_curve(1.1, 0.2);
  const workflows::ResampledPair grid = workflows::resample_on_common_grid(mid, mid);
  double sq = 0;
  for (double q : grid.measured.q_kPa) sq += q * q;
  const double rms_q = std::sqrt(sq / double(grid.measured.q_kPa.size()));
  const double peak_kPa = 250;
  EXPECT_NEAR(workflows::cloud_scatter({&low, &mid, &high}, peak_kPa), 0.1 * rms_q / peak_kPa,
              1e-12);
  // Two clouds: the sd of 1 and 1.1, 0.1 / sqrt 2.
  EXPECT_NEAR(workflows::cloud_scatter({&mid, &high}, peak_kPa),
              0.1 / std::sqrt(2.0) * rms_q / peak_kPa, 1e-12);
  // A shear that stopped at 10 %: the pair compares on the range the two share.
  const dem::Curve stopped = sand_curve(1.1, 0.1);
  const workflows::ResampledPair shared = workflows::resample_on_common_grid(mid, stopped);
  double sq_shared = 0;
  for (double q : shared.simulated.q_kPa) sq_shared += q * q;
  const double rms_shared = std::sqrt(sq_shared / double(shared.simulated.q_kPa.size()));
  EXPECT_NEAR(workflows::cloud_scatter({&mid, &stopped}, peak_kPa),
              0.1 / std::sqrt(2.0) * rms_shared / peak_kPa, 1e-9);
  EXPECT_TRUE(std::isnan(workflows::cloud_scatter({&mid}, peak_kPa)));
  EXPECT_TRUE(std::isnan(workflows::cloud_scatter({&low, &mid}, 0.0)));
}

}  // namespace
