// Calibration against analytic stand-ins for the DEM (known inverses): sweep -> fit -> invert
// recovers the parameters, identifiability warnings, the calibrate loop with refinement and
// resume, the surrogates file, the calibrate config's errors, and the CLI.
#include <gtest/gtest.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "workflows/calibration/calibration.hpp"
#include "workflows/calibration/calibration_report.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/cli/calibration_cli.hpp"

namespace {

namespace fs = std::filesystem;
using namespace workflows;

fs::path fresh_dir_path(const std::string& name) {
  return fs::temp_directory_path() / ("demcal_test_calibration_" + std::to_string(::getpid())) / name;
}

fs::path fresh_dir(const std::string& name) {
  const fs::path dir = fresh_dir_path(name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

surrogate::ParameterSpace labenne_like_space() {
  using surrogate::Scale;
  return {{{"kn_Pa", 3e8, 3e9, Scale::kLog, std::nullopt},
           {"alpha", 0.01, 0.2, Scale::kLog, std::nullopt},
           {"mu_deg", 15, 45, Scale::kLinear, std::nullopt},
           {"beta_r", 0.0, 0.5, Scale::kLinear, std::nullopt},
           {"eta_r", 0.2, 1.5, Scale::kLinear, std::nullopt}}};
}

// A sand-like map the surrogates represent exactly (log E and log q_residual linear in the log
// stiffnesses and in beta_r; the rest linear), so its inverse is known: E and nu from K^n and
// alpha, the friction angles from mu and eta_r, the residual strength from beta_r alone.
std::map<std::string, double> sand_map(const std::vector<double>& x) {
  const double kn = x[0], alpha = x[1], mu = x[2], beta = x[3], eta = x[4];
  return {{"E_MPa", 96 * std::pow(kn / 9.6e8, 0.8) * std::pow(alpha / 0.04, 0.25)},
          {"nu", 0.28 - 0.05 * std::log(alpha / 0.04)},
          {"phi_peak_deg", 15 + 0.5 * mu + 4 * eta},
          {"psi_deg", 0.4 * mu - 3 * eta},
          {"q_residual_kPa", 150 * std::exp(0.8 * beta)},
          {"q_peak_kPa", 200 + 5 * mu},
          {"porosity", 0.4}};
}

PointResult sand(const SweepPoint& p) {
  PointResult r;
  r.outputs = sand_map(p.physical);
  return r;
}

std::vector<surrogate::Target> targets_at(const std::vector<double>& x,
                                          const std::vector<std::string>& names) {
  const auto y = sand_map(x);
  std::vector<surrogate::Target> t;
  for (const auto& n : names) t.push_back({n, y.at(n), 0.01 * std::abs(y.at(n)) + 1e-3});
  return t;
}

SurrogateSet fitted_sand_surrogates(const fs::path& dir) {
  DesignSpec design;
  design.points = 40;
  const RunConfig run = parse_config("", "test", {});
  SweepOptions quiet;
  quiet.quiet = true;
  run_sweep(dir.string(), make_design_plan(labenne_like_space(), design, run), run, sand, quiet);
  return fit_store(read_sweep_store(dir.string(), false), FitSettings{});
}

TEST(Calibration, SweepFitInvertRecoversTheParametersOfAnAnalyticSimulator) {
  const SurrogateSet set = fitted_sand_surrogates(fresh_dir("pipeline"));
  ASSERT_EQ(set.surfaces.size(), 7u);
  for (const auto& s : set.surfaces) {
    if (s.property.name == "porosity") continue;  // constant: Q2 undefined
    EXPECT_GT(s.fit.q2_loo, 0.999) << s.property.name << ": " << s.fit.brief_report();
  }
  const auto& E = set.surfaces[0];
  ASSERT_EQ(E.property.name, "E_MPa");
  EXPECT_EQ(E.transform, surrogate::OutputTransform::kLog);
  EXPECT_EQ(E.property.unit, "MPa");
  // Sensitivities: E depends on kn and alpha, not on mu, beta_r or eta_r.
  const auto sens = surrogate::sensitivities(E);
  EXPECT_GT(sens[0].relative_range, 1.0) << "E over kn's range";
  EXPECT_LT(std::abs(sens[2].relative_range), 1e-6) << "E over mu's range";

  const std::vector<double> hidden = {1.3e9, 0.06, 31.0, 0.2, 0.9};
  const auto report = invert_targets(
      set, targets_at(hidden, {"E_MPa", "nu", "phi_peak_deg", "psi_deg", "q_residual_kPa"}), 16);
  const auto& got = report.result.parameters_physical;
  EXPECT_NEAR(got[0] / hidden[0], 1.0, 1e-3) << "kn_Pa: got " << got[0];
  EXPECT_NEAR(got[1] / hidden[1], 1.0, 1e-3) << "alpha: got " << got[1];
  EXPECT_NEAR(got[2], hidden[2], 0.02) << "mu_deg";
  EXPECT_NEAR(got[3], hidden[3], 0.002) << "beta_r";
  EXPECT_NEAR(got[4], hidden[4], 0.002) << "eta_r";
  EXPECT_TRUE(report.result.not_identifiable.empty());
  // The targets' uncertainties map onto the parameters by hand: nu gives sd(ln alpha) =
  // sd(nu) / 0.05, and ln E = 0.8 ln kn + 0.25 ln alpha then gives
  // sd(ln kn) = sqrt(sd(ln E)^2 + (0.25 sd(ln alpha))^2) / 0.8.
  const double sd_nu = 0.01 * sand_map(hidden).at("nu") + 1e-3;
  const double sd_ln_kn = std::hypot(0.01, 0.25 * sd_nu / 0.05) / 0.8;
  EXPECT_NEAR(report.result.standard_deviation_physical(0) / got[0] / sd_ln_kn, 1.0, 0.02)
      << "sd(kn)/kn " << report.result.standard_deviation_physical(0) / got[0] << " vs "
      << sd_ln_kn;
  EXPECT_NEAR(report.result.standard_deviation_physical(1) / got[1] / (sd_nu / 0.05), 1.0, 0.02);
  EXPECT_NEAR(report.result.standard_deviation_physical(3), 0.01 / 0.8, 2e-4)
      << "beta_r from q_residual alone: sd(ln q) = 1 %, d ln q / d beta_r = 0.8";

  const nlohmann::json j = to_json(report);
  EXPECT_NEAR(j["parameters"]["mu_deg"].get<double>(), 31.0, 0.02);
  EXPECT_TRUE(j["parameter_std"]["beta_r"].is_number());
}

TEST(Calibration, ResidualStrengthMissingLeavesBetaRNotIdentifiable) {
  const SurrogateSet set = fitted_sand_surrogates(fresh_dir("identifiable"));
  const std::vector<double> hidden = {1.3e9, 0.06, 31.0, 0.2, 0.9};
  // Labenne's Table A: E, nu, phi, psi and no residual strength.
  const auto report =
      invert_targets(set, targets_at(hidden, {"E_MPa", "nu", "phi_peak_deg", "psi_deg"}), 8);
  const auto& ni = report.result.not_identifiable;
  EXPECT_NE(std::find(ni.begin(), ni.end(), "beta_r"), ni.end());
  bool warned = false;
  for (const auto& w : report.result.warnings)
    warned = warned || (w.find("'beta_r'") != std::string::npos &&
                        w.find("not identifiable") != std::string::npos);
  EXPECT_TRUE(warned) << inversion_table(report);
  EXPECT_NE(inversion_table(report).find("NOT IDENTIFIABLE"), std::string::npos);
  EXPECT_NEAR(report.result.parameters_physical[2], 31.0, 0.05) << "mu is still found";
  EXPECT_TRUE(to_json(report)["parameter_std"]["beta_r"].is_null());
}

TEST(Calibration, SurrogatesFileRoundTripsAndForeignFilesAreRefused) {
  const fs::path dir = fresh_dir("file");
  const SurrogateSet set = fitted_sand_surrogates(dir);
  const std::string path = (dir / "surrogates.json").string();
  save_surrogates(set, path);
  const SurrogateSet back = load_surrogates(path);
  ASSERT_EQ(back.surfaces.size(), set.surfaces.size());
  const std::vector<double> x = {1e9, 0.05, 30, 0.1, 1.0};
  for (std::size_t k = 0; k < set.surfaces.size(); ++k) {
    EXPECT_EQ(back.surfaces[k].property.name, set.surfaces[k].property.name) << "order kept";
    EXPECT_EQ(back.surfaces[k].predict(x), set.surfaces[k].predict(x)) << set.surfaces[k].property.name;
  }
  EXPECT_DOUBLE_EQ(back.confinement_kPa, 100.0);
  const nlohmann::json j = to_json(set);
  EXPECT_TRUE(j["properties"]["E_MPa"]["q2_loo"].is_number());
  EXPECT_EQ(j["properties"]["E_MPa"]["sensitivities"].size(), 5u);
  const std::string table = surrogate_table(set);
  EXPECT_NE(table.find("phi_peak_deg"), std::string::npos) << table;

  std::ofstream(dir / "foreign.json") << R"({"format": "something.else"})";
  try {
    load_surrogates((dir / "foreign.json").string());
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("not a demcal surrogates file"), std::string::npos)
        << e.what();
  }
  EXPECT_THROW(invert_targets(set, {{"E_typo", 1, 1}}, 4), std::invalid_argument);
}

// ---- calibrate with a stand-in the global quadratic cannot follow ----------------------------

constexpr double kHiddenKn = 2.2e9, kHiddenMu = 27.0;

// E wiggles in ln kn (a quadratic over the whole box misses it by several per cent); E grows
// with sqrt(confinement) and phi does not depend on it, as for a sand.
PointResult wiggly(const SweepPoint& p) {
  const double s = std::log(p.value("kn_Pa") / 1e9), mu = p.value("mu_deg");
  PointResult r;
  r.outputs["E_MPa"] = 60 * std::exp(0.8 * s + 0.12 * std::sin(3 * s)) *
                       std::sqrt(p.confinement_kPa / 100);
  r.outputs["phi_peak_deg"] = 12 + 0.55 * mu + 0.004 * mu * mu;
  r.curve.axial_strain = {0, 0.01, 0.02, 0.03};
  r.curve.volumetric_strain = {0, 0.002, 0.001, -0.002};
  r.curve.q_kPa = {0, 120, 180, 170};
  return r;
}

std::string wiggly_config(const SweepPoint& truth) {
  const auto y = wiggly(truth).outputs;
  std::ostringstream t;
  t.precision(17);
  t << R"(set = ["sample.particles=300"]
[design]
kind = "lhs"
points = 12
seed = 3
[parameters.kn_Pa]
low = 1e8
high = 1e10
scale = "log"
[parameters.mu_deg]
low = 10
high = 45
[parameters.alpha]
fixed = 0.04
[fit]
properties = ["E_MPa", "phi_peak_deg"]
[targets.E_MPa]
value = )" << y.at("E_MPa") << "\nstandard_deviation = " << 0.01 * y.at("E_MPa") << R"(
[targets.phi_peak_deg]
value = )" << y.at("phi_peak_deg") << R"(
standard_deviation = 0.2
[verification]
tolerance_sd = 1.0
max_rounds = 4
refine_points = 8
shrink = 0.2
[predict]
confinements_kPa = [200, 300]
)";
  return t.str();
}

TEST(Calibration, CalibrateRefinesAroundTheEstimateUntilTheSimulatorMatches) {
  const fs::path dir = fresh_dir("calibrate");
  SweepPoint truth;
  truth.names = {"kn_Pa", "mu_deg"};
  truth.physical = {kHiddenKn, kHiddenMu};
  truth.confinement_kPa = 100;
  const CalibrationConfig config = parse_calibration_config(wiggly_config(truth), "wiggly.toml", "");
  ASSERT_EQ(config.space.free_count(), 2u);
  CalibrationHooks hooks;
  hooks.quiet = true;
  hooks.plots = false;
  hooks.evaluate = wiggly;
  const CalibrationOutcome out = calibrate(config, dir.string(), hooks);
  ASSERT_FALSE(out.interrupted);
  const nlohmann::json& d = out.document;
  EXPECT_TRUE(out.verified) << d["rounds"].dump(1);
  EXPECT_GE(d["rounds"].size(), 2u) << "the first estimate misses at a 1 % tolerance on E";
  EXPECT_FALSE(d["rounds"][0]["verified"].get<bool>());
  EXPECT_NEAR(d["parameters"]["kn_Pa"].get<double>() / kHiddenKn, 1.0, 0.02) << d["rounds"].dump(1);
  EXPECT_NEAR(d["parameters"]["mu_deg"].get<double>(), kHiddenMu, 0.5);
  EXPECT_DOUBLE_EQ(d["parameters"]["alpha"].get<double>(), 0.04) << "fixed";
  EXPECT_DOUBLE_EQ(d["parameters"]["beta_r"].get<double>(), config.run.material.beta_r)
      << "no table: fixed at the run config's value";

  for (const char* key : {"parameters", "parameter_std", "surrogates", "targets", "checks",
                          "dem_runs", "wall_s"})
    EXPECT_TRUE(d.contains(key)) << key;
  EXPECT_EQ(d["parameters"].size(), 5u);
  EXPECT_TRUE(d["surrogates"]["E_MPa"]["q2_loo"].is_number());
  ASSERT_EQ(d["checks"].size(), 3u);
  const auto& cal = d["checks"][0];
  EXPECT_EQ(cal["role"], "calibration");
  EXPECT_LE(std::abs(cal["error"]["E_MPa"]["normalised"].get<double>()), 1.0);
  EXPECT_TRUE(cal["surrogate"]["E_MPa"].is_number());
  const auto& p300 = d["checks"][2];
  EXPECT_EQ(p300["role"], "prediction");
  EXPECT_DOUBLE_EQ(p300["confinement_kPa"].get<double>(), 300);
  EXPECT_NEAR(p300["dem"]["E_MPa"].get<double>() / cal["dem"]["E_MPa"].get<double>(),
              std::sqrt(3.0), 1e-9);
  // 4 noise replicates, 12 design points, 8 per refinement round, 3 replicates per verification
  // and per prediction confinement (the defaults), and each verification's estimate on the
  // design cloud (samples of their own, the default).
  EXPECT_EQ(d["dem_runs"].get<std::size_t>(),
            4 + 12 + 8 * (d["rounds"].size() - 1) + (3 + 1) * d["rounds"].size() + 3 * 2);
  EXPECT_TRUE(fs::exists(dir / "report" / "summary.md"));
  EXPECT_TRUE(fs::exists(dir / "calibration.json"));
  EXPECT_TRUE(fs::exists(dir / "surrogates.json"));

  // Resume: the same command on the same folder runs nothing and gives the same answer.
  int calls = 0;
  hooks.evaluate = [&](const SweepPoint& p) {
    ++calls;
    return wiggly(p);
  };
  const CalibrationOutcome again = calibrate(config, dir.string(), hooks);
  EXPECT_EQ(calls, 0);
  EXPECT_EQ(again.document["parameters"], d["parameters"]);
  // Its wall time is its own; the time of all calls adds the first call's stages (to 1 ns: the
  // document sums them in another order, so a >= on the sums failed by an ulp now and then).
  double first_stages = 0;
  for (const auto& stage : d["stages"]) first_stages += stage["wall_s"].get<double>();
  EXPECT_DOUBLE_EQ(d["wall_s_all_calls"].get<double>(), d["wall_s"].get<double>());
  EXPECT_NEAR(again.document["wall_s_all_calls"].get<double>() - again.document["wall_s"].get<double>(),
              first_stages, 1e-9);
}

// ---- replicates, noise, a box that follows the estimate, attainability ------------------------

// A cloud's own deviation: every property of every run on the cloud of `seed` is offset by a
// normal deviate of sd `sd[property]` (the same at every point: what one cloud does), zero for
// the design's own cloud (seed 1) when `design_cloud_exact`.
std::map<std::string, double> cloud_offsets(std::uint64_t seed, const std::map<std::string, double>& sd,
                                            bool design_cloud_exact) {
  std::map<std::string, double> out;
  std::mt19937_64 rng(seed * 7919 + 13);
  std::normal_distribution<double> normal(0.0, 1.0);
  for (const auto& [name, s] : sd) out[name] = design_cloud_exact && seed == 1 ? 0.0 : s * normal(rng);
  return out;
}

// sand_map on the point, plus the cloud's offsets.
PointEvaluator noisy_sand(std::map<std::string, double> sd, bool design_cloud_exact = false) {
  return [sd, design_cloud_exact](const SweepPoint& p) {
    PointResult r;
    r.outputs = sand_map(p.physical);
    for (const auto& [name, off] : cloud_offsets(p.seed.value_or(1), sd, design_cloud_exact))
      r.outputs[name] += off;
    return r;
  };
}

std::string sand_config(const std::string& mu_box, const std::string& extra) {
  return R"(set = ["sample.particles=300"]
[design]
kind = "lhs"
points = 10
seed = 2
[parameters.mu_deg]
)" + mu_box + R"(
[parameters.eta_r]
fixed = 1.0
[parameters.kn_Pa]
fixed = 9.6e8
[parameters.alpha]
fixed = 0.04
[parameters.beta_r]
fixed = 0.1
[fit]
properties = ["phi_peak_deg", "psi_deg"]
)" + extra;
}

CalibrationOutcome calibrate_with(const std::string& toml, const std::string& dir,
                                  const PointEvaluator& evaluate) {
  const CalibrationConfig config = parse_calibration_config(toml, "sand.toml", "");
  CalibrationHooks hooks;
  hooks.quiet = true;
  hooks.plots = false;
  hooks.evaluate = evaluate;
  return calibrate(config, fresh_dir(dir).string(), hooks);
}

// [design] samples = "own": the design and refinement points prepare their own samples, so no
// round runs its estimate on a design cloud (one DEM run fewer per round), and the verdict is
// the same on this simulator, which has no cloud.
TEST(Calibration, DesignPointsOfTheirOwnRunNoDesignCloud) {
  SweepPoint truth;
  truth.names = {"kn_Pa", "mu_deg"};
  truth.physical = {kHiddenKn, kHiddenMu};
  truth.confinement_kPa = 100;
  std::string text = wiggly_config(truth);
  text.replace(text.find("[design]\n"), 9, "[design]\nsamples = \"own\"\n");
  const CalibrationConfig config = parse_calibration_config(text, "wiggly.toml", "");
  ASSERT_TRUE(config.design_own_samples);
  CalibrationHooks hooks;
  hooks.quiet = true;
  hooks.plots = false;
  hooks.evaluate = wiggly;
  const nlohmann::json d = calibrate(config, fresh_dir("calibrate_own_design").string(), hooks).document;
  EXPECT_TRUE(d["verified"].get<bool>()) << d["rounds"].dump(1);
  EXPECT_EQ(d["dem_runs"].get<std::size_t>(),
            4 + 12 + 8 * (d["rounds"].size() - 1) + 3 * d["rounds"].size() + 3 * 2);
  for (const auto& stage : d["stages"])
    EXPECT_EQ(stage["stage"].get<std::string>().find("design cloud"), std::string::npos) << stage.dump();
}

TEST(CalibrationNoise, ReplicatesAtTheCentreRecoverTheCloudScatter) {
  const double sd_phi = 0.8, sd_psi = 1.5;
  const std::string toml = sand_config("low = 20\nhigh = 40", R"(
[targets.phi_peak_deg]
value = 34.0
standard_deviation = 1.0
[noise]
replicates = 20
[verification]
max_rounds = 0
)");
  const auto out = calibrate_with(toml, "noise", noisy_sand({{"phi_peak_deg", sd_phi}, {"psi_deg", sd_psi}}));
  const auto& noise = out.document["noise"];
  ASSERT_TRUE(noise.contains("phi_peak_deg")) << noise.dump(1);
  // 20 at the centre and R at the estimate (3, or more while the verdict is undecided): 19 +
  // R - 1 degrees of freedom; the sd to within 30 %.
  const auto at_estimate = out.document["rounds"][0]["replicates"].get<std::size_t>();
  EXPECT_GE(at_estimate, 3u);
  EXPECT_EQ(noise["phi_peak_deg"]["dof"].get<std::size_t>(), 19u + at_estimate - 1);
  EXPECT_EQ(noise["phi_peak_deg"]["particles"].get<int>(), 300);
  EXPECT_NEAR(noise["phi_peak_deg"]["sd"].get<double>() / sd_phi, 1.0, 0.3) << noise.dump(1);
  EXPECT_NEAR(noise["psi_deg"]["sd"].get<double>() / sd_psi, 1.0, 0.3) << noise.dump(1);
  EXPECT_TRUE(out.document["surrogates"]["phi_peak_deg"]["noise_sd"].is_number());
}

TEST(CalibrationNoise, VerificationJudgesTheMeanNotTheDesignsOwnCloud) {
  // The design's cloud (seed 1) is exact; every other cloud sits 5 sd above in phi: one run on
  // the design's cloud meets the target. The mean of three misses it by 3.3 sd, but their own
  // scatter (sd 2.9, 2 dof) leaves the tolerance inside its 95 % interval, so three more seeds
  // run: the mean of six misses by 4.2 sd, beyond 2 sd by more than its interval (2.57 se).
  const PointEvaluator evaluate = [](const SweepPoint& p) {
    PointResult r;
    r.outputs = sand_map(p.physical);
    if (p.seed.value_or(1) != 1) r.outputs["phi_peak_deg"] += 5.0;
    return r;
  };
  const std::string targets = R"(
[targets.phi_peak_deg]
value = 34.0
standard_deviation = 1.0
[noise]
replicates = 0
[verification]
tolerance_sd = 2.0
)";
  const auto once = calibrate_with(sand_config("low = 20\nhigh = 40", targets + "max_rounds = 0\n"),
                                   "mean-once", evaluate);
  const auto& check = once.document["checks"][0];
  ASSERT_EQ(check["replicates"]["n_ok"].get<int>(), 6);
  const double own = check["replicates"]["runs"][0]["dem"]["phi_peak_deg"].get<double>();
  EXPECT_NEAR(own, 34.0, 0.05) << "the single run on the design's cloud passes";
  EXPECT_NEAR(check["dem"]["phi_peak_deg"].get<double>(), 34.0 + 25.0 / 6, 0.05);
  EXPECT_TRUE(once.document["rounds"][0]["decided_above_noise"].get<bool>());
  EXPECT_FALSE(once.verified) << "the mean misses by 3.3 sd";
  EXPECT_NE(once.document["verdict"].get<std::string>().find("NOT verified"), std::string::npos);
  // With a round more, the cloud bias (mean - own cloud) is taken off the targets: the mean hits.
  const auto twice = calibrate_with(sand_config("low = 20\nhigh = 40", targets + "max_rounds = 1\n"),
                                    "mean-twice", evaluate);
  EXPECT_TRUE(twice.verified) << twice.document["rounds"].dump(1);
  EXPECT_NEAR(twice.document["checks"][0]["dem"]["phi_peak_deg"].get<double>(), 34.0, 2.0);
}

TEST(CalibrationNoise, AVerdictWithinTheNoiseOfTheToleranceIsUndecidedNotVerified) {
  // The design's cloud (seed 1) is exact, so the estimate is right; every other cloud's phi is
  // off by a deviate of 3 target sds: even the mean of nine seeds (se 1 target sd) cannot tell
  // a mean near the target from one 2 sd off, so no verdict is a finding.
  const std::string toml = sand_config("low = 20\nhigh = 40", R"(
[targets.phi_peak_deg]
value = 34.0
standard_deviation = 0.5
[noise]
replicates = 0
[verification]
max_rounds = 0
)");
  const auto out = calibrate_with(toml, "undecided",
                                  noisy_sand({{"phi_peak_deg", 1.5}}, /*design_cloud_exact=*/true));
  const auto& round = out.document["rounds"][0];
  EXPECT_EQ(round["replicates"].get<int>(), 9) << "3, then 3 more twice: max_replicates";
  EXPECT_FALSE(round["decided_above_noise"].get<bool>()) << round.dump(1);
  EXPECT_FALSE(out.verified);
  const std::string verdict = out.document["verdict"].get<std::string>();
  EXPECT_EQ(verdict.rfind("NOT verified (undecided", 0), 0u) << verdict;
}

// The sand map with mu's box `mu_box`, a phi_peak target and `rounds` refinement rounds, no noise
// stage: the box tests' config.
std::string phi_target_config(const std::string& mu_box, double phi, double sd, int rounds) {
  return sand_config(mu_box, "[targets.phi_peak_deg]\nvalue = " + std::to_string(phi) +
                                 "\nstandard_deviation = " + std::to_string(sd) +
                                 "\n[noise]\nreplicates = 0\n[verification]\nmax_rounds = " +
                                 std::to_string(rounds) + "\nrefine_points = 6\n");
}

TEST(CalibrationBox, ATargetOutsideTheBoxIsReachedAfterTheBoxExtends) {
  // phi = 15 + 0.5 mu + 4 eta_r: 39 needs mu = 40, beyond the box's 30.
  const std::string toml = phi_target_config("low = 15\nhigh = 30", 39.0, 0.3, 4);
  const auto out = calibrate_with(toml, "box", sand);
  const auto& d = out.document;
  EXPECT_TRUE(out.verified) << d["rounds"].dump(1);
  EXPECT_NEAR(d["parameters"]["mu_deg"].get<double>(), 40.0, 0.6);
  ASSERT_GE(d["rounds"].size(), 2u);
  bool extended = false;
  for (const auto& r : d["rounds"])
    for (const auto& dim : r["space"])
      if (dim["name"] == "mu_deg" && dim["high"].get<double>() > 30) extended = true;
  EXPECT_TRUE(extended) << d["rounds"].dump(1);
  // The report's parameter table gives the space the estimate came from, and the box it left.
  std::ifstream summary(fresh_dir_path("box") / "report" / "summary.md");
  const std::string md((std::istreambuf_iterator<char>(summary)), std::istreambuf_iterator<char>());
  EXPECT_NE(md.find("(extended from [15, 30])"), std::string::npos) << md;
}

TEST(CalibrationBox, ATargetBeyondThePhysicalLimitsIsReportedUnattainable) {
  // phi = 15 + 0.5 mu + 4: 70 needs mu = 102 deg, beyond mu < 89.
  const std::string toml = phi_target_config("low = 60\nhigh = 85", 70.0, 0.5, 3);
  const auto out = calibrate_with(toml, "unattainable", sand);
  const auto& d = out.document;
  EXPECT_FALSE(out.verified);
  ASSERT_EQ(d["attainability"].size(), 1u) << d.dump(1);
  const auto& a = d["attainability"][0];
  EXPECT_EQ(a["property"], "phi_peak_deg");
  EXPECT_EQ(a["status"], "unattainable") << a.dump(1);
  EXPECT_EQ(a["moved_by"], "mu_deg");
  EXPECT_NEAR(a["nearest_dem"].get<double>(), 15 + 0.5 * 89 + 4, 0.5) << "mu at its limit, 89 deg";
  EXPECT_NEAR(d["parameters"]["mu_deg"].get<double>(), 89.0, 0.5);
  bool warned = false;
  for (const auto& w : d["warnings"])
    warned = warned || w.get<std::string>().find("unattainable: phi_peak_deg") != std::string::npos;
  EXPECT_TRUE(warned) << d["warnings"].dump(1);
}

TEST(CalibrationReport, TheTargetPlaneShowsTheWorstMissAgainstTheTargetItTradesWith) {
  // psi is the worst miss; phi follows psi over the points (psi = 0.5 phi - 4), E does not.
  const std::vector<surrogate::Target> targets = {
      {"E_MPa", 96, 5}, {"phi_peak_deg", 36.5, 1}, {"psi_deg", 11.4, 1}};
  std::vector<StoredPoint> points;
  const double e[] = {90, 60, 110, 75, 95, 70};
  for (int k = 0; k < 6; ++k) {
    StoredPoint p;
    const double phi = 30 + 2 * k;
    p.outputs = {{"E_MPa", e[k]}, {"phi_peak_deg", phi}, {"psi_deg", 0.5 * phi - 4}};
    points.push_back(p);
  }
  const auto axes = target_plane_axes(targets, "psi_deg", points);
  ASSERT_TRUE(axes.has_value());
  EXPECT_EQ(axes->second, 2u) << "y: psi, the worst miss";
  EXPECT_EQ(axes->first, 1u) << "x: phi_peak, which psi follows; E is uncorrelated";

  // E missed worst: E is the y axis.
  const auto e_worst = target_plane_axes(targets, "E_MPa", points);
  ASSERT_TRUE(e_worst.has_value());
  EXPECT_EQ(e_worst->second, 0u);
  EXPECT_FALSE(target_plane_axes({targets[0]}, "E_MPa", points).has_value()) << "one target: no plane";
}

// ---- the calibrate config --------------------------------------------------------------------

std::string config_error(const std::string& toml) {
  try {
    parse_calibration_config(toml, "cal.toml", "");
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(CalibrationConfig, LabenneConfigParses) {
  const CalibrationConfig c =
      load_calibration_config(std::string(DEMCAL_SOURCE_DIR) + "/data/labenne/calibrate.toml");
  ASSERT_EQ(c.space.size(), 5u);
  EXPECT_EQ(c.space[0].name, "kn_Pa");
  EXPECT_EQ(c.space[0].scale, surrogate::Scale::kLog);
  EXPECT_EQ(c.space[1].scale, surrogate::Scale::kLog) << "alpha";
  EXPECT_EQ(c.targets.targets.size(), 4u) << "Table A from targets.toml";
  EXPECT_DOUBLE_EQ(c.run.material.kn_Pa, 9.6e8) << "the base run is labenne.toml";
  EXPECT_DOUBLE_EQ(c.run.sample.target_porosity, 0.40) << "prepared to Table A's porosity";
  ASSERT_EQ(c.predict_confinements_kPa.size(), 2u);
  EXPECT_DOUBLE_EQ(c.predict_confinements_kPa[1], 300);
  // Table B lies inside the box, so the one-at-a-time design around it is possible.
  const auto base = base_point(c);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_GE(base[i], c.space[i].low) << c.space[i].name;
    EXPECT_LE(base[i], c.space[i].high) << c.space[i].name;
  }
}

// A test ended once its features are known has no residual to fit or to match; without the
// residual in [fit] or [targets] the early end is fine.
TEST(CalibrationConfig, NoResidualIsFittedOrMatchedOnTestsThatEndEarly) {
  const std::string early = "set = [\"triaxial.end_after_features_strain=0.02\"]\n"
                            "[parameters.mu_deg]\nlow = 10\nhigh = 40\n";
  std::string e = config_error(early);
  EXPECT_NE(e.find("[fit] properties name q_residual_kPa, but [triaxial] end_after_features_strain = 0.02"),
            std::string::npos) << e;
  e = config_error(early + "[fit]\nproperties = [\"E_MPa\"]\n"
                   "[targets.q_residual_kPa]\nvalue = 200\nstandard_deviation = 10\n");
  EXPECT_NE(e.find("[targets] name q_residual_kPa"), std::string::npos) << e;
  EXPECT_EQ(config_error(early + "[fit]\nproperties = [\"E_MPa\", \"psi_deg\"]\n"), "(no error)");
}

TEST(CalibrationConfig, BadInputIsAnErrorNamingTheKey) {
  const std::string free = "[parameters.mu_deg]\nlow = 10\nhigh = 40\n";
  std::string e = config_error(free + "[design]\npionts = 10\n");
  EXPECT_NE(e.find("[design]: unknown key 'pionts'"), std::string::npos) << e;
  e = config_error(free + "[design]\nsamples = \"mine\"\n");
  EXPECT_NE(e.find("[design] samples must be \"own\" or \"shared\""), std::string::npos) << e;
  e = config_error("[parameters.kn]\nlow = 1\nhigh = 2\n");
  EXPECT_NE(e.find("unknown key 'kn'"), std::string::npos) << e;
  EXPECT_NE(e.find("kn_Pa"), std::string::npos) << "names the known parameters: " << e;
  e = config_error("[parameters.mu_deg]\nlow = 40\nhigh = 40\n");
  EXPECT_NE(e.find("[parameters.mu_deg]: low = 40 must be below high = 40"), std::string::npos)
      << e;
  e = config_error("[parameters.mu_deg]\nlow = 10\nhigh = 95\n");
  EXPECT_NE(e.find("[parameters.mu_deg] high = 95 is outside the allowed range"),
            std::string::npos)
      << e;
  e = config_error("[parameters.beta_r]\nlow = 0\nhigh = 1\nscale = \"log\"\n");
  EXPECT_NE(e.find("log scale needs low > 0"), std::string::npos) << e;
  e = config_error("[parameters.mu_deg]\nlow = 10\nhigh = 40\nscale = \"logarithmic\"\n");
  EXPECT_NE(e.find("scale"), std::string::npos) << e;
  e = config_error("[parameters.mu_deg]\nlow = 10\nhigh = 40\nfixed = 50\n");
  EXPECT_NE(e.find("fixed = 50 lies outside [10, 40]"), std::string::npos) << e;
  e = config_error("[parameters.mu_deg]\nlow = 10\n");
  EXPECT_NE(e.find("give both low and high"), std::string::npos) << e;
  e = config_error("");
  EXPECT_NE(e.find("every parameter is fixed"), std::string::npos) << e;
  e = config_error(free + "[design]\nkind = \"grid\"\n");
  EXPECT_NE(e.find("unknown design kind 'grid'"), std::string::npos) << e;
  e = config_error(free + "[design]\npoints = 20000\n");
  EXPECT_NE(e.find("[design] points = 20000 is outside the allowed range [1, 10000]"),
            std::string::npos)
      << e;
  e = config_error(free + "colour = \"red\"\n");
  EXPECT_NE(e.find("unknown key 'colour'"), std::string::npos) << e;
  e = config_error(free + "[targets.E_MPa]\nvalue = 96\nstandard_deviation = 0\n");
  EXPECT_NE(e.find("standard_deviation = 0 must be > 0"), std::string::npos) << e;
  e = config_error(free + "[targets.E_MPa]\nvalue = 96\nsd = 5\n");
  EXPECT_NE(e.find("[targets.E_MPa]: unknown key 'sd'"), std::string::npos) << e;
  e = config_error(free + "[fit]\nproperties = [\"E\"]\n");
  EXPECT_NE(e.find("unknown property 'E'"), std::string::npos) << e;
  e = config_error(free + "[verification]\nshrink = 0.7\n");
  EXPECT_NE(e.find("shrink = 0.7"), std::string::npos) << e;
  e = config_error(free + "[verification]\nsamples = \"mine\"\n");
  EXPECT_NE(e.find("[verification] samples must be \"own\" or \"shared\""), std::string::npos) << e;
  e = config_error(free + "[verification]\nreplicates = 4\nmax_replicates = 3\n");
  EXPECT_NE(e.find("max_replicates"), std::string::npos) << e;
  e = config_error("run = \"no/such/run.toml\"\n" + free);
  EXPECT_NE(e.find("no/such/run.toml"), std::string::npos) << e;
  e = config_error("set = [\"material.kn = 1\"]\n" + free);
  EXPECT_NE(e.find("[material] kn"), std::string::npos) << "run config errors come through: " << e;
  e = config_error(free + "[design\n");
  EXPECT_NE(e.find("malformed TOML"), std::string::npos) << e;

  const fs::path dir = fresh_dir("config");
  std::ofstream(dir / "t200.toml") << "confinement_kPa = 200\n[targets.E_MPa]\nvalue = 1\n"
                                      "standard_deviation = 1\n";
  std::ofstream(dir / "cal.toml") << free << "[targets]\nfile = \"t200.toml\"\n";
  try {
    load_calibration_config((dir / "cal.toml").string());
    FAIL() << "expected an error";
  } catch (const ConfigError& e2) {
    EXPECT_NE(std::string(e2.what()).find("targets measured at 200 kPa"), std::string::npos)
        << e2.what();
  }
}

// A floating value beyond int64 is a range error, not an undefined cast; 2^63 is the first one
// past the largest seed, and a fraction or NaN is not a whole number.
TEST(CalibrationConfig, HugeFloatingIntegerIsARangeError) {
  const std::string free = "[parameters.mu_deg]\nlow = 10\nhigh = 40\n";
  const std::string seed_range = "[0, 9223372036854775807]";
  for (const auto& [toml, expected] : std::vector<std::pair<std::string, std::string>>{
           {"points = 1e19", "[design] points = 1e+19 is outside the allowed range [1, 10000]"},
           {"points = -1e19", "[design] points = -1e+19 is outside the allowed range [1, 10000]"},
           {"points = inf", "[design] points = inf is outside the allowed range [1, 10000]"},
           {"points = 20000.0", "[design] points = 20000 is outside the allowed range [1, 10000]"},
           {"seed = 9.223372036854775808e18",
            "[design] seed = 9.22337e+18 is outside the allowed range " + seed_range},
           {"points = nan", "[design] points must be a whole number"},
           {"points = 10.5", "[design] points must be a whole number"}}) {
    const std::string e = config_error(free + "[design]\n" + toml + "\n");
    EXPECT_NE(e.find(expected), std::string::npos)
        << toml << ": expected '" << expected << "', got '" << e << "'";
  }
  EXPECT_EQ(
      parse_calibration_config(free + "[design]\npoints = 12.0\n", "cal.toml", "").design.points,
      12u);
}

TEST(CalibrationConfig, TargetsFileOfLabenne) {
  const TargetSet t = load_targets(std::string(DEMCAL_SOURCE_DIR) + "/data/labenne/targets.toml");
  ASSERT_EQ(t.targets.size(), 4u);
  EXPECT_DOUBLE_EQ(*t.confinement_kPa, 100.0);
  bool found = false;
  for (const auto& x : t.targets)
    if (x.property == "E_MPa") {
      found = true;
      EXPECT_DOUBLE_EQ(x.value, 96.0);
      EXPECT_DOUBLE_EQ(x.standard_deviation, 5.0);
    }
  EXPECT_TRUE(found);
}

// ---- the command line ------------------------------------------------------------------------

int run_cli(std::vector<std::string> args) {
  CLI::App app{"demcal"};
  app.require_subcommand(1);
  add_calibration_commands(app);
  args.insert(args.begin(), "demcal");
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  try {
    app.parse(static_cast<int>(argv.size()), argv.data());
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  return 0;
}

TEST(CalibrationCli, FitAndInvertFromTheCommandLine) {
  const fs::path dir = fresh_dir("cli");
  fitted_sand_surrogates(dir);  // leaves the sweep store in dir
  testing::internal::CaptureStdout();
  EXPECT_EQ(run_cli({"fit", "--sweep", dir.string()}), 0);
  const std::string table = testing::internal::GetCapturedStdout();
  EXPECT_NE(table.find("E_MPa"), std::string::npos) << table;
  ASSERT_TRUE(fs::exists(dir / "surrogates.json"));

  const std::vector<double> hidden = {1.3e9, 0.06, 31.0, 0.2, 0.9};
  const auto y = sand_map(hidden);
  std::ofstream(dir / "targets.toml") << "confinement_kPa = 100\n[targets.E_MPa]\nvalue = "
                                      << y.at("E_MPa") << "\nstandard_deviation = 1\n"
                                      << "[targets.nu]\nvalue = " << y.at("nu")
                                      << "\nstandard_deviation = 0.01\n";
  testing::internal::CaptureStdout();
  EXPECT_EQ(run_cli({"invert", "--surrogates", (dir / "surrogates.json").string(), "--targets",
                     (dir / "targets.toml").string(), "--out", (dir / "inv.json").string()}),
            0);
  const std::string printed = testing::internal::GetCapturedStdout();
  EXPECT_NE(printed.find("NOT IDENTIFIABLE"), std::string::npos)
      << "mu, beta_r, eta_r cannot come from E and nu: " << printed;
  std::ifstream in(dir / "inv.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  EXPECT_NEAR(j["parameters"]["alpha"].get<double>(), 0.06, 1e-3) << "nu pins alpha";

  testing::internal::CaptureStderr();
  EXPECT_EQ(run_cli({"fit", "--sweep", (dir / "no-such-sweep").string()}), 2);
  const std::string error = testing::internal::GetCapturedStderr();
  EXPECT_NE(error.find("demcal: error:"), std::string::npos) << error;
  EXPECT_NE(error.find("no sweep store"), std::string::npos) << error;
}

}  // namespace
