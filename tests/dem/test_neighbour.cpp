// Verlet lists: the pair list equals a brute-force O(N^2) search; after random moves within the
// skin the engine still finds every contact; springs are carried over across rebuilds.
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "dem/neighbour.hpp"
#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

using PairSet = std::set<std::pair<std::int32_t, std::int32_t>>;

PairSet brute_force(const Particles& p, double skin_m) {
  PairSet s;
  for (std::size_t i = 0; i < p.size(); ++i)
    for (std::size_t j = i + 1; j < p.size(); ++j) {
      const double reach = p.radius[i] + p.radius[j] + skin_m;
      if ((p.position[j] - p.position[i]).squaredNorm() < reach * reach)
        s.insert({std::int32_t(i), std::int32_t(j)});
    }
  return s;
}

PairSet listed(const PairList& l) {
  PairSet s;
  for (std::size_t q = 0; q < l.size(); ++q) s.insert({l.a[q], l.b[q]});
  return s;
}

// A random cloud at solid fraction 0.3, squeezed to 0.8 of its size so that spheres overlap and
// many pairs fall within the skin.
Particles squeezed_cloud(std::int64_t particles, double radius_spread = CloudSpec{}.radius_spread) {
  CloudSpec cloud;
  cloud.particles = particles;
  cloud.radius_spread = radius_spread;
  cloud.solid_fraction = 0.3;
  double side = 0;
  Particles p = random_cloud(cloud, 2650.0, side);
  for (Vec3& x : p.position) x *= 0.8;
  return p;
}

// Structural invariants of a pair list: sorted by (a, b), a < b, CSR offsets and reverse index.
void check_structure(const PairList& l, std::size_t n) {
  ASSERT_EQ(l.first.size(), n + 1);
  ASSERT_EQ(l.b_first.size(), n + 1);
  ASSERT_EQ(std::size_t(l.first[n]), l.size());
  for (std::size_t i = 0; i < n; ++i)
    for (std::int32_t q = l.first[i]; q < l.first[i + 1]; ++q) {
      ASSERT_EQ(l.a[q], std::int32_t(i));
      ASSERT_LT(l.a[q], l.b[q]);
      if (q > l.first[i]) {
        ASSERT_LT(l.b[q - 1], l.b[q]) << "segment of " << i << " not sorted";
      }
    }
  for (std::size_t i = 0; i < n; ++i)
    for (std::int32_t k = l.b_first[i]; k < l.b_first[i + 1]; ++k)
      ASSERT_EQ(l.b[l.b_pairs[k]], std::int32_t(i)) << "reverse index of " << i;
}

TEST(VerletList, EqualsBruteForce) {
  for (double spread : {0.0, 0.3, 0.6}) {
    SCOPED_TRACE("radius spread " + std::to_string(spread));
    const Particles p = squeezed_cloud(300, spread);
    for (double skin : {0.0, 0.05e-3, 0.3e-3}) {
      const PairList l = build_pair_list(p, skin, PairList{});
      check_structure(l, p.size());
      const PairSet expected = brute_force(p, skin);
      EXPECT_EQ(listed(l), expected) << "skin " << skin << ": list has " << l.size()
                                     << " pairs, brute force " << expected.size();
      EXPECT_GT(expected.size(), 100u);
    }
  }
}

// Two small clusters 250 m apart along each axis: 1e5 cells of the reach per axis, 1e15 in all if
// nothing bounded the product. The grid coarsens its cells and still finds every pair.
TEST(VerletList, ClustersFarApartEqualBruteForce) {
  Particles p = squeezed_cloud(100);
  for (std::size_t i = 0; i < p.size(); i += 2) p.position[i] += Vec3::Constant(250.0);
  const double skin = 0.3e-3;
  const PairList l = build_pair_list(p, skin, PairList{});
  check_structure(l, p.size());
  const PairSet expected = brute_force(p, skin);
  EXPECT_EQ(listed(l), expected) << "list has " << l.size() << " pairs, brute force "
                                 << expected.size();
  EXPECT_GT(expected.size(), 10u);
  std::vector<std::size_t> order = spatial_order(p, 2 * CloudSpec{}.mean_radius_m);
  std::sort(order.begin(), order.end());
  for (std::size_t i = 0; i < order.size(); ++i) ASSERT_EQ(order[i], i) << "not a permutation";
}

TEST(VerletList, HistoryCarriedForPersistingPairsOnly) {
  Particles p = squeezed_cloud(200);
  const double skin = 0.1e-3;
  PairList old = build_pair_list(p, skin, PairList{});
  std::map<std::pair<std::int32_t, std::int32_t>, Vec3> tag;
  for (std::size_t q = 0; q < old.size(); ++q) {
    old.history[q].shear_force = Vec3(double(old.a[q]), double(old.b[q]), 1.0);
    old.history[q].rolling_moment = Vec3(1.0, double(old.b[q]), double(old.a[q]));
    old.history[q].normal = Vec3::UnitZ();
    tag[{old.a[q], old.b[q]}] = old.history[q].shear_force;
  }
  std::mt19937_64 rng(3);
  for (Vec3& x : p.position)
    x += 0.3e-3 * Vec3(uniform01(rng) - 0.5, uniform01(rng) - 0.5, uniform01(rng) - 0.5);
  const PairList fresh = build_pair_list(p, skin, old);
  int carried = 0, created = 0;
  for (std::size_t q = 0; q < fresh.size(); ++q) {
    const auto it = tag.find({fresh.a[q], fresh.b[q]});
    if (it != tag.end()) {
      EXPECT_EQ(fresh.history[q].shear_force, it->second)
          << "pair " << fresh.a[q] << "-" << fresh.b[q];
      EXPECT_EQ(fresh.history[q].rolling_moment, Vec3(1.0, double(fresh.b[q]), double(fresh.a[q])));
      ++carried;
    } else {
      EXPECT_EQ(fresh.history[q].shear_force, Vec3::Zero()) << "new pair must start unloaded";
      EXPECT_EQ(fresh.history[q].normal, Vec3::Zero()) << "new pair must be flagged as new";
      ++created;
    }
  }
  EXPECT_GT(carried, 100);
  EXPECT_GT(created, 10) << "the moves should have created new pairs";
  EXPECT_LT(fresh.size(), old.size() + std::size_t(created)) << "and dropped some";
}

// Engine level: random moves of every sphere by less than half the skin, without telling the
// engine; the contacts the step evaluates equal the brute-force contacts.
struct MovedContacts {
  PairSet found, expected;
  std::size_t before = 0;
};

MovedContacts moved_contacts(int threads) {
  test::SampleSpec spec;
  spec.particles = 200;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.0;
  spec.max_overlap_ratio = 0.5;  // the random moves may push some overlaps past 0.1 r
  Simulation sim = test::servo_sample(spec, Material{});
  {
    test::ThreadCount one(1);  // preparation; the checked steps below run at `threads`
    sim.run(2500);
  }
  test::ThreadCount scope(threads);
  double r_min = 1e300;
  for (double r : sim.particles().radius) r_min = std::min(r_min, r);
  const double skin = sim.settings().skin_factor * r_min;
  MovedContacts out;
  out.before = std::size_t(contact_count(sim));
  sim.invalidate_lists();
  sim.step();  // rebuilds at the current positions
  std::mt19937_64 rng(17);
  Particles& p = sim.particles();
  for (Vec3& x : p.position) {
    Vec3 d;
    do {
      d = Vec3(uniform01(rng) - 0.5, uniform01(rng) - 0.5, uniform01(rng) - 0.5);
    } while (d.squaredNorm() > 0.25);
    x += 0.4 * skin * 2 * d;  // |move| < 0.4 skin, plus the step's own small motion
  }
  PairSet expected;
  for (std::size_t i = 0; i < p.size(); ++i)
    for (std::size_t j = i + 1; j < p.size(); ++j) {
      const double reach = p.radius[i] + p.radius[j];
      if ((p.position[j] - p.position[i]).squaredNorm() < reach * reach)
        expected.insert({std::int32_t(i), std::int32_t(j)});
    }
  const std::int64_t builds = sim.list_builds();
  sim.step();
  EXPECT_EQ(sim.list_builds(), builds) << "no rebuild expected: the moves were within the skin";
  for (std::size_t q = 0; q < sim.pairs().size(); ++q)
    if (sim.pairs().history[q].normal.squaredNorm() > 0)
      out.found.insert({sim.pairs().a[q], sim.pairs().b[q]});
  out.expected = expected;
  return out;
}

TEST(VerletList, EngineFindsEveryContactAfterMovesWithinTheSkin) {
  const MovedContacts one = moved_contacts(1);
  const MovedContacts two = moved_contacts(2);
  for (const MovedContacts* m : {&one, &two}) {
    EXPECT_GT(m->expected.size(), 150u);
    EXPECT_EQ(m->found, m->expected) << "engine evaluated " << m->found.size()
                                     << " contacts, brute force finds " << m->expected.size();
    EXPECT_NE(m->expected.size(), m->before) << "the moves should change the contact set";
  }
  EXPECT_EQ(one.found, two.found);
}

// A run that rebuilds its lists at every step must give exactly the same result as one that
// rebuilds only when needed: the springs (pair and wall) survive the rebuilds.
std::vector<Vec3> compaction(bool rebuild_every_step, std::int64_t& builds) {
  test::ThreadCount one_thread(1);
  test::SampleSpec spec;
  spec.particles = 150;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.0;
  Simulation sim = test::servo_sample(spec, Material{});
  sim.walls().friction_tan = 0.3;  // wall springs too
  for (int s = 0; s < 2500; ++s) {
    if (rebuild_every_step) sim.invalidate_lists();
    sim.step();
  }
  builds = sim.list_builds();
  std::vector<Vec3> state = sim.particles().position;
  state.insert(state.end(), sim.particles().angular_velocity.begin(),
               sim.particles().angular_velocity.end());
  return state;
}

TEST(VerletList, RebuildingEveryStepChangesNothing) {
  std::int64_t builds_needed = 0, builds_always = 0;
  const std::vector<Vec3> needed = compaction(false, builds_needed);
  const std::vector<Vec3> always = compaction(true, builds_always);
  ASSERT_EQ(builds_always, 2500);
  ASSERT_LT(builds_needed, 500);
  double max_diff = 0;
  for (std::size_t i = 0; i < needed.size(); ++i)
    max_diff = std::max(max_diff, (needed[i] - always[i]).norm());
  EXPECT_EQ(max_diff, 0.0) << "rebuilding the lists changed the result (history lost or list "
                              "incomplete); max difference "
                           << max_diff;
}

// A Simulation rebuilt from a saved state (particles, walls, contact springs) continues exactly
// like the original: restore() carries the springs onto its fresh lists.
TEST(VerletList, RestoreContinuesTheRunExactly) {
  test::ThreadCount one_thread(1);
  test::SampleSpec spec;
  spec.particles = 150;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.0;
  Simulation original = test::servo_sample(spec, Material{});
  original.walls().friction_tan = 0.3;
  original.run(2000);
  ASSERT_GT(contact_count(original), 100);
  Simulation copy(original.particles(), original.walls(), original.law().material(),
                  original.settings());
  copy.restore(original.pairs(), original.wall_contacts(), original.steps_done(),
               original.time_s());
  EXPECT_EQ(copy.steps_done(), original.steps_done());
  EXPECT_EQ(copy.time_step_s(), original.time_step_s());
  Simulation fresh(original.particles(), original.walls(), original.law().material(),
                   original.settings());  // contrast: same state without the springs
  original.run(500);
  copy.run(500);
  fresh.run(500);
  EXPECT_EQ(copy.particles().position, original.particles().position)
      << "the restored run departs from the original";
  for (int w = 0; w < 6; ++w)
    EXPECT_EQ(copy.walls().walls[w].position_m, original.walls().walls[w].position_m);
  EXPECT_NE(fresh.particles().position, original.particles().position)
      << "contrast: dropping the springs should change the run";
}

}  // namespace
}  // namespace dem
