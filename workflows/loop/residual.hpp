#pragma once
// The residual an engineer reads: each test's macro errors in units of the lab's repeatability
// (the manifest's [repeatability], Repeatability in measured_data.hpp), and the trend of the
// macro properties with confinement, measured and simulated side by side. The loop's choice is
// made in the same units (its held-out cost is the sum of squared errors in sd units).
#include <optional>
#include <string>
#include <vector>

#include "workflows/io/measured_data.hpp"

namespace workflows {

// (simulated - measured) / sd, with the sd of `property` at the measured value.
double error_in_sd_units(const Repeatability& r, const std::string& property, double simulated,
                         double measured);

// A trend with confinement: the least-squares slope of the property (or of its log10) against
// log10(sigma3). For E50 that is the exponent n of E50 ~ sigma3^n; for the angles, the change
// per decade of confinement.
struct TrendFeature {
  const char* name;
  const char* property;  // a MacroProperties key
  bool log_value;
  const char* unit;
};
inline constexpr TrendFeature kTrendFeatures[] = {
    {"E50_exponent", "E_MPa", true, "-"},
    {"phi_peak_per_decade_deg", "phi_peak_deg", false, "deg per decade of sigma3"},
    {"psi_per_decade_deg", "psi_deg", false, "deg per decade of sigma3"},
};

// The slope over the given points; empty with fewer than two distinct confinements, or a
// non-positive value where log_value. Throws std::invalid_argument on sizes that differ.
std::optional<double> trend_slope(const std::vector<double>& confinement_kPa,
                                  const std::vector<double>& value, bool log_value);

// The slope's standard error when each value scatters independently with its own sd (property
// units): sqrt(sum_i w_i^2 sd_i^2), w_i the point's weight in the least-squares slope (for a
// log value, sd_i / (v_i ln 10)). Empty where the slope is, or with a negative or NaN sd; throws
// std::invalid_argument on sizes that differ. With the seeds' scatter of one DEM run it is the
// scatter of a simulated trend between clouds; with the repeatability, the measured trend's.
std::optional<double> trend_slope_se(const std::vector<double>& confinement_kPa,
                                     const std::vector<double>& value, const std::vector<double>& sd,
                                     bool log_value);

}  // namespace workflows
