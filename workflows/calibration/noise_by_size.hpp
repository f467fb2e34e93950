#pragma once
// The scatter of one DEM run between cloud seeds, against the sample size (`demcal noise`): R
// replicate runs of the calibrate config's base run (its [material], at its confinement), one
// per cloud seed, at each of several sizes. The sample size a calibration needs is the smallest
// whose one-run scatter is at most a share (default half) of every target's standard deviation:
// then one run's noise adds at most ~12 % to a target's uncertainty (sqrt(1 + 0.5^2) = 1.12).
#include <cstddef>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/calibration/calibration.hpp"

namespace workflows {

struct SizeNoise {
  std::size_t particles = 0;
  ReplicateSet replicates;
  double dem_wall_s = 0;  // summed over the replicate runs
};

// Which size is quiet enough for the targets, and why.
struct QuietSize {
  std::optional<std::size_t> measured;  // the smallest measured size that meets every target
  // When none does: the size at which the largest measured one would, if the scatter falls as
  // 1/sqrt(N) (independent grains); nullopt when a target's property was not measured.
  std::optional<std::size_t> extrapolated;
  std::string limiting_property;  // the target needing the most spheres
  std::string why;                // one sentence
  // When the means at the quiet size (or, with none, at the second largest) differ from the
  // largest size's by more than 2 standard errors and more than `share` of a target's sd: the
  // noise rule does not see a size bias, so it is said apart (else empty).
  std::string bias;
};

// A target property's mean at one size against another's (the largest measured), in target sds
// (a stiffness or strength relative to its value, as its scatter is judged), with the standard
// error of that difference in the same units; nullopt without an sd at both sizes.
struct SizeShift {
  double shift_sd = 0, se_sd = 0;
};
std::optional<SizeShift> shift_between_sizes(const SizeNoise& size, const SizeNoise& reference,
                                             const surrogate::Target& target);

// `sizes` ordered by particles. A property meets its target at a size when its sd there is at
// most `share` of the target's standard deviation; stiffnesses and strengths (E, q) relative to
// their values (the runs' mean, the target's value).
QuietSize smallest_quiet_size(const std::vector<SizeNoise>& sizes,
                              const std::vector<surrogate::Target>& targets, double share = 0.5);

struct NoiseBySizeSettings {
  std::vector<std::size_t> particles = {1000, 2000, 4000};
  std::size_t replicates = 6;
  double share = 0.5;
};

// Runs the replicates into DIR/n<N>/ (resumable sweep stores, their clouds beside them) and
// writes DIR/noise.json and DIR/noise.md; returns noise.json's document. Throws
// std::invalid_argument for fewer than 2 replicates or no size.
nlohmann::json measure_noise_by_size(const CalibrationConfig& config,
                                     const NoiseBySizeSettings& settings, const std::string& dir,
                                     const CalibrationHooks& hooks = {});

}  // namespace workflows
