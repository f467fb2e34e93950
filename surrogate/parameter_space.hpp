#pragma once
// The calibration parameter space: named dimensions with bounds, a scale and an optional fixed
// value. Every design, surface and inversion works in unit-cube coordinates u in [0, 1]:
//   linear:  u = (p - low) / (high - low)
//   log:     u = (ln p - ln low) / (ln high - ln low)     (stiffnesses span decades)
// Response surfaces see z = 2u - 1 in [-1, 1], so their coefficients are comparable across inputs.
#include <cmath>
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace surrogate {

enum class Scale { kLinear, kLog };

std::string_view to_string(Scale scale);
// Throws std::invalid_argument naming the text when it is neither "linear" nor "log".
Scale parse_scale(std::string_view text);

struct Dimension {
  std::string name;   // e.g. "kn_Pa": the unit belongs in the name
  double low = 0.0;   // physical lower bound
  double high = 1.0;  // physical upper bound
  Scale scale = Scale::kLinear;
  std::optional<double> fixed_value;  // physical; when set the dimension is not varied

  bool is_fixed() const { return fixed_value.has_value(); }

  // Templated so the inversion can differentiate through the map (T = ceres::Jet).
  template <typename T>
  T to_physical(const T& unit) const {
    using std::exp;
    if (scale == Scale::kLog) return exp(std::log(low) + unit * std::log(high / low));
    return low + unit * (high - low);
  }
  template <typename T>
  T to_unit(const T& physical) const {
    using std::log;
    if (scale == Scale::kLog) return (log(physical) - std::log(low)) / std::log(high / low);
    return (physical - low) / (high - low);
  }
  // d p / d u at a physical value: the chain rule that maps unit covariances to physical ones.
  double physical_per_unit(double physical) const {
    return scale == Scale::kLog ? physical * std::log(high / low) : high - low;
  }
};

struct ParameterSpace {
  std::vector<Dimension> dimensions;

  std::size_t size() const { return dimensions.size(); }
  const Dimension& operator[](std::size_t i) const { return dimensions[i]; }

  // First problem found, naming the dimension, or nullopt when the space is usable: empty or
  // duplicate names, non-finite bounds, low >= high, log scale with low <= 0, fixed value outside
  // [low, high].
  std::optional<std::string> validate() const;

  std::optional<std::size_t> index_of(std::string_view name) const;
  // Indices of the dimensions that are varied, in order: the coordinates of designs' free part,
  // of response-surface inputs and of the inversion unknowns.
  std::vector<std::size_t> free_indices() const;
  std::size_t free_count() const { return free_indices().size(); }

  // Full-length vectors, one entry per dimension. to_unit clamps nothing; fixed dimensions map
  // to (and from) their fixed value whatever the argument holds.
  std::vector<double> to_unit(const std::vector<double>& physical) const;
  std::vector<double> to_physical(const std::vector<double>& unit) const;
  // Centre of the cube (u = 0.5, the geometric mean for log dimensions), fixed values kept.
  std::vector<double> centre_physical() const;
};

}  // namespace surrogate
