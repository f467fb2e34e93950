// Two-sphere head-on collision in the engine: the linear spring's contact duration
// pi sqrt(m*/k_n), restitution 1 without damping, momentum conservation; and the engine's use of
// the pair stiffness for unequal radii.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "dem/contact_law.hpp"
#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

struct CollisionResult {
  double contact_time_s = 0;
  double expected_contact_time_s = 0;
  double restitution = 0;
  double momentum_error = 0;  // |P_after - P_before| / |P_before|
  double max_angular_speed = 0;
  double dissipated_J = 0;
  double kinetic_before_J = 0;
};

// Spheres of radii 1 and 0.6 mm approach along an oblique line n; the step is 1/2000 of the
// analytic contact duration.
CollisionResult head_on_collision(double damping) {
  test::ThreadCount one_thread(1);
  const Material material;  // Table B
  const double r_a = 1.0e-3, r_b = 0.6e-3, gap = 1.0e-6;
  const Vec3 n = Vec3(1.0, 2.0, 2.0) / 3.0;
  const Vec3 x_a = Vec3::Constant(0.05);
  Particles p =
      test::two_spheres(r_a, x_a, r_b, x_a + (r_a + r_b + gap) * n, material.density_kg_m3);
  p.velocity[0] = 0.10 * n;
  p.velocity[1] = -0.15 * n;
  const double m_a = p.mass[0], m_b = p.mass[1];
  const double m_star = m_a * m_b / (m_a + m_b);
  const double kn = ContactLaw(material).pair(r_a, r_b).kn;

  CollisionResult out;
  out.expected_contact_time_s = std::numbers::pi * std::sqrt(m_star / kn);
  EngineSettings settings;
  settings.damping = damping;
  settings.time_step_s = out.expected_contact_time_s / 2000;
  Simulation sim(std::move(p), cubic_box(0.1), material, settings);

  const Vec3 momentum_before =
      m_a * sim.particles().velocity[0] + m_b * sim.particles().velocity[1];
  const double approach = (sim.particles().velocity[1] - sim.particles().velocity[0]).dot(n);
  out.kinetic_before_J = kinetic_energy_J(sim);
  std::int64_t contact_steps = 0;
  bool separated = false;
  for (int s = 0; s < 20000 && !separated; ++s) {
    sim.step();
    const bool touching = sim.particles().force[1].squaredNorm() > 0;
    if (touching) ++contact_steps;
    if (contact_steps > 0 && !touching) separated = true;
    for (std::size_t i = 0; i < 2; ++i)
      out.max_angular_speed =
          std::max(out.max_angular_speed, sim.particles().angular_velocity[i].norm());
  }
  EXPECT_TRUE(separated) << "the spheres never separated (contact steps " << contact_steps << ")";
  const Particles& q = sim.particles();
  out.contact_time_s = double(contact_steps) * sim.time_step_s();
  out.restitution = -(q.velocity[1] - q.velocity[0]).dot(n) / approach;
  const Vec3 momentum_after = m_a * q.velocity[0] + m_b * q.velocity[1];
  out.momentum_error = (momentum_after - momentum_before).norm() / momentum_before.norm();
  out.dissipated_J = dissipated_energy_J(sim);
  return out;
}

TEST(Collision, HeadOnUndampedMatchesTheLinearSpring) {
  const CollisionResult r = head_on_collision(0.0);
  EXPECT_NEAR(r.contact_time_s / r.expected_contact_time_s, 1.0, 0.01)
      << "contact duration: expected pi sqrt(m*/k_n) = " << r.expected_contact_time_s << " s, got "
      << r.contact_time_s << " s";
  EXPECT_NEAR(r.restitution, 1.0, 1e-3)
      << "restitution without damping: expected 1, got " << r.restitution;
  EXPECT_LT(r.momentum_error, 1e-12)
      << "momentum not conserved: relative change " << r.momentum_error;
  // Round-off in the tangential projection of an oblique normal may spin the spheres a little;
  // a physical spin would be of order v/r = 100 rad/s.
  EXPECT_LT(r.max_angular_speed, 1e-6) << "a head-on collision must not spin the spheres";
  EXPECT_LT(r.dissipated_J, 1e-12 * r.kinetic_before_J)
      << "nothing should dissipate without damping or sliding, got " << r.dissipated_J << " J";
}

// Contrast: with Cundall damping the same collision loses energy, so the restitution check above
// does measure something.
TEST(Collision, CundallDampingLowersRestitution) {
  const CollisionResult r = head_on_collision(0.3);
  EXPECT_LT(r.restitution, 0.95) << "damping 0.3 should make the collision inelastic, got e = "
                                 << r.restitution;
  EXPECT_GT(r.dissipated_J, 0.0) << "damping must be booked as dissipation";
}

// The engine's normal force for unequal radii is k_n delta with k_n = rbar K/2, rbar the mean
// radius (checked by hand: rbar = 0.75 mm, K = 9.6e8 Pa -> k_n = 3.6e5 N/m).
TEST(Collision, EngineUsesTheMeanRadiusStiffness) {
  test::ThreadCount one_thread(1);
  const Material material;
  const double r_a = 1.0e-3, r_b = 0.5e-3, overlap = 2.0e-6;
  const Vec3 n = Vec3(0.0, 0.6, 0.8);
  const Vec3 x_a = Vec3::Constant(0.05);
  EngineSettings settings;
  settings.damping = 0;
  Simulation sim(
      test::two_spheres(r_a, x_a, r_b, x_a + (r_a + r_b - overlap) * n, material.density_kg_m3),
      cubic_box(0.1), material, settings);
  sim.step();
  const double kn_by_hand = 3.6e5;
  const Vec3 expected = kn_by_hand * overlap * n;  // on B, along A -> B
  EXPECT_LT((sim.particles().force[1] - expected).norm(), 1e-9 * expected.norm())
      << "force on B: expected " << expected.transpose() << " N, got "
      << sim.particles().force[1].transpose() << " N";
  EXPECT_LT((sim.particles().force[0] + expected).norm(), 1e-9 * expected.norm())
      << "force on A: expected " << (-expected).transpose() << " N, got "
      << sim.particles().force[0].transpose() << " N";
}

// Oblique collision of two spinning spheres, no damping: whatever the friction and rolling
// springs do, the kinetic energy lost must be booked as dissipation once the spheres have
// separated (no springs left). Step: 1/50 of the default (safety 0.02 * sqrt(m/k)).
struct ObliqueCase {
  const char* name;
  double mu_deg, beta_r;
};

TEST(Collision, ObliqueSpinningImpactBooksTheEnergyItLoses) {
  test::ThreadCount one_thread(1);
  for (const ObliqueCase c : {ObliqueCase{"sliding", 30.0, 0.0}, ObliqueCase{"rolling", 0.0, 0.12},
                              ObliqueCase{"sliding and rolling", 30.0, 0.12}}) {
    SCOPED_TRACE(c.name);
    Material material;
    material.mu_deg = c.mu_deg;
    material.beta_r = c.beta_r;
    const double r_a = 1e-3, r_b = 0.8e-3;
    const Vec3 x_a = Vec3::Constant(0.05);
    Particles p = test::two_spheres(r_a, x_a, r_b, x_a + Vec3(r_a + r_b + 1e-7, 0.5 * r_a, 0.0),
                                    material.density_kg_m3);
    p.velocity[0] = Vec3(1.0, 0.0, 0.0);
    p.velocity[1] = Vec3(-1.0, 0.3, 0.0);
    p.angular_velocity[0] = Vec3(0.0, 0.0, 1500.0);
    p.angular_velocity[1] = Vec3(500.0, -800.0, 0.0);
    EngineSettings settings;
    settings.damping = 0;
    settings.time_step_safety = 0.02;
    Simulation sim(std::move(p), cubic_box(0.1), material, settings);
    const double before = kinetic_energy_J(sim);
    bool touched = false, separated = false;
    for (int s = 0; s < 20000 && !separated; ++s) {
      sim.step();
      const bool touching = sim.particles().force[1].squaredNorm() > 0;
      touched = touched || touching;
      separated = touched && !touching;
    }
    ASSERT_TRUE(separated);
    sim.run(10);
    const double after = kinetic_energy_J(sim), dissipated = dissipated_energy_J(sim);
    EXPECT_GT(before - after, 0.005 * before) << "the impact should lose energy";
    EXPECT_NEAR(after + dissipated, before, 1e-3 * before)
        << "kinetic energy lost " << before - after << " J, booked as dissipated " << dissipated
        << " J";
  }
}

}  // namespace
}  // namespace dem
