#pragma once
// Measured triaxial curves: file readers (Karlsruhe fine sand .dat, plain CSV), the manifest that
// lists a series of tests and their roles, and the error metrics between a simulated and a
// measured curve.
//
// Formats
//   kfs: the Karlsruhe fine sand database (Wichtmann & Triantafyllidis 2016, Acta Geotech. 11,
//        739-761): a header line naming the columns, an optional units line ("[%] ... [-]"),
//        blank lines, then tab- (or space-) separated rows, LF or CRLF line ends. The columns
//        are placed by name, in any order, case-insensitive: eps1 [%], epsv [%] (compression +),
//        eps3 [%], epsq [%], the void ratio e [-] ("Void ratio" or "Porenzahl"; the header says
//        [%]), q [kPa], p' [kPa] ("p"), eta = q/p' [-] ("eta" or "eta = q/p"); the header may
//        start with "**". eps1, epsv, q and p are required, the others optional; a name it cannot
//        place, a column named twice or a missing required one is an error naming the line.
//        Read as axial_strain = eps1/100, volumetric_strain = epsv/100, sigma3 = p' - q/3,
//        sigma1 = sigma3 + q.
//   csv: a header line naming at least axial_strain, volumetric_strain and q_kPa in any order,
//        optionally sigma1_kPa, sigma3_kPa and void_ratio; other columns are ignored. Strains as
//        fractions, compression and contraction positive. Lines starting with '#' and blank lines
//        are skipped.
// Both readers keep every row as recorded (short load-pause dips in q are data) and throw
// std::runtime_error naming the file, the line number and what was expected for a malformed
// file.
#include <cstddef>
#include <filesystem>
#include <functional>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "dem/curve.hpp"

namespace workflows {

enum class DataFormat { kInfer, kKfs, kCsv };

// "kfs" | "csv" (and "infer"); throws std::invalid_argument otherwise.
DataFormat parse_data_format(std::string_view name);
std::string_view to_string(DataFormat format);

struct MeasuredCurve {
  dem::Curve curve;
  std::optional<double> initial_void_ratio;  // first row's e (kfs; csv with void_ratio)
  std::optional<double> initial_sigma3_kPa;  // first row's sigma3, when the file gives it
};

// kfs when the first non-blank line is a Karlsruhe header (starts with "eps1", after an optional
// "**", or names its columns in another order); csv for a ".csv" extension or a comma-separated
// header naming the required columns. Throws std::runtime_error when the file cannot be opened
// or matches neither.
DataFormat infer_data_format(const std::filesystem::path& file);

MeasuredCurve read_kfs(const std::filesystem::path& file);
MeasuredCurve read_csv_curve(const std::filesystem::path& file);
// Dispatches on `format`, inferring it first when kInfer.
MeasuredCurve read_measured_curve(const std::filesystem::path& file,
                                  DataFormat format = DataFormat::kInfer);

// ---------------------------------------------------------------------------------------------
// Manifest (TOML):
//   name = "kfs-very-dense"
//   e_min = 0.677               # optional, with e_max: the sand's limiting void ratios
//   e_max = 1.054               #   (0 < e_min < e_max; they place initial_void_ratio)
//   [[test]]
//   file = "TMD22.dat"          # relative to the manifest's folder, or absolute
//   format = "kfs"              # optional: "kfs" | "csv", inferred when absent
//   confinement_kPa = 100       # > 0
//   role = "calibrate"          # calibrate | diagnose | predict
//   initial_void_ratio = 0.735  # optional, > 0
//   [repeatability]             # optional: one test's sd for a repeat on the same sand
//   E_relative = 0.05           #   (Repeatability below: keys, defaults and ranges)
// Unknown keys, missing keys, a bad role or format and a non-positive confinement throw
// std::runtime_error naming the manifest, the test index (0-based, in file order) and the key.

enum class TestRole { kCalibrate, kDiagnose, kPredict };
std::string_view to_string(TestRole role);

struct MeasuredTest {
  std::string file;                        // as written in the manifest
  std::filesystem::path path;              // resolved against the manifest's folder
  DataFormat format = DataFormat::kInfer;  // as resolved (never kInfer once loaded)
  double confinement_kPa = 0.0;
  TestRole role = TestRole::kCalibrate;
  // The manifest's value when given, else the file's first row (kfs), else empty.
  std::optional<double> initial_void_ratio;
  std::optional<double> initial_sigma3_kPa;  // from the file, when it gives stresses
  dem::Curve curve;
};

// The lab's repeatability: the sd of a macro property between repeat tests on the same sand, the
// unit the loop measures its residuals and costs in. Defaults: what one drained test on a
// reconstituted sand allows (E50 and strengths about 5 %, the angles about 1 degree).
// Manifest keys [repeatability]: E_relative, q_peak_relative, q_residual_relative (fractions of
// the measured value, in (0, 1]); nu (in (0, 0.5]); phi_peak_deg, psi_deg (in (0, 20]).
struct Repeatability {
  double E_relative = 0.05;
  double q_peak_relative = 0.05;
  double q_residual_relative = 0.05;
  double nu = 0.03;
  double phi_peak_deg = 0.75;
  double psi_deg = 1.5;
  // The sd of `property` (a MacroProperties key) at the measured `value`, in its own unit;
  // throws std::invalid_argument for a property without a repeatability.
  double sd(const std::string& property, double value) const;
};

// Each property the repeatability covers: the MacroProperties key, the manifest key and its
// upper bound, and whether the sd (and the loop's error of the property) is a fraction of the
// measured value (a stiffness, a strength) or in the property's own unit (a ratio, an angle).
struct RepeatabilityKey {
  const char* property;
  const char* key;
  bool relative;
  double max;
  double Repeatability::*sd;
};
inline constexpr RepeatabilityKey kRepeatabilityKeys[] = {
    {"E_MPa", "E_relative", true, 1, &Repeatability::E_relative},
    {"nu", "nu", false, 0.5, &Repeatability::nu},
    {"phi_peak_deg", "phi_peak_deg", false, 20, &Repeatability::phi_peak_deg},
    {"psi_deg", "psi_deg", false, 20, &Repeatability::psi_deg},
    {"q_peak_kPa", "q_peak_relative", true, 1, &Repeatability::q_peak_relative},
    {"q_residual_kPa", "q_residual_relative", true, 1, &Repeatability::q_residual_relative},
};

struct MeasuredSet {
  std::string name;
  std::optional<double> e_min, e_max;  // the sand's limiting void ratios, both or neither
  Repeatability repeatability;
  std::vector<MeasuredTest> tests;

  // The position in `tests` of a test of this set (tests are referred to by pointer). The
  // pointers are compared by std::less: `<` on pointers into different arrays is unspecified.
  std::size_t index_of(const MeasuredTest* test) const {
    const std::less<const MeasuredTest*> before;
    if (before(test, tests.data()) || !before(test, tests.data() + tests.size()))
      throw std::logic_error(name + ": a test not of the measured set");
    return std::size_t(test - tests.data());
  }
};

// Parses the manifest and loads every test's curve.
MeasuredSet read_manifest(const std::filesystem::path& manifest);

// ---------------------------------------------------------------------------------------------
// Error metrics. Both curves are resampled by linear interpolation on `grid_points` equally
// spaced axial strains spanning the overlap of their axial-strain ranges; then
//   nrmse_q  = RMS(q_sim - q_meas) / max(q_meas)
//   nrmse_ev = RMS(ev_sim - ev_meas) / (max(ev_meas) - min(ev_meas))
// with max/min taken over the resampled measured values. Samples whose axial strain does not
// exceed every earlier one are skipped for the interpolation (logging noise), so the
// interpolant is single-valued.

struct ComparisonOptions {
  std::size_t grid_points = 200;  // >= 2
};

struct ResampledPair {
  std::vector<double> axial_strain;  // the common grid
  dem::Curve simulated;                   // axial_strain, volumetric_strain, q_kPa on the grid
  dem::Curve measured;
};

struct CurveErrors {
  double nrmse_q = 0.0;
  double nrmse_ev = 0.0;
  double axial_strain_from = 0.0;  // the overlap used
  double axial_strain_to = 0.0;
};

// Throws std::invalid_argument for curves with fewer than 2 rows, mismatched columns, a zero
// overlap, or grid_points < 2.
ResampledPair resample_on_common_grid(const dem::Curve& simulated, const dem::Curve& measured,
                                      const ComparisonOptions& options = {});
// Also throws std::invalid_argument when max(q_meas) <= 0 or the measured eps_v is constant.
CurveErrors compare_curves(const dem::Curve& simulated, const dem::Curve& measured,
                           const ComparisonOptions& options = {});

}  // namespace workflows
