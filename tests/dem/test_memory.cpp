// The engine's own memory (Simulation::memory): it covers every per-particle and per-pair array,
// grows in proportion to the number of spheres, and stays within a sane range per sphere.
#include <gtest/gtest.h>

#include <omp.h>

#include <cstddef>

#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

Simulation listed_sample(std::int64_t particles) {
  Simulation sim = test::loose_servo_sample(particles);
  sim.run(1);  // the first step builds the lists
  return sim;
}

// What the arrays must hold at least: their sizes times their element sizes.
std::size_t lower_bound_bytes(const Simulation& sim) {
  const std::size_t n = sim.particles().size(), pairs = sim.pairs().size();
  const std::size_t per_particle = 7 * sizeof(Vec3) + 6 * sizeof(double) + sizeof(std::int64_t);
  // Per pair: a, b, b_pairs, its history, its two contribution records' indices; the
  // contribution records themselves are fewer (rings, SpherePassPlan) and counted from the plan.
  const std::size_t per_pair = 3 * sizeof(std::int32_t) + sizeof(ContactHistory) +
                               2 * sizeof(std::int32_t);
  const SpherePassPlan plan = plan_sphere_pass(sim.pairs(), omp_get_max_threads());
  return n * per_particle + pairs * per_pair +
         std::size_t(plan.records) * sizeof(ContactContribution);
}

TEST(SimulationMemory, CoversTheArraysAndGrowsWithTheParticleCount) {
  const Simulation small = listed_sample(200);
  const Simulation large = listed_sample(800);
  ASSERT_GT(small.pairs().size(), 0u) << "the sample should have listed pairs";

  for (const Simulation* sim : {&small, &large}) {
    const EngineMemory m = sim->memory();
    const double per_particle = double(m.total_bytes()) / double(sim->particles().size());
    EXPECT_GE(m.total_bytes(), lower_bound_bytes(*sim)) << "expected at least the arrays' sizes";
    EXPECT_GT(m.cell_grid_bytes, 0u);
    EXPECT_GT(m.wall_list_bytes, 0u);
    // A few hundred bytes of particle state plus a few pairs of ~250 bytes each.
    EXPECT_GT(per_particle, 300.0) << "got " << per_particle << " bytes per particle";
    EXPECT_LT(per_particle, 20000.0) << "got " << per_particle << " bytes per particle";
  }
  // Four times the spheres: about four times the bytes (capacities may run up to 2x ahead).
  const double ratio = double(large.memory().total_bytes()) / double(small.memory().total_bytes());
  EXPECT_GT(ratio, 2.0) << "expected about 4, got " << ratio;
  EXPECT_LT(ratio, 8.0) << "expected about 4, got " << ratio;
}

}  // namespace
}  // namespace dem
