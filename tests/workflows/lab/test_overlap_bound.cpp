// Runs that used to stop at the overlap bound (engine.max_overlap_ratio), at 1000 spheres: a
// servo target raised to five times the walls' stress, a triaxial test at 1000 kPa on a sample
// made at 200, a cloud compacted at 1000 kPa, and a soft, high-alpha design point of the Labenne
// box. Each run sets the bound to the largest overlap it may reach (the engine checks it at every
// step), so finishing is the assertion.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>

#include "workflows/io/state_io.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/loop/loop.hpp"

namespace {

using workflows::RunConfig;

// The largest pair overlap now, over the smaller radius (the engine's bound measure).
double largest_overlap_ratio(const dem::Simulation& sim) {
  const dem::Particles& p = sim.particles();
  const dem::PairList& pl = sim.pairs();
  double worst = 0;
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const int a = pl.a[q], b = pl.b[q];
    const double overlap = p.radius[a] + p.radius[b] - (p.position[b] - p.position[a]).norm();
    worst = std::max(worst, overlap / std::min(p.radius[a], p.radius[b]));
  }
  return worst;
}

class OverlapBound : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::filesystem::temp_directory_path() /
           ("demcal_test_overlap_" + std::to_string(::getpid()));
    std::filesystem::create_directories(dir_);
  }
  static void TearDownTestSuite() { std::filesystem::remove_all(dir_); }

  // The Labenne run config of `demcal calibrate` (data/labenne/calibrate.toml): 1000 spheres.
  static RunConfig labenne(double confinement_kPa) {
    RunConfig c = workflows::load_config(std::string(DEMCAL_SOURCE_DIR) + "/data/labenne/labenne.toml",
                                         {"sample.particles=1000"});
    c.triaxial.confinement_kPa = confinement_kPa;
    c.threads = 1;
    return c;
  }
  // A sample compacted at `config`'s confinement with its material, saved once per name.
  static std::string sample(const RunConfig& config, const std::string& name) {
    const std::string path = (dir_ / (name + ".h5")).string();
    if (!std::filesystem::exists(path)) {
      workflows::PreparationReport report;
      const dem::Simulation sim = workflows::prepare_sample(config, report, /*quiet=*/true);
      workflows::save_sample(path, sim, config);
    }
    return path;
  }
  static std::filesystem::path dir_;
};
std::filesystem::path OverlapBound::dir_;

// 200 -> 1000 kPa: the walls' target jumped to five times the stress they carried, and the servo
// drove them into the packing at their speed cap (3.9 m/s): grains reached 3 m/s, the stress
// overshot to 1050 kPa and the largest overlap to 0.034 before settling at 0.029. The target is
// now raised gradually (ramp_servo_targets); the overlap never exceeds its settled value.
TEST_F(OverlapBound, ReequilibrationAtFiveTimesTheCompactionStressHasNoShock) {
  RunConfig c = labenne(1000);
  RunConfig at200 = labenne(200);
  at200.sample.compaction = "walls";  // the sample these figures are of (the default until 2026-12-22)
  c.sample.load_from = sample(at200, "at200kPa-walls");
  c.engine.max_overlap_ratio = 0.031;  // 0.0289 with the ramp, 0.0339 with the jump
  dem::Simulation sim = workflows::load_sample(c.sample.load_from, c);
  sim.set_friction_deg(c.material.mu_deg);  // as run_triaxial does before it re-equilibrates
  sim.walls().servo.gain = c.triaxial.servo_gain;
  sim.walls().servo.integral_gain = c.triaxial.servo_integral_gain;
  sim.walls().servo.max_speed_m_s =
      20 * workflows::strain_rate_per_s(c) * sim.walls().length_m(0);  // as run_triaxial
  for (dem::Wall& w : sim.walls().walls) {
    w.control = dem::WallControl::servo;
    w.target_stress_Pa = 1e6;
    w.velocity_m_s = w.servo_integral_m_s = 0;
  }
  const double from_Pa = (sim.walls().stress_Pa(0) + sim.walls().stress_Pa(1) + sim.walls().stress_Pa(2)) / 3;
  EXPECT_NEAR(from_Pa / 1e3, 200, 10) << "the sample carries its compaction stress";
  const std::int64_t ramp_steps = workflows::ramp_servo_targets(sim, 1e6);
  EXPECT_EQ(ramp_steps, std::int64_t(std::ceil(1000 * std::log2(1e6 / from_Pa))))
      << "1000 steps per doubling from " << from_Pa / 1e3 << " kPa";
  double peak_kPa = 0;
  for (int chunk = 0; chunk < 10; ++chunk) {
    sim.run(100);
    for (int axis = 0; axis < 3; ++axis)
      peak_kPa = std::max(peak_kPa, sim.walls().stress_Pa(axis) / 1e3);
  }
  EXPECT_LT(peak_kPa, 1010) << "expected no overshoot beyond 1 % of 1000 kPa";
  for (int axis = 0; axis < 3; ++axis)
    EXPECT_NEAR(sim.walls().stress_Pa(axis) / 1e3, 1000, 10) << "axis " << axis;
  EXPECT_LT(dem::unbalanced_force_ratio(sim), 0.02);
  EXPECT_LT(largest_overlap_ratio(sim), 0.031);
}

// Calibrate at 200 kPa, diagnose at 1000 (a measured set's roles): a whole triaxial test at
// 1000 kPa on a sample compacted at 200, through run_triaxial, which ramps the servo target. Its
// largest overlap comes near the engine's default bound (0.1): 0.094-0.111 on the clouds it has
// run on (at 0.111 it stopped at 5.3 % strain). What it reaches is static: at every
// row the force-weighted mean overlap is 7.3-9.1 times sigma1/K^n, the largest 4.5 times that
// mean at most, and the unbalanced-force ratio below 0.035. That is the linear law at
// K^n/sigma1 = 300 (sigma1 3.3 MPa at the peak), not a shock, so this test sets the bound above
// the largest overlap measured and asserts the static scaling instead: a shock breaks it.
TEST_F(OverlapBound, TriaxialAt1000kPaOnASampleCompactedAt200IsStaticToTenPercent) {
  RunConfig c = labenne(1000);
  c.sample.load_from = sample(labenne(200), "at200kPa");
  c.triaxial.max_axial_strain = 0.10;
  c.engine.max_overlap_ratio = 0.12;
  double largest = 0, mean_over_load_min = 1e9, mean_over_load_max = 0, tail = 0, unbalanced = 0;
  workflows::ShearHooks hooks;
  hooks.observer = [&](const dem::Simulation& sim, const dem::Curve&, bool) {
    const double load = sim.walls().stress_Pa(2) / sim.law().material().kn_Pa;  // sigma1 / K^n
    const double mean = dem::loaded_overlap_ratio(sim), worst = largest_overlap_ratio(sim);
    largest = std::max(largest, worst);
    mean_over_load_min = std::min(mean_over_load_min, mean / load);
    mean_over_load_max = std::max(mean_over_load_max, mean / load);
    tail = std::max(tail, worst / mean);
    unbalanced = std::max(unbalanced, dem::unbalanced_force_ratio(sim));
  };
  workflows::TriaxialResult r;
  ASSERT_NO_THROW(r = workflows::run_triaxial(c, hooks, /*quiet=*/true).result);
  EXPECT_NEAR(r.curve.axial_strain.back(), 0.10, 1e-3);
  EXPECT_LT(largest, 0.12);
  EXPECT_GT(mean_over_load_min, 6.5);
  EXPECT_LT(mean_over_load_max, 10);
  EXPECT_LT(tail, 5.5) << "largest over force-weighted mean overlap";
  EXPECT_LT(unbalanced, 0.05);
  EXPECT_LT(r.max_sigma3_deviation, 0.05) << "the servo held 1000 kPa";
  std::printf("largest overlap %.4f; mean/(sigma1/K^n) %.2f-%.2f; largest/mean %.2f; unbalanced %.3g\n",
              largest, mean_over_load_min, mean_over_load_max, tail, unbalanced);
}

// The same test at the default bound (0.1) through the loop's DEM runs, with K^n 0.7 times the
// sample's (the largest overlap above, 0.094, over 0.7 is past the bound): the shear stops past
// 1 % strain, and the run throws ShearStopped with the curve it had recorded, so the loop can
// still compare it with a model that went further (evaluation.hpp, the predict error).
TEST_F(OverlapBound, AShearStoppedAtTheBoundKeepsItsCurveSoFar) {
  RunConfig c = labenne(1000);
  c.triaxial.max_axial_strain = 0.10;
  const std::string at200 = sample(labenne(200), "at200kPa");
  workflows::MeasuredTest t;
  t.file = "at1000kPa.csv";
  t.confinement_kPa = 1000;
  const workflows::TestSimulator simulate =
      workflows::dem_test_simulator(c, [&](const workflows::MeasuredTest&) { return at200; });
  try {
    simulate({{"kn_Pa", 0.7 * c.material.kn_Pa}}, t, {});
    ADD_FAILURE() << "the shear at K^n/sigma1 ~ 200 did not reach the overlap bound";
  } catch (const workflows::ShearStopped& e) {
    const dem::Curve& so_far = e.curve;
    ASSERT_GT(so_far.size(), 10u);
    EXPECT_GT(so_far.axial_strain.back(), 0.01);
    EXPECT_LT(so_far.axial_strain.back(), 0.10);
    EXPECT_EQ(so_far.q_kPa.size(), so_far.axial_strain.size());
    EXPECT_GT(*std::max_element(so_far.q_kPa.begin(), so_far.q_kPa.end()), 1000) << "q past sigma3";
    EXPECT_NE(std::string(e.what()).find("engine.max_overlap_ratio"), std::string::npos) << e.what();
    std::printf("stopped at axial strain %.4f, %zu rows\n", so_far.axial_strain.back(), so_far.size());
  }
}

// A loose cloud compacted straight at 1000 kPa (1.04e-3 K^n) stopped at the overlap bound at step
// 398: the walls close in at their speed cap, which grows with sqrt(confinement), and hit the
// grains at it. It is now compacted at 4e-4 K^n (384 kPa, and that stress's cap) and ramped to
// 1000 kPa. The first impacts still reach 0.061-0.07 (0.03 at 100 kPa).
TEST_F(OverlapBound, LooseCloudCompactsAt1000kPa) {
  RunConfig c = labenne(1000);
  c.engine.max_overlap_ratio = 0.075;
  workflows::PreparationReport report;
  std::unique_ptr<dem::Simulation> sim;
  ASSERT_NO_THROW(sim = std::make_unique<dem::Simulation>(
                      workflows::prepare_sample(c, report, /*quiet=*/true)));
  for (int axis = 0; axis < 3; ++axis)
    EXPECT_NEAR(sim->walls().stress_Pa(axis) / 1e3, 1000, 10) << "axis " << axis;
  EXPECT_LT(largest_overlap_ratio(*sim), 0.05) << "settled at 1000 kPa";
  EXPECT_LT(report.porosity, 0.42) << "a dense frictionless packing";
}

// A soft, high-alpha point of the Labenne box (the design's point 38: K^n 3.14e8 Pa, alpha
// 0.0945) on the sweep's shared sample, compacted with the base material. Its largest overlap
// is static: held at 5.4 % strain it stays at 0.083 while the unbalanced force falls to 4e-5.
// It grows with sigma1 on a few small spheres at the platens' edges and reached 0.1 at 6 %
// (sigma1 0.56 MPa); to 3 % it stays below 0.055.
TEST_F(OverlapBound, SoftHighAlphaPointShearsToThreePercent) {
  RunConfig c = labenne(100);
  c.sample.load_from = sample(labenne(100), "labenne100kPa");
  c.material.kn_Pa = 3.14e8;
  c.material.alpha = 0.0945;
  c.material.mu_deg = 27.9;
  c.material.beta_r = 0.349;
  c.material.eta_r = 1.02;
  c.triaxial.max_axial_strain = 0.03;
  c.engine.max_overlap_ratio = 0.055;  // reached: about 0.05
  workflows::TriaxialResult r;
  ASSERT_NO_THROW(r = workflows::run_triaxial(c, {}, /*quiet=*/true).result);
  EXPECT_NEAR(r.curve.axial_strain.back(), 0.03, 1e-3);
  EXPECT_GT(r.macro.q_peak_kPa, 250);
}

}  // namespace
