// The sphere pass's plan (SpherePassPlan): each contact's contributions are kept where the
// integration looks for them, and nothing overwrites them before they are read, for any thread
// count; the rings are a fraction of the one-record-per-slot layout they replace.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <set>
#include <vector>

#include "dem/neighbour.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

// A spatially ordered cloud (as every generated packing is) listed with a wide skin: many pairs.
PairList wide_pair_list(std::int64_t particles) {
  const Simulation sim = test::loose_servo_sample(particles);
  return build_pair_list(sim.particles(), 0.8 * test::SampleSpec{}.mean_radius_m, PairList{});
}

// Replays the pass's writes and reads in the order the plan prescribes, each plan thread in turn,
// and checks that every read finds what the pair that owns the slot wrote. Tags: 2q + side.
void replay(const PairList& l, const SpherePassPlan& plan) {
  const std::int64_t n = std::int64_t(l.first.size()) - 1;
  // The pair (and side) that owns each global slot.
  std::vector<std::int64_t> owner(2 * l.size(), -1);
  for (std::int64_t i = 0; i < n; ++i) {
    for (std::int32_t q = l.first[i]; q < l.first[i + 1]; ++q)
      owner[l.slot_begin(i) + (q - l.first[i])] = 2 * std::int64_t(q);
    const std::int64_t as_b = l.slot_begin(i) + (l.first[i + 1] - l.first[i]);
    for (std::int32_t k = l.b_first[i]; k < l.b_first[i + 1]; ++k)
      owner[as_b + (k - l.b_first[i])] = 2 * std::int64_t(l.b_pairs[k]) + 1;
  }
  ASSERT_EQ(std::count(owner.begin(), owner.end(), -1), 0) << "every slot has a pair";

  std::vector<std::int64_t> record(std::size_t(plan.records), -1);
  const std::int64_t first_ring = plan.ring_offset[0];
  auto check_sphere = [&](std::int64_t i, std::int64_t offset, std::int64_t mask) {
    for (std::int64_t s = l.slot_begin(i); s < l.slot_begin(i + 1); ++s) {
      const std::int64_t at = offset + (s & mask);
      ASSERT_GE(at, 0);
      ASSERT_LT(at, plan.records);
      ASSERT_EQ(record[at], owner[s]) << "sphere " << i << " slot " << s << " record " << at;
    }
  };
  for (int t = 0; t < plan.threads; ++t) {
    const std::int64_t ring_end = plan.ring_offset[t] + plan.ring_mask[t] + 1;
    for (std::int64_t s0 = plan.begin[t]; s0 < plan.begin[t + 1];
         s0 += SpherePassPlan::kBlockSpheres) {
      const std::int64_t s1 = std::min(plan.begin[t + 1], s0 + SpherePassPlan::kBlockSpheres);
      for (std::int32_t q = l.first[s0]; q < l.first[s1]; ++q)
        for (int side = 0; side < 2; ++side) {
          const std::int32_t at = plan.pair_slots[q][side];
          // A thread writes its own ring or the shared region only: no other thread's ring.
          ASSERT_TRUE(at < first_ring || (at >= plan.ring_offset[t] && at < ring_end))
              << "pair " << q << " of thread " << t << " writes record " << at;
          record[at] = 2 * std::int64_t(q) + side;
        }
      for (std::int64_t i = std::max(s0, plan.shared_end[t]); i < s1; ++i)
        check_sphere(i, plan.ring_offset[t], plan.ring_mask[t]);
    }
  }
  for (int t = 0; t < plan.threads; ++t)
    for (std::int64_t i = plan.begin[t]; i < plan.shared_end[t]; ++i)
      check_sphere(i, plan.shared_offset[t], ~std::int64_t(0));
}

TEST(SpherePassPlan, EveryContributionIsReadWhereItWasWrittenForAnyThreadCount) {
  const PairList l = wide_pair_list(3000);
  ASSERT_GT(l.size(), 6000u) << "the wide skin should list a few pairs per sphere";
  for (int threads : {1, 2, 3, 4, 7}) {
    SCOPED_TRACE("threads " + std::to_string(threads));
    const SpherePassPlan plan = plan_sphere_pass(l, threads);
    ASSERT_EQ(plan.begin.front(), 0);
    ASSERT_EQ(plan.begin.back(), std::int64_t(l.first.size()) - 1);
    for (int t = 0; t < threads; ++t) {
      ASSERT_LE(plan.begin[t], plan.begin[t + 1]);
      ASSERT_GE(plan.shared_end[t], plan.begin[t]);
      ASSERT_LE(plan.shared_end[t], plan.begin[t + 1]);
    }
    EXPECT_EQ(plan.shared_end[0], 0) << "the first thread shares no sphere";
    replay(l, plan);
  }
}

TEST(SpherePassPlan, RingsAreAFractionOfOneRecordPerSlot) {
  const PairList l = wide_pair_list(3000);
  const SpherePassPlan plan = plan_sphere_pass(l, 1);
  // 3000 spheres in index (cell) order: a block's pairs reach about two layers of ~200 spheres
  // ahead, so the ring holds a fraction of the 2 records per pair an unblocked pass keeps.
  EXPECT_LT(double(plan.records), 0.5 * 2.0 * double(l.size()))
      << plan.records << " records for " << l.size() << " pairs";
  EXPECT_GT(plan.records, 0);
}

TEST(SpherePassPlan, AListWithoutPairsNeedsNoRecords) {
  Particles p = test::two_spheres(1e-3, Vec3::Zero(), 1e-3, Vec3(1.0, 0, 0), 2650);
  const PairList l = build_pair_list(p, 1e-4, PairList{});
  ASSERT_EQ(l.size(), 0u);
  const SpherePassPlan plan = plan_sphere_pass(l, 2);
  EXPECT_EQ(plan.begin.back(), 2);
  EXPECT_LE(plan.records, 2) << "one unused record per ring at most";
  EXPECT_THROW(plan_sphere_pass(l, 0), std::invalid_argument);
}

}  // namespace
}  // namespace dem
