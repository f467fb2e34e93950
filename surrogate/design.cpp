#include "surrogate/design.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <limits>
#include <numeric>
#include <stdexcept>
#include <string>
#include <utility>

#include "surrogate/random.hpp"

namespace surrogate {
namespace {

void require_valid(const ParameterSpace& space) {
  if (auto error = space.validate()) throw std::invalid_argument(*error);
}

// A point with every fixed dimension at its value; free coordinates are overwritten by callers.
UnitPoint fixed_template(const ParameterSpace& space) {
  return space.to_unit(space.centre_physical());
}

struct ClosestPair {
  double distance = std::numeric_limits<double>::infinity();
  std::size_t i = 0;
  std::size_t j = 0;
};

ClosestPair closest_pair(const std::vector<UnitPoint>& points) {
  ClosestPair best;
  double best_squared = std::numeric_limits<double>::infinity();
  for (std::size_t i = 0; i < points.size(); ++i) {
    for (std::size_t j = i + 1; j < points.size(); ++j) {
      double squared = 0.0;
      for (std::size_t k = 0; k < points[i].size(); ++k) {
        const double delta = points[i][k] - points[j][k];
        squared += delta * delta;
      }
      if (squared < best_squared) {
        best_squared = squared;
        best.i = i;
        best.j = j;
      }
    }
  }
  best.distance = std::sqrt(best_squared);
  return best;
}

std::vector<UnitPoint> random_latin_hypercube(const UnitPoint& fixed,
                                              const std::vector<std::size_t>& free, std::size_t n,
                                              bool centred, Rng& rng) {
  std::vector<UnitPoint> points(n, fixed);
  std::vector<std::size_t> stratum(n);
  for (std::size_t dim : free) {
    std::iota(stratum.begin(), stratum.end(), std::size_t{0});
    for (std::size_t i = n - 1; i > 0; --i) {  // Fisher-Yates, portable unlike std::shuffle
      std::swap(stratum[i], stratum[uniform_index(rng, i + 1)]);
    }
    for (std::size_t i = 0; i < n; ++i) {
      const double offset = centred ? 0.5 : uniform01(rng);
      points[i][dim] = (static_cast<double>(stratum[i]) + offset) / static_cast<double>(n);
    }
  }
  return points;
}

// Joe & Kuo (2008), new-joe-kuo-6.21201, rows d = 2..21: degree s of the primitive polynomial,
// its inner coefficients a, initial direction numbers m_1..m_s.
struct DirectionRow {
  unsigned s;
  unsigned a;
  std::array<std::uint32_t, 7> m;
};
constexpr std::array<DirectionRow, kSobolMaxDimensions - 1> kJoeKuo = {{
    {1, 0, {1}},
    {2, 1, {1, 3}},
    {3, 1, {1, 3, 1}},
    {3, 2, {1, 1, 1}},
    {4, 1, {1, 1, 3, 3}},
    {4, 4, {1, 3, 5, 13}},
    {5, 2, {1, 1, 5, 5, 17}},
    {5, 4, {1, 1, 5, 5, 5}},
    {5, 7, {1, 1, 7, 11, 19}},
    {5, 11, {1, 1, 5, 1, 1}},
    {5, 13, {1, 1, 1, 3, 11}},
    {5, 14, {1, 3, 5, 5, 31}},
    {6, 1, {1, 3, 3, 9, 7, 49}},
    {6, 13, {1, 1, 1, 15, 21, 21}},
    {6, 16, {1, 3, 1, 13, 27, 49}},
    {6, 19, {1, 1, 1, 15, 7, 5}},
    {6, 22, {1, 3, 1, 15, 13, 25}},
    {6, 25, {1, 1, 5, 5, 19, 61}},
    {7, 1, {1, 3, 7, 11, 23, 15, 103}},
    {7, 4, {1, 3, 7, 13, 13, 15, 69}},
}};

constexpr unsigned kSobolBits = 32;
using DirectionNumbers = std::array<std::uint32_t, kSobolBits>;  // v_k scaled by 2^32

DirectionNumbers direction_numbers(std::size_t sobol_dimension) {
  DirectionNumbers v{};
  if (sobol_dimension == 0) {
    for (unsigned k = 0; k < kSobolBits; ++k) v[k] = std::uint32_t{1} << (kSobolBits - 1 - k);
    return v;
  }
  const DirectionRow& row = kJoeKuo[sobol_dimension - 1];
  for (unsigned k = 0; k < row.s; ++k) v[k] = row.m[k] << (kSobolBits - 1 - k);
  // v_k = v_{k-s} ^ (v_{k-s} >> s) ^ sum_{l=1}^{s-1} a_l v_{k-l}, a_l the bits of a, MSB first.
  for (unsigned k = row.s; k < kSobolBits; ++k) {
    v[k] = v[k - row.s] ^ (v[k - row.s] >> row.s);
    for (unsigned l = 1; l < row.s; ++l) {
      if ((row.a >> (row.s - 1 - l)) & 1u) v[k] ^= v[k - l];
    }
  }
  return v;
}

}  // namespace

std::vector<UnitPoint> latin_hypercube(const ParameterSpace& space,
                                       const LatinHypercubeOptions& options) {
  require_valid(space);
  if (options.n_points == 0) throw std::invalid_argument("latin_hypercube: n_points must be > 0");
  const std::size_t n = options.n_points;
  const std::vector<std::size_t> free = space.free_indices();
  const UnitPoint fixed = fixed_template(space);
  Rng rng(options.seed);

  std::vector<UnitPoint> best = random_latin_hypercube(fixed, free, n, options.centred, rng);
  ClosestPair best_pair = closest_pair(best);
  for (int c = 1; c < options.n_candidates; ++c) {
    std::vector<UnitPoint> candidate = random_latin_hypercube(fixed, free, n, options.centred, rng);
    const ClosestPair pair = closest_pair(candidate);
    if (pair.distance > best_pair.distance) {
      best = std::move(candidate);
      best_pair = pair;
    }
  }
  if (n < 2 || free.empty()) return best;

  // Only moving a point of the closest pair can raise d_min, so the swap always involves one.
  for (int it = 0; it < options.n_swap_iterations; ++it) {
    const std::size_t p = (rng() & 1u) ? best_pair.i : best_pair.j;
    std::size_t q = uniform_index(rng, n - 1);
    if (q >= p) ++q;
    const std::size_t dim = free[uniform_index(rng, free.size())];
    std::swap(best[p][dim], best[q][dim]);
    const ClosestPair pair = closest_pair(best);
    if (pair.distance > best_pair.distance) {
      best_pair = pair;
    } else {
      std::swap(best[p][dim], best[q][dim]);
    }
  }
  return best;
}

std::vector<UnitPoint> sobol(const ParameterSpace& space, std::size_t n_points) {
  require_valid(space);
  const std::vector<std::size_t> free = space.free_indices();
  if (free.size() > kSobolMaxDimensions) {
    throw std::invalid_argument("sobol: " + std::to_string(free.size()) +
                                " free dimensions, at most " + std::to_string(kSobolMaxDimensions) +
                                " supported");
  }
  if (n_points >= (std::size_t{1} << kSobolBits)) {
    throw std::invalid_argument("sobol: n_points must be below 2^32");
  }
  std::vector<DirectionNumbers> v;
  for (std::size_t k = 0; k < free.size(); ++k) v.push_back(direction_numbers(k));

  std::vector<UnitPoint> points(n_points, fixed_template(space));
  std::vector<std::uint32_t> x(free.size(), 0);
  for (std::size_t n = 1; n <= n_points; ++n) {
    // Gray-code order: point n differs from n-1 by v_c, c the lowest zero bit of n - 1.
    const unsigned c = static_cast<unsigned>(std::countr_one(n - 1));
    for (std::size_t k = 0; k < free.size(); ++k) {
      x[k] ^= v[k][c];
      points[n - 1][free[k]] = static_cast<double>(x[k]) * 0x1.0p-32;
    }
  }
  return points;
}

std::vector<UnitPoint> one_at_a_time(const ParameterSpace& space,
                                     const std::vector<double>& base_physical, int n_levels) {
  require_valid(space);
  if (n_levels < 2) throw std::invalid_argument("one_at_a_time: n_levels must be >= 2");
  UnitPoint base = space.to_unit(base_physical);
  constexpr double kRoundoff = 1e-12;  // a base exactly at a log bound may map to 1 + 1 ulp
  for (std::size_t i : space.free_indices()) {
    if (!(base[i] >= -kRoundoff && base[i] <= 1.0 + kRoundoff)) {
      throw std::invalid_argument("one_at_a_time: base value of '" + space[i].name +
                                  "' outside its bounds");
    }
    base[i] = std::clamp(base[i], 0.0, 1.0);
  }
  std::vector<UnitPoint> points{base};
  for (std::size_t i : space.free_indices()) {
    for (int level = 0; level < n_levels; ++level) {
      UnitPoint point = base;
      point[i] = static_cast<double>(level) / static_cast<double>(n_levels - 1);
      points.push_back(std::move(point));
    }
  }
  return points;
}

double min_pairwise_distance(const std::vector<UnitPoint>& points) {
  return closest_pair(points).distance;
}

std::vector<std::vector<double>> to_physical(const ParameterSpace& space,
                                             const std::vector<UnitPoint>& points) {
  std::vector<std::vector<double>> physical;
  physical.reserve(points.size());
  for (const UnitPoint& point : points) physical.push_back(space.to_physical(point));
  return physical;
}

}  // namespace surrogate
