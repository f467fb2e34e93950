#pragma once
// One-parameter sensitivity of a surface's property s, for the calibration figures (E and nu
// against K^n and alpha, psi against mu, the residual strength against beta_r, the peak against
// eta_r). With every other input at the centre of its range (z = 0):
//   range_i = max_{z_i in [-1,1]} s - min_{z_i in [-1,1]} s       (property units)
//   slope_i = d s / d z_i at the centre  (property units per half range, via Jets through the
//             surface's own expression)
// The range is exact: with the others at z = 0 the fit-space polynomial in z_i is quadratic, and
// exp is monotone, so the extremes lie at z_i = -1, +1 or the vertex.
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include "surrogate/response_surface.hpp"

namespace surrogate {

struct Sensitivity {
  std::string parameter;
  double output_at_centre = 0.0;  // s at the centre of the space, property units
  double range = 0.0;             // as above, property units
  double relative_range = 0.0;    // range / |output_at_centre|, infinite when that is 0
  double slope_at_centre = 0.0;   // as above
};

// One entry per input (free dimension), in input order.
std::vector<Sensitivity> sensitivities(const ResponseSurface& surface);

// The curve behind a sensitivity: n_points values of one input across its bounds (physical,
// log-spaced for log dimensions), others at the centre, and s there.
struct Sweep {
  std::string parameter;
  std::vector<double> input_physical;
  std::vector<double> output;
};
// Throws std::invalid_argument when parameter is not an input or n_points < 2.
Sweep sweep(const ResponseSurface& surface, std::string_view parameter, std::size_t n_points);

}  // namespace surrogate
