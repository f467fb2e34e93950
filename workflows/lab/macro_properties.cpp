#include "workflows/lab/macro_properties.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "workflows/io/format.hpp"

namespace workflows {
namespace {

constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr double kPerMega = 1e-3;  // kPa -> MPa

[[noreturn]] void fail(const std::string& what) {
  throw std::invalid_argument("extract_macro_properties: " + what);
}

// Least-squares slope of y against x over rows [first, last]; centred sums for accuracy.
double least_squares_slope(const std::vector<double>& x, const std::vector<double>& y,
                           std::size_t first, std::size_t last) {
  const double n = static_cast<double>(last - first + 1);
  double x_mean = 0.0;
  double y_mean = 0.0;
  for (std::size_t i = first; i <= last; ++i) {
    x_mean += x[i];
    y_mean += y[i];
  }
  x_mean /= n;
  y_mean /= n;
  double sxx = 0.0;
  double sxy = 0.0;
  for (std::size_t i = first; i <= last; ++i) {
    sxx += (x[i] - x_mean) * (x[i] - x_mean);
    sxy += (x[i] - x_mean) * (y[i] - y_mean);
  }
  if (!(sxx > 0.0)) {
    std::ostringstream msg;
    msg << "expected rows " << first << ".." << last << " to span a positive axial strain, got "
        << "a zero range";
    fail(msg.str());
  }
  return sxy / sxx;
}

void check_column(const std::vector<double>& column, const char* name, std::size_t rows,
                  bool optional) {
  if (optional && column.empty()) return;
  if (column.size() != rows) {
    std::ostringstream msg;
    msg << "expected " << name << " to have " << rows << " rows (as axial_strain), got "
        << column.size();
    fail(msg.str());
  }
  for (std::size_t i = 0; i < rows; ++i) {
    if (!std::isfinite(column[i])) {
      std::ostringstream msg;
      msg << "expected finite " << name << ", got " << column[i] << " at row " << i;
      fail(msg.str());
    }
  }
}

void check_curve(const dem::Curve& curve, const MacroOptions& options) {
  const std::size_t rows = curve.size();
  if (rows < options.min_samples) {
    std::ostringstream msg;
    msg << "expected at least " << options.min_samples << " rows, got " << rows;
    fail(msg.str());
  }
  check_column(curve.axial_strain, "axial_strain", rows, false);
  check_column(curve.volumetric_strain, "volumetric_strain", rows, false);
  check_column(curve.q_kPa, "q_kPa", rows, false);
  check_column(curve.sigma1_kPa, "sigma1_kPa", rows, true);
  check_column(curve.sigma3_kPa, "sigma3_kPa", rows, true);

  const auto [lo, hi] = std::minmax_element(curve.axial_strain.begin(), curve.axial_strain.end());
  const double range = *hi - *lo;
  if (!(range > 0.0)) fail("expected axial strain to increase, got a constant axial strain");
  const double tolerance = options.monotonic_tolerance_fraction * range;
  double running_max = curve.axial_strain.front();
  for (std::size_t i = 1; i < rows; ++i) {
    const double eps = curve.axial_strain[i];
    if (running_max - eps > tolerance) {
      std::ostringstream msg;
      msg << "expected axial strain non-decreasing (within " << tolerance << "), got " << eps
          << " at row " << i << " after " << running_max;
      fail(msg.str());
    }
    running_max = std::max(running_max, eps);
  }
}

// sigma1/sigma3 per row, from the curve's stresses or sigma3 = confinement, sigma1 = sigma3 + q.
std::vector<double> stress_ratio(const dem::Curve& curve, const MacroOptions& options) {
  const bool has_sigma3 = !curve.sigma3_kPa.empty();
  if (!has_sigma3 && !(options.confinement_kPa > 0.0)) {
    std::ostringstream msg;
    msg << "expected sigma3_kPa in the curve or options.confinement_kPa > 0, got neither "
        << "(confinement_kPa = " << options.confinement_kPa << ")";
    fail(msg.str());
  }
  std::vector<double> ratio(curve.size());
  for (std::size_t i = 0; i < curve.size(); ++i) {
    const double sigma3 = has_sigma3 ? curve.sigma3_kPa[i] : options.confinement_kPa;
    if (!(sigma3 > 0.0)) {
      std::ostringstream msg;
      msg << "expected sigma3 > 0 kPa, got " << sigma3 << " at row " << i;
      fail(msg.str());
    }
    const double sigma1 = curve.sigma1_kPa.empty() ? sigma3 + curve.q_kPa[i] : curve.sigma1_kPa[i];
    ratio[i] = sigma1 / sigma3;
  }
  return ratio;
}

// Most negative local slope d eps_v/d eps_a over windows of at least `min_strain` axial strain
// and `min_rows` rows, and the last row of its window; the whole curve is one window when it is
// shorter than that.
struct DilationWindow {
  double rate = 0.0;
  std::size_t last_row = 0;
};
DilationWindow steepest_dilation(const std::vector<double>& eps_a, const std::vector<double>& eps_v,
                                 double min_strain, std::size_t min_rows) {
  const std::size_t rows = eps_a.size();
  std::optional<DilationWindow> steepest;
  std::size_t last = 0;
  for (std::size_t first = 0; first + min_rows <= rows; ++first) {
    last = std::max(last, first + min_rows - 1);
    while (last < rows && eps_a[last] - eps_a[first] < min_strain) ++last;
    if (last >= rows) break;
    const double slope = least_squares_slope(eps_a, eps_v, first, last);
    if (!steepest || slope < steepest->rate) steepest = DilationWindow{slope, last};
  }
  return steepest ? *steepest : DilationWindow{least_squares_slope(eps_a, eps_v, 0, rows - 1), rows - 1};
}

// The median spacing of the axial strain between rows (0 for fewer than 2 rows).
double median_row_spacing(const std::vector<double>& eps_a) {
  std::vector<double> steps;
  for (std::size_t i = 1; i < eps_a.size(); ++i) steps.push_back(std::abs(eps_a[i] - eps_a[i - 1]));
  if (steps.empty()) return 0.0;
  std::nth_element(steps.begin(), steps.begin() + std::ptrdiff_t(steps.size() / 2), steps.end());
  return steps[steps.size() / 2];
}

// The most rows (odd when `odd`) that span no more than `max_strain` at row spacing `h`, and no
// more than `rows`.
std::size_t rows_within(double max_strain, double h, std::size_t rows, bool odd) {
  if (!(h > 0.0)) return rows;
  const double fit = std::floor(max_strain / h) + 1.0;
  std::size_t n = fit >= double(rows) ? rows : std::max<std::size_t>(1, std::size_t(fit));
  if (odd && n % 2 == 0) --n;
  return std::max<std::size_t>(1, n);
}

// Why the sampling does not resolve the strain at q_peak/2, or "": the rows around the crossing
// give it by linear interpolation (`eps50`) and by a quadratic through the three rows ending at
// `cross` (eps as a function of q). Their gap, relative to eps50 from the start, is curvature the
// rows do not sample; the quadratic misses part of it too (the Karlsruhe curves digitised at 40
// points erred by 1.6-1.9 times the gap against their full logs), so twice the gap is taken as
// the linear estimate's error.
std::string e50_resolution(const std::vector<double>& eps_a, const std::vector<double>& q,
                           std::size_t cross, double eps50, const MacroOptions& options) {
  const double from = eps50 - eps_a.front();
  if (cross < 2)
    return "no row between the start and q_peak/2 (the first row past the start, at axial "
           "strain " + formatted(eps_a[1]) + ", is already above it)";
  const double q_half = q[cross] - (q[cross] - q[cross - 1]) * (eps_a[cross] - eps50) /
                                       (eps_a[cross] - eps_a[cross - 1]);
  double quadratic = 0.0;  // Lagrange in q through rows cross-2 .. cross
  for (std::size_t j = cross - 2; j <= cross; ++j) {
    double w = 1.0;
    for (std::size_t k = cross - 2; k <= cross; ++k)
      if (k != j) w *= (q_half - q[k]) / (q[j] - q[k]);
    quadratic += w * eps_a[j];
  }
  const double error = 2 * std::abs(quadratic - eps50) / from;
  if (std::isfinite(error) && error <= options.e50_interpolation_tolerance) return "";
  return "the rows around q_peak/2 (axial strain " + formatted(eps_a[cross - 1]) + " to " +
         formatted(eps_a[cross]) + ") leave its strain uncertain by about " + formatted(100 * error, "%.1f") +
         " % (twice the gap of linear and quadratic interpolation; tolerance " +
         formatted(100 * options.e50_interpolation_tolerance, "%.1f") + " %)";
}

}  // namespace

bool MacroOptions::is_valid(std::string* error) const {
  std::ostringstream msg;
  if (!(initial_range_fraction_of_peak > 0.0 && initial_range_fraction_of_peak < 1.0)) {
    msg << "initial_range_fraction_of_peak: expected in (0, 1), got "
        << initial_range_fraction_of_peak;
  } else if (initial_range_min_samples < 2) {
    msg << "initial_range_min_samples: expected >= 2, got " << initial_range_min_samples;
  } else if (!(spike_threshold_sigmas >= 0.0 && std::isfinite(spike_threshold_sigmas))) {
    msg << "spike_threshold_sigmas: expected finite and >= 0 (0 disables), got "
        << spike_threshold_sigmas;
  } else if (!(spike_floor_fraction >= 0.0 && spike_floor_fraction < 1.0)) {
    msg << "spike_floor_fraction: expected in [0, 1), got " << spike_floor_fraction;
  } else if (median_window_samples < 1 || median_window_samples % 2 == 0) {
    msg << "median_window_samples: expected an odd number >= 1, got " << median_window_samples;
  } else if (quadratic_window_samples < 1 || quadratic_window_samples % 2 == 0) {
    msg << "quadratic_window_samples: expected an odd number >= 1, got "
        << quadratic_window_samples;
  } else if (!(dilation_window_axial_strain >= 0.0 && dilation_window_axial_strain < 1.0)) {
    msg << "dilation_window_axial_strain: expected in [0, 1), got " << dilation_window_axial_strain;
  } else if (!(smoothing_max_axial_strain > 0.0 && smoothing_max_axial_strain < 1.0)) {
    msg << "smoothing_max_axial_strain: expected in (0, 1), got " << smoothing_max_axial_strain;
  } else if (!(dilation_window_max_axial_strain > 0.0 && dilation_window_max_axial_strain < 1.0)) {
    msg << "dilation_window_max_axial_strain: expected in (0, 1), got " << dilation_window_max_axial_strain;
  } else if (!(e50_interpolation_tolerance > 0.0)) {
    msg << "e50_interpolation_tolerance: expected > 0, got " << e50_interpolation_tolerance;
  } else if (dilation_window_min_samples < 2) {
    msg << "dilation_window_min_samples: expected >= 2, got " << dilation_window_min_samples;
  } else if (!(confinement_kPa >= 0.0 && std::isfinite(confinement_kPa))) {
    msg << "confinement_kPa: expected finite and >= 0, got " << confinement_kPa;
  } else if (!(monotonic_tolerance_fraction >= 0.0 && monotonic_tolerance_fraction < 1.0)) {
    msg << "monotonic_tolerance_fraction: expected in [0, 1), got " << monotonic_tolerance_fraction;
  } else if (min_samples < std::max<std::size_t>(3, initial_range_min_samples)) {
    msg << "min_samples: expected >= 3 and >= initial_range_min_samples ("
        << initial_range_min_samples << "), got " << min_samples;
  } else {
    return true;
  }
  if (error != nullptr) *error = msg.str();
  return false;
}

std::vector<double> remove_spikes(const std::vector<double>& values,
                                  const std::vector<double>& axial_strain, double threshold_sigmas,
                                  double floor_fraction) {
  const std::size_t rows = values.size();
  std::vector<double> cleaned = values;
  if (rows < 3 || threshold_sigmas <= 0.0) return cleaned;
  // Departure of each interior row from the chord through its two neighbours.
  std::vector<double> chord(rows, 0.0);
  std::vector<double> departure(rows, 0.0);
  for (std::size_t i = 1; i + 1 < rows; ++i) {
    const double span = axial_strain[i + 1] - axial_strain[i - 1];
    const double t = span > 0.0 ? (axial_strain[i] - axial_strain[i - 1]) / span : 0.5;
    chord[i] = values[i - 1] + t * (values[i + 1] - values[i - 1]);
    departure[i] = values[i] - chord[i];
  }
  std::vector<double> magnitude;
  magnitude.reserve(rows - 2);
  for (std::size_t i = 1; i + 1 < rows; ++i) magnitude.push_back(std::abs(departure[i]));
  auto middle = magnitude.begin() + static_cast<std::ptrdiff_t>(magnitude.size() / 2);
  std::nth_element(magnitude.begin(), middle, magnitude.end());
  const double noise_sigma = 1.4826 * *middle;  // MAD -> standard deviation for Gaussian noise
  const auto [lo, hi] = std::minmax_element(values.begin(), values.end());
  const double threshold = std::max(threshold_sigmas * noise_sigma, floor_fraction * (*hi - *lo));
  for (std::size_t i = 1; i + 1 < rows; ++i) {
    const double d = std::abs(departure[i]);
    // A spike's neighbours depart by half as much the other way: only the peak of |d| is it.
    if (d > threshold && d >= std::abs(departure[i - 1]) && d >= std::abs(departure[i + 1])) {
      cleaned[i] = chord[i];
    }
  }
  return cleaned;
}

std::vector<double> moving_median(const std::vector<double>& values, std::size_t window) {
  if (window < 1 || window % 2 == 0) {
    throw std::invalid_argument("moving_median: expected an odd window >= 1, got " +
                                std::to_string(window));
  }
  const std::size_t half = window / 2;
  const std::size_t rows = values.size();
  std::vector<double> smoothed(rows);
  std::vector<double> scratch;
  scratch.reserve(window);
  for (std::size_t i = 0; i < rows; ++i) {
    const std::size_t reach = std::min({half, i, rows - 1 - i});
    scratch.assign(values.begin() + static_cast<std::ptrdiff_t>(i - reach),
                   values.begin() + static_cast<std::ptrdiff_t>(i + reach + 1));
    auto middle = scratch.begin() + static_cast<std::ptrdiff_t>(reach);
    std::nth_element(scratch.begin(), middle, scratch.end());
    smoothed[i] = *middle;
  }
  return smoothed;
}

std::vector<double> local_quadratic_smooth(const std::vector<double>& values,
                                           const std::vector<double>& axial_strain,
                                           std::size_t window) {
  if (window < 1 || window % 2 == 0) {
    throw std::invalid_argument("local_quadratic_smooth: expected an odd window >= 1, got " +
                                std::to_string(window));
  }
  const std::size_t half = window / 2;
  const std::size_t rows = values.size();
  std::vector<double> smoothed = values;
  for (std::size_t i = 0; i < rows; ++i) {
    const std::size_t reach = std::min({half, i, rows - 1 - i});
    if (reach < 2) continue;  // a quadratic through 3 points is the data itself
    // Fit y = c0 + c1 u + c2 u^2 with u = (x - x_i) / width, so the smoothed value is c0; the
    // scaling keeps the normal equations well conditioned whatever the strain step.
    const double width = std::max(axial_strain[i + reach] - axial_strain[i],
                                  axial_strain[i] - axial_strain[i - reach]);
    if (!(width > 0.0)) continue;
    double s[5] = {0, 0, 0, 0, 0};  // sums of u^k
    double t[3] = {0, 0, 0};        // sums of y u^k
    for (std::size_t j = i - reach; j <= i + reach; ++j) {
      const double u = (axial_strain[j] - axial_strain[i]) / width;
      double uk = 1.0;
      for (int k = 0; k < 5; ++k) {
        s[k] += uk;
        if (k < 3) t[k] += values[j] * uk;
        uk *= u;
      }
    }
    // Cramer's rule on the 3x3 normal equations.
    const double det = s[0] * (s[2] * s[4] - s[3] * s[3]) - s[1] * (s[1] * s[4] - s[3] * s[2]) +
                       s[2] * (s[1] * s[3] - s[2] * s[2]);
    if (!(std::abs(det) > 1e-12 * s[0] * s[2] * s[4])) continue;  // rows (nearly) coincide
    const double det0 = t[0] * (s[2] * s[4] - s[3] * s[3]) - s[1] * (t[1] * s[4] - s[3] * t[2]) +
                        s[2] * (t[1] * s[3] - s[2] * t[2]);
    smoothed[i] = det0 / det;
  }
  return smoothed;
}

MacroProperties extract_macro_properties(const dem::Curve& curve, const MacroOptions& options) {
  std::string error;
  if (!options.is_valid(&error)) fail("invalid options: " + error);
  check_curve(curve, options);

  const std::vector<double>& eps_a = curve.axial_strain;
  const double h = median_row_spacing(eps_a);
  const std::size_t smoothing_rows = rows_within(options.smoothing_max_axial_strain, h, curve.size(), true);
  const std::size_t median_window = std::min(options.median_window_samples, smoothing_rows);
  const std::size_t quadratic_window = std::min(options.quadratic_window_samples, smoothing_rows);
  // The spike test judges a row by the chord through its two neighbours: a 3-row window, kept
  // to the same strain span (on a coarse curve the knee's row is real, not a spike).
  const bool spikes = smoothing_rows >= 3;
  const auto smooth = [&](const std::vector<double>& values) {
    return local_quadratic_smooth(
        moving_median(spikes ? remove_spikes(values, eps_a, options.spike_threshold_sigmas,
                                             options.spike_floor_fraction)
                             : values,
                      median_window),
        eps_a, quadratic_window);
  };
  const std::vector<double> q = smooth(curve.q_kPa);
  const std::vector<double> eps_v = smooth(curve.volumetric_strain);
  const std::vector<double> ratio = smooth(stress_ratio(curve, options));
  const std::size_t rows = curve.size();

  MacroProperties out;
  const auto peak = static_cast<std::size_t>(std::max_element(q.begin(), q.end()) - q.begin());
  out.q_peak_kPa = q[peak];
  out.axial_strain_at_peak = eps_a[peak];
  out.volumetric_strain_at_peak = eps_v[peak];

  // E50. The smoothed first row is the raw one: every stage keeps it (see the header).
  const double q0 = q.front();
  const double eps0 = eps_a.front();
  const double q_half = 0.5 * out.q_peak_kPa;
  if (!(q0 < q_half)) {
    std::ostringstream msg;
    msg << "expected q to start below half its peak (" << q_half << " kPa), got q0 = " << q0
        << " kPa";
    fail(msg.str());
  }
  std::size_t cross = 1;
  while (q[cross] < q_half) ++cross;  // terminates: q[peak] >= q_half
  const double t = (q_half - q[cross - 1]) / (q[cross] - q[cross - 1]);
  const double eps50 = eps_a[cross - 1] + t * (eps_a[cross] - eps_a[cross - 1]);
  if (!(eps50 > eps0)) {
    std::ostringstream msg;
    msg << "expected the axial strain at q_peak/2 above the first row's " << eps0 << ", got "
        << eps50;
    fail(msg.str());
  }
  out.E_MPa = (q_half - q0) / (eps50 - eps0) * kPerMega;
  if (const std::string why = e50_resolution(eps_a, q, cross, eps50, options); !why.empty())
    out.unresolved["E_MPa"] = why;

  // E0 and nu share the initial range.
  std::size_t initial_last = 0;
  const double q_initial = options.initial_range_fraction_of_peak * out.q_peak_kPa;
  while (initial_last < peak && q[initial_last] < q_initial) ++initial_last;
  initial_last = std::min(rows - 1, std::max(initial_last, options.initial_range_min_samples - 1));
  out.E0_MPa = least_squares_slope(eps_a, q, 0, initial_last) * kPerMega;
  out.nu = 0.5 * (1.0 - least_squares_slope(eps_a, eps_v, 0, initial_last));
  if (q[initial_last] > q_half)
    for (const char* p : {"E0_MPa", "nu"})
      out.unresolved[p] = "the initial range's " + std::to_string(initial_last + 1) +
                          " rows reach above q_peak/2";

  const auto ratio_peak = std::max_element(ratio.begin(), ratio.end());
  out.phi_peak_deg = std::asin((*ratio_peak - 1.0) / (*ratio_peak + 1.0)) * kRadToDeg;

  const std::size_t dilation_rows =
      std::min(options.dilation_window_min_samples,
               std::max<std::size_t>(3, rows_within(options.dilation_window_max_axial_strain, h, rows, false)));
  const DilationWindow dilation =
      steepest_dilation(eps_a, eps_v, options.dilation_window_axial_strain, dilation_rows);
  const double rate = dilation.rate;
  out.psi_deg = rate < 0.0 ? std::asin(-rate / (2.0 - rate)) * kRadToDeg : 0.0;
  out.axial_strain_of_last_feature =
      std::max({out.axial_strain_at_peak, eps_a[static_cast<std::size_t>(ratio_peak - ratio.begin())],
                eps_a[dilation.last_row]});

  const auto [lo, hi] = std::minmax_element(eps_a.begin(), eps_a.end());
  const double residual_from = *lo + 0.75 * (*hi - *lo);
  double q_sum = 0.0;
  std::size_t q_count = 0;
  for (std::size_t i = 0; i < rows; ++i) {
    if (eps_a[i] >= residual_from) {
      q_sum += q[i];
      ++q_count;
    }
  }
  out.q_residual_kPa = q_sum / static_cast<double>(q_count);  // q_count >= 1: the max row
  return out;
}

bool features_known(const dem::Curve& curve, const MacroOptions& options, double margin_strain) {
  if (curve.size() < options.min_samples || curve.axial_strain.back() < margin_strain) return false;
  MacroProperties m;
  try {
    m = extract_macro_properties(curve, options);
  } catch (const std::invalid_argument&) {
    return false;  // e.g. no E50 crossing yet
  }
  // q now: the median of the last 5 rows, so that one noisy row neither ends nor holds the test.
  std::vector<double> last(curve.q_kPa.end() - std::min<std::ptrdiff_t>(5, curve.size()), curve.q_kPa.end());
  std::nth_element(last.begin(), last.begin() + last.size() / 2, last.end());
  return curve.axial_strain.back() - m.axial_strain_of_last_feature >= margin_strain &&
         last[last.size() / 2] <= (1 - kSofteningPastAKnownPeak) * m.q_peak_kPa;
}

std::optional<std::size_t> rows_when_features_known(const dem::Curve& curve, const MacroOptions& options,
                                                    double margin_strain) {
  for (std::size_t rows = options.min_samples; rows <= curve.size(); ++rows)
    if (features_known(dem::first_rows(curve, rows), options, margin_strain)) return rows;
  return std::nullopt;
}

double macro_value(const MacroProperties& m, std::string_view key) {
  for (const MacroField& f : kMacroFields)
    if (key == f.key) return m.*f.value;
  throw std::invalid_argument("'" + std::string(key) + "' is not a macro property of a measured curve");
}

}  // namespace workflows
