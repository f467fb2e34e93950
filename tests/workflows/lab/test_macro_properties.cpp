// extract_macro_properties on analytic curves with closed-form E50, nu, peak, residual and
// dilatancy, clean, noisy and with single-sample spikes; and on bad input.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>

#include "workflows/lab/macro_properties.hpp"

namespace workflows {
namespace {

constexpr double kDeg = 180.0 / std::numbers::pi;

// Hyperbolic hardening q = eps / (a + b eps) up to the peak (Kondner 1963), a linear softening to
// a constant residual; eps_v linear contraction at slope 1 - 2 nu, a parabolic turn to a linear
// dilation at rate d, and a second turn to zero rate (critical state).
struct AnalyticTest {
  double a = 1.0 / 60000.0;          // 1/E_initial, 1/kPa
  double b = 2.1666666666666667e-3;  // 1/q_ult, 1/kPa
  double eps_peak = 0.05;
  double eps_soft_end = 0.10;  // q reaches q_residual here and stays
  double q_residual_kPa = 300.0;
  double nu = 0.25;
  double eps_contract_end = 0.01;  // linear contraction up to here
  double eps_dilate_start = 0.04;  // linear dilation from here ...
  double eps_dilate_end = 0.12;    // ... to here, then turns to zero rate by eps_critical
  double eps_critical = 0.16;
  double dilation_rate = 0.6;  // -d eps_v/d eps_a in the linear dilation
  double sigma3_kPa = 100.0;
  double eps_max = 0.2;
  int rows = 300;

  double q_peak_kPa() const { return eps_peak / (a + b * eps_peak); }
  double q(double eps) const {
    if (eps <= eps_peak) return eps / (a + b * eps);
    if (eps >= eps_soft_end) return q_residual_kPa;
    const double t = (eps - eps_peak) / (eps_soft_end - eps_peak);
    return q_peak_kPa() + t * (q_residual_kPa - q_peak_kPa());
  }
  // E50 = q50 / eps50 with eps50 = a q50 / (1 - b q50), q0 = 0 at eps0 = 0.
  double e50_kPa() const { return (1.0 - b * 0.5 * q_peak_kPa()) / a; }
  // eps_v rate piecewise linear in eps_a between the breakpoints, integrated.
  double ev_rate(double eps) const {
    const double s0 = 1.0 - 2.0 * nu;
    if (eps <= eps_contract_end) return s0;
    if (eps <= eps_dilate_start) {
      const double t = (eps - eps_contract_end) / (eps_dilate_start - eps_contract_end);
      return s0 + t * (-dilation_rate - s0);
    }
    if (eps <= eps_dilate_end) return -dilation_rate;
    if (eps <= eps_critical) {
      const double t = (eps - eps_dilate_end) / (eps_critical - eps_dilate_end);
      return -dilation_rate * (1.0 - t);
    }
    return 0.0;
  }
  double ev(double eps) const {
    // Trapezoid on a fine grid is exact for a piecewise-linear rate whose kinks fall on the grid.
    const int steps = 20000;
    const double h = eps / steps;
    double sum = 0.0;
    for (int i = 0; i < steps; ++i) sum += 0.5 * h * (ev_rate(i * h) + ev_rate((i + 1) * h));
    return sum;
  }
  double psi_deg() const { return std::asin(dilation_rate / (2.0 + dilation_rate)) * kDeg; }
  double phi_deg() const {
    const double ratio = (sigma3_kPa + q_peak_kPa()) / sigma3_kPa;
    return std::asin((ratio - 1.0) / (ratio + 1.0)) * kDeg;
  }

  dem::Curve sample() const {
    dem::Curve c;
    double ev_so_far = 0.0;
    double eps_prev = 0.0;
    for (int i = 0; i < rows; ++i) {
      const double eps = eps_max * i / (rows - 1);
      // Accumulate eps_v sample to sample (Simpson on each step) to keep this O(rows).
      if (i > 0) {
        const double mid = 0.5 * (eps_prev + eps);
        ev_so_far +=
            (eps - eps_prev) / 6.0 * (ev_rate(eps_prev) + 4.0 * ev_rate(mid) + ev_rate(eps));
      }
      eps_prev = eps;
      c.axial_strain.push_back(eps);
      c.volumetric_strain.push_back(ev_so_far);
      c.q_kPa.push_back(q(eps));
      c.sigma3_kPa.push_back(sigma3_kPa);
      c.sigma1_kPa.push_back(sigma3_kPa + q(eps));
    }
    return c;
  }
};

// Deterministic standard normal: mt19937 is specified bit for bit; Box-Muller by hand because
// std::normal_distribution is implementation-defined.
class Gaussian {
 public:
  explicit Gaussian(std::uint32_t seed) : engine_(seed) {}
  double operator()() {
    const double u1 = (static_cast<double>(engine_()) + 1.0) / 4294967296.0;
    const double u2 = static_cast<double>(engine_()) / 4294967296.0;
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  }

 private:
  std::mt19937 engine_;
};

// Relative noise on q (and sigma1 consistently), absolute noise on eps_v scaled by its range.
dem::Curve add_noise(dem::Curve c, double q_relative, double ev_fraction_of_range, std::uint32_t seed) {
  Gaussian normal(seed);
  double ev_min = c.volumetric_strain.front();
  double ev_max = ev_min;
  for (double v : c.volumetric_strain) {
    ev_min = std::min(ev_min, v);
    ev_max = std::max(ev_max, v);
  }
  const double ev_sigma = ev_fraction_of_range * (ev_max - ev_min);
  for (std::size_t i = 1; i < c.size(); ++i) {  // the first row is the reference state
    c.q_kPa[i] *= 1.0 + q_relative * normal();
    c.sigma1_kPa[i] = c.sigma3_kPa[i] + c.q_kPa[i];
    c.volumetric_strain[i] += ev_sigma * normal();
  }
  return c;
}

std::size_t nearest_row(const dem::Curve& c, double eps) {
  std::size_t best = 0;
  for (std::size_t i = 0; i < c.size(); ++i) {
    if (std::abs(c.axial_strain[i] - eps) < std::abs(c.axial_strain[best] - eps)) best = i;
  }
  return best;
}

std::string message_of(const dem::Curve& c, const MacroOptions& options = {}) {
  try {
    extract_macro_properties(c, options);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "no exception";
}

TEST(MovingMedian, RemovesASingleSpikeAndKeepsMonotonicData) {
  const std::vector<double> values = {0.0, 1.0, 2.0, 30.0, 4.0, 5.0, 6.0};
  const std::vector<double> smoothed = moving_median(values, 5);
  const std::vector<double> expected = {0.0, 1.0, 2.0, 4.0, 5.0, 5.0, 6.0};
  ASSERT_EQ(smoothed.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    EXPECT_NEAR(smoothed[i], expected[i], 1e-12) << "row " << i;
  }
  // Window 1 is the identity.
  const std::vector<double> same = moving_median(values, 1);
  for (std::size_t i = 0; i < values.size(); ++i) EXPECT_NEAR(same[i], values[i], 1e-12);
  EXPECT_THROW(moving_median(values, 4), std::invalid_argument);
}

TEST(RemoveSpikes, PutsAnIsolatedSpikeOnItsNeighboursChordAndLeavesTheRest) {
  // A gently curved y on irregular x (30 rows: the noise estimate is a median over the column,
  // so a spike must touch fewer than half its rows) with one spike of +50 at row 10.
  std::vector<double> x;
  std::vector<double> y;
  for (int i = 0; i < 30; ++i) {
    x.push_back(i + 0.3 * (i % 2));
    y.push_back(2.0 * x.back() + 0.01 * x.back() * x.back());
  }
  std::vector<double> spiky = y;
  spiky[10] += 50.0;
  const std::vector<double> cleaned = remove_spikes(spiky, x, 5.0, 0.02);
  const double chord = y[9] + (y[11] - y[9]) * (x[10] - x[9]) / (x[11] - x[9]);
  EXPECT_NEAR(cleaned[10], chord, 1e-12) << "expected the spike on the chord " << chord;
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (i != 10) {
      EXPECT_NEAR(cleaned[i], y[i], 1e-12) << "row " << i << " should be untouched";
    }
  }
  // A clean curve is left alone; threshold 0 disables the removal.
  const std::vector<double> clean = remove_spikes(y, x, 5.0, 0.02);
  for (std::size_t i = 0; i < y.size(); ++i) EXPECT_NEAR(clean[i], y[i], 1e-12);
  EXPECT_NEAR(remove_spikes(spiky, x, 0.0, 0.02)[10], spiky[10], 1e-12);
}

TEST(LocalQuadraticSmooth, IsExactOnAParabolaWithIrregularSpacing) {
  std::vector<double> x;
  std::vector<double> y;
  for (int i = 0; i < 20; ++i) {
    x.push_back(0.01 * i + 0.002 * (i % 3));
    y.push_back(3.0 - 40.0 * x.back() + 900.0 * x.back() * x.back());
  }
  const std::vector<double> s = local_quadratic_smooth(y, x, 7);
  for (std::size_t i = 0; i < y.size(); ++i) EXPECT_NEAR(s[i], y[i], 1e-10) << "row " << i;
  // On alternating +-1 noise about a line the centre of 7 rows averages most of it away.
  std::vector<double> noisy(20);
  std::vector<double> uniform(20);
  for (int i = 0; i < 20; ++i) {
    uniform[i] = i;
    noisy[i] = 5.0 * i + (i % 2 == 0 ? 1.0 : -1.0);
  }
  const std::vector<double> n = local_quadratic_smooth(noisy, uniform, 7);
  for (int i = 3; i < 17; ++i) EXPECT_NEAR(n[i], 5.0 * i, 0.34) << "row " << i;
  EXPECT_THROW(local_quadratic_smooth(y, x, 6), std::invalid_argument);
}

TEST(MacroProperties, RecoversClosedFormValuesFromACleanCurve) {
  const AnalyticTest t;
  const MacroProperties p = extract_macro_properties(t.sample());
  const double h = t.eps_max / (t.rows - 1);

  // Peak at a kink: the median can sit up to two samples down either flank (<= 2 h * 2000 kPa).
  EXPECT_NEAR(p.q_peak_kPa, t.q_peak_kPa(), 4.0 * h * 2000.0)
      << "expected q_peak " << t.q_peak_kPa() << " kPa, got " << p.q_peak_kPa;
  // E50 from the closed form at the q_peak found: only the interpolation across one sample step
  // and the quadratic smoothing of a hyperbola are left (0.1 %). Against the true peak, the
  // kink's sampling costs about as much again.
  const double e50_at_found_peak_MPa = (1.0 - t.b * 0.5 * p.q_peak_kPa) / t.a * 1e-3;
  EXPECT_NEAR(p.E_MPa / e50_at_found_peak_MPa, 1.0, 2e-3)
      << "expected E50 " << e50_at_found_peak_MPa << " MPa, got " << p.E_MPa;
  EXPECT_NEAR(p.E_MPa / (t.e50_kPa() * 1e-3), 1.0, 3e-3)
      << "expected E50 " << t.e50_kPa() * 1e-3 << " MPa, got " << p.E_MPa;
  EXPECT_NEAR(p.axial_strain_at_peak, t.eps_peak, 2.0 * h);
  EXPECT_NEAR(p.volumetric_strain_at_peak, t.ev(t.eps_peak), 2.0 * h * t.dilation_rate);
  EXPECT_NEAR(p.phi_peak_deg, t.phi_deg(), 0.1)
      << "expected phi_peak " << t.phi_deg() << " deg, got " << p.phi_peak_deg;
  // The quadratic smoothing rounds the kinks of eps_v by a hair.
  EXPECT_NEAR(p.psi_deg, t.psi_deg(), 0.01)
      << "expected psi " << t.psi_deg() << " deg, got " << p.psi_deg;
  EXPECT_NEAR(p.q_residual_kPa, t.q_residual_kPa, 1e-9);
  // eps_v is exactly linear over the initial range, so nu is exact.
  EXPECT_NEAR(p.nu, t.nu, 1e-9) << "expected nu " << t.nu << ", got " << p.nu;
  // The line fitted to a concave curve over [0, X] is steeper than its tangent at X and flatter
  // than its initial tangent 1/a; X is at most one step past q = 0.3 q_peak.
  const double eps_end = 0.3 * t.q_peak_kPa() * t.a / (1.0 - t.b * 0.3 * t.q_peak_kPa()) + h;
  const double tangent_end_kPa = t.a / ((t.a + t.b * eps_end) * (t.a + t.b * eps_end));
  EXPECT_GT(p.E0_MPa, tangent_end_kPa * 1e-3);
  EXPECT_LT(p.E0_MPa, 1e-3 / t.a);
  EXPECT_GT(p.E0_MPa, p.E_MPa) << "expected the initial modulus above E50";
}

TEST(MacroProperties, InitialModulusAndPoissonRatioAreExactOnALinearStart) {
  // q = E eps up to q = 280 kPa at eps = 0.0056, then a parabola with the same slope there and
  // zero slope at the peak (q = 400 kPa at eps = 0.0104), then linear softening to 250 kPa.
  // The smoothing windows around q_peak/2 (eps = 0.004 +- 3 rows) stay on the line.
  const double E_kPa = 50000.0;
  const double nu = 0.2;
  dem::Curve c;
  const int rows = 400;
  for (int i = 0; i < rows; ++i) {
    const double eps = 0.15 * i / (rows - 1) + (i % 3) * 1e-5;  // slightly irregular spacing
    double q = 0.0;
    if (eps <= 0.0056) {
      q = E_kPa * eps;
    } else if (eps <= 0.0104) {
      q = 400.0 - 5.2083333333333333e6 * (0.0104 - eps) * (0.0104 - eps);
    } else {
      q = 400.0 - 150.0 * std::min(1.0, (eps - 0.0104) / 0.0896);
    }
    c.axial_strain.push_back(eps);
    c.volumetric_strain.push_back((1.0 - 2.0 * nu) * std::min(eps, 0.01) -
                                  0.3 * std::max(0.0, eps - 0.01));
    c.q_kPa.push_back(q);
  }
  MacroOptions options;
  options.confinement_kPa = 100.0;  // no sigma3 in the curve: the option supplies it
  const MacroProperties p = extract_macro_properties(c, options);
  EXPECT_NEAR(p.E0_MPa, E_kPa * 1e-3, 1e-9) << "expected E0 50 MPa, got " << p.E0_MPa;
  EXPECT_NEAR(p.nu, nu, 1e-9) << "expected nu 0.2, got " << p.nu;
  // q_peak/2 ~ 200 kPa falls on the linear part, so E50 = E exactly.
  EXPECT_NEAR(p.E_MPa, E_kPa * 1e-3, 1e-9) << "expected E50 50 MPa, got " << p.E_MPa;
  // The median sits at most two steps (h = 3.8e-4) down the parabola: 5.2e6 (2 h)^2 = 3 kPa.
  EXPECT_NEAR(p.q_peak_kPa, 400.0, 3.0) << "expected q_peak 400 kPa, got " << p.q_peak_kPa;
  EXPECT_NEAR(p.axial_strain_at_peak, 0.0104, 2 * 3.8e-4);
  EXPECT_NEAR(p.phi_peak_deg, std::asin(400.0 / 600.0) * kDeg, 0.1);
  EXPECT_NEAR(p.psi_deg, std::asin(0.3 / 2.3) * kDeg, 0.02);
  EXPECT_NEAR(p.q_residual_kPa, 250.0, 1e-9);
}

TEST(MacroProperties, ConfinementOptionMatchesExplicitSigma3) {
  const AnalyticTest t;
  dem::Curve with = t.sample();
  dem::Curve without = with;
  without.sigma1_kPa.clear();
  without.sigma3_kPa.clear();
  MacroOptions options;
  options.confinement_kPa = t.sigma3_kPa;
  const MacroProperties a = extract_macro_properties(with);
  const MacroProperties b = extract_macro_properties(without, options);
  EXPECT_NEAR(a.phi_peak_deg, b.phi_peak_deg, 1e-12);
  EXPECT_NEAR(a.E_MPa, b.E_MPa, 1e-12);
}

TEST(MacroProperties, StaysWithinAFewPercentUnderNoise) {
  const AnalyticTest t;
  // 1.5 % relative noise on q; on eps_v 0.3 % of its range (2e-4, what a DEM's wall-based
  // volume typically shows), over five seeds. Over 20 seeds the worst E50 is 3.6 % off, q_peak
  // 1.3 %, psi 4 % (the maximum over windows of noisy slopes is biased up), phi 0.22 deg.
  for (std::uint32_t seed = 1; seed <= 5; ++seed) {
    const dem::Curve noisy = add_noise(t.sample(), 0.015, 0.003, seed);
    const MacroProperties p = extract_macro_properties(noisy);
    EXPECT_NEAR(p.E_MPa / (t.e50_kPa() * 1e-3), 1.0, 0.05)
        << "seed " << seed << ": expected E50 " << t.e50_kPa() * 1e-3 << " MPa, got " << p.E_MPa;
    EXPECT_NEAR(p.q_peak_kPa / t.q_peak_kPa(), 1.0, 0.03)
        << "seed " << seed << ": expected q_peak " << t.q_peak_kPa() << " kPa, got "
        << p.q_peak_kPa;
    EXPECT_NEAR(p.psi_deg / t.psi_deg(), 1.0, 0.05)
        << "seed " << seed << ": expected psi " << t.psi_deg() << " deg, got " << p.psi_deg;
    EXPECT_NEAR(p.phi_peak_deg, t.phi_deg(), 0.4)
        << "seed " << seed << ": expected phi " << t.phi_deg() << " deg, got " << p.phi_peak_deg;
    EXPECT_NEAR(p.q_residual_kPa / t.q_residual_kPa, 1.0, 0.01)
        << "seed " << seed << ": expected q_residual 300 kPa, got " << p.q_residual_kPa;
  }
}

TEST(MacroProperties, AWiderDilationWindowCopesWithNoisierVolumes) {
  // eps_v noise of 1 % of its range (7e-4): 1 % windows overestimate psi by up to 15 % (20
  // seeds); 2 % windows (30 rows here) by up to 10 %.
  const AnalyticTest t;
  MacroOptions wide;
  wide.dilation_window_axial_strain = 0.02;
  for (std::uint32_t seed = 1; seed <= 5; ++seed) {
    const MacroProperties p =
        extract_macro_properties(add_noise(t.sample(), 0.015, 0.01, seed), wide);
    EXPECT_NEAR(p.psi_deg / t.psi_deg(), 1.0, 0.10)
        << "seed " << seed << ": expected psi " << t.psi_deg() << " deg, got " << p.psi_deg;
  }
}

TEST(MacroProperties, SingleSampleSpikesDoNotDecideTheResult) {
  const AnalyticTest t;
  const dem::Curve clean = t.sample();
  const MacroProperties reference = extract_macro_properties(clean);

  // A q spike x1.5 at the peak and another at ~0.4 q_peak (just below the E50 crossing), an
  // eps_v jump of -1 % axial strain in the dilating part, and a dip (load pause) after the peak.
  dem::Curve spiky = clean;
  const std::size_t at_peak = nearest_row(spiky, t.eps_peak);
  const std::size_t below_half =
      nearest_row(spiky, 0.4 * t.q_peak_kPa() * t.a / (1.0 - t.b * 0.4 * t.q_peak_kPa()));
  const std::size_t dilating = nearest_row(spiky, 0.08);
  const std::size_t dip = nearest_row(spiky, 0.07);
  for (std::size_t row : {at_peak, below_half}) {
    spiky.q_kPa[row] *= 1.5;
    spiky.sigma1_kPa[row] = spiky.sigma3_kPa[row] + spiky.q_kPa[row];
  }
  spiky.volumetric_strain[dilating] -= 0.01;
  spiky.q_kPa[dip] *= 0.5;
  spiky.sigma1_kPa[dip] = spiky.sigma3_kPa[dip] + spiky.q_kPa[dip];

  const MacroProperties p = extract_macro_properties(spiky);
  EXPECT_NEAR(p.q_peak_kPa / reference.q_peak_kPa, 1.0, 0.01)
      << "expected q_peak " << reference.q_peak_kPa << " kPa, got " << p.q_peak_kPa;
  EXPECT_NEAR(p.E_MPa / reference.E_MPa, 1.0, 0.01)
      << "expected E50 " << reference.E_MPa << " MPa, got " << p.E_MPa;
  EXPECT_NEAR(p.psi_deg / reference.psi_deg, 1.0, 0.01)
      << "expected psi " << reference.psi_deg << " deg, got " << p.psi_deg;
  EXPECT_NEAR(p.phi_peak_deg, reference.phi_peak_deg, 0.1);
  EXPECT_NEAR(p.axial_strain_at_peak, reference.axial_strain_at_peak, 0.002);

  // Without any smoothing the same spikes take over: the filters are doing the work.
  MacroOptions raw;
  raw.spike_threshold_sigmas = 0.0;
  raw.median_window_samples = 1;
  raw.quadratic_window_samples = 1;
  const MacroProperties unfiltered = extract_macro_properties(spiky, raw);
  EXPECT_GT(unfiltered.q_peak_kPa, 1.4 * reference.q_peak_kPa)
      << "expected the raw spike to decide q_peak, got " << unfiltered.q_peak_kPa;
  EXPECT_GT(unfiltered.psi_deg, 1.15 * reference.psi_deg)
      << "expected the raw eps_v jump to decide psi, got " << unfiltered.psi_deg;
}

TEST(MacroProperties, ContractiveSampleHasZeroDilatancy) {
  AnalyticTest t;
  t.dilation_rate = 0.0;
  t.nu = 0.2;
  // Contraction, then the rate turns to zero (dilation_rate = 0) and stays there.
  const MacroProperties p = extract_macro_properties(t.sample());
  // The smoothing may round the turn to zero rate into a hair of dilation, never more.
  EXPECT_NEAR(p.psi_deg, 0.0, 0.01) << "expected psi 0 for a contracting sample, got " << p.psi_deg;
  EXPECT_NEAR(p.nu, 0.2, 1e-9);
}

// The rows of `c` up to axial strain `eps`.
dem::Curve prefix_to(const dem::Curve& c, double eps) {
  std::size_t rows = 0;
  while (rows < c.size() && c.axial_strain[rows] <= eps) ++rows;
  return dem::first_rows(c, rows);
}

// A curve's features are known `margin` past the last of them, and not before; the curve cut
// there gives the whole curve's E50, nu, phi_peak and psi.
void expect_known_from(const AnalyticTest& t, double last_feature, double margin) {
  const dem::Curve full = t.sample();
  const MacroProperties whole = extract_macro_properties(full);
  const double h = t.eps_max / (t.rows - 1);
  EXPECT_NEAR(whole.axial_strain_of_last_feature, last_feature, 0.01);
  const double known_at = whole.axial_strain_of_last_feature + margin;
  EXPECT_FALSE(features_known(prefix_to(full, known_at - 1.5 * h), {}, margin));
  const dem::Curve cut = prefix_to(full, known_at + 1.5 * h);
  ASSERT_TRUE(features_known(cut, {}, margin)) << "known at " << known_at;
  const MacroProperties p = extract_macro_properties(cut);
  EXPECT_NEAR(p.E_MPa / whole.E_MPa, 1.0, 1e-3);
  EXPECT_NEAR(p.nu, whole.nu, 1e-4);
  EXPECT_NEAR(p.phi_peak_deg, whole.phi_peak_deg, 0.01);
  EXPECT_NEAR(p.psi_deg, whole.psi_deg, 0.01);
}

TEST(FeaturesKnown, APeakAfterTheSteepestDilationIsTheLastFeature) {
  AnalyticTest t;  // dilation steepest at 4 % (its window ends within 1 % past), peak at 5 %
  t.eps_dilate_end = t.eps_dilate_start;
  expect_known_from(t, t.eps_peak, 0.02);
}

TEST(FeaturesKnown, DilationSteepestAfterThePeakIsTheLastFeature) {
  AnalyticTest t;  // peak at 3 %, dilation steepest at 6 %: its window ends about 0.7 % later
  t.eps_peak = 0.03;
  t.eps_soft_end = 0.08;
  t.eps_dilate_start = t.eps_dilate_end = 0.06;
  t.eps_critical = 0.12;
  expect_known_from(t, 0.065, 0.02);
}

TEST(FeaturesKnown, AHardeningCurveIsNeverKnown) {
  AnalyticTest t;  // q still rising at the last row
  t.eps_peak = t.eps_max;
  t.eps_soft_end = 2 * t.eps_max;
  const dem::Curve c = t.sample();
  EXPECT_NEAR(extract_macro_properties(c).axial_strain_of_last_feature, t.eps_max, 1e-12);
  EXPECT_FALSE(features_known(c, {}, 0.01));
  EXPECT_FALSE(features_known(prefix_to(c, 0.005), {}, 0.001)) << "too few rows to extract";
}

TEST(MacroProperties, SmallBackwardStepsInAxialStrainAreNoise) {
  const AnalyticTest t;
  const MacroProperties reference = extract_macro_properties(t.sample());
  dem::Curve c = t.sample();
  c.axial_strain[100] = c.axial_strain[99] - 1e-4;  // steps back by 1e-4 (0.05 % of the range)
  const MacroProperties p = extract_macro_properties(c);
  EXPECT_NEAR(p.E_MPa / reference.E_MPa, 1.0, 1e-9);
  EXPECT_NEAR(p.q_peak_kPa / reference.q_peak_kPa, 1.0, 1e-9);
}

TEST(MacroProperties, RejectsBadInputWithAClearMessage) {
  const AnalyticTest t;
  const dem::Curve good = t.sample();

  dem::Curve short_curve = good;
  for (auto* column : {&short_curve.axial_strain, &short_curve.volumetric_strain,
                       &short_curve.q_kPa, &short_curve.sigma1_kPa, &short_curve.sigma3_kPa}) {
    column->resize(5);
  }
  EXPECT_NE(message_of(short_curve).find("expected at least 10 rows, got 5"), std::string::npos)
      << message_of(short_curve);

  dem::Curve nan_q = good;
  nan_q.q_kPa[42] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(message_of(nan_q).find("finite q_kPa"), std::string::npos) << message_of(nan_q);
  EXPECT_NE(message_of(nan_q).find("row 42"), std::string::npos) << message_of(nan_q);

  dem::Curve inf_ev = good;
  inf_ev.volumetric_strain[7] = std::numeric_limits<double>::infinity();
  EXPECT_NE(message_of(inf_ev).find("finite volumetric_strain"), std::string::npos);

  dem::Curve backwards = good;
  backwards.axial_strain[150] = 0.05;  // a 5 % step back in a 20 % range
  EXPECT_NE(message_of(backwards).find("non-decreasing"), std::string::npos)
      << message_of(backwards);
  EXPECT_NE(message_of(backwards).find("row 150"), std::string::npos);

  dem::Curve ragged = good;
  ragged.q_kPa.pop_back();
  EXPECT_NE(message_of(ragged).find("q_kPa to have 300 rows"), std::string::npos)
      << message_of(ragged);

  dem::Curve no_sigma3 = good;
  no_sigma3.sigma1_kPa.clear();
  no_sigma3.sigma3_kPa.clear();
  EXPECT_NE(message_of(no_sigma3).find("confinement_kPa"), std::string::npos)
      << message_of(no_sigma3);

  dem::Curve flat = good;
  for (double& q : flat.q_kPa) q = 50.0;
  EXPECT_NE(message_of(flat).find("half its peak"), std::string::npos) << message_of(flat);

  MacroOptions even;
  even.median_window_samples = 4;
  EXPECT_NE(message_of(good, even).find("median_window_samples"), std::string::npos);
  std::string error;
  EXPECT_FALSE(even.is_valid(&error));
  EXPECT_TRUE(MacroOptions{}.is_valid(&error));
}

}  // namespace
}  // namespace workflows
