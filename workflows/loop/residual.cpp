#include "workflows/loop/residual.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace workflows {

double error_in_sd_units(const Repeatability& r, const std::string& property, double simulated,
                         double measured) {
  return (simulated - measured) / r.sd(property, measured);
}

std::optional<double> trend_slope(const std::vector<double>& confinement_kPa,
                                  const std::vector<double>& value, bool log_value) {
  if (confinement_kPa.size() != value.size())
    throw std::invalid_argument("trend_slope: " + std::to_string(confinement_kPa.size()) +
                                " confinements and " + std::to_string(value.size()) + " values");
  const std::size_t n = value.size();
  if (n < 2) return std::nullopt;
  std::vector<double> x(n), y(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (!(confinement_kPa[i] > 0) || (log_value && !(value[i] > 0)) || !std::isfinite(value[i]))
      return std::nullopt;
    x[i] = std::log10(confinement_kPa[i]);
    y[i] = log_value ? std::log10(value[i]) : value[i];
  }
  double mx = 0, my = 0;
  for (std::size_t i = 0; i < n; ++i) mx += x[i] / double(n), my += y[i] / double(n);
  double sxx = 0, sxy = 0;
  for (std::size_t i = 0; i < n; ++i)
    sxx += (x[i] - mx) * (x[i] - mx), sxy += (x[i] - mx) * (y[i] - my);
  // Two confinements within 0.1 % of each other do not make a trend.
  if (!(sxx > 1e-12 * double(n))) return std::nullopt;
  return sxy / sxx;
}

}  // namespace workflows
