// ParameterSpace: unit-cube maps (linear and log) and validation messages naming the dimension.
#include <gtest/gtest.h>

#include <cmath>

#include "surrogate/parameter_space.hpp"

namespace surrogate {
namespace {

ParameterSpace sand_space() {
  return ParameterSpace{{
      {"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt},
      {"alpha", 0.1, 0.9, Scale::kLinear, std::nullopt},
      {"mu_deg", 10.0, 40.0, Scale::kLinear, 25.0},
  }};
}

TEST(ParameterSpace, LogDimensionMapsDecadesLinearly) {
  const Dimension kn = sand_space()[0];
  // 1e7 is one decade of two: the middle of the cube.
  EXPECT_NEAR(kn.to_unit(1e7), 0.5, 1e-12) << "expected u(1e7) = 0.5, got " << kn.to_unit(1e7);
  EXPECT_NEAR(kn.to_physical(0.25), std::pow(10.0, 6.5), 1e-6 * std::pow(10.0, 6.5))
      << "expected 10^6.5, got " << kn.to_physical(0.25);
  // dp/du = p ln(high/low) for a log dimension.
  EXPECT_NEAR(kn.physical_per_unit(1e7), 1e7 * std::log(100.0), 1e-3);
}

TEST(ParameterSpace, RoundTripAndFixedDimensions) {
  const ParameterSpace space = sand_space();
  const std::vector<double> physical{3.3e6, 0.42, 12.0};  // mu_deg is fixed: 12 is ignored
  const std::vector<double> unit = space.to_unit(physical);
  EXPECT_NEAR(unit[1], (0.42 - 0.1) / 0.8, 1e-14);
  EXPECT_NEAR(unit[2], 0.5, 1e-14) << "fixed mu_deg = 25 lies at u = 0.5, got " << unit[2];
  const std::vector<double> back = space.to_physical(unit);
  EXPECT_NEAR(back[0], 3.3e6, 1e-6);
  EXPECT_NEAR(back[1], 0.42, 1e-14);
  EXPECT_DOUBLE_EQ(back[2], 25.0);
  EXPECT_EQ(space.free_indices(), (std::vector<std::size_t>{0, 1}));
  EXPECT_EQ(space.index_of("alpha"), std::optional<std::size_t>(1));
  EXPECT_FALSE(space.index_of("beta_r").has_value());
  const std::vector<double> centre = space.centre_physical();
  EXPECT_NEAR(centre[0], 1e7, 1e-5) << "centre of a log dimension is the geometric mean";
  EXPECT_NEAR(centre[1], 0.5, 1e-14);
}

TEST(ParameterSpace, ValidateNamesTheOffendingDimension) {
  EXPECT_FALSE(sand_space().validate().has_value());

  ParameterSpace inverted = sand_space();
  inverted.dimensions[1].low = 0.9;
  inverted.dimensions[1].high = 0.1;
  ASSERT_TRUE(inverted.validate().has_value());
  EXPECT_NE(inverted.validate()->find("'alpha'"), std::string::npos) << *inverted.validate();
  EXPECT_NE(inverted.validate()->find("below high"), std::string::npos) << *inverted.validate();

  ParameterSpace log_zero = sand_space();
  log_zero.dimensions[0].low = 0.0;
  ASSERT_TRUE(log_zero.validate().has_value());
  EXPECT_NE(log_zero.validate()->find("'kn_Pa'"), std::string::npos) << *log_zero.validate();
  EXPECT_NE(log_zero.validate()->find("log scale"), std::string::npos) << *log_zero.validate();

  ParameterSpace fixed_out = sand_space();
  fixed_out.dimensions[2].fixed_value = 45.0;
  ASSERT_TRUE(fixed_out.validate().has_value());
  EXPECT_NE(fixed_out.validate()->find("'mu_deg'"), std::string::npos) << *fixed_out.validate();
  EXPECT_NE(fixed_out.validate()->find("fixed value 45"), std::string::npos)
      << *fixed_out.validate();

  ParameterSpace duplicate = sand_space();
  duplicate.dimensions[2].name = "alpha";
  ASSERT_TRUE(duplicate.validate().has_value());
  EXPECT_NE(duplicate.validate()->find("duplicate"), std::string::npos) << *duplicate.validate();
}

}  // namespace
}  // namespace surrogate
