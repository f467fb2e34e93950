#pragma once
// Verlet lists built with linked cells: every pair (a < b) of spheres closer than
// r_a + r_b + skin, and every sphere closer than r + skin to a wall. The lists are rebuilt when
// some sphere has moved more than skin/2 (or a wall more than skin/2 minus the largest sphere
// displacement); contact history is carried over for pairs that are in both lists.
// Lists are always sorted (by a, then b), so results do not depend on the thread count.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "dem/contact_law.hpp"
#include "dem/particles.hpp"
#include "dem/walls.hpp"

namespace dem {

struct PairList {
  std::vector<std::int32_t> first;   // size N+1: pairs with a == i are [first[i], first[i+1])
  std::vector<std::int32_t> a;       // per pair
  std::vector<std::int32_t> b;       // per pair, b > a
  std::vector<ContactHistory> history;
  std::vector<std::int32_t> b_first; // size N+1: pairs with b == i are b_pairs[b_first[i] ...]
  std::vector<std::int32_t> b_pairs;

  std::size_t size() const { return b.size(); }
  // Sphere i's contributions are the slots [slot_begin(i), slot_begin(i + 1)): its pairs as a,
  // then as b (SpherePassPlan keeps them).
  std::int64_t slot_begin(std::int64_t i) const { return std::int64_t(first[i]) + b_first[i]; }
};

struct WallContactList {
  std::vector<std::int32_t> first;     // size N+1: entries of particle i are [first[i], first[i+1])
  std::vector<std::int32_t> particle;  // per entry
  std::vector<std::int8_t> wall;       // per entry, WallBox index
  std::vector<ContactHistory> history;

  std::size_t size() const { return particle.size(); }
};

// Builds the pair list for the current positions; history is taken from `old` where the pair
// was already listed, and is new (zero) otherwise.
PairList build_pair_list(const Particles& p, double skin_m, const PairList& old);
// The same into `out` (not `old`), reusing its memory: lists are rebuilt often.
void build_pair_list(const Particles& p, double skin_m, const PairList& old, PairList& out);
WallContactList build_wall_list(const Particles& p, const WallBox& box, double skin_m,
                                const WallContactList& old);

// Bytes of the linked cells a pair-list build allocates for these positions (freed after it).
std::size_t cell_grid_bytes(const Particles& p, double skin_m);

// Orders particles along a space-filling walk of cells, for memory locality.
std::vector<std::size_t> spatial_order(const Particles& p, double cell_m);

}  // namespace dem
