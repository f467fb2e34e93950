// The numerical triaxial test at small N: known macro responses, quasi-static rate, stress
// measures, servo, thread-count identity and the prepared-sample round trip.
#include <gtest/gtest.h>
#include <unistd.h>
#include <omp.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <utility>

#include "workflows/calibration/sweep.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/lab/triaxial.hpp"

namespace {

using workflows::RunConfig;

// One dense frictionless sample shared by the tests (re-equilibrated at each test's parameters).
class Triaxial : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::filesystem::temp_directory_path() / ("demcal_test_triaxial_" + std::to_string(::getpid()));
    std::filesystem::create_directories(dir_);
    RunConfig c = base();
    c.material.beta_r = 0;
    c.material.eta_r = 0;
    workflows::PreparationReport report;
    dem::Simulation sim = workflows::prepare_sample(c, report, /*quiet=*/true);
    workflows::save_sample(sample_path(), sim, c);
  }
  static std::string sample_path() { return (dir_ / "sample.h5").string(); }

  static RunConfig base() {
    RunConfig c = workflows::parse_config("", "test", {});
    c.sample.particles = 400;
    c.sample.seed = 7;
    c.triaxial.max_axial_strain = 0.06;
    c.triaxial.record_every_strain = 2e-4;
    return c;
  }
  static RunConfig on_sample(double mu_deg, double beta_r, double eta_r) {
    RunConfig c = base();
    c.sample.load_from = sample_path();
    c.material.mu_deg = mu_deg;
    c.material.beta_r = beta_r;
    c.material.eta_r = eta_r;
    return c;
  }
  static workflows::TriaxialResult run(const RunConfig& c) {
    return workflows::run_triaxial(c, {}, /*quiet=*/true).result;
  }
  static std::filesystem::path dir_;
};
std::filesystem::path Triaxial::dir_;

TEST_F(Triaxial, FrictionlessSpheresHaveTheLowKnownFrictionAngle) {
  const auto r = run(on_sample(0, 0, 0));
  // Frictionless sphere packings keep a small macroscopic friction and no dilatancy: sin(phi)
  // ~ 0.1 in large periodic samples (Peyneau & Roux 2008). With six rigid walls it is higher:
  // 0.17 (9.6 deg) at 2000 spheres, 0.15-0.17 at 400. The large-strain value (q_residual over
  // the last quarter) is checked: the peak of such a flat, noisy curve is a single fluctuation
  // (9.5-13 deg at 400 spheres, depending on the start of loading). mu = 10 deg gives ~20 deg.
  const double sin_phi = r.macro.q_residual_kPa / (r.macro.q_residual_kPa + 2 * 100.0);
  EXPECT_GT(sin_phi, 0.06) << "q_residual " << r.macro.q_residual_kPa << " kPa";
  EXPECT_LT(sin_phi, 0.2) << "q_residual " << r.macro.q_residual_kPa << " kPa";
}

TEST_F(Triaxial, FrictionAngleGrowsWithMuAndWithRollingStiffness) {
  const double phi_mu10 = run(on_sample(10, 0, 0)).macro.phi_peak_deg;
  const double phi_mu30 = run(on_sample(30, 0, 0)).macro.phi_peak_deg;
  const double phi_mu30_roll = run(on_sample(30, 0.5, 1.0)).macro.phi_peak_deg;
  EXPECT_LT(phi_mu10 + 2, phi_mu30) << "phi(mu=10) " << phi_mu10 << " vs phi(mu=30) " << phi_mu30;
  EXPECT_LT(phi_mu30 + 1, phi_mu30_roll)
      << "phi(beta_r=0) " << phi_mu30 << " vs phi(beta_r=0.5) " << phi_mu30_roll;
}

TEST_F(Triaxial, QuasiStaticHalvingTheRateBarelyChangesThePeak) {
  RunConfig fast = on_sample(30, 0.12, 1.0);
  fast.triaxial.max_axial_strain = 0.04;
  RunConfig slow = fast;
  slow.triaxial.inertial_number = 0.5 * fast.triaxial.inertial_number;
  const double q_fast = run(fast).macro.q_peak_kPa, q_slow = run(slow).macro.q_peak_kPa;
  EXPECT_NEAR(q_fast / q_slow, 1.0, 0.05) << "q_peak " << q_fast << " (I) vs " << q_slow << " (I/2)";
}

TEST_F(Triaxial, ServoHoldsSigma3AndWallStressMatchesLoveWeber) {
  RunConfig c = on_sample(30, 0.12, 1.0);
  c.triaxial.max_axial_strain = 0.03;
  auto tr = workflows::run_triaxial(c, {}, true);
  const auto& curve = tr.result.curve;
  double mean_dev = 0;
  for (double s3 : curve.sigma3_kPa) mean_dev += std::abs(s3 / 100.0 - 1);
  mean_dev /= double(curve.size());
  // 400 spheres: each lateral wall touches ~50, so single rows fluctuate. (10 000 spheres with
  // the default loading ramp: 0.9 % at most; see README, triaxial.loading_ramp_strain.) Here:
  // mean within 1 %, every row within 3 %.
  EXPECT_LT(mean_dev, 0.01) << "mean |sigma3/100 kPa - 1| = " << mean_dev;
  EXPECT_LT(tr.result.max_sigma3_deviation, 0.03) << tr.result.max_sigma3_deviation;

  const dem::Simulation& sim = *tr.sim;
  const Eigen::Matrix3d s = dem::love_weber_stress_Pa(sim);
  for (int axis = 0; axis < 3; ++axis) {
    const double wall = sim.walls().stress_Pa(axis);
    EXPECT_NEAR(s(axis, axis) / wall, 1.0, 0.03)
        << "axis " << axis << ": Love-Weber " << s(axis, axis) << " Pa vs walls " << wall << " Pa";
  }
}

TEST_F(Triaxial, OneAndTwoThreadsGiveTheSameCurve) {
  RunConfig c = on_sample(30, 0.12, 1.0);
  c.triaxial.max_axial_strain = 0.01;
  c.threads = 1;
  const auto one = run(c);
  c.threads = 2;
  const auto two = run(c);
  omp_set_num_threads(2);
  ASSERT_EQ(one.curve.size(), two.curve.size());
  for (std::size_t i = 0; i < one.curve.size(); ++i) {
    ASSERT_EQ(one.curve.q_kPa[i], two.curve.q_kPa[i]) << "row " << i;
    ASSERT_EQ(one.curve.volumetric_strain[i], two.curve.volumetric_strain[i]) << "row " << i;
  }
}

// Ending a test once its features are known (triaxial.end_after_features_strain). A softening
// test ends early as the full test's first rows, bit for bit, with its E50, nu, phi_peak and psi,
// and its residual marked unresolved. A test that has not softened runs to its end: at mu = 30
// deg this one's q still wanders up at 6 %, and a rule without the softening condition cut it at
// 5.3 %, 0.35 deg below its phi_peak.
TEST_F(Triaxial, ASofteningTestEndsOnceItsFeaturesAreKnownAPlateauRunsToTheEnd) {
  RunConfig plateau = on_sample(30, 0.12, 1.0);
  plateau.triaxial.end_after_features_strain = 0.01;
  EXPECT_EQ(run(plateau).curve.axial_strain.back(), run(on_sample(30, 0.12, 1.0)).curve.axial_strain.back());

  RunConfig c = on_sample(45, 0.12, 1.0);
  const auto full = run(c);
  c.triaxial.end_after_features_strain = 0.01;
  const auto cut = run(c);
  ASSERT_LT(cut.curve.size(), full.curve.size()) << "ended at " << cut.curve.axial_strain.back();
  EXPECT_GE(cut.curve.axial_strain.back(), cut.macro.axial_strain_of_last_feature + 0.01);
  workflows::MacroOptions options;
  options.confinement_kPa = 100;
  EXPECT_EQ(workflows::rows_when_features_known(full.curve, options, 0.01), cut.curve.size())
      << "where demcal macro --end-after-features says the test ends";
  for (std::size_t i = 0; i < cut.curve.size(); ++i) {
    ASSERT_EQ(cut.curve.q_kPa[i], full.curve.q_kPa[i]) << "row " << i;
    ASSERT_EQ(cut.curve.volumetric_strain[i], full.curve.volumetric_strain[i]) << "row " << i;
  }
  // The spike filter's noise level is the curve's own, so a shorter curve may differ by a hair.
  EXPECT_NEAR(cut.macro.E_MPa / full.macro.E_MPa, 1.0, 1e-3);
  EXPECT_NEAR(cut.macro.nu, full.macro.nu, 1e-3);
  EXPECT_NEAR(cut.macro.phi_peak_deg, full.macro.phi_peak_deg, 0.05);
  EXPECT_NEAR(cut.macro.psi_deg, full.macro.psi_deg, 0.05);
  EXPECT_EQ(cut.macro.unresolved.count("q_residual_kPa"), 1u);
  EXPECT_EQ(full.macro.unresolved.count("q_residual_kPa"), 0u);
  EXPECT_EQ(workflows::point_outputs(cut).count("q_residual_kPa"), 0u) << "what a store keeps";
  EXPECT_EQ(workflows::point_outputs(full).count("q_residual_kPa"), 1u);
}

TEST_F(Triaxial, PreparedSampleRoundTripKeepsStateAndSprings) {
  RunConfig c = on_sample(30, 0.12, 1.0);
  dem::Simulation a = workflows::load_sample(sample_path(), c);
  a.run(300);  // build springs
  const std::string path = (dir_ / "roundtrip.h5").string();
  workflows::save_sample(path, a, c);
  dem::Simulation b = workflows::load_sample(path, c);
  ASSERT_EQ(a.particles().size(), b.particles().size());
  for (std::size_t i = 0; i < a.particles().size(); ++i)
    ASSERT_EQ(a.particles().position[i], b.particles().position[i]) << "particle " << i;
  // Continuing both for the same steps gives the same state: the springs were restored.
  a.run(200);
  b.run(200);
  for (std::size_t i = 0; i < a.particles().size(); ++i)
    ASSERT_NEAR((a.particles().position[i] - b.particles().position[i]).norm(), 0.0, 1e-15)
        << "particle " << i;
}

// The adaptive step (a stiffness that grows with the overlap) is part of the state: a saved and
// reloaded sample steps on with the same step and the same trajectory as the one kept in memory.
TEST_F(Triaxial, PreparedSampleRoundTripKeepsTheAdaptiveStep) {
  RunConfig c = on_sample(30, 0.12, 1.0);
  c.material.extensions.pressure_dependent_stiffness.enabled = true;
  c.material.extensions.pressure_dependent_stiffness.exponent = 0.5;
  c.material.extensions.pressure_dependent_stiffness.reference_overlap_ratio = 1e-4;
  dem::Simulation a = workflows::load_sample(sample_path(), c);
  a.run(250);  // off the re-measuring steps (every 100)
  ASSERT_TRUE(a.adaptive_time_step());
  ASSERT_LT(a.time_step_overlap_ratio(), c.engine.max_overlap_ratio);
  const std::string path = (dir_ / "roundtrip_adaptive.h5").string();
  workflows::save_sample(path, a, c);
  dem::Simulation b = workflows::load_sample(path, c);
  EXPECT_EQ(b.time_step_overlap_ratio(), a.time_step_overlap_ratio());
  EXPECT_EQ(b.time_step_s(), a.time_step_s());
  a.run(200);
  b.run(200);
  EXPECT_EQ(b.time_step_s(), a.time_step_s());
  for (std::size_t i = 0; i < a.particles().size(); ++i)
    ASSERT_NEAR((a.particles().position[i] - b.particles().position[i]).norm(), 0.0, 1e-15)
        << "particle " << i;
}

// A made-up porosity(friction), increasing and curved like the DEM's (steep near 0).
double curved_porosity(double mu_deg) { return 0.418 + 0.09 * std::sqrt(mu_deg / 40); }

TEST(PreparationFriction, SearchReachesATargetInsideTheRangeInFewTries) {
  for (const double target : {0.425, 0.44, 0.48, 0.505}) {
    const auto found = workflows::find_preparation_friction(target, 1e-3, 40, curved_porosity);
    EXPECT_TRUE(found.reached) << target;
    EXPECT_NEAR(found.porosity, target, 1e-3);
    EXPECT_NEAR(curved_porosity(found.mu_deg), found.porosity, 1e-15);
    EXPECT_LE(found.evaluations, 8) << target;
    EXPECT_NEAR(found.densest_porosity, 0.418, 1e-15);
    EXPECT_NEAR(found.loosest_porosity, 0.508, 1e-15);
  }
}

TEST(PreparationFriction, TargetsOutsideTheRangeStopAtOnceWithTheNearestEnd) {
  const auto dense = workflows::find_preparation_friction(0.40, 1e-3, 40, curved_porosity);
  EXPECT_FALSE(dense.reached);
  EXPECT_EQ(dense.evaluations, 1);  // frictionless is as dense as it gets
  EXPECT_EQ(dense.mu_deg, 0);
  const auto loose = workflows::find_preparation_friction(0.55, 1e-3, 40, curved_porosity);
  EXPECT_FALSE(loose.reached);
  EXPECT_EQ(loose.evaluations, 2);
  EXPECT_EQ(loose.mu_deg, 40);
  // Within the tolerance of an end counts as reached at that end.
  EXPECT_TRUE(workflows::find_preparation_friction(0.4175, 1e-3, 40, curved_porosity).reached);
}

// From a guess the search needs neither end of the range when the guess and one step bracket
// the target: the frictionless compaction is the slowest of all.
TEST(PreparationFriction, AGuessNearTheAnswerSkipsTheEndsOfTheRange) {
  std::vector<double> tried;
  auto porosity = [&](double mu) { tried.push_back(mu); return curved_porosity(mu); };
  const double target = curved_porosity(2.0);  // 0.4381
  const auto at_once = workflows::find_preparation_friction(target, 1e-3, 40, porosity, 10, 2.1);
  EXPECT_TRUE(at_once.reached);
  EXPECT_EQ(at_once.evaluations, 1);
  EXPECT_EQ(at_once.mu_deg, 2.1);
  for (const double guess : {1.0, 3.5}) {  // too dense, too loose
    tried.clear();
    const auto found = workflows::find_preparation_friction(target, 1e-3, 40, porosity, 10, guess);
    EXPECT_TRUE(found.reached) << guess;
    EXPECT_NEAR(curved_porosity(found.mu_deg), target, 1e-3) << guess;
    EXPECT_LE(found.evaluations, 4) << guess;
    for (const double mu : tried) {
      EXPECT_GT(mu, 0) << "guess " << guess;
      EXPECT_LT(mu, 40) << "guess " << guess;
    }
    EXPECT_EQ(found.densest_porosity, 0) << "not evaluated";
    EXPECT_EQ(found.loosest_porosity, 0) << "not evaluated";
  }
}

// A guess far off, or a target out of reach, still ends at the range's ends like a cold start.
TEST(PreparationFriction, AGuessThatDoesNotBracketFallsBackToTheEnds) {
  const auto far = workflows::find_preparation_friction(0.50, 1e-3, 40, curved_porosity, 10, 0.01);
  EXPECT_TRUE(far.reached);
  EXPECT_NEAR(far.porosity, 0.50, 1e-3);
  const auto dense = workflows::find_preparation_friction(0.40, 1e-3, 40, curved_porosity, 10, 5);
  EXPECT_FALSE(dense.reached);
  EXPECT_EQ(dense.mu_deg, 0);
  EXPECT_NEAR(dense.densest_porosity, 0.418, 1e-15);
  const auto loose = workflows::find_preparation_friction(0.55, 1e-3, 40, curved_porosity, 10, 5);
  EXPECT_FALSE(loose.reached);
  EXPECT_EQ(loose.mu_deg, 40);
  EXPECT_NEAR(loose.loosest_porosity, 0.508, 1e-15);
}

// `c` prepared frictionless (the densest packing, into `densest`), then to a target 0.02 looser
// in the region c says, within 0.003 (into `report`).
dem::Simulation prepared_looser_than_densest(RunConfig& c, workflows::PreparationReport& densest,
                                             workflows::PreparationReport& report) {
  workflows::prepare_sample(c, densest, /*quiet=*/true);
  const bool in_core = c.sample.porosity_region == "core";
  c.sample.target_porosity = (in_core ? densest.core_porosity : densest.porosity) + 0.02;
  c.sample.porosity_tolerance = 0.003;
  return workflows::prepare_sample(c, report, /*quiet=*/true);
}

TEST(PreparationFriction, SampleIsPreparedAtTheTargetPorosityOrTheErrorNamesTheRange) {
  // The preparation this test was written on (the defaults until 2026-12-22): a box target.
  RunConfig c = workflows::parse_config("", "test", {"sample.particles=200", "sample.seed=5",
                                                     "engine.threads=1", "sample.compaction=walls",
                                                     "sample.porosity_region=box"});
  // A target a third of the way to a loose packing: the search lands within the tolerance,
  // with a friction above zero, and the cloud is the same (same number of spheres).
  workflows::PreparationReport densest, report;
  const dem::Simulation sim = prepared_looser_than_densest(c, densest, report);
  EXPECT_NEAR(dem::porosity(sim), c.sample.target_porosity, 0.003);
  EXPECT_NEAR(report.porosity, dem::porosity(sim), 1e-15);
  EXPECT_GT(report.preparation_mu_deg, 0);
  EXPECT_GE(report.compactions, 3);
  EXPECT_EQ(sim.particles().size(), 200u);

  // Started from the friction that search found, the search compacts once, at that friction:
  // the same sample, bit for bit.
  RunConfig warm = c;
  warm.sample.preparation_mu_guess_deg = report.preparation_mu_deg;
  workflows::PreparationReport warm_report;
  const dem::Simulation again = workflows::prepare_sample(warm, warm_report, /*quiet=*/true);
  EXPECT_EQ(warm_report.compactions, 1);
  EXPECT_EQ(warm_report.preparation_mu_deg, report.preparation_mu_deg);
  for (std::size_t i = 0; i < sim.particles().size(); ++i)
    ASSERT_EQ(again.particles().position[i], sim.particles().position[i]) << "particle " << i;

  c.sample.target_porosity = densest.porosity - 0.03;
  try {
    workflows::prepare_sample(c, report, /*quiet=*/true);
    FAIL() << "a porosity denser than frictionless must be refused";
  } catch (const workflows::ConfigError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("[sample] target_porosity"), std::string::npos) << what;
    EXPECT_NE(what.find("at preparation friction 0 deg"), std::string::npos) << what;
  }
}

// Porosity of the box's central half (a cube of half its side) and of the shell between it and
// the core (kCoreMarginRadii radii from the walls): equal in a packing without a gradient.
std::pair<double, double> inner_half_and_shell_porosity(const dem::Simulation& sim, double margin_m) {
  double core_m3 = 1, inner_m3 = 1;
  for (int k = 0; k < 3; ++k) {
    core_m3 *= sim.walls().length_m(k) - 2 * margin_m;
    inner_m3 *= sim.walls().length_m(k) / 2;
  }
  const double inner = dem::core_porosity(sim, sim.walls().length_m(0) / 4);
  const double core = dem::core_porosity(sim, margin_m);
  const double shell = 1 - ((1 - core) * core_m3 - (1 - inner) * inner_m3) / (core_m3 - inner_m3);
  return {inner, shell};
}

// A rough cloud (rolling resistance, some friction) compacted by its walls closing in arches:
// its centre stays looser than the layers the walls pushed together (at 4000 spheres, seeds 1
// and 2: +0.025 and +0.018). Closed in on the centre uniformly, it is as dense inside as out
// (-0.0015 and -0.0013).
TEST(Preparation, AUniformClosingLeavesNoDensityGradientWhereTheWallsLeaveOne) {
  RunConfig c = workflows::parse_config(
      "", "test", {"sample.particles=4000", "engine.threads=2", "material.kn_Pa=2.48e9",
                   "material.alpha=0.1", "material.mu_deg=14", "material.beta_r=0.25",
                   "material.eta_r=1.4", "sample.preparation_mu_deg=1.2"});
  const double margin_m = workflows::kCoreMarginRadii * c.sample.mean_radius_m;
  c.sample.compaction = "walls";
  workflows::PreparationReport report;
  const dem::Simulation walls = workflows::prepare_sample(c, report, /*quiet=*/true);
  const auto [walls_inner, walls_shell] = inner_half_and_shell_porosity(walls, margin_m);
  EXPECT_GT(walls_inner - walls_shell, 0.012) << "the gradient the uniform closing removes";
  c.sample.compaction = "uniform";
  const dem::Simulation uniform = workflows::prepare_sample(c, report, /*quiet=*/true);
  const auto [inner, shell] = inner_half_and_shell_porosity(uniform, margin_m);
  EXPECT_NEAR(inner, shell, 0.006) << "centre " << inner << ", shell " << shell;
  EXPECT_NEAR(report.core_porosity, dem::core_porosity(uniform, margin_m), 1e-15);
  EXPECT_LT(uniform.walls().stress_Pa(0), 1.01 * c.triaxial.confinement_kPa * 1e3) << "at the confinement";
  EXPECT_GT(uniform.walls().stress_Pa(0), 0.99 * c.triaxial.confinement_kPa * 1e3) << "at the confinement";
}

// With [sample] porosity_region = "core" the search meets the target in the core, which is
// denser than the box: the walls' first layers are looser.
TEST(PreparationFriction, ACoreTargetIsMetInTheCore) {
  RunConfig c = workflows::parse_config("", "test", {"sample.particles=1000", "sample.seed=3",
                                                     "engine.threads=1", "sample.compaction=uniform",
                                                     "sample.porosity_region=core"});
  workflows::PreparationReport densest, report;
  const dem::Simulation sim = prepared_looser_than_densest(c, densest, report);
  const double margin_m = workflows::kCoreMarginRadii * c.sample.mean_radius_m;
  EXPECT_NEAR(dem::core_porosity(sim, margin_m), c.sample.target_porosity, 0.003);
  EXPECT_GT(dem::porosity(sim), dem::core_porosity(sim, margin_m) + 0.01) << "the box is looser";
  EXPECT_GT(report.preparation_mu_deg, 0);
}

// SIGTERM during a long compaction used to wait for the shear to start. A stop asked for
// during the preparation ends it within one poll (200 steps), and says nothing was saved.
TEST(PreparationStop, AStopDuringTheCompactionThrowsInterruptedWithNothingSaved) {
  RunConfig c = workflows::parse_config("", "test", {"sample.particles=200", "sample.seed=5",
                                                     "engine.threads=1"});
  volatile std::sig_atomic_t stop = 1;
  workflows::ShearHooks hooks;
  hooks.stop_requested = &stop;
  try {
    workflows::run_triaxial(c, hooks, /*quiet=*/true);
    FAIL() << "a stop during the compaction must end the run";
  } catch (const workflows::Interrupted& e) {
    EXPECT_FALSE(e.state_saved);
    EXPECT_NE(std::string(e.what()).find("during the compaction"), std::string::npos) << e.what();
  }
  stop = 0;  // unset, the same preparation runs to the end
  workflows::PreparationReport report;
  EXPECT_NO_THROW(workflows::prepare_sample(c, report, /*quiet=*/true, &stop));
  EXPECT_GT(report.steps, 200);
}

TEST_F(Triaxial, CorruptOrForeignSampleFileIsAClearError) {
  const std::string bad = (dir_ / "not_hdf5.h5").string();
  std::FILE* f = std::fopen(bad.c_str(), "w");
  std::fputs("this is not HDF5", f);
  std::fclose(f);
  try {
    workflows::load_sample(bad, base());
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(bad), std::string::npos) << e.what();
  }
}

}  // namespace
