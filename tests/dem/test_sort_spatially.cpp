// Simulation::sort_spatially renumbers the spheres and keeps every state and spring: the sorted
// run is the unsorted one, sphere by sphere (matched by id), to round-off.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <random>
#include <vector>

#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

// 300 spheres in random index order, compacted with friction, rolling and twisting springs.
Simulation shuffled_compaction() {
  test::SampleSpec spec;
  spec.particles = 300;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.0;
  Material m;
  m.extensions.twisting_resistance.enabled = true;
  Simulation sim = test::servo_sample(spec, m);
  std::vector<std::size_t> order(sim.particles().size());
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), std::mt19937_64(5));
  sim.particles().permute(order);
  sim.run(2500);
  return sim;
}

// Where each id sits in the arrays.
std::vector<std::size_t> index_of_id(const Particles& p) {
  std::vector<std::size_t> at(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) at[std::size_t(p.id[i])] = i;
  return at;
}

double largest_position_gap_m(const Simulation& x, const Simulation& y) {
  const std::vector<std::size_t> in_y = index_of_id(y.particles());
  double gap = 0;
  for (std::size_t i = 0; i < x.particles().size(); ++i) {
    const std::size_t j = in_y[std::size_t(x.particles().id[i])];
    gap = std::max(gap, (x.particles().position[i] - y.particles().position[j]).norm());
  }
  return gap;
}

TEST(SortSpatially, RenumbersTheSpheresAndKeepsEveryStateAndSpring) {
  test::ThreadCount one(1);
  Simulation unsorted = shuffled_compaction();
  ASSERT_GT(contact_count(unsorted), 150) << "the compaction should have made contacts";
  Simulation sorted = unsorted;
  sorted.sort_spatially();

  // A real renumbering: the shuffled order is not the cell order.
  const Particles &u = unsorted.particles(), &s = sorted.particles();
  std::size_t moved = 0;
  for (std::size_t i = 0; i < u.size(); ++i) moved += u.id[i] != s.id[i];
  EXPECT_GT(moved, u.size() / 2);
  // Every sphere's state goes with its id, exactly.
  const std::vector<std::size_t> in_sorted = index_of_id(s);
  for (std::size_t i = 0; i < u.size(); ++i) {
    const std::size_t j = in_sorted[std::size_t(u.id[i])];
    ASSERT_EQ(u.position[i], s.position[j]) << "id " << u.id[i];
    ASSERT_EQ(u.velocity[i], s.velocity[j]);
    ASSERT_EQ(u.angular_velocity[i], s.angular_velocity[j]);
    ASSERT_EQ(u.rotation[i], s.rotation[j]);
    ASSERT_EQ(u.radius[i], s.radius[j]);
    ASSERT_EQ(u.dissipated_J[i], s.dissipated_J[j]);
  }
  // The springs: the same contacts, the same stored energy (a lost or sign-flipped spring would
  // change the energy or the next steps' forces).
  EXPECT_EQ(contact_count(sorted), contact_count(unsorted));
  const double e_unsorted = elastic_energy_J(unsorted);
  ASSERT_GT(e_unsorted, 0.0);
  EXPECT_LT(test::relative_error(elastic_energy_J(sorted), e_unsorted), 1e-12);
  EXPECT_EQ(sorted.steps_done(), unsorted.steps_done());

  // Both go on alike: sums in another order differ at round-off only.
  unsorted.run(300);
  sorted.run(300);
  const double r = 1e-3;
  EXPECT_LT(largest_position_gap_m(sorted, unsorted), 1e-9 * r);
  EXPECT_LT(test::relative_error(elastic_energy_J(sorted), elastic_energy_J(unsorted)), 1e-6);
  for (int w = 0; w < 6; ++w)
    EXPECT_LT(test::relative_error(sorted.walls().walls[w].position_m,
                                   unsorted.walls().walls[w].position_m),
              1e-12)
        << "wall " << w;
}

TEST(SortSpatially, SortingASortedSampleChangesNothing) {
  test::ThreadCount one(1);
  Simulation sim = shuffled_compaction();
  sim.sort_spatially();
  const std::vector<std::int64_t> ids = sim.particles().id;
  const double energy = elastic_energy_J(sim);
  sim.sort_spatially();
  EXPECT_EQ(sim.particles().id, ids);
  EXPECT_EQ(elastic_energy_J(sim), energy);
}

TEST(SortSpatially, OnlyLargeSamplesAreRenumberedByTheWorkflowsRule) {
  test::ThreadCount one(1);
  Simulation small = shuffled_compaction();
  const std::vector<std::int64_t> ids = small.particles().id;
  EXPECT_FALSE(small.sort_spatially_if_large());
  EXPECT_EQ(small.particles().id, ids) << "below the threshold nothing moves";

  test::SampleSpec spec;
  spec.particles = Simulation::kSortFromParticles;
  Simulation large = test::servo_sample(spec, Material{});
  std::vector<std::size_t> order(large.particles().size());
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), std::mt19937_64(7));
  large.particles().permute(order);
  const std::vector<std::int64_t> shuffled = large.particles().id;
  EXPECT_TRUE(large.sort_spatially_if_large());
  EXPECT_NE(large.particles().id, shuffled) << "from the threshold on the spheres are renumbered";
}

TEST(SortSpatially, BeforeTheFirstStepThereAreNoSpringsToCarry) {
  test::SampleSpec spec;
  spec.particles = 50;
  Simulation sim = test::servo_sample(spec, Material{});
  EXPECT_NO_THROW(sim.sort_spatially());
  EXPECT_NO_THROW(sim.run(10));
}

}  // namespace
}  // namespace dem
