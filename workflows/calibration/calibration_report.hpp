#pragma once
// What `demcal calibrate` leaves for a person to read first: DIR/report/summary.md and, when
// gnuplot is there, PNG plots beside it (curves at every confinement, surrogate parity plots
// over the DEM points, sensitivities of the global surrogates).
#include <cstddef>
#include <map>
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
  std::size_t pool_size_at_fit = 0;  // ReportData::training[0, this) existed when it was fitted
  SurrogateSet surrogates;
  InversionReport inversion;
  std::vector<double> estimate_physical;
  std::map<std::string, double> surrogate_at_estimate;
  StoredPoint verification;  // the DEM at the estimate
  double max_error_sd = 0;   // max over targets of |DEM - target| / sd (inf when it failed)
  bool verified = false;
  std::vector<std::string> notes;
};

struct ReportData {
  const CalibrationConfig* config = nullptr;
  std::vector<RoundRecord> rounds;
  std::size_t best = 0;                  // the round reported
  std::vector<StoredPoint> predictions;  // DEM at the other confinements
  SurrogateSet global;                   // round 0's surrogates over the whole box
  std::vector<StoredPoint> training;     // every ok DEM point at the calibration confinement
  std::vector<std::string> warnings;
  const nlohmann::json* document = nullptr;  // calibration.json's content
};

// Writes DIR/summary.md (always) and the plots (when `plots`); plot trouble is noted in the
// summary, never thrown.
void write_report(const std::string& dir, const ReportData& data, bool plots);

}  // namespace workflows
