#include "dem/neighbour.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <omp.h>
#include <stdexcept>
#include <string>

namespace dem {
namespace {

// Linked cells over the particles' bounding box.
struct CellGrid {
  Vec3 origin;
  double cell_m = 1;
  std::array<int, 3> dims{1, 1, 1};
  std::vector<std::int32_t> cell_first;  // size cells+1
  std::vector<std::int32_t> members;     // particle indices, sorted by cell then index

  int cell_coord(double x, int axis) const {
    const int c = static_cast<int>((x - origin[axis]) / cell_m);
    return std::clamp(c, 0, dims[axis] - 1);
  }
  int cell_of(const Vec3& x) const {
    return cell_coord(x[0], 0) + dims[0] * (cell_coord(x[1], 1) + dims[1] * cell_coord(x[2], 2));
  }
};

// Cells of side cell_m over a box of `extent_m`, as a double (it may exceed any integer type).
double cell_count(const Vec3& extent_m, double cell_m) {
  double cells = 1;
  for (int d = 0; d < 3; ++d) cells *= std::floor(extent_m[d] / cell_m) + 1;
  return cells;
}

// Most cells a grid of n particles gets: a loose cloud (solid fraction 0.01: ~52 cells of two
// radii per particle) keeps its own, particles far apart do not ask for petabytes; and cell
// indices are ints.
double max_cells(std::size_t n) {
  return std::min(std::max(double(1 << 20), 128.0 * double(n)),
                  double(std::numeric_limits<int>::max()));
}

// The cell side for a grid over `extent_m`: reach_m (the search looks one cell around), grown
// until the grid has at most max_cells cells. Larger cells find the same pairs, only slower.
double cell_side_m(const Vec3& extent_m, double reach_m, std::size_t n) {
  double side = reach_m;
  while (cell_count(extent_m, side) > max_cells(n)) side *= 1.25;
  return side;
}

// The cells covering the particles' bounding box (no members yet): of side reach_m, or larger
// when that many cells would be too many (cell_side_m).
CellGrid grid_shape(const Particles& p, double reach_m) {
  CellGrid g;
  const std::size_t n = p.size();
  Vec3 lo = Vec3::Constant(1e300), hi = Vec3::Constant(-1e300);
  for (std::size_t i = 0; i < n; ++i) {
    lo = lo.cwiseMin(p.position[i]);
    hi = hi.cwiseMax(p.position[i]);
  }
  if (n == 0) lo = hi = Vec3::Zero();
  for (int d = 0; d < 3; ++d) {
    if (!(std::floor((hi[d] - lo[d]) / reach_m) + 1 < 2e5)) {
      throw std::runtime_error("neighbour search: particles spread over " +
                               std::to_string(hi[d] - lo[d]) + " m along axis " +
                               std::to_string(d) + " (non-finite or exploded positions)");
    }
  }
  g.origin = lo;
  g.cell_m = cell_side_m(hi - lo, reach_m, n);
  for (int d = 0; d < 3; ++d)
    g.dims[d] = static_cast<int>(std::floor((hi[d] - lo[d]) / g.cell_m) + 1);
  return g;
}

std::size_t cell_count(const CellGrid& g) {
  return std::size_t(g.dims[0]) * g.dims[1] * g.dims[2];
}

CellGrid make_grid(const Particles& p, double reach_m) {
  CellGrid g = grid_shape(p, reach_m);
  const std::size_t n = p.size();
  const std::size_t cells = cell_count(g);
  std::vector<std::int32_t> cell_index(n);
  g.cell_first.assign(cells + 1, 0);
  for (std::size_t i = 0; i < n; ++i) {
    cell_index[i] = g.cell_of(p.position[i]);
    ++g.cell_first[cell_index[i] + 1];
  }
  for (std::size_t c = 0; c < cells; ++c) g.cell_first[c + 1] += g.cell_first[c];
  g.members.resize(n);
  std::vector<std::int32_t> fill(g.cell_first.begin(), g.cell_first.end() - 1);
  for (std::size_t i = 0; i < n; ++i) g.members[fill[cell_index[i]]++] = std::int32_t(i);
  return g;
}

// Cells wide enough that every pair within reach is in neighbouring cells.
double pair_cell_m(const Particles& p, double skin_m) { return 2 * p.max_radius_m() + skin_m; }

// Writes to `out` every j > i within r_i + r_j + skin of particle i, unsorted; returns how many.
// Branch-free: every candidate of the 27 cells is written, and kept if it qualifies.
std::int32_t neighbours(const Particles& p, const CellGrid& g, double skin_m, std::size_t i,
                        std::vector<std::int32_t>& out) {
  const Vec3& xi = p.position[i];
  const double ri = p.radius[i];
  const int cx = g.cell_coord(xi[0], 0), cy = g.cell_coord(xi[1], 1), cz = g.cell_coord(xi[2], 2);
  const int x0 = std::max(cx - 1, 0), x1 = std::min(cx + 1, g.dims[0] - 1);
  std::int32_t count = 0;
  for (int z = std::max(cz - 1, 0); z <= std::min(cz + 1, g.dims[2] - 1); ++z)
    for (int y = std::max(cy - 1, 0); y <= std::min(cy + 1, g.dims[1] - 1); ++y) {
      // Cells x0..x1 of a row are contiguous in `members`.
      const int row = g.dims[0] * (y + g.dims[1] * z);
      const std::int32_t k0 = g.cell_first[x0 + row], k1 = g.cell_first[x1 + row + 1];
      if (out.size() < std::size_t(count + k1 - k0)) out.resize(2 * (count + k1 - k0));
      for (std::int32_t k = k0; k < k1; ++k) {
        const std::int32_t j = g.members[k];
        const double reach = ri + p.radius[j] + skin_m;
        out[count] = j;
        count += (std::size_t(j) > i) & ((p.position[j] - xi).squaredNorm() < reach * reach);
      }
    }
  return count;
}

}  // namespace

PairList build_pair_list(const Particles& p, double skin_m, const PairList& old) {
  PairList list;
  build_pair_list(p, skin_m, old, list);
  return list;
}

void build_pair_list(const Particles& p, double skin_m, const PairList& old, PairList& list) {
  const std::int64_t n = std::int64_t(p.size());
  const CellGrid grid = make_grid(p, pair_cell_m(p, skin_m));
  const bool has_old = old.first.size() == std::size_t(n) + 1;
  list.first.assign(n + 1, 0);

#pragma omp parallel
  {
    // One search: each thread lists the neighbours of a fixed range of particles in a buffer of
    // its own, each particle's sorted; the buffers are then copied to their places in the list,
    // so it is the same for any number of threads.
    const std::int64_t threads = omp_get_num_threads(), thread = omp_get_thread_num();
    const std::int64_t begin = n * thread / threads, end = n * (thread + 1) / threads;
    // Kept from build to build (lists are rebuilt often): no allocation, no page faults.
    static thread_local std::vector<std::int32_t> mine, scratch(256);
    mine.clear();
    for (std::int64_t i = begin; i < end; ++i) {
      const std::int32_t count = neighbours(p, grid, skin_m, std::size_t(i), scratch);
      std::sort(scratch.begin(), scratch.begin() + count);
      mine.insert(mine.end(), scratch.begin(), scratch.begin() + count);
      list.first[i + 1] = count;
    }
#pragma omp barrier
#pragma omp single
    {
      for (std::int64_t i = 0; i < n; ++i) list.first[i + 1] += list.first[i];
      const std::size_t pairs = list.first[n];
      list.a.resize(pairs);
      list.b.resize(pairs);
      list.history.resize(pairs);
    }
    std::copy(mine.begin(), mine.end(), list.b.begin() + list.first[begin]);
    for (std::int64_t i = begin; i < end; ++i) {
      std::fill(list.a.begin() + list.first[i], list.a.begin() + list.first[i + 1],
                std::int32_t(i));
      // Springs are carried over from the old (sorted) segment of i where the pair was listed.
      std::int32_t o = has_old ? old.first[i] : 0;
      const std::int32_t o_end = has_old ? old.first[i + 1] : 0;
      for (std::int32_t q = list.first[i]; q < list.first[i + 1]; ++q) {
        while (o < o_end && old.b[o] < list.b[q]) ++o;
        list.history[q] = o < o_end && old.b[o] == list.b[q] ? old.history[o] : ContactHistory{};
      }
    }
  }

  // Reverse index: pairs grouped by b, in pair order.
  const std::size_t pairs = list.size();
  list.b_first.assign(n + 1, 0);
  for (std::size_t q = 0; q < pairs; ++q) ++list.b_first[list.b[q] + 1];
  for (std::int64_t i = 0; i < n; ++i) list.b_first[i + 1] += list.b_first[i];
  list.b_pairs.resize(pairs);
  std::vector<std::int32_t> fill(list.b_first.begin(), list.b_first.end() - 1);
  for (std::size_t q = 0; q < pairs; ++q) list.b_pairs[fill[list.b[q]]++] = std::int32_t(q);
}

WallContactList build_wall_list(const Particles& p, const WallBox& box, double skin_m,
                                const WallContactList& old) {
  const std::size_t n = p.size();
  WallContactList list;
  list.first.assign(n + 1, 0);
  const bool has_old = old.first.size() == n + 1;
  for (std::size_t i = 0; i < n; ++i) {
    for (int w = 0; w < 6; ++w) {
      const Wall& wall = box.walls[w];
      const double distance = wall.inward_sign() * (p.position[i][wall.axis] - wall.position_m);
      if (distance >= p.radius[i] + skin_m) continue;
      ContactHistory h;
      if (has_old) {
        for (std::int32_t o = old.first[i]; o < old.first[i + 1]; ++o)
          if (old.wall[o] == w) h = old.history[o];
      }
      list.particle.push_back(std::int32_t(i));
      list.wall.push_back(std::int8_t(w));
      list.history.push_back(h);
    }
    list.first[i + 1] = std::int32_t(list.particle.size());
  }
  return list;
}

std::size_t cell_grid_bytes(const Particles& p, double skin_m) {
  // make_grid's cell_first and fill (per cell), cell_index and members (per particle).
  const std::size_t cells = cell_count(grid_shape(p, pair_cell_m(p, skin_m)));
  return (2 * cells + 1 + 2 * p.size()) * sizeof(std::int32_t);
}

std::vector<std::size_t> spatial_order(const Particles& p, double cell_m) {
  const CellGrid grid = make_grid(p, cell_m);
  return std::vector<std::size_t>(grid.members.begin(), grid.members.end());
}

}  // namespace dem
