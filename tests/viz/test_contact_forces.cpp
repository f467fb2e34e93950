// The contact data behind forces_NNNN.vtp: the forces of the engine's last step, so that wall
// sums equal the walls' measured forces and capped contacts read as sliding / rolling-plastic.
#include <gtest/gtest.h>

#include <cmath>

#include "dem/packing.hpp"
#include "viz/vtk_writer.hpp"
#include "viz_test_support.hpp"

namespace viz {
namespace {

using dem::Vec3;

// Three spheres in a large fixed box: B (1) and C (2) overlap A (0) on either side along x.
// B moves and spins fast enough to take both of its springs to their caps in one step; C is at
// rest, so its springs stay at zero.
struct ThreeSpheres {
  static constexpr double r = 1e-3;
  static constexpr double overlap = 0.01 * r;
  dem::Simulation sim;

  static dem::Simulation build() {
    dem::Material m;
    m.mu_deg = 0.05;  // small caps, so that modest velocities reach them
    m.eta_r = 0.01;
    m.beta_r = 1.0;
    const Vec3 c(0.05, 0.05, 0.05);
    dem::Particles p;
    p.add(c, r, m.density_kg_m3);
    p.add(c + Vec3(2 * r - overlap, 0, 0), r, m.density_kg_m3);
    p.add(c - Vec3(2 * r - overlap, 0, 0), r, m.density_kg_m3);
    return dem::Simulation(std::move(p), dem::cubic_box(0.1), m);
  }

  ThreeSpheres() : sim(build()) {
    const dem::PairStiffness k = sim.law().pair(r, r);
    const double dt = sim.time_step_s();
    const double fn = k.kn * overlap;
    sim.particles().velocity[1] = Vec3(0, 5 * fn * k.tan_mu / (k.ks * dt), 0);
    sim.particles().angular_velocity[1] = Vec3(0, 5 * fn * k.roll_cap_arm / (k.kr * dt), 0);
    sim.step();
  }
};

TEST(ContactForces, SpringsAtTheirCapsAreFlaggedAndForcesAreThoseTheEngineApplied) {
  ThreeSpheres s;
  const dem::Particles& p = s.sim.particles();
  const ContactForces c = contact_forces(s.sim);
  ASSERT_EQ(c.size(), 2u) << "expected the pairs A-B and A-C only (no wall contacts)";
  ASSERT_EQ(c.pair_count(), 2u);
  const dem::PairStiffness k = s.sim.law().pair(ThreeSpheres::r, ThreeSpheres::r);
  for (std::size_t q = 0; q < 2; ++q) {
    ASSERT_EQ(c.a[q], 0);
    ASSERT_EQ(c.wall[q], -1);
    const int other = c.b[q];
    // The only contact force on B (or C) is this pair's: its normal part is F_n, along the
    // normal of the configuration the step evaluated (leapfrog: x - dt v).
    const double dt = s.sim.time_step_s();
    const Vec3 n = ((p.position[other] - dt * p.velocity[other]) - (p.position[0] - dt * p.velocity[0]))
                       .normalized();
    EXPECT_NEAR(c.normal_force_N[q], p.force[other].dot(n), 1e-9 * c.normal_force_N[q])
        << "sphere " << other << ": dumped F_n vs the engine's force along the normal";
    EXPECT_NEAR(c.normal_force_N[q], k.kn * ThreeSpheres::overlap, 0.01 * c.normal_force_N[q]);
    EXPECT_EQ((c.end[q] - p.position[other]).norm(), 0.0);
  }
  // q = 0 is A-B (pairs sorted by b): at both caps.
  ASSERT_EQ(c.b[0], 1);
  EXPECT_EQ(c.sliding[0], 1);
  EXPECT_EQ(c.rolling_plastic[0], 1);
  EXPECT_NEAR(c.shear_force_N[0].norm(), c.normal_force_N[0] * k.tan_mu,
              1e-10 * c.normal_force_N[0] * k.tan_mu);
  EXPECT_NEAR(c.rolling_moment_Nm[0], c.normal_force_N[0] * k.roll_cap_arm,
              1e-10 * c.normal_force_N[0] * k.roll_cap_arm);
  // q = 1 is A-C: no relative motion at the last step, so elastic and zero.
  ASSERT_EQ(c.b[1], 2);
  EXPECT_EQ(c.sliding[1], 0);
  EXPECT_EQ(c.rolling_plastic[1], 0);
  EXPECT_EQ(c.shear_force_N[1].norm(), 0.0);
  EXPECT_EQ(c.rolling_moment_Nm[1], 0.0);
  EXPECT_EQ(c.coordination, (std::vector<std::int32_t>{2, 1, 1}));
}

TEST(ContactForces, WallSumsEqualTheWallsMeasuredForcesWhileTheWallsMove) {
  const dem::Simulation& sim = test::shared_sample();
  const ContactForces c = contact_forces(sim);

  std::size_t pairs_in_contact = 0;  // the engine resets the history of pairs not in contact
  for (const dem::ContactHistory& h : sim.pairs().history)
    if (h.normal.squaredNorm() > 0) ++pairs_in_contact;
  EXPECT_EQ(c.pair_count(), pairs_in_contact);
  // Compacted: most spheres touch another. (Not more pairs than spheres: the count moves with
  // rounding, above 250 of 250 in the -O3 x86-64-v3 build, exactly 250 in the sanitizer build.)
  EXPECT_GT(pairs_in_contact, sim.particles().size() / 2) << "the sample should be compacted";
  std::int64_t coordination_sum = 0;
  for (std::int32_t z : c.coordination) coordination_sum += z;
  EXPECT_EQ(coordination_sum, 2 * std::int64_t(c.pair_count()));

  for (int w = 0; w < 6; ++w) {
    const dem::Wall& wall = sim.walls().walls[w];
    double sum = 0;
    int count = 0;
    for (std::size_t k = 0; k < c.size(); ++k)
      if (c.wall[k] == w) {
        sum += c.normal_force_N[k];
        ++count;
        EXPECT_EQ(c.rolling_plastic[k], 0);
        EXPECT_EQ(c.sliding[k], 0) << "frictionless walls have no cap to reach";
        EXPECT_EQ(c.end[k][wall.axis], wall.position_m);
      }
    EXPECT_EQ(count, wall.contacts) << "wall " << w;
    ASSERT_GT(wall.normal_force_N, 0) << "wall " << w << " should be loaded";
    EXPECT_NEAR(sum, wall.normal_force_N, 1e-9 * wall.normal_force_N)
        << "wall " << w << ": sum of dumped F_n vs Wall::normal_force_N";
  }
  const dem::Wall& top = sim.walls().walls[5];
  ASSERT_EQ(top.control, dem::WallControl::velocity);
  ASSERT_NE(top.velocity_m_s, 0.0);
}

}  // namespace
}  // namespace viz
