#include "workflows/loop/residual.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace workflows {

double error_in_sd_units(const Repeatability& r, const std::string& property, double simulated,
                         double measured) {
  return (simulated - measured) / r.sd(property, measured);
}

namespace {

// The trend's abscissae log10(sigma3) and ordinates (the value or its log10), and each point's
// weight in the least-squares slope, (x_i - mean x) / Sxx; empty where no slope is defined.
struct TrendPoints {
  std::vector<double> y, weight;
};
std::optional<TrendPoints> trend_points(const std::vector<double>& confinement_kPa,
                                        const std::vector<double>& value, bool log_value) {
  if (confinement_kPa.size() != value.size())
    throw std::invalid_argument("trend_slope: " + std::to_string(confinement_kPa.size()) +
                                " confinements and " + std::to_string(value.size()) + " values");
  const std::size_t n = value.size();
  if (n < 2) return std::nullopt;
  std::vector<double> x(n);
  TrendPoints p{std::vector<double>(n), std::vector<double>(n)};
  for (std::size_t i = 0; i < n; ++i) {
    if (!(confinement_kPa[i] > 0) || (log_value && !(value[i] > 0)) || !std::isfinite(value[i]))
      return std::nullopt;
    x[i] = std::log10(confinement_kPa[i]);
    p.y[i] = log_value ? std::log10(value[i]) : value[i];
  }
  double mx = 0;
  for (double xi : x) mx += xi / double(n);
  double sxx = 0;
  for (double xi : x) sxx += (xi - mx) * (xi - mx);
  // Two confinements within 0.1 % of each other do not make a trend.
  if (!(sxx > 1e-12 * double(n))) return std::nullopt;
  for (std::size_t i = 0; i < n; ++i) p.weight[i] = (x[i] - mx) / sxx;
  return p;
}

}  // namespace

std::optional<double> trend_slope(const std::vector<double>& confinement_kPa,
                                  const std::vector<double>& value, bool log_value) {
  const auto p = trend_points(confinement_kPa, value, log_value);
  if (!p) return std::nullopt;
  double slope = 0;
  for (std::size_t i = 0; i < p->y.size(); ++i) slope += p->weight[i] * p->y[i];
  return slope;
}

std::optional<double> trend_slope_se(const std::vector<double>& confinement_kPa,
                                     const std::vector<double>& value, const std::vector<double>& sd,
                                     bool log_value) {
  if (sd.size() != value.size())
    throw std::invalid_argument("trend_slope_se: " + std::to_string(value.size()) + " values and " +
                                std::to_string(sd.size()) + " sds");
  const auto p = trend_points(confinement_kPa, value, log_value);
  if (!p) return std::nullopt;
  double var = 0;
  for (std::size_t i = 0; i < sd.size(); ++i) {
    if (!(sd[i] >= 0)) return std::nullopt;
    // d log10(v) = dv / (v ln 10): a relative scatter.
    const double sd_y = log_value ? sd[i] / (value[i] * std::log(10.0)) : sd[i];
    var += p->weight[i] * p->weight[i] * sd_y * sd_y;
  }
  return std::sqrt(var);
}

}  // namespace workflows
