// Sensitivity of a surface with hand-picked coefficients: ranges, vertices and slopes by hand.
#include <gtest/gtest.h>

#include <cmath>

#include "surrogate/sensitivity.hpp"

namespace surrogate {
namespace {

// g = 3 + z0 - 0.5 z1 + 0.5 z0^2 + 0 z0 z1 + z1^2 over alpha (linear) and kn_Pa (log).
ResponseSurface known_surface(OutputTransform transform) {
  const ParameterSpace space{{{"alpha", 0.1, 0.9, Scale::kLinear, std::nullopt},
                              {"mu_deg", 10.0, 40.0, Scale::kLinear, 20.0},
                              {"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt}}};
  ResponseSurface surface = make_surface({"E", "MPa"}, space, 2, transform);
  surface.coefficients = {3.0, 1.0, -0.5, 0.5, 0.0, 1.0};
  return surface;
}

TEST(Sensitivity, RangesAndSlopesOfAKnownQuadratic) {
  const std::vector<Sensitivity> s = sensitivities(known_surface(OutputTransform::kIdentity));
  ASSERT_EQ(s.size(), 2u) << "one entry per free input (mu_deg is fixed)";
  // alpha: 3 + z + z^2/2 on [-1, 1]: 2.5 at -1 (the vertex), 4.5 at +1.
  EXPECT_EQ(s[0].parameter, "alpha");
  EXPECT_NEAR(s[0].output_at_centre, 3.0, 1e-14);
  EXPECT_NEAR(s[0].range, 2.0, 1e-14) << "expected 4.5 - 2.5, got " << s[0].range;
  EXPECT_NEAR(s[0].relative_range, 2.0 / 3.0, 1e-14);
  EXPECT_NEAR(s[0].slope_at_centre, 1.0, 1e-14);
  // kn_Pa: 3 - z/2 + z^2: 4.5 at -1, minimum 2.9375 at the vertex z = 0.25.
  EXPECT_EQ(s[1].parameter, "kn_Pa");
  EXPECT_NEAR(s[1].range, 4.5 - 2.9375, 1e-14) << "vertex missed: got " << s[1].range;
  EXPECT_NEAR(s[1].slope_at_centre, -0.5, 1e-14);
}

TEST(Sensitivity, LogTransformReportsPropertyUnits) {
  const std::vector<Sensitivity> s = sensitivities(known_surface(OutputTransform::kLog));
  EXPECT_NEAR(s[1].output_at_centre, std::exp(3.0), 1e-12);
  EXPECT_NEAR(s[1].range, std::exp(4.5) - std::exp(2.9375), 1e-10)
      << "extremes of exp(g) are those of g";
  EXPECT_NEAR(s[1].slope_at_centre, -0.5 * std::exp(3.0), 1e-12) << "d exp(g)/dz = exp(g) g'";
}

TEST(Sensitivity, SweepSpansTheBoundsWithOthersAtTheCentre) {
  const ResponseSurface surface = known_surface(OutputTransform::kIdentity);
  const Sweep sweep_kn = sweep(surface, "kn_Pa", 5);
  ASSERT_EQ(sweep_kn.input_physical.size(), 5u);
  EXPECT_NEAR(sweep_kn.input_physical[0], 1e6, 1e-6);
  EXPECT_NEAR(sweep_kn.input_physical[2], 1e7, 1e-5) << "log dimensions are swept log-spaced";
  EXPECT_NEAR(sweep_kn.input_physical[4], 1e8, 1e-4);
  const std::vector<double> expected{4.5, 3.0 + 0.25 + 0.25, 3.0, 3.0 - 0.25 + 0.25, 3.5};
  for (std::size_t k = 0; k < 5; ++k) {
    EXPECT_NEAR(sweep_kn.output[k], expected[k], 1e-12) << "sample " << k;
  }
  EXPECT_THROW(sweep(surface, "mu_deg", 5), std::invalid_argument) << "fixed: not an input";
}

}  // namespace
}  // namespace surrogate
