#include "dem/packing.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>
#include <vector>

#include "dem/neighbour.hpp"

namespace dem {

Particles random_cloud(const CloudSpec& spec, double density_kg_m3, double& box_side_m) {
  if (spec.particles < 1) throw std::invalid_argument("sample.particles must be >= 1");
  if (!(spec.radius_spread >= 0 && spec.radius_spread < 1))
    throw std::invalid_argument("sample.radius_spread must be in [0, 1)");
  if (!(spec.solid_fraction > 0 && spec.solid_fraction <= 0.3))
    throw std::invalid_argument("sample.initial_solid_fraction must be in (0, 0.3]");
  std::mt19937_64 rng(spec.seed);
  std::vector<double> radii(spec.particles);
  double solid = 0;
  for (double& r : radii) {
    r = spec.mean_radius_m * (1 - spec.radius_spread + 2 * spec.radius_spread * uniform01(rng));
    solid += sphere_volume_m3(r);
  }
  // Largest first: small spheres fill the gaps left by large ones.
  std::sort(radii.begin(), radii.end(), std::greater<>());
  const double side = std::cbrt(solid / spec.solid_fraction);
  box_side_m = side;
  const double r_max = radii.front();
  const double cell = 2 * r_max;
  const int cells = std::max(1, int(side / cell));
  const double cell_m = side / cells;
  std::vector<std::vector<std::int32_t>> grid(std::size_t(cells) * cells * cells);
  auto coord = [&](double x) { return std::clamp(int(x / cell_m), 0, cells - 1); };

  Particles p;
  for (std::size_t k = 0; k < radii.size(); ++k) {
    const double r = radii[k];
    bool placed = false;
    for (int attempt = 0; attempt < 100000 && !placed; ++attempt) {
      Vec3 x;
      for (int d = 0; d < 3; ++d) x[d] = r + (side - 2 * r) * uniform01(rng);
      const int cx = coord(x[0]), cy = coord(x[1]), cz = coord(x[2]);
      bool free = true;
      for (int z = std::max(cz - 1, 0); z <= std::min(cz + 1, cells - 1) && free; ++z)
        for (int y = std::max(cy - 1, 0); y <= std::min(cy + 1, cells - 1) && free; ++y)
          for (int xx = std::max(cx - 1, 0); xx <= std::min(cx + 1, cells - 1) && free; ++xx)
            for (std::int32_t j : grid[xx + cells * (y + cells * z)]) {
              const double reach = r + p.radius[j];
              if ((p.position[j] - x).squaredNorm() < reach * reach) {
                free = false;
                break;
              }
            }
      if (!free) continue;
      grid[cx + cells * (cy + cells * cz)].push_back(std::int32_t(p.size()));
      p.add(x, r, density_kg_m3);
      placed = true;
    }
    if (!placed)
      throw std::runtime_error("random cloud: could not place sphere " + std::to_string(k) +
                               " at solid fraction " + std::to_string(spec.solid_fraction));
  }
  p.permute(spatial_order(p, 2 * r_max));
  for (std::size_t i = 0; i < p.size(); ++i) p.id[i] = std::int64_t(i);
  return p;
}

WallBox cubic_box(double side_m) {
  WallBox box;
  for (int axis = 0; axis < 3; ++axis) {
    box.low(axis).position_m = 0;
    box.high(axis).position_m = side_m;
  }
  return box;
}

}  // namespace dem
