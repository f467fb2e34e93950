#pragma once
// What `demcal calibrate` leaves for a person to read first: DIR/report/summary.md and, when
// gnuplot is there, PNG plots beside it (curves at every confinement, surrogate parity plots
// over the DEM points, sensitivities of the global surrogates).
#include <cstddef>
#include <map>
#include <optional>
#include <utility>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "workflows/calibration/calibration.hpp"

namespace workflows {

// One fit -> invert -> verify round of the calibration.
struct RoundRecord {
  int index = 0;
  surrogate::ParameterSpace box;  // the surrogates' and the inversion's space
  bool local_fit = false;         // fitted on the points in a box around an earlier estimate
  double half_width = 0.5;        // of the refinement box, unit coordinates of `space`
  std::size_t pool_size_at_fit = 0;  // ReportData::training[0, this) existed when it was fitted
  SurrogateSet surrogates;
  InversionReport inversion;
  std::vector<double> estimate_physical;
  std::map<std::string, double> surrogate_at_estimate;
  surrogate::ParameterSpace space;  // the design space, extended past a bound the estimate reached
  ReplicateSet replicates;           // the DEM at the estimate, one run per cloud seed
  StoredPoint verification;  // their mean (status ok when one or more ran), judged on
  std::map<std::string, double> verification_se;  // standard error of that mean, per property
  // mean - the estimate's run on the design's cloud: what the next round's inversion corrects
  // for, since the design's points all share that cloud (and, with samples of their own, its
  // preparation).
  std::map<std::string, double> cloud_bias;
  double max_error_sd = 0;   // max over targets of |mean - target| / sd (inf when all failed)
  std::string max_error_property;
  // The verdict stands above the noise: every target inside the tolerance by more than its
  // mean's 95 % interval, or one outside it by more (VerificationSettings::max_replicates).
  bool decided = true;
  bool verified = false;  // within the tolerance, and decided
  std::vector<std::string> notes;
};

// Whether a missed target can be met: the nearest the DEM came, and what moves it.
struct Attainability {
  std::string property;
  std::string status;  // "met", "missed" (within the limits, not reached), "unattainable"
  double target = 0, nearest_dem = 0, noise_sd = 0;
  std::string moved_by;  // the parameter the surrogate finds moves it most
  std::string note;      // in plain words
};

struct ReportData {
  const CalibrationConfig* config = nullptr;
  std::vector<RoundRecord> rounds;
  std::size_t best = 0;                   // the round reported
  ReplicateSet noise_replicates;          // at the design centre
  std::map<std::string, NoiseEstimate> noise;  // pooled over every replicate set
  // Pooled over the verifications' replicates only (noise_at_estimates): the standard errors of
  // their means and the verdict's margin.
  std::map<std::string, NoiseEstimate> noise_at_estimates;
  std::vector<ReplicateSet> predictions;  // DEM at the other confinements, one set each
  std::vector<Attainability> attainability;
  SurrogateSet global;                   // round 0's surrogates over the whole box
  std::vector<StoredPoint> training;     // every ok DEM point at the calibration confinement
  std::vector<std::string> warnings;
  const nlohmann::json* document = nullptr;  // calibration.json's content
};

// The plane the report draws every DEM point in, as indices into `targets` {x, y}: y is
// `worst` (RoundRecord::max_error_property, the target the verification mean misses most; the
// first target when it names none), x the other target whose DEM values follow y's most
// closely over `points` (largest |correlation|): the one it trades against, so a target out of
// reach shows as a point outside the cloud. Nullopt for fewer than two targets.
std::optional<std::pair<std::size_t, std::size_t>> target_plane_axes(
    const std::vector<surrogate::Target>& targets, const std::string& worst,
    const std::vector<StoredPoint>& points);

// Writes DIR/summary.md (always) and the plots (when `plots`); plot trouble is noted in the
// summary, never thrown.
void write_report(const std::string& dir, const ReportData& data, bool plots);

}  // namespace workflows
