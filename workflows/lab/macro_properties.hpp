#pragma once
// Macro-properties of a drained triaxial compression curve, the quantities a DEM calibration
// matches: stiffness (E50, E0), Poisson's ratio, peak friction and dilatancy angles, peak and
// residual deviator.
//
// Definitions (s = a spike-free copy of the curve, see "Smoothing" below):
//   q_peak_kPa      = max_i s.q[i];  the peak index i_p also gives axial/volumetric strain at peak.
//   E_MPa   (E50)   = (q_peak/2 - q0) / (eps50 - eps0),  eps50 = first axial strain at which s.q
//                     reaches q_peak/2, linearly interpolated between samples; q0, eps0 = first
//                     row.
//   E0_MPa          = least-squares slope of s.q against eps_a over the initial range
//                     [first row, first row with s.q >= initial_range_fraction_of_peak * q_peak].
//   nu              = (1 - d eps_v/d eps_a) / 2, the slope fitted by least squares over the same
//                     initial range (elastic, isotropic: eps_v = (1 - 2 nu) eps_a under constant
//                     sigma3).
//   phi_peak_deg    = asin((R - 1) / (R + 1)),  R = max_i sigma1/sigma3 (Mohr-Coulomb, c = 0).
//   psi_deg         = max over windows of asin(-r / (2 - r)),  r = local least-squares slope
//                     d eps_v/d eps_a (Vermeer & de Borst 1984 with eps_v = eps_a + 2 eps_r);
//                     0 when no window dilates (r >= 0 everywhere): psi is never negative.
//   q_residual_kPa  = mean of s.q over the last quarter of the axial-strain range.
//
// Smoothing (s): q, eps_v and sigma1/sigma3 each pass three stages before any of the above.
//   1. Spike removal: a row departing from the chord through its two neighbours by more than
//      max(5 noise sigmas, 2 % of the column's range) is put on that chord. A median alone
//      would not do: on the steep early branch it shifts the values after a spike by one row,
//      which moves the E50 crossing by a whole sampling step (~10 % for a 300-row DEM curve).
//   2. Centred moving median over 5 rows: removes dips and spikes up to 2 rows long (lab load
//      pauses); on locally monotonic data it returns the sample itself.
//   3. Centred local quadratic least squares over 7 rows (Savitzky-Golay on the actual, possibly
//      irregular, strains): averages noise and is exact on lines and parabolas.
// Windows shrink symmetrically at the ends, so the first row (q0, eps0) is never altered. On a
// clean curve the cost is confined to sharp features: q_peak may sit up to two rows down the
// flanks of a kinked or narrow peak.
#include <cstddef>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "dem/curve.hpp"

namespace workflows {

struct MacroOptions {
  // Initial (quasi-elastic) range for E0 and nu: from the first row up to the first row where the
  // smoothed q reaches this fraction of q_peak. 0.1: a dense sand (and a dense DEM sample)
  // yields early, so a wider range averages plastic contraction into nu and E0; the triaxial
  // test records every 1e-4 of strain over its first 1 % so this range holds enough rows.
  double initial_range_fraction_of_peak = 0.1;
  // The initial range is extended to at least this many rows, so the line fit is never
  // decided by one or two samples. (A 300-row DEM curve to 20 % strain has only ~5 rows below
  // 0.3 q_peak: E0 there is a secant-like average, below the true initial tangent.)
  std::size_t initial_range_min_samples = 3;

  // Single-sample spikes: a row departing from the chord through its two neighbours by more than
  // max(spike_threshold_sigmas * noise sigma, spike_floor_fraction * (max - min of the column))
  // is replaced by that chord; the noise sigma is 1.4826 * median |departure| of the column.
  // 0 disables the spike removal.
  double spike_threshold_sigmas = 5.0;
  double spike_floor_fraction = 0.02;

  // Centred moving-median window (odd, samples) applied after the spike removal to q, eps_v and
  // sigma1/sigma3; 1 disables it. 5 removes dips (load pauses) up to 2 samples long.
  std::size_t median_window_samples = 5;
  // Then a centred local quadratic least-squares fit over this many rows (odd; Savitzky-Golay on
  // the actual axial strains): averages noise yet keeps lines and parabolas exact. 1 disables it.
  std::size_t quadratic_window_samples = 7;
  // Both windows, and the spike test's 3 rows, are narrowed (to odd row counts, down to 1; the
  // spike test is then skipped) so that they span no more than this
  // axial strain at the curve's median row spacing: on a curve digitised at 1 % steps a 7-row
  // window would average the peak away. Dense logs (Karlsruhe 0.05 %, DEM <= 0.1 %) are not
  // narrowed.
  double smoothing_max_axial_strain = 0.01;

  // Window for the local dilation rate: each window spans at least this axial strain (fraction)
  // and at least `dilation_window_min_samples` rows, whichever is larger; windows start at every
  // row. A curve shorter than one window is fitted as a single window.
  double dilation_window_axial_strain = 0.01;
  std::size_t dilation_window_min_samples = 21;
  // The row minimum counts no more rows than span this axial strain at the median row spacing
  // (and at least 3): 21 rows of a coarse curve would be its whole dilation.
  double dilation_window_max_axial_strain = 0.03;

  // E50 is unresolved (MacroProperties::unresolved) when twice the gap between its strain by
  // linear interpolation between the rows around q_peak/2 and by a quadratic through three rows
  // exceeds this share of that strain: half the loop's 5 % measurement sd of E50.
  double e50_interpolation_tolerance = 0.025;

  // sigma3 used when the curve carries no sigma3_kPa (kPa, > 0 then); ignored otherwise.
  double confinement_kPa = 0.0;

  // Axial strain may step back by up to this fraction of its total range (logging noise) before
  // the curve counts as non-monotonic.
  double monotonic_tolerance_fraction = 0.005;

  // Fewer rows than this cannot give an initial range, a peak and a residual.
  std::size_t min_samples = 10;

  // True when every field is in range; otherwise false with the reason in *error (if given).
  bool is_valid(std::string* error) const;
};

struct MacroProperties {
  double E_MPa = 0.0;   // E50, secant modulus at half the peak deviator
  double E0_MPa = 0.0;  // initial tangent modulus
  double nu = 0.0;      // Poisson's ratio from the initial volumetric slope
  double phi_peak_deg = 0.0;
  double psi_deg = 0.0;  // maximum dilatancy angle, >= 0
  double q_peak_kPa = 0.0;
  double q_residual_kPa = 0.0;
  double axial_strain_at_peak = 0.0;       // fraction
  double volumetric_strain_at_peak = 0.0;  // fraction, contraction positive
  // The largest axial strain among the deviator's peak, the stress ratio's peak and the end of
  // the steepest dilation window: the curve to here decides E50, E0, nu, phi_peak and psi, so a
  // test may end some strain past it (TriaxialSpec::end_after_features_strain). Not a property.
  double axial_strain_of_last_feature = 0.0;
  // Properties the curve's sampling cannot resolve (name -> why), e.g. E50 of a curve whose first
  // row past the start is already above q_peak/2. Their values above are still the formula's.
  std::map<std::string, std::string> unresolved;
};

// Each scalar of MacroProperties by its key: the one list that its JSON, the loop's lookups and
// the reports name the properties by.
struct MacroField {
  const char* key;
  double MacroProperties::*value;
};
inline constexpr MacroField kMacroFields[] = {
    {"E_MPa", &MacroProperties::E_MPa},
    {"E0_MPa", &MacroProperties::E0_MPa},
    {"nu", &MacroProperties::nu},
    {"phi_peak_deg", &MacroProperties::phi_peak_deg},
    {"psi_deg", &MacroProperties::psi_deg},
    {"q_peak_kPa", &MacroProperties::q_peak_kPa},
    {"q_residual_kPa", &MacroProperties::q_residual_kPa},
    {"axial_strain_at_peak", &MacroProperties::axial_strain_at_peak},
    {"volumetric_strain_at_peak", &MacroProperties::volumetric_strain_at_peak},
};

// The value of the property named `key`; throws std::invalid_argument for a key not in
// kMacroFields.
double macro_value(const MacroProperties& m, std::string_view key);

// Throws std::invalid_argument for invalid options, for a curve with fewer than
// options.min_samples rows, mismatched column lengths, non-finite values, axial strain that runs
// backwards beyond the tolerance, no sigma3 (neither in the curve nor confinement_kPa), or a q
// whose first value is already half its peak (no E50 crossing).
MacroProperties extract_macro_properties(const dem::Curve& curve, const MacroOptions& options = {});

// A peak is known once the test has softened past it: on a plateau or a hardening curve a later
// row may still rise above it (a 400-sphere test still wandering up at 6 % strain, cut 1 % past
// its peak so far, lost 0.35 deg of phi_peak).
inline constexpr double kSofteningPastAKnownPeak = 0.05;  // of q_peak

// True when `curve` reaches `margin_strain` of axial strain past its last feature
// (MacroProperties::axial_strain_of_last_feature) and the median of its last 5 rows of q lies
// kSofteningPastAKnownPeak below the peak, so that a longer test would not move its E50, nu,
// phi_peak or psi; false while it is too short to extract them.
bool features_known(const dem::Curve& curve, const MacroOptions& options, double margin_strain);

// The rows a test of `curve` with TriaxialSpec::end_after_features_strain = `margin_strain` would
// have recorded (the first row count at which features_known holds), or nullopt when it would
// have run to the curve's end.
std::optional<std::size_t> rows_when_features_known(const dem::Curve& curve, const MacroOptions& options,
                                                    double margin_strain);

// Replaces single-sample spikes of `values` (sampled at `axial_strain`) by the chord through
// their neighbours; see MacroOptions::spike_threshold_sigmas. First and last rows are kept.
std::vector<double> remove_spikes(const std::vector<double>& values,
                                  const std::vector<double>& axial_strain, double threshold_sigmas,
                                  double floor_fraction);

// Centred local quadratic least-squares fit over `window` rows (odd), evaluated at each row;
// the window shrinks symmetrically at the ends and the first and last two rows are kept.
std::vector<double> local_quadratic_smooth(const std::vector<double>& values,
                                           const std::vector<double>& axial_strain,
                                           std::size_t window);

// Centred moving median with a window of `window` samples (odd), shrinking symmetrically at the
// ends. Exposed for tests and for callers that want the same spike-free curve.
std::vector<double> moving_median(const std::vector<double>& values, std::size_t window);

}  // namespace workflows
