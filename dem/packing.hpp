#pragma once
// Random loose packings: a non-overlapping cloud of spheres in a cubic box, and the box of walls
// around it. Deterministic for a seed on every platform (own uniform from the raw 64-bit draw).
#include <cstdint>
#include <random>

#include "dem/contact_law.hpp"
#include "dem/particles.hpp"
#include "dem/walls.hpp"

namespace dem {

// Uniform in [0, 1) from the top 53 bits of a 64-bit Mersenne twister draw.
inline double uniform01(std::mt19937_64& rng) { return double(rng() >> 11) * 0x1.0p-53; }

struct CloudSpec {
  std::int64_t particles = 1000;
  double mean_radius_m = 1e-3;
  double radius_spread = 0.3;          // radii uniform in mean * [1 - spread, 1 + spread]
  double solid_fraction = 0.25;        // of the cubic box the cloud fills
  std::uint64_t seed = 1;
};

// Places the spheres by random sequential addition (no overlaps), sorted along cells for memory
// locality. Throws if the box is too full to place them.
Particles random_cloud(const CloudSpec& spec, double density_kg_m3, double& box_side_m);

// Six walls enclosing [0, side]^3, all fixed.
WallBox cubic_box(double side_m);

}  // namespace dem
