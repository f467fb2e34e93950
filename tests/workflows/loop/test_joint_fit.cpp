// The joint fit's pieces on closed-form responses (no DEM): the base box, the effect's range,
// the cost in sd units, the noise between seeds, and a joint fit that must recover a planted
// stiffness exponent and the base parameters, where the base model alone cannot.
#include <gtest/gtest.h>

#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "workflows/loop/confirmation.hpp"
#include "workflows/loop/joint_fit.hpp"

namespace {

using namespace workflows;

surrogate::ParameterSpace base_space() {
  surrogate::ParameterSpace s;
  s.dimensions = {{"kn_Pa", 4e8, 4e9, surrogate::Scale::kLog, std::nullopt},
                  {"mu_deg", 15, 40, surrogate::Scale::kLinear, std::nullopt},
                  {"alpha", 0.02, 0.08, surrogate::Scale::kLinear, 0.04}};
  return s;
}

// The window follows the estimate past the space's bounds (a deliberate change: it used to move
// inside [0, 1], which pinned soft sets to the K^n floor) and stops only at physical limits.
TEST(JointFit, TheBaseBoxIsAWindowAroundTheEstimateCutOnlyAtPhysicalLimits) {
  const auto box = box_around(base_space(), {{"kn_Pa", 1.2649e9}, {"mu_deg", 40.0}}, 0.25);
  // kn at u = 0.5 (the geometric mean of 4e8 and 4e9): u in [0.25, 0.75].
  EXPECT_NEAR(base_space()[0].to_unit(box[0].low), 0.25, 1e-3);
  EXPECT_NEAR(base_space()[0].to_unit(box[0].high), 0.75, 1e-3);
  EXPECT_EQ(box[0].scale, surrogate::Scale::kLog);
  // mu on the space's upper bound (u = 1): the window is centred there, [0.75, 1.25] -> [33.75, 46.25].
  EXPECT_NEAR(box[1].low, 33.75, 1e-9);
  EXPECT_NEAR(box[1].high, 46.25, 1e-9);
  ASSERT_TRUE(box[2].is_fixed());
  EXPECT_EQ(*box[2].fixed_value, 0.04);
  // A K^n below the space (2e8, u = -0.30) gets its window there: a log scale has no floor.
  const auto soft = box_around(base_space(), {{"kn_Pa", 2e8}, {"mu_deg", 15.0}}, 0.25);
  EXPECT_NEAR(base_space()[0].to_unit(soft[0].low), base_space()[0].to_unit(2e8) - 0.25, 1e-9);
  EXPECT_LT(soft[0].high, 4e8);
  // mu on the space's floor (15 deg) goes below it, to 8.75 deg; at 2 deg the window would
  // reach -4.25 deg and moves inside mu >= 0; near 89 deg it moves below that limit.
  EXPECT_NEAR(soft[1].low, 15.0 - 6.25, 1e-9);
  const auto zero = box_around(base_space(), {{"mu_deg", 2.0}}, 0.25);
  EXPECT_NEAR(zero[1].low, 0.0, 1e-9);
  EXPECT_NEAR(zero[1].high, 12.5, 1e-9);
  const auto steep = box_around(base_space(), {{"mu_deg", 88.0}}, 0.25);
  EXPECT_NEAR(steep[1].high, 89.0, 1e-9);
  EXPECT_NEAR(steep[1].low, 89.0 - 12.5, 1e-9);
  EXPECT_THROW(box_around(base_space(), {}, 0.6), std::invalid_argument);
  EXPECT_THROW(box_around(base_space(), {}, 0), std::invalid_argument);
}

TEST(JointFit, AnEffectSearchesItsGridsRangeOnALogScaleWhenItSpansAFactorFour) {
  const auto hertz = joint_effect({"pressure_dependent_stiffness", "exponent", {0.25, 0.5, 1.0}, {}, {}});
  EXPECT_EQ(hertz.dimension.name, "pressure_dependent_stiffness.exponent");
  EXPECT_EQ(hertz.dimension.low, 0.25);
  EXPECT_EQ(hertz.dimension.high, 1.0);
  EXPECT_EQ(hertz.dimension.scale, surrogate::Scale::kLog);
  const auto platen = joint_effect({"platen_friction", "mu_deg", {10.0, 20.0, 30.0}, {}, {}});
  EXPECT_EQ(platen.dimension.scale, surrogate::Scale::kLinear);
  EXPECT_THROW(joint_effect({"x", "y", {}, {}, {}}), std::invalid_argument);
}

TEST(JointFit, TheCostIsTheSquaredResidualsInSdUnitsAndNanWhenAnOutputIsMissing) {
  MeasuredTest t;
  const FittingTest f{&t, {{"E_MPa", 40, 2}, {"phi_peak_deg", 35, 0.75}}};
  EXPECT_NEAR(target_cost(f, {{"E_MPa", 44}, {"phi_peak_deg", 35.75}}), 4 + 1, 1e-12);
  EXPECT_TRUE(std::isnan(target_cost(f, {{"E_MPa", 44}})));
  EXPECT_TRUE(std::isnan(target_cost(f, {{"E_MPa", 44}, {"phi_peak_deg", NAN}})));
}

TEST(JointFit, TheNoiseBetweenSeedsIsPooledOverSetsInSdUnits) {
  MeasuredTest t;
  const FittingTest f{&t, {{"E_MPa", 40, 2}}};
  // Set 1: 38, 40, 42 (s^2 = 4, 2 dof); set 2: 41, 43 (s^2 = 2, 1 dof): pooled (8 + 2) / 3.
  const NoiseInSdUnits n = noise_in_sd_units({{&f, {{{"E_MPa", 38}}, {{"E_MPa", 40}}, {{"E_MPa", 42}}}},
                                              {&f, {{{"E_MPa", 41}}, {{"E_MPa", 43}}}}});
  EXPECT_EQ(n.dof, 3u);
  EXPECT_NEAR(n.sd_units.at("E_MPa"), std::sqrt(10.0 / 3) / 2, 1e-12);
}

// E = 30 MPa (K^n / 1e9 Pa) (p / 100 kPa)^b with b the effect's exponent (0 without it), and
// phi = mu / 2 + 20: the data have K^n 1.5e9, mu 26, b 0.5.
SimulatedTest closed_form(const std::map<std::string, double>& p, const MeasuredTest& t,
                          const std::vector<std::string>& overrides) {
  double b = 0;
  for (const auto& o : overrides)
    if (o.rfind("pressure_dependent_stiffness.exponent=", 0) == 0) b = std::stod(o.substr(o.find('=') + 1));
  SimulatedTest s;
  s.macro["E_MPa"] = 30 * p.at("kn_Pa") / 1e9 * std::pow(t.confinement_kPa / 100, b);
  s.macro["phi_peak_deg"] = p.at("mu_deg") / 2 + 20;
  return s;
}

// base_refit and the pressure-dependent stiffness (exponent 0.25-1) fitted on `fit` with the
// closed-form simulator, in a box around K^n 1.2e9 Pa and mu 25 deg; `runs` counts both.
struct BaseAndHertz {
  JointFit base, hertz;
  int runs = 0;
};
BaseAndHertz fit_base_and_hertz(const std::vector<FittingTest>& fit, const JointFitSettings& settings) {
  const auto box = box_around(base_space(), {{"kn_Pa", 1.2e9}, {"mu_deg", 25.0}}, 0.25);
  const auto quiet = [](const std::string&) {};
  BaseAndHertz out;
  out.base = joint_fit("base_refit", box, std::nullopt, fit, settings, closed_form, quiet, out.runs);
  out.hertz = joint_fit("pressure_dependent_stiffness", box,
                        joint_effect({"pressure_dependent_stiffness", "exponent", {0.25, 0.5, 1.0}, {}, {}}),
                        fit, settings, closed_form, quiet, out.runs);
  return out;
}

// Tests at 100 and 200 kPa (kept in `tests`) with targets E50 45 MPa (sd 2) and phi_peak (sd 0.75).
std::vector<FittingTest> two_fitting_tests(std::vector<MeasuredTest>& tests, double phi_peak_deg) {
  tests.assign(2, MeasuredTest{});
  std::vector<FittingTest> fit;
  for (std::size_t k = 0; k < 2; ++k) {
    tests[k].confinement_kPa = 100.0 * double(k + 1);
    tests[k].file = "test_" + std::to_string(k) + ".csv";
    fit.push_back({&tests[k], {{"E_MPa", 45, 2}, {"phi_peak_deg", phi_peak_deg, 0.75}}});
  }
  return fit;
}

// `points` design points, fitting and inverting E50 and phi_peak.
JointFitSettings e50_and_phi_settings(std::size_t points) {
  JointFitSettings settings;
  settings.points = points;
  settings.properties = {"E_MPa", "phi_peak_deg"};
  return settings;
}

// The same effort for a model with one parameter less is the same residual degrees of freedom,
// not the same number of points: the effect's model spends more of its points on terms.
TEST(JointFit, EveryModelKeepsTheResidualDegreesOfFreedomOfThePointsGiven) {
  EXPECT_EQ(points_for_model(42, 5, 5, 2), 42u);  // 21 quadratic terms + 21
  EXPECT_EQ(points_for_model(42, 5, 4, 2), 36u);  // 15 + 21
  EXPECT_EQ(points_for_model(12, 5, 4, 2), 11u);  // fewer than 21 + 2: linear, 5 + 6
  EXPECT_EQ(points_for_model(8, 3, 2, 2), 7u);    // CI's: linear, 3 + 4
  EXPECT_EQ(points_for_model(8, 3, 2, 1), 7u);
  EXPECT_THROW(points_for_model(6, 5, 4, 2), std::invalid_argument);  // 6 on 6 linear terms

  std::vector<MeasuredTest> tests;
  const std::vector<FittingTest> fit = two_fitting_tests(tests, 33);
  JointFitSettings settings;
  settings.points = 20;  // for K^n, mu and the exponent: 10 quadratic terms + 10
  settings.points_free = 3;
  settings.properties = {"E_MPa", "phi_peak_deg"};
  const auto [base, hertz, runs] = fit_base_and_hertz(fit, settings);
  EXPECT_EQ(base.points, 16u);  // 6 quadratic terms in K^n and mu + 10
  EXPECT_EQ(hertz.points, 20u);
  EXPECT_EQ(base.degree, 2);
  EXPECT_EQ(hertz.degree, 2);
  EXPECT_EQ(residual_dof(base), 10u);
  EXPECT_EQ(residual_dof(hertz), 10u);
  EXPECT_EQ(runs, (16 + 20) * 2);
}

TEST(JointFit, AJointFitRecoversAPlantedExponentWhereTheBaseModelCannot) {
  std::vector<MeasuredTest> tests(3);
  std::vector<FittingTest> fit;
  const double conf[] = {100, 50, 400};
  for (std::size_t k = 0; k < 3; ++k) {
    tests[k].confinement_kPa = conf[k];
    tests[k].file = "test_" + std::to_string(int(conf[k])) + ".csv";
    const double e = 45 * std::sqrt(conf[k] / 100);
    fit.push_back({&tests[k], {{"E_MPa", e, 0.05 * e}, {"phi_peak_deg", 33, 0.75}}});
  }
  JointFitSettings settings;
  settings.points = 20;
  settings.properties = {"E_MPa", "phi_peak_deg"};
  const auto [base, hertz, runs] = fit_base_and_hertz(fit, settings);
  EXPECT_EQ(runs, 2 * 20 * 3);
  EXPECT_EQ(hertz.degree, 2);
  ASSERT_TRUE(hertz.effect_value.has_value());
  EXPECT_NEAR(*hertz.effect_value, 0.5, 0.03);
  EXPECT_NEAR(hertz.parameters.at("kn_Pa"), 1.5e9, 0.03 * 1.5e9);
  EXPECT_NEAR(hertz.parameters.at("mu_deg"), 26, 0.1);
  EXPECT_EQ(hertz.parameters.at("alpha"), 0.04);
  EXPECT_LT(hertz.cost, 0.1);
  // Without the exponent E cannot follow 0.71-2x across the tests: sd units in the tens.
  EXPECT_GT(base.cost, 30);
  ASSERT_EQ(hertz.held_out_parameters.size(), 3u);
  ASSERT_EQ(hertz.held_out_overrides.size(), 3u);
  // Left out, the 400 kPa test is predicted from 50 and 100 kPa: the exponent carries it.
  EXPECT_LT(std::abs(hertz.held_out_residual_surrogate[2].at("E_MPa")), 1.0);
  EXPECT_GT(std::abs(base.held_out_residual_surrogate[2].at("E_MPa")), 5.0);
  // Inside its box, with every target within what its design reached.
  EXPECT_TRUE(hertz.box_holds_fit());
  EXPECT_TRUE(hertz.targets_outside_training.empty());
}

// A phi_peak of 45 deg needs mu 50 in the closed form, far past the box around mu 25: the
// estimate sits on the box's bound and the target lies above every design point's phi_peak,
// so the box does not hold the fit, and it says which parameter and which target.
TEST(JointFit, ABoxThatDoesNotReachTheDataSaysSo) {
  std::vector<MeasuredTest> tests;
  const std::vector<FittingTest> fit = two_fitting_tests(tests, 45);
  JointFitSettings settings = e50_and_phi_settings(12);
  const auto [base, hertz, runs] = fit_base_and_hertz(fit, settings);
  EXPECT_FALSE(base.box_holds_fit());
  EXPECT_EQ(base.at_bound, std::vector<std::string>{"mu_deg"});
  EXPECT_EQ(base.targets_outside_training,
            (std::vector<std::string>{"phi_peak_deg@test_0.csv", "phi_peak_deg@test_1.csv"}));
  const nlohmann::json j = to_json(base);
  EXPECT_FALSE(j["box_holds_fit"].get<bool>());
  EXPECT_EQ(j["at_bound"], nlohmann::json::array({"mu_deg"}));
}

// The same data with boxes that follow the fit: each design is centred on the last estimate,
// which moves the box by its half-width (mu 18.75-31.25, then 25-37.5, ...) until it holds the
// fit, at mu 50 (at 43.75-56.25: the design centred on 50 is the first whose phi_peak reaches
// 45). With one round more than the first, the estimate is still on the bound, and says so.
TEST(JointFit, ABoxThatFollowsItsEstimateReachesTheData) {
  std::vector<MeasuredTest> tests;
  const std::vector<FittingTest> fit = two_fitting_tests(tests, 45);
  JointFitSettings settings = e50_and_phi_settings(12);
  settings.space = base_space();
  settings.half_width = 0.25;
  const auto box = box_around(base_space(), {{"kn_Pa", 1.2e9}, {"mu_deg", 25.0}}, 0.25);
  const auto quiet = [](const std::string&) {};
  int runs = 0;
  settings.follow_rounds = 6;
  const JointFit followed =
      joint_fit("base_refit", box, std::nullopt, fit, settings, closed_form, quiet, runs);
  EXPECT_TRUE(followed.box_holds_fit()) << followed.at_bound.size();
  EXPECT_EQ(followed.rounds, 5u);  // boxes centred on mu 25, 31.25, 37.5, 43.75 and 50 deg
  EXPECT_NEAR(followed.parameters.at("mu_deg"), 50, 0.5);
  EXPECT_EQ(runs, 5 * 12 * 2);
  settings.follow_rounds = 1;
  const JointFit once =
      joint_fit("base_refit", box, std::nullopt, fit, settings, closed_form, quiet, runs);
  EXPECT_EQ(once.rounds, 2u);
  EXPECT_FALSE(once.box_holds_fit());
  EXPECT_NEAR(once.parameters.at("mu_deg"), 37.5, 1e-6);
}

}  // namespace

namespace {

using workflows::EffectEvidence;

// The held-out totals per seed of the YADE twin at 150 spheres (seeds 3, 4, 5; base_refit 128.4,
// 212.0, 244.0): twisting and the pressure-dependent stiffness both gain above 2 se, and one
// leads the other by 3.2 +- 9.0. That is not a finding, so nothing is chosen.
TEST(EffectChoice, TwoConfirmedEffectsWithinTheirScatterAreNotDistinguished) {
  const std::vector<EffectEvidence> effects = {
      {{79.48, 151.88, 152.72}, 66.8, true},    // twisting_resistance
      {{97.51, 156.41, 139.77}, 63.6, true},    // pressure_dependent_stiffness
      {{218.65, 261.10, 204.57}, -33.3, false}, // platen_friction
  };
  const auto choice = workflows::choose_effect(effects, 2.0);
  ASSERT_TRUE(choice.best);
  EXPECT_EQ(*choice.best, 0u);
  EXPECT_FALSE(choice.chosen);
  ASSERT_EQ(choice.undistinguished.size(), 1u) << "the unconfirmed platen friction is no rival";
  EXPECT_EQ(choice.undistinguished[0].effect, 1u);
  EXPECT_NEAR(choice.undistinguished[0].lead_of_best.mean, 3.20, 0.01);
  EXPECT_NEAR(choice.undistinguished[0].lead_of_best.se, 8.97, 0.01);
}

TEST(EffectChoice, ALeadAboveTwiceItsErrorChoosesTheBest) {
  // The rival costs 20 +- 1 more on every seed: a lead of 20 with se 0.58.
  const std::vector<EffectEvidence> effects = {{{50, 60, 70}, 100, true}, {{69, 81, 90}, 80, true}};
  const auto choice = workflows::choose_effect(effects, 2.0);
  ASSERT_TRUE(choice.chosen);
  EXPECT_EQ(*choice.chosen, 0u);
  EXPECT_TRUE(choice.undistinguished.empty());
  // Alone, a confirmed effect is chosen; unconfirmed, nothing is.
  EXPECT_EQ(workflows::choose_effect({effects[0]}, 2.0).chosen, std::optional<std::size_t>(0));
  EXPECT_FALSE(workflows::choose_effect({{{50, 60, 70}, 100, false}}, 2.0).best);
}

// Two seeds x two tests. Seed 0, test 1: the base model failed, the effects cost 7 and 3; seed 1,
// test 0: every model failed. A failure pays the worst cost reached there (7), and 0 where no
// model ran, so the gains compare the same tests on every seed.
TEST(HeldOutCharge, AFailedRunPaysTheWorstCostAnyModelReachedThereAndNothingWhereNoneRan) {
  const double nan = std::nan("");
  auto runs = [](std::vector<std::vector<double>> cost) {
    return HeldOutRuns{cost, {}, {{false, false}, {false, false}}};
  };
  HeldOutRuns base = runs({{1, nan}, {nan, 2}}), a = runs({{1, 7}, {nan, 2}}), b = runs({{2, 3}, {nan, nan}});
  charge_failed_runs({&base, &a, &b});
  EXPECT_EQ(base.cost, (std::vector<std::vector<double>>{{1, 7}, {0, 2}}));
  EXPECT_EQ(a.cost, (std::vector<std::vector<double>>{{1, 7}, {0, 2}}));
  EXPECT_EQ(b.cost, (std::vector<std::vector<double>>{{2, 3}, {0, 2}}));
  EXPECT_EQ(base.charged, (std::vector<std::vector<bool>>{{false, true}, {true, false}}));
  EXPECT_EQ(b.charged, (std::vector<std::vector<bool>>{{false, false}, {true, true}}));
  // b ran test 1 on seed 0 where the base model could not: credited 4 there.
  EXPECT_DOUBLE_EQ(paired_difference({1 + 7, 0 + 2}, {2 + 3, 0 + 2}).mean, 1.5);
}

TEST(EffectChoice, PairedDifferencesSkipFailedSeedsAndNeedTwoPairs) {
  const double nan = std::nan("");
  const auto d = workflows::paired_difference({10, nan, 14}, {8, 9, 10});
  EXPECT_DOUBLE_EQ(d.mean, 3.0);  // seeds 1 and 3: 2 and 4
  EXPECT_DOUBLE_EQ(d.se, 1.0);    // sd sqrt(2) over sqrt(2)
  EXPECT_TRUE(std::isnan(workflows::paired_difference({10, nan}, {8, 9}).se));
  EXPECT_TRUE(std::isnan(workflows::paired_difference({nan}, {8}).mean));
}

}  // namespace
