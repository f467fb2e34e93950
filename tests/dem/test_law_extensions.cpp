// The law's optional extensions (dem::LawExtensions) on two spheres and small runs: each against
// its formula, off = the base law bit for bit, and the energy balance with each one on.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include "dem/contact_law.hpp"
#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

constexpr double kRadius = 1e-3;
constexpr double kKn0 = 4.8e5;  // 1 mm pair: r K K/(K+K) = 1e-3 * 9.6e8 / 2 [N/m]

Material hertz_material(double exponent, double xi = 1e-3) {
  Material m;
  m.extensions.pressure_dependent_stiffness.enabled = true;
  m.extensions.pressure_dependent_stiffness.exponent = exponent;
  m.extensions.pressure_dependent_stiffness.reference_overlap_ratio = xi;
  return m;
}

ContactKinematics pressed(double overlap_m, const Vec3& tangential_velocity = Vec3::Zero()) {
  ContactKinematics k;
  k.normal = Vec3(0, 0, 1);
  k.overlap_m = overlap_m;
  k.tangential_velocity = tangential_velocity;
  k.rolling_velocity = Vec3::Zero();
  return k;
}

double normal_force(const ContactLaw& law, double overlap_m) {
  ContactHistory h;
  return law.evaluate(law.pair(kRadius, kRadius), pressed(overlap_m), 1e-6, h).normal_force;
}

// Undamped gas of 200 spheres (as in test_energy.cpp) with the given law: the largest
// |E_k + E_e + D - E_0| over 30 samples, and the final positions.
struct GasRun {
  double initial_J = 0, max_error_J = 0, max_elastic_J = 0, dissipated_J = 0;
  std::vector<Vec3> positions;
};
GasRun gas(const Material& material, int threads, double spin_rad_s = 2000.0) {
  test::ThreadCount scope(threads);
  CloudSpec cloud;
  cloud.particles = 200;
  cloud.solid_fraction = 0.3;
  cloud.seed = 11;
  double side = 0;
  Particles p = random_cloud(cloud, material.density_kg_m3, side);
  test::randomise_velocities(p, 2.0, spin_rad_s, 5);
  EngineSettings settings;
  settings.damping = 0;
  settings.time_step_safety = 0.05;
  Simulation sim(std::move(p), cubic_box(side), material, settings);
  GasRun out;
  out.initial_J = kinetic_energy_J(sim);
  for (int sample = 0; sample < 30; ++sample) {
    sim.run(100);
    const double elastic = elastic_energy_J(sim);
    const double total = kinetic_energy_J(sim) + elastic + dissipated_energy_J(sim);
    out.max_error_J = std::max(out.max_error_J, std::abs(total - out.initial_J));
    out.max_elastic_J = std::max(out.max_elastic_J, elastic);
  }
  out.dissipated_J = dissipated_energy_J(sim);
  out.positions = sim.particles().position;
  return out;
}

// A compacting servo sample (base-law engine path or the extensions' one), with friction,
// rolling and wall contacts: positions and angular velocities after 4000 steps.
std::vector<Vec3> compacted_positions(const Material& material, int threads) {
  test::ThreadCount scope(threads);
  test::SampleSpec spec;
  spec.particles = 150;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.5;
  Simulation sim = test::servo_sample(spec, material);
  sim.walls().friction_tan = 0.2;
  sim.run(4000);
  // At least one contact per two spheres. The count itself moves with rounding: above 100 in
  // the -O3 x86-64-v3 build (fused multiply-add), 99 in the sanitizer build (generic x86-64).
  EXPECT_GT(contact_count(sim), spec.particles / 2) << "the run must exercise the contacts";
  std::vector<Vec3> out = sim.particles().position;
  out.insert(out.end(), sim.particles().angular_velocity.begin(),
             sim.particles().angular_velocity.end());
  return out;
}

// ---- pressure_dependent_stiffness -------------------------------------------------------------

TEST(PressureDependentStiffness, NormalForceAndTangentStiffnessFollowTheFormula) {
  for (double e : {0.5, 1.0 / 3.0, 1.0}) {
    SCOPED_TRACE("exponent " + std::to_string(e));
    const double xi = 1e-3;
    const ContactLaw law(hertz_material(e, xi));
    const double ref = xi * kRadius;  // overlap at which k_n = k_n0
    for (double overlap : {1e-8, 3e-7, 1e-6, 1e-5}) {
      const double expected = kKn0 * std::pow(ref, -e) * std::pow(overlap, 1 + e) / (1 + e);
      EXPECT_NEAR(normal_force(law, overlap), expected, 1e-12 * expected) << "F_n at " << overlap;
      // Tangent stiffness by central difference against k_n0 (delta / xi r)^e.
      const double h = 1e-4 * overlap;
      const double kt = (normal_force(law, overlap + h) - normal_force(law, overlap - h)) / (2 * h);
      const double kt_expected = kKn0 * std::pow(overlap / ref, e);
      EXPECT_NEAR(kt, kt_expected, 1e-6 * kt_expected) << "k_n(delta) at " << overlap;
      EXPECT_NEAR(law.stiffness_scale(law.pair(kRadius, kRadius), overlap),
                  std::pow(overlap / ref, e), 1e-14 * std::pow(overlap / ref, e));
      // Shear stiffness alpha k_n(delta): one step of tangential displacement du.
      ContactHistory hist;
      const double u = 1e-3, dt = 1e-7;
      const ContactResult r =
          law.evaluate(law.pair(kRadius, kRadius), pressed(overlap, Vec3(u, 0, 0)), dt, hist);
      const double ks_expected = 0.04 * kt_expected;
      EXPECT_NEAR(-r.force_on_b.x() / (u * dt), ks_expected, 1e-12 * ks_expected)
          << "k_s = alpha k_n(delta)";
      EXPECT_NEAR(hist.stiffness_scale, std::pow(overlap / ref, e), 1e-14 * std::pow(overlap / ref, e));
    }
    // At the reference overlap the tangent stiffness is today's k_n0.
    EXPECT_NEAR(normal_force(law, ref), kKn0 * ref / (1 + e), 1e-12 * kKn0 * ref);
  }
}

TEST(PressureDependentStiffness, NormalEnergyIsTheIntegralOfTheForce) {
  const ContactLaw law(hertz_material(0.5));
  const PairStiffness k = law.pair(kRadius, kRadius);
  const double delta = 2e-5;
  const int n = 20000;  // Simpson's rule on F_n over [0, delta]
  double integral = 0;
  for (int i = 0; i <= n; ++i) {
    const double w = (i == 0 || i == n) ? 1 : (i % 2 ? 4 : 2);
    integral += w * normal_force(law, delta * i / n);
  }
  integral *= delta / n / 3;
  EXPECT_NEAR(law.elastic_energy_J(k, delta, ContactHistory{}), integral, 1e-6 * integral);
  // With the default law the energy is the linear spring's.
  const ContactLaw linear{Material{}};
  EXPECT_EQ(linear.elastic_energy_J(k, delta, ContactHistory{}), 0.5 * kKn0 * delta * delta);
}

TEST(PressureDependentStiffness, OffIsTheLinearLawExactly) {
  Material off = hertz_material(0.9, 0.2);
  off.extensions.pressure_dependent_stiffness.enabled = false;  // parameters set, effect off
  const ContactLaw base{Material{}}, law(off);
  for (double overlap : {1e-7, 1e-6, 1e-5}) {
    ContactHistory h1, h2;
    const ContactKinematics kin = pressed(overlap, Vec3(0.01, 0.002, 0));
    for (int step = 0; step < 50; ++step) {
      const ContactResult a = base.evaluate(base.pair(kRadius, kRadius), kin, 1e-6, h1);
      const ContactResult b = law.evaluate(law.pair(kRadius, kRadius), kin, 1e-6, h2);
      ASSERT_EQ(a.force_on_b, b.force_on_b);
      ASSERT_EQ(a.dissipated_J, b.dissipated_J);
    }
    EXPECT_EQ(normal_force(law, overlap), kKn0 * overlap);
  }
  EXPECT_EQ(law.max_stiffness_scale(0.1), 1.0);
  // The engine: the same run, with the effect off, bit for bit as the base law.
  EXPECT_EQ(compacted_positions(off, 1), compacted_positions(Material{}, 1));
}

// Exponent 0 is the linear law through the extensions' engine path (12-field history, per-wall
// friction, stiffness bookkeeping): the run must be bit-identical to the base path's.
TEST(PressureDependentStiffness, ExponentZeroRunsBitIdenticalToTheBaseLaw) {
  const std::vector<Vec3> base = compacted_positions(Material{}, 2);
  EXPECT_EQ(compacted_positions(hertz_material(0.0), 2), base);
  EXPECT_EQ(compacted_positions(hertz_material(0.0), 1), base);
}

TEST(PressureDependentStiffness, TimeStepUsesTheStiffnessAtTheOverlapBound) {
  auto critical = [](const Material& m) {
    Particles p = test::two_spheres(kRadius, Vec3(0.005, 0.005, 0.005), kRadius,
                                    Vec3(0.0075, 0.005, 0.005), m.density_kg_m3);
    EngineSettings s;
    s.max_overlap_ratio = 0.1;
    return Simulation(std::move(p), cubic_box(0.02), m, s).critical_time_step_s();
  };
  // k_n max = k_n0 (0.1 / 1e-3)^0.5 = 10 k_n0 (k_n dominates the shear/rolling springs).
  EXPECT_NEAR(critical(hertz_material(0.5)), critical(Material{}) / std::sqrt(10.0),
              1e-12 * critical(Material{}));
}

// The automatic step takes the stiffness at twice the largest overlap present, not at the
// bound: two spheres pressed to 0.004 r step at 0.3 sqrt(m / k(0.008 r)), (0.1 / 0.008)^(1/4) =
// 1.88 times the step at the bound's k(0.1 r) for exponent 0.5.
TEST(PressureDependentStiffness, AutomaticStepTakesTheStiffnessAtTheOverlapsPresent) {
  auto pressed_pair = [](const Material& m, EngineSettings s = {}) {
    Particles p = test::two_spheres(kRadius, Vec3(0.005, 0.005, 0.005), kRadius,
                                    Vec3(0.005 + (2 - 0.004) * kRadius, 0.005, 0.005),
                                    m.density_kg_m3);
    Simulation sim(std::move(p), cubic_box(0.02), m, s);
    sim.step();
    return sim;
  };
  const Simulation hertz = pressed_pair(hertz_material(0.5));
  EXPECT_TRUE(hertz.adaptive_time_step());
  EXPECT_NEAR(hertz.time_step_overlap_ratio(), 0.008, 1e-9);
  EXPECT_NEAR(hertz.time_step_s(), 0.3 * hertz.critical_time_step_s(0.008), 1e-18);
  EXPECT_NEAR(hertz.time_step_s() / (0.3 * hertz.critical_time_step_s()),
              std::pow(0.1 / 0.008, 0.25), 1e-9);
  // The linear law's step does not depend on the overlap; a step set by hand is kept.
  const Simulation linear = pressed_pair(Material{});
  EXPECT_FALSE(linear.adaptive_time_step());
  EXPECT_EQ(linear.time_step_s(), 0.3 * linear.critical_time_step_s());
  EngineSettings fixed;
  fixed.time_step_s = 0.2 * hertz.critical_time_step_s();
  const Simulation by_hand = pressed_pair(hertz_material(0.5), fixed);
  EXPECT_FALSE(by_hand.adaptive_time_step());
  EXPECT_EQ(by_hand.time_step_s(), fixed.time_step_s);
}

// An undamped, frictionless impact at 10 m/s from a step set at the reference overlap: sphere 0
// against sphere 1 head-on (each at 5 m/s), or against the wall x = 0 (sphere 1 far off, at
// rest), followed until they part.
struct Impact {
  double first_step_s = 0, shortest_step_s = 0, last_step_s = 0;
  double deepest_ratio = 0;        // largest overlap / r reached
  double worst_fraction = 0;       // largest step / critical step at the overlap present
  double parting_over_approach = 0;
  bool parted = false;
};
Impact impact(bool on_wall, double time_step_safety) {
  Material m = hertz_material(0.5);
  m.mu_deg = 0;
  m.beta_r = 0;
  const Vec3 x0 = on_wall ? Vec3(0.0012 + kRadius, 0.01, 0.01) : Vec3(0.008, 0.01, 0.01);
  const Vec3 x1 = on_wall ? Vec3(0.02, 0.02, 0.02) : Vec3(0.0102 + 2 * kRadius, 0.01, 0.01);
  Particles p = test::two_spheres(kRadius, x0, kRadius, x1, m.density_kg_m3);
  const double approach_m_s = 10.0;
  p.velocity[0] = Vec3(on_wall ? -approach_m_s : 0.5 * approach_m_s, 0, 0);
  if (!on_wall) p.velocity[1] = Vec3(-0.5 * approach_m_s, 0, 0);
  EngineSettings s;
  s.damping = 0;
  s.time_step_safety = time_step_safety;
  Simulation sim(std::move(p), cubic_box(0.03), m, s);
  auto overlap_ratio = [&] {
    const Particles& q = sim.particles();
    return on_wall ? 1 - q.position[0].x() / kRadius : 2 - (q.position[1] - q.position[0]).norm() / kRadius;
  };
  sim.step();
  Impact out;
  out.first_step_s = out.shortest_step_s = sim.time_step_s();
  bool touched = false;
  for (int k = 0; k < 200000 && !(touched && overlap_ratio() < -0.01); ++k) {
    const double ratio = overlap_ratio();
    if (ratio > 0) {
      touched = true;
      out.worst_fraction = std::max(out.worst_fraction, sim.time_step_s() / sim.critical_time_step_s(ratio));
    }
    out.deepest_ratio = std::max(out.deepest_ratio, ratio);
    out.shortest_step_s = std::min(out.shortest_step_s, sim.time_step_s());
    sim.step();
  }
  out.parted = touched && overlap_ratio() < -0.01;
  const Particles& q = sim.particles();
  out.parting_over_approach = (on_wall ? q.velocity[0].x() : q.velocity[1].x() - q.velocity[0].x()) / approach_m_s;
  sim.run(2 * Simulation::kAdaptEverySteps);
  out.last_step_s = sim.time_step_s();
  return out;
}

// At the default safety the overlap outgrows the reference within a step of contact, and the
// step follows it down before the contact reaches it: every step well inside the critical one at
// the overlap present, and back to the reference's once apart (on a pair, and on a wall: the
// walls' contacts are checked like the pairs'). The energy is checked at safety 0.05, as in the
// gas below: at 0.3 a 10 m/s contact lasts 9 steps, and the resolution costs 7.5 % of the energy
// (the linear law's 7 steps cost 2.1 %); 0.1 gives 0.6 %, 0.05 0.1 % (dem/README.md).
TEST(PressureDependentStiffness, AutomaticStepFollowsAnImpactDownAndBackUp) {
  for (const bool on_wall : {false, true}) {
    SCOPED_TRACE(on_wall ? "on a wall" : "on a pair");
    const Impact i = impact(on_wall, 0.3);
    ASSERT_TRUE(i.parted);
    EXPECT_GT(i.deepest_ratio, 0.01) << "the impact must reach well past the reference overlap";
    EXPECT_LT(i.deepest_ratio, 0.1);
    EXPECT_LT(i.shortest_step_s, 0.7 * i.first_step_s) << "the step must follow the overlap down";
    EXPECT_LT(i.worst_fraction, 0.5) << "a step came near the critical one at its overlap";
    EXPECT_EQ(i.last_step_s, i.first_step_s) << "apart again, the step is the reference's";
    const Impact fine = impact(on_wall, 0.05);
    ASSERT_TRUE(fine.parted);
    EXPECT_NEAR(fine.parting_over_approach, 1.0, 0.01) << "the impact lost or made energy";
    EXPECT_LT(fine.shortest_step_s, 0.7 * fine.first_step_s);
  }
}

TEST(PressureDependentStiffness, UndampedRunKeepsTheEnergyBalance) {
  const Material m = hertz_material(0.5);
  const GasRun one = gas(m, 1), two = gas(m, 2);
  EXPECT_LT(one.max_error_J, 0.01 * one.initial_J)
      << "E_k + E_e + D drifted from " << one.initial_J << " J by " << one.max_error_J << " J";
  EXPECT_GT(one.max_elastic_J, 0.0);
  EXPECT_GT(one.dissipated_J, 0.05 * one.initial_J) << "friction and rolling should dissipate";
  EXPECT_EQ(one.positions, two.positions) << "1 and 2 threads differ";
  // Frictionless and without rolling the normal spring alone conserves E_k + E_e tightly.
  Material elastic = m;
  elastic.mu_deg = 0;
  elastic.beta_r = 0;
  const GasRun e = gas(elastic, 1);
  EXPECT_LT(e.max_error_J, 1e-3 * e.initial_J);
}

}  // namespace
}  // namespace dem

namespace dem {
namespace {

// ---- platen_friction ---------------------------------------------------------------------------

// A sphere pressed into each wall and dragged along it (position and velocity reset every
// step): on the two platens (axis 2) the sliding force is tan(mu_platen) |F_n|; the lateral
// walls stay frictionless (box friction 0).
TEST(PlatenFriction, SlidingOnThePlatensOnlyMeetsItsFriction) {
  test::ThreadCount one_thread(1);
  Material m;
  m.extensions.platen_friction.enabled = true;
  m.extensions.platen_friction.mu_deg = 25.0;
  const double r = 1e-3, overlap = 3e-6, side = 0.01, kn = 4.8e5, speed = 0.5;
  for (int w = 0; w < 6; ++w) {
    SCOPED_TRACE("wall " + std::to_string(w));
    const int axis = w / 2, tangent = (axis + 1) % 3;
    Vec3 x = Vec3::Constant(0.5 * side);
    x[axis] = w % 2 == 0 ? r - overlap : side - r + overlap;
    Particles p;
    p.add(x, r, m.density_kg_m3);
    EngineSettings settings;
    settings.damping = 0;
    Simulation sim(std::move(p), cubic_box(side), m, settings);
    for (int step = 0; step < 400; ++step) {
      sim.particles().position[0][axis] = x[axis];
      sim.particles().velocity[0] = Vec3::Zero();
      sim.particles().velocity[0][tangent] = speed;
      sim.particles().angular_velocity[0] = Vec3::Zero();
      sim.step();
    }
    const Vec3 f = sim.particles().force[0];
    EXPECT_NEAR(std::abs(f[axis]), kn * overlap, 1e-9 * kn * overlap) << "|F_n| = k_n delta";
    const double expected = axis == 2 ? std::tan(25.0 * std::numbers::pi / 180) * kn * overlap : 0.0;
    EXPECT_NEAR(-f[tangent], expected, 1e-9 * kn * overlap)
        << "sliding force opposes the motion with tan(mu_platen) |F_n| on the platens only";
    EXPECT_NEAR(sim.walls().walls[w].force_N[tangent], -f[tangent], 1e-12)
        << "the wall gets the reaction";
  }
}

TEST(PlatenFriction, OffOrZeroLeavesTheWallsAsTheBoxSays) {
  Material m;
  m.extensions.platen_friction.mu_deg = 40.0;  // set but off
  const ContactLaw off(m);
  for (int axis = 0; axis < 3; ++axis) EXPECT_EQ(off.wall_friction_tan(axis, 0.3), 0.3);
  EXPECT_EQ(compacted_positions(m, 2), compacted_positions(Material{}, 2));
  // On: axis 2 gets tan(mu_platen), the lateral walls keep the box friction.
  m.extensions.platen_friction.enabled = true;
  m.extensions.platen_friction.mu_deg = std::atan(0.2) * 180 / std::numbers::pi;
  const ContactLaw on(m);
  EXPECT_NEAR(on.wall_friction_tan(2, 0.0), 0.2, 1e-15);
  EXPECT_EQ(on.wall_friction_tan(0, 0.1), 0.1);
  EXPECT_EQ(on.wall_friction_tan(1, 0.1), 0.1);
}

TEST(PlatenFriction, UndampedRunKeepsTheEnergyBalance) {
  Material m;
  m.extensions.platen_friction.enabled = true;
  m.extensions.platen_friction.mu_deg = 30.0;
  const GasRun one = gas(m, 1), two = gas(m, 2);
  EXPECT_LT(one.max_error_J, 0.01 * one.initial_J);
  EXPECT_EQ(one.positions, two.positions) << "1 and 2 threads differ";
}

}  // namespace
}  // namespace dem

namespace dem {
namespace {

// ---- twisting_resistance -----------------------------------------------------------------------

Material twisting_material(double beta_t, double eta_t) {
  Material m;
  m.extensions.twisting_resistance.enabled = true;
  m.extensions.twisting_resistance.beta_t = beta_t;
  m.extensions.twisting_resistance.eta_t = eta_t;
  return m;
}

ContactKinematics twisted(double overlap_m, double twist_rad_s) {
  ContactKinematics k = pressed(overlap_m);
  k.twist_velocity_rad_s = twist_rad_s;
  return k;
}

TEST(TwistingResistance, SpringThenCapThenElasticUnloading) {
  const double beta_t = 0.2, eta_t = 0.3, overlap = 1e-5, dt = 1e-6, w = 20.0;
  const ContactLaw law(twisting_material(beta_t, eta_t));
  const PairStiffness k = law.pair(kRadius, kRadius);
  const double kt = beta_t * 0.04 * kKn0 * kRadius * kRadius;
  ASSERT_NEAR(k.kt, kt, 1e-15 * kt) << "k_t = beta_t k_s r^2";
  const double fn = kKn0 * overlap, cap = eta_t * kRadius * fn;
  const double onset = cap / kt;  // twist angle at which the cap is reached
  ContactHistory h;
  double dissipated = 0;
  const int load_steps = int(2 * onset / (w * dt));
  int elastic = 0, plastic = 0;
  for (int step = 1; step <= load_steps; ++step) {
    const ContactResult r = law.evaluate(k, twisted(overlap, w), dt, h);
    const double theta = step * w * dt;
    dissipated += r.dissipated_J;
    if (kt * theta < cap * (1 - 1e-9)) {
      ASSERT_NEAR(r.twist_moment_on_b, -kt * theta, 1e-9 * kt * theta) << "M_t = -k_t theta";
      ASSERT_FALSE(r.twisting_plastic);
      ++elastic;
    } else if (kt * theta > cap * (1 + 1e-9)) {
      ASSERT_NEAR(r.twist_moment_on_b, -cap, 1e-12 * cap) << "capped at eta_t r |F_n|";
      ASSERT_TRUE(r.twisting_plastic);
      ASSERT_NEAR(dissipated, cap * (theta - onset), 1e-6 * cap * theta) << "cap x slip";
      ++plastic;
    }
    ASSERT_EQ(r.rolling_moment_on_b, Vec3::Zero()) << "twist makes no rolling moment";
    ASSERT_EQ(r.force_on_b, fn * Vec3(0, 0, 1)) << "nor any shear";
  }
  ASSERT_GT(elastic, 100);
  ASSERT_GT(plastic, 100);
  EXPECT_NEAR(law.elastic_energy_J(k, overlap, h) - 0.5 * kKn0 * overlap * overlap,
              0.5 * cap * cap / kt, 1e-9 * cap * cap / kt);
  // Reversal unloads with slope k_t, no dissipation, down to the opposite cap.
  const double at_reversal = dissipated;
  for (int step = 1; step < int(2 * onset / (w * dt)); ++step) {
    const ContactResult r = law.evaluate(k, twisted(overlap, -w), dt, h);
    ASSERT_NEAR(r.twist_moment_on_b, -cap + kt * step * w * dt, 1e-9 * cap);
    ASSERT_FALSE(r.twisting_plastic) << "unloading step " << step;
    dissipated += r.dissipated_J;
  }
  EXPECT_EQ(dissipated, at_reversal);
}

TEST(TwistingResistance, OffGivesNoTwistingMoment) {
  Material off = twisting_material(0.5, 0.5);
  off.extensions.twisting_resistance.enabled = false;
  const ContactLaw law(off);
  const PairStiffness k = law.pair(kRadius, kRadius);
  EXPECT_EQ(k.kt, 0.0);
  ContactHistory h;
  for (int step = 0; step < 100; ++step) {
    const ContactResult r = law.evaluate(k, twisted(1e-5, 50.0), 1e-6, h);
    ASSERT_EQ(r.twist_moment_on_b, 0.0);
    ASSERT_EQ(h.twist_moment, 0.0);
  }
  EXPECT_EQ(compacted_positions(off, 2), compacted_positions(Material{}, 2));
  // On with beta_t = 0: the extensions' engine path, bit for bit the base law.
  EXPECT_EQ(compacted_positions(twisting_material(0.0, 0.5), 2), compacted_positions(Material{}, 2));
}

// Two spheres pressed together, B spinning about the normal: the engine applies -k_t theta
// on B and the opposite on A, both along n.
TEST(TwistingResistance, EngineAppliesEqualAndOppositeTorquesAlongTheNormal) {
  test::ThreadCount one_thread(1);
  const Material m = twisting_material(0.2, 10.0);
  const Vec3 n = Vec3(1, 2, 2) / 3.0;
  const Vec3 centre = Vec3::Constant(0.01);
  const double overlap = 2e-6;
  Particles p = test::two_spheres(kRadius, centre, kRadius, centre + (2 * kRadius - overlap) * n,
                                  m.density_kg_m3);
  const double w = 30.0;
  p.angular_velocity[1] = w * n;
  EngineSettings settings;
  settings.damping = 0;
  Simulation sim(std::move(p), cubic_box(0.02), m, settings);
  sim.step();
  const double kt = 0.2 * 0.04 * kKn0 * kRadius * kRadius;
  const Vec3 expected_b = -kt * w * sim.time_step_s() * n;
  EXPECT_LT((sim.particles().torque[1] - expected_b).norm(), 1e-9 * expected_b.norm());
  EXPECT_LT((sim.particles().torque[0] + expected_b).norm(), 1e-9 * expected_b.norm());
  EXPECT_NEAR(sim.pairs().history[0].twist_moment, -kt * w * sim.time_step_s(),
              1e-9 * expected_b.norm());
}

TEST(TwistingResistance, UndampedRunKeepsTheEnergyBalance) {
  const Material m = twisting_material(0.2, 0.5);
  const GasRun one = gas(m, 1), two = gas(m, 2);
  EXPECT_LT(one.max_error_J, 0.01 * one.initial_J)
      << "E_k + E_e + D drifted from " << one.initial_J << " J by " << one.max_error_J << " J";
  EXPECT_EQ(one.positions, two.positions) << "1 and 2 threads differ";
  // Twisting dissipates on top of the base law's losses.
  EXPECT_GT(one.dissipated_J, gas(Material{}, 1).dissipated_J);
}

}  // namespace
}  // namespace dem

namespace dem {
namespace {

// ---- contact_cohesion --------------------------------------------------------------------------

Material cohesive_material(double normal_Pa, double shear_Pa) {
  Material m;
  m.extensions.contact_cohesion.enabled = true;
  m.extensions.contact_cohesion.normal_strength_Pa = normal_Pa;
  m.extensions.contact_cohesion.shear_strength_Pa = shear_Pa;
  return m;
}

// A bonded pair pulled apart: F_n = k_n delta < 0 up to sigma_n r^2 (1 N here), then the bond
// breaks, the force drops to zero and the contact is the base law from then on.
TEST(ContactCohesion, TensionHeldUpToTheStrengthThenBreaksForGood) {
  const ContactLaw law(cohesive_material(1e6, 1e6));
  const PairStiffness k = law.pair(kRadius, kRadius);
  const double strength_N = 1e6 * kRadius * kRadius;
  ContactHistory h;
  h.bond = 1;
  double dissipated = 0;
  bool broke = false;
  for (int step = 0; step <= 400 && !broke; ++step) {
    const double overlap = 1e-6 - step * 1e-8;  // down to -3e-6 m: beyond -strength / k_n
    const ContactResult r = law.evaluate(k, pressed(overlap), 1e-6, h);
    dissipated += r.dissipated_J;
    if (kKn0 * -overlap <= strength_N) {
      ASSERT_FALSE(r.bond_broken) << "step " << step;
      ASSERT_EQ(h.bond, 1.0);
      ASSERT_NEAR(r.normal_force, kKn0 * overlap, 1e-9 * strength_N) << "F_n = k_n delta";
      ASSERT_NEAR(law.elastic_energy_J(k, overlap, h), 0.5 * kKn0 * overlap * overlap, 1e-20);
    } else {
      ASSERT_TRUE(r.bond_broken) << "tension " << kKn0 * -overlap << " N > " << strength_N;
      EXPECT_EQ(h.bond, 0.0);
      EXPECT_EQ(r.normal_force, 0.0);
      EXPECT_EQ(r.force_on_b, Vec3::Zero());
      EXPECT_NEAR(dissipated, 0.5 * kKn0 * overlap * overlap, 1e-12)
          << "the bond's stored energy is booked as dissipated";
      EXPECT_GT(-overlap * kKn0, strength_N);
      EXPECT_LT(-overlap * kKn0, strength_N + kKn0 * 1e-8 * 1.01) << "broke at the first step past";
      broke = true;
    }
  }
  ASSERT_TRUE(broke);
  // Pressed again and pulled: no tension, no re-bonding.
  for (double overlap : {1e-6, 2e-6, 1e-7}) {
    const ContactResult r = law.evaluate(k, pressed(overlap), 1e-6, h);
    EXPECT_EQ(r.normal_force, kKn0 * overlap);
    EXPECT_EQ(h.bond, 0.0) << "a broken bond never re-forms";
  }
}

// Bonded, pressed at 1e-6 m (F_n = 0.48 N) and dragged: the shear spring passes the Coulomb cap
// and breaks at sigma_s r^2 + tan(mu) F_n; then it slides at the Coulomb cap.
TEST(ContactCohesion, ShearHeldUpToStrengthPlusFrictionThenCoulomb) {
  const ContactLaw law(cohesive_material(1e6, 1e5));
  const PairStiffness k = law.pair(kRadius, kRadius);
  const double overlap = 1e-6, fn = kKn0 * overlap;
  const double coulomb = std::tan(30.0 * std::numbers::pi / 180) * fn;
  const double strength = 1e5 * kRadius * kRadius + coulomb;
  ContactHistory h;
  h.bond = 1;
  const double u = 0.01, dt = 1e-6, ks = 0.04 * kKn0;
  bool broke = false;
  for (int step = 1; step <= 5000 && !broke; ++step) {
    const ContactResult r = law.evaluate(k, pressed(overlap, Vec3(u, 0, 0)), dt, h);
    const double elastic = ks * u * dt * step;
    if (elastic <= strength) {
      ASSERT_FALSE(r.bond_broken);
      ASSERT_NEAR(-r.force_on_b.x(), elastic, 1e-9 * elastic) << "elastic past the Coulomb cap";
    } else {
      ASSERT_TRUE(r.bond_broken);
      EXPECT_NEAR(-r.force_on_b.x(), coulomb, 1e-12 * coulomb) << "Coulomb once broken";
      EXPECT_GT(elastic, coulomb * 1.2);
      broke = true;
    }
  }
  ASSERT_TRUE(broke);
  const ContactResult r = law.evaluate(k, pressed(overlap, Vec3(u, 0, 0)), dt, h);
  EXPECT_TRUE(r.sliding);
  EXPECT_NEAR(-r.force_on_b.x(), coulomb, 1e-12 * coulomb);
}

// The engine: two touching spheres bonded, then pulled apart (positions imposed every
// step): B feels the tension k_n delta towards A until it passes sigma_n r^2, then nothing; they
// never re-bond, even when pushed back into contact and pulled again.
TEST(ContactCohesion, EngineHoldsTensionBreaksAndNeverRebonds) {
  test::ThreadCount one_thread(1);
  const Material m = cohesive_material(2e5, 1e6);  // 0.2 N
  const Vec3 n(1, 0, 0), xa = Vec3::Constant(0.01);
  Particles p = test::two_spheres(kRadius, xa, kRadius, xa + (2 * kRadius - 1e-7) * n,
                                  m.density_kg_m3);
  EngineSettings settings;
  settings.damping = 0;
  Simulation sim(std::move(p), cubic_box(0.02), m, settings);
  sim.step();
  EXPECT_EQ(sim.bond_current_contacts(), 1);
  double max_tension = 0;
  bool broke = false;
  const double step_m = 1e-9;  // B's imposed opening per step
  for (int step = 0; step < 1000; ++step) {
    const double gap = -1e-7 + step * step_m;
    sim.particles().position[0] = xa;
    sim.particles().velocity[0] = Vec3::Zero();
    sim.particles().position[1] = xa + (2 * kRadius + gap) * n;
    sim.particles().velocity[1] = Vec3::Zero();
    sim.step();
    const double f = sim.particles().force[1].dot(n);  // < 0: pulled back towards A
    if (!broke && sim.pairs().history[0].bond == 0) broke = true;
    if (!broke) {
      max_tension = std::max(max_tension, -f);
    } else if (gap > 0) {
      ASSERT_EQ(f, 0.0) << "no tension once broken";
    }
  }
  EXPECT_TRUE(broke);
  EXPECT_GT(max_tension, 0.9 * 0.2);
  EXPECT_LE(max_tension, 0.2 * (1 + 1e-9)) << "tension capped at sigma_n r^2";
  EXPECT_GT(max_tension, 0.2 - kKn0 * 2e-9) << "held up to the strength";
  // Back into contact and apart again: compression only, no bond.
  sim.particles().position[1] = xa + (2 * kRadius - 1e-7) * n;
  sim.particles().velocity[1] = Vec3::Zero();
  sim.step();
  EXPECT_EQ(sim.pairs().history[0].bond, 0.0);
  EXPECT_GT(sim.particles().force[1].dot(n), 0.0);
  sim.particles().position[1] = xa + (2 * kRadius + 1e-7) * n;
  sim.step();
  EXPECT_EQ(sim.particles().force[1], Vec3::Zero());
}

TEST(ContactCohesion, OffOrUnbondedIsTheBaseLaw) {
  Material off = cohesive_material(1e6, 1e6);
  off.extensions.contact_cohesion.enabled = false;
  EXPECT_EQ(compacted_positions(off, 2), compacted_positions(Material{}, 2));
  // On but no bond made: the extensions' engine path, bit for bit the base law.
  EXPECT_EQ(compacted_positions(cohesive_material(1e6, 1e6), 2), compacted_positions(Material{}, 2));
  Particles p = test::two_spheres(kRadius, Vec3::Constant(0.005), kRadius, Vec3::Constant(0.008),
                                  off.density_kg_m3);
  Simulation sim(std::move(p), cubic_box(0.02), off);
  EXPECT_THROW(sim.bond_current_contacts(), std::logic_error) << "bonds need the effect on";
}

// The gas of the other energy tests, its contacts bonded after 500 steps: the balance closes
// through bonding, tension and breaks.
TEST(ContactCohesion, UndampedRunKeepsTheEnergyBalance) {
  for (int threads : {1, 2}) {
    test::ThreadCount scope(threads);
    const Material m = cohesive_material(2e5, 2e5);
    CloudSpec cloud;
    cloud.particles = 200;
    cloud.solid_fraction = 0.3;
    cloud.seed = 11;
    double side = 0;
    Particles p = random_cloud(cloud, m.density_kg_m3, side);
    test::randomise_velocities(p, 2.0, 2000.0, 5);
    EngineSettings settings;
    settings.damping = 0;
    settings.time_step_safety = 0.05;
    Simulation sim(std::move(p), cubic_box(side), m, settings);
    const double e0 = kinetic_energy_J(sim);
    double max_error = 0;
    std::int64_t bonds = 0, max_bonded = 0;
    for (int sample = 0; sample < 30; ++sample) {
      sim.run(100);
      if (sample == 4) bonds = sim.bond_current_contacts();
      std::int64_t bonded = 0;
      for (const ContactHistory& h : sim.pairs().history) bonded += h.bond > 0;
      max_bonded = std::max(max_bonded, bonded);
      const double total = kinetic_energy_J(sim) + elastic_energy_J(sim) + dissipated_energy_J(sim);
      max_error = std::max(max_error, std::abs(total - e0));
    }
    EXPECT_GT(bonds, 3) << "the run must bond some contacts";
    EXPECT_LT(max_error, 0.01 * e0) << "threads " << threads;
  }
}

}  // namespace
}  // namespace dem
