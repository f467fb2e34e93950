// The engine's results do not depend on the thread count: a servo compaction of 300 spheres with
// friction and rolling gives bit-identical states at 1, 2 and 3 OpenMP threads.
#include <gtest/gtest.h>

#include <array>
#include <vector>

#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

struct CompactionState {
  std::vector<Vec3> position, velocity, angular_velocity;
  std::vector<double> dissipated_J;
  std::array<double, 6> wall_force_N{}, wall_position_m{};
  std::int64_t contacts = 0;
  std::int64_t list_builds = 0;
  double wall_work_J = 0;
};

CompactionState compact(int threads) {
  test::ThreadCount scope(threads);
  test::SampleSpec spec;
  spec.particles = 300;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.0;
  spec.target_stress_Pa = 50e3;
  Simulation sim = test::servo_sample(spec, Material{});  // Table B: mu 30, beta_r 0.12, eta_r 1
  sim.run(3000);
  CompactionState s;
  const Particles& p = sim.particles();
  s.position = p.position;
  s.velocity = p.velocity;
  s.angular_velocity = p.angular_velocity;
  s.dissipated_J = p.dissipated_J;
  for (int w = 0; w < 6; ++w) {
    s.wall_force_N[w] = sim.walls().walls[w].normal_force_N;
    s.wall_position_m[w] = sim.walls().walls[w].position_m;
  }
  s.contacts = contact_count(sim);
  s.list_builds = sim.list_builds();
  s.wall_work_J = sim.wall_work_J();
  return s;
}

void expect_identical(const CompactionState& one, const CompactionState& two) {
  // The run must exercise contacts, sliding and rolling for the comparison to mean anything.
  ASSERT_GT(one.contacts, 200) << "too few contacts after the compaction";
  ASSERT_GT(one.list_builds, 10) << "the neighbour lists should have been rebuilt";
  ASSERT_GT(one.wall_force_N[0], 0.0);
  std::size_t first_difference = one.position.size();
  for (std::size_t i = 0; i < one.position.size(); ++i) {
    if (one.position[i] != two.position[i] || one.velocity[i] != two.velocity[i] ||
        one.angular_velocity[i] != two.angular_velocity[i] ||
        one.dissipated_J[i] != two.dissipated_J[i]) {
      first_difference = i;
      break;
    }
  }
  EXPECT_EQ(first_difference, one.position.size())
      << "particle " << first_difference << " differs between the thread counts";
  for (int w = 0; w < 6; ++w) {
    EXPECT_EQ(one.wall_force_N[w], two.wall_force_N[w]) << "wall " << w << " force";
    EXPECT_EQ(one.wall_position_m[w], two.wall_position_m[w]) << "wall " << w << " position";
  }
  EXPECT_EQ(one.contacts, two.contacts);
  EXPECT_EQ(one.list_builds, two.list_builds);
  EXPECT_EQ(one.wall_work_J, two.wall_work_J);
}

TEST(ThreadIdentity, ServoCompactionIsBitIdenticalAtOneAndTwoThreads) {
  expect_identical(compact(1), compact(2));
}

// Three threads split the spheres unevenly and share some between all three (SpherePassPlan).
TEST(ThreadIdentity, ServoCompactionIsBitIdenticalAtOneAndThreeThreads) {
  expect_identical(compact(1), compact(3));
}

}  // namespace
}  // namespace dem
