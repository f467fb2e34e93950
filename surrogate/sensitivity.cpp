#include "surrogate/sensitivity.hpp"

#include <ceres/jet.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace surrogate {
namespace {

void require_valid(const ResponseSurface& surface) {
  if (auto error = surface.validate()) throw std::invalid_argument(*error);
}

double output_at(const ResponseSurface& surface, std::size_t input, double z_i) {
  std::vector<double> z(surface.basis.n_inputs, 0.0);
  z[input] = z_i;
  return surface.predict_scaled(z);
}

double slope_at_centre(const ResponseSurface& surface, std::size_t input) {
  using Jet = ceres::Jet<double, 1>;
  const std::vector<Jet> c(surface.coefficients.begin(), surface.coefficients.end());
  std::vector<Jet> z(surface.basis.n_inputs, Jet(0.0));
  z[input] = Jet(0.0, 0);
  return surface.output(c.data(), z.data()).v[0];
}

}  // namespace

std::vector<Sensitivity> sensitivities(const ResponseSurface& surface) {
  require_valid(surface);
  const std::vector<std::string> names = surface.input_names();
  std::vector<Sensitivity> result;
  for (std::size_t i = 0; i < names.size(); ++i) {
    Sensitivity s;
    s.parameter = names[i];
    s.output_at_centre = output_at(surface, i, 0.0);
    const double low = output_at(surface, i, -1.0);
    const double high = output_at(surface, i, 1.0);
    double min = std::min({low, high, s.output_at_centre});
    double max = std::max({low, high, s.output_at_centre});
    // Fit space along z_i: g = g0 + b z + a z^2, read off the three values in fit space.
    const auto to_g = [&](double value) {
      return surface.transform == OutputTransform::kLog ? std::log(value) : value;
    };
    const double a = 0.5 * (to_g(high) + to_g(low)) - to_g(s.output_at_centre);
    const double b = 0.5 * (to_g(high) - to_g(low));
    if (a != 0.0) {
      const double vertex = -b / (2.0 * a);
      if (vertex > -1.0 && vertex < 1.0) {
        const double at_vertex = output_at(surface, i, vertex);
        min = std::min(min, at_vertex);
        max = std::max(max, at_vertex);
      }
    }
    s.range = max - min;
    s.relative_range = s.output_at_centre != 0.0 ? s.range / std::abs(s.output_at_centre)
                                                 : std::numeric_limits<double>::infinity();
    s.slope_at_centre = slope_at_centre(surface, i);
    result.push_back(s);
  }
  return result;
}

Sweep sweep(const ResponseSurface& surface, std::string_view parameter, std::size_t n_points) {
  require_valid(surface);
  if (n_points < 2) throw std::invalid_argument("sweep: n_points must be >= 2");
  const std::vector<std::string> names = surface.input_names();
  const auto it = std::find(names.begin(), names.end(), parameter);
  if (it == names.end()) {
    throw std::invalid_argument("sweep: '" + std::string(parameter) + "' is not an input of '" +
                                surface.property.name + "'");
  }
  const std::size_t input = static_cast<std::size_t>(it - names.begin());
  const Dimension& dimension = surface.space[surface.space.free_indices()[input]];
  Sweep result{std::string(parameter), {}, {}};
  for (std::size_t k = 0; k < n_points; ++k) {
    const double u = static_cast<double>(k) / static_cast<double>(n_points - 1);
    result.input_physical.push_back(dimension.to_physical(u));
    result.output.push_back(output_at(surface, input, 2.0 * u - 1.0));
  }
  return result;
}

}  // namespace surrogate
