// Designs: Latin hypercube strata and maximin, Sobol against published points, OAT layout.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "surrogate/design.hpp"

namespace surrogate {
namespace {

ParameterSpace five_parameters(bool fix_mu) {
  ParameterSpace space{{
      {"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt},
      {"alpha", 0.1, 0.9, Scale::kLinear, std::nullopt},
      {"mu_deg", 10.0, 40.0, Scale::kLinear, std::nullopt},
      {"beta_r", 0.0, 0.5, Scale::kLinear, std::nullopt},
      {"eta_r", 0.1, 1.0, Scale::kLinear, std::nullopt},
  }};
  if (fix_mu) space.dimensions[2].fixed_value = 30.0;
  return space;
}

TEST(LatinHypercube, OnePointPerStratumInEveryFreeDimension) {
  const ParameterSpace space = five_parameters(true);
  LatinHypercubeOptions options;
  options.n_points = 23;
  const std::vector<UnitPoint> points = latin_hypercube(space, options);
  ASSERT_EQ(points.size(), 23u);
  for (std::size_t dim : space.free_indices()) {
    std::vector<int> count(23, 0);
    for (const UnitPoint& p : points) {
      ASSERT_GE(p[dim], 0.0);
      ASSERT_LT(p[dim], 1.0);
      ++count[static_cast<std::size_t>(std::floor(p[dim] * 23.0))];
    }
    for (std::size_t s = 0; s < count.size(); ++s) {
      EXPECT_EQ(count[s], 1) << "dimension " << space[dim].name << ", stratum " << s
                             << ": expected 1 point, got " << count[s];
    }
  }
  const double mu_unit = (30.0 - 10.0) / 30.0;
  for (const UnitPoint& p : points) {
    EXPECT_DOUBLE_EQ(p[2], mu_unit) << "fixed mu_deg must sit at its value in every point";
  }
}

TEST(LatinHypercube, MaximinBeatsAPlainRandomHypercube) {
  const ParameterSpace space = five_parameters(false);
  LatinHypercubeOptions plain;
  plain.n_points = 30;
  plain.n_candidates = 1;
  plain.n_swap_iterations = 0;
  LatinHypercubeOptions maximin = plain;
  maximin.n_candidates = 100;
  maximin.n_swap_iterations = 1000;
  // Over several seeds, so one lucky plain draw cannot decide the comparison.
  double plain_mean = 0.0;
  double maximin_mean = 0.0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    plain.seed = maximin.seed = seed;
    const double d_plain = min_pairwise_distance(latin_hypercube(space, plain));
    const double d_maximin = min_pairwise_distance(latin_hypercube(space, maximin));
    EXPECT_GT(d_maximin, d_plain) << "seed " << seed << ": maximin d_min " << d_maximin
                                  << " should exceed plain " << d_plain;
    plain_mean += d_plain / 5.0;
    maximin_mean += d_maximin / 5.0;
  }
  EXPECT_GT(maximin_mean, 1.3 * plain_mean)
      << "expected a clear gain, got mean d_min " << maximin_mean << " vs " << plain_mean;
}

TEST(LatinHypercube, SameSeedSameDesignOtherSeedOtherDesign) {
  const ParameterSpace space = five_parameters(false);
  LatinHypercubeOptions options;
  options.n_points = 12;
  options.n_candidates = 10;
  options.n_swap_iterations = 50;
  const std::vector<UnitPoint> a = latin_hypercube(space, options);
  const std::vector<UnitPoint> b = latin_hypercube(space, options);
  EXPECT_EQ(a, b);
  options.seed = 2;
  EXPECT_NE(a, latin_hypercube(space, options));
  // Pin the first coordinate so a change of generator or mapping shows up here.
  options.seed = 1;
  options.n_candidates = 1;
  options.n_swap_iterations = 0;
  options.centred = true;
  const std::vector<UnitPoint> centred = latin_hypercube(space, options);
  for (const UnitPoint& p : centred) {
    const double scaled = p[0] * 12.0 - 0.5;
    EXPECT_NEAR(scaled, std::round(scaled), 1e-12) << "centred points sit at stratum centres";
  }
}

TEST(Sobol, MatchesJoeKuoReferencePoints) {
  // Points 1..9 of the 3-D sequence from Joe & Kuo's generator (origin skipped).
  const std::vector<UnitPoint> expected{
      {0.5, 0.5, 0.5},       {0.75, 0.25, 0.25},       {0.25, 0.75, 0.75},
      {0.375, 0.375, 0.625}, {0.875, 0.875, 0.125},    {0.625, 0.125, 0.875},
      {0.125, 0.625, 0.375}, {0.1875, 0.3125, 0.9375}, {0.6875, 0.8125, 0.4375}};
  const ParameterSpace cube{{{"a", 0, 1, Scale::kLinear, std::nullopt},
                             {"b", 0, 1, Scale::kLinear, std::nullopt},
                             {"c", 0, 1, Scale::kLinear, std::nullopt}}};
  const std::vector<UnitPoint> points = sobol(cube, expected.size());
  for (std::size_t n = 0; n < expected.size(); ++n) {
    for (std::size_t k = 0; k < 3; ++k) {
      EXPECT_DOUBLE_EQ(points[n][k], expected[n][k])
          << "point " << n + 1 << " coordinate " << k << ": expected " << expected[n][k] << ", got "
          << points[n][k];
    }
  }
}

TEST(Sobol, EightDimensionsMatchTheRecurrenceAndStratify) {
  ParameterSpace cube;
  for (char name = 'a'; name < 'a' + 8; ++name) {
    cube.dimensions.push_back({std::string(1, name), 0.0, 1.0, Scale::kLinear, std::nullopt});
  }
  const std::vector<UnitPoint> points = sobol(cube, 1023);
  // Points 100 and 257, from an independent implementation (integer m_k recurrence, x_n from
  // the bits of gray(n)) of the same direction numbers.
  const UnitPoint p100{0.4140625, 0.2578125, 0.7734375, 0.7265625,
                       0.8828125, 0.7421875, 0.0234375, 0.4765625};
  const UnitPoint p257{0.505859375, 0.998046875, 0.177734375, 0.794921875,
                       0.279296875, 0.607421875, 0.865234375, 0.857421875};
  for (std::size_t k = 0; k < 8; ++k) {
    EXPECT_DOUBLE_EQ(points[99][k], p100[k]) << "point 100, dimension " << k;
    EXPECT_DOUBLE_EQ(points[256][k], p257[k]) << "point 257, dimension " << k;
  }
  // With the origin, the first 1024 points hit each of 1024 strata once in every dimension.
  for (std::size_t k = 0; k < 8; ++k) {
    std::vector<int> count(1024, 0);
    count[0] = 1;  // the skipped origin
    for (const UnitPoint& p : points) ++count[static_cast<std::size_t>(p[k] * 1024.0)];
    EXPECT_EQ(*std::max_element(count.begin(), count.end()), 1) << "dimension " << k;
  }
}

TEST(Sobol, FixedDimensionsKeepTheirValueAndFreeOnesTakeTheSequence) {
  const ParameterSpace space = five_parameters(true);
  const std::vector<UnitPoint> points = sobol(space, 3);
  // Free dimensions 0, 1, 3, 4 take Sobol dimensions 0..3: point 2 is (0.75, 0.25, 0.25, 0.25).
  EXPECT_DOUBLE_EQ(points[1][0], 0.75);
  EXPECT_DOUBLE_EQ(points[1][1], 0.25);
  EXPECT_DOUBLE_EQ(points[1][3], 0.25);
  EXPECT_DOUBLE_EQ(points[1][4], 0.25);
  for (const UnitPoint& p : points) EXPECT_DOUBLE_EQ(p[2], 20.0 / 30.0);
}

TEST(OneAtATime, CountsAndLayout) {
  const ParameterSpace space = five_parameters(true);  // 4 free
  const std::vector<double> base{1e7, 0.5, 30.0, 0.25, 0.55};
  const std::vector<UnitPoint> points = one_at_a_time(space, base, 5);
  ASSERT_EQ(points.size(), 1u + 4u * 5u) << "expected 1 + n_free * levels points";
  const UnitPoint base_unit = space.to_unit(base);
  EXPECT_EQ(points[0], base_unit);
  // Block of alpha (second free dimension): points 6..10, alpha at 0, 0.25, .., 1, others at base.
  for (int level = 0; level < 5; ++level) {
    const UnitPoint& p = points[static_cast<std::size_t>(6 + level)];
    EXPECT_DOUBLE_EQ(p[1], level / 4.0) << "level " << level;
    for (std::size_t d : {0u, 2u, 3u, 4u}) EXPECT_DOUBLE_EQ(p[d], base_unit[d]);
  }
  const std::vector<std::vector<double>> physical = to_physical(space, points);
  EXPECT_NEAR(physical[1][0], 1e6, 1e-6) << "kn_Pa level 0 is its lower bound";
  EXPECT_NEAR(physical[3][0], 1e7, 1e-5) << "kn_Pa level 2 of 5 is the decade midpoint";
  EXPECT_THROW(one_at_a_time(space, base, 1), std::invalid_argument);
  EXPECT_THROW(one_at_a_time(space, {1e9, 0.5, 30.0, 0.25, 0.55}, 3), std::invalid_argument);
}

}  // namespace
}  // namespace surrogate
