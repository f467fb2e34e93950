#pragma once
// The numerical triaxial test of the paper: a random cloud compacted isotropically by six
// frictionless servo walls to the confinement, brought to equilibrium at the test friction, then
// sheared at constant axial strain rate with the lateral walls holding sigma3.
#include <csignal>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

#include "dem/curve.hpp"
#include "dem/simulation.hpp"
#include "workflows/io/config.hpp"
#include "workflows/io/progress.hpp"
#include "workflows/lab/macro_properties.hpp"

namespace workflows {

// Strain rate of the shear from the inertial number I = rate * d_mean * sqrt(rho / p).
double strain_rate_per_s(const RunConfig& config);

// The core of a sample: its box without kCoreMarginRadii mean radii along every wall
// (dem::core_porosity), which leaves out the walls' looser first layers. A smaller box holds
// more of them: prepared uniformly at the Labenne estimate to a core porosity of 0.40, the box's
// is 0.429 at 6000 spheres and 0.418 at 24 000, and the response agrees within about half a
// target sd (data/labenne/noise-at-estimate-by-size-uniform/).
inline constexpr double kCoreMarginRadii = 4;
inline constexpr double kDepthShellRadii = 2;

struct PreparationReport {
  double porosity = 0;
  double core_porosity = 0;       // kCoreMarginRadii from the walls
  // Shells kDepthShellRadii mean radii thick, from the walls inwards (dem::porosity_by_depth).
  std::vector<double> porosity_by_depth;
  double coordination = 0;
  bool loaded = false;            // from [sample] load_from: the rest is of the loaded state
  double preparation_mu_deg = 0;  // the friction the sample was finally compacted with
  int compactions = 1;            // more than one when a target porosity was searched
  std::int64_t steps = 0;         // of the compaction kept
  double wall_s = 0;              // all compactions
};

// The porosity that [sample] target_porosity is measured by: the core's or the box's.
inline double target_region_porosity(const PreparationReport& report, const SampleSpec& sample) {
  return sample.porosity_region == "core" ? report.core_porosity : report.porosity;
}

// The porosity of `sim` that [sample] target_porosity is measured by (porosity_region).
double region_porosity(const dem::Simulation& sim, const RunConfig& config);

// A step that stopped the shear (dem::InstabilityError: an overlap past engine.max_overlap_ratio,
// an unstable step), with the curve recorded up to there. Whatever catches InstabilityError or
// std::exception sees a failed run; the loop's predict error uses the curve to compare every
// model over the strain range all of them reached (workflows/loop/evaluation.hpp).
struct ShearStopped : dem::InstabilityError {
  ShearStopped(const std::string& why, dem::Curve so_far)
      : dem::InstabilityError(why), curve(std::move(so_far)) {}
  dem::Curve curve;
};

// A stop asked for by a signal. `state_saved`: the shear checkpointed before it threw, so the
// run resumes; a stop during the preparation has nothing to resume from.
struct Interrupted : std::runtime_error {
  using std::runtime_error::runtime_error;
  bool state_saved = true;
};

// A cloud compacted to the confinement at the preparation friction (not yet at the test
// friction). With [sample] target_porosity > 0 the preparation friction is searched instead
// (find_preparation_friction, each try a fresh compaction of the same cloud, starting from
// [sample] preparation_mu_guess_deg when it is > 0, the porosity measured in the box or its core
// as [sample] porosity_region says) and preparation_mu_deg is not used. Throws if equilibrium is
// not reached, or if the target lies
// outside what the search range reaches (naming both ends). `stop_requested` (may be null) is
// polled every 200 steps of a compaction: when it turns true, throws Interrupted (nothing saved).
dem::Simulation prepare_sample(const RunConfig& config, PreparationReport& report,
                               bool quiet = false,
                               const volatile std::sig_atomic_t* stop_requested = nullptr);

// The preparation friction that gives a target porosity. `porosity_at(mu_deg)` grows with the
// friction (a rougher compaction jams looser), up to noise. Regula falsi with the Illinois
// correction on a bracket: stops once within `tolerance`, after `max_evaluations`, or at once
// when the target is outside [porosity_at(0), porosity_at(mu_max_deg)]. Returns the closest
// friction evaluated. Without a guess (guess_deg 0) the bracket is [0, mu_max_deg]. With one,
// the first try is the guess, the second a step aimed at the target with the slope
// kTypicalPorosityPerPreparationDeg, then secant steps past it until two tries bracket it; an
// end of the range only when those do not: the frictionless compaction is the slowest to
// settle (59-74 s of a 6000-sphere search's 130-165 s at the Labenne estimate), and a guess
// from a sibling run usually lands within the tolerance at once.
struct FrictionForPorosity {
  double mu_deg = 0;
  double porosity = 0;
  int evaluations = 0;
  bool reached = false;           // |porosity - target| <= tolerance
  double densest_porosity = 0;    // at mu = 0 (0 when not evaluated)
  double loosest_porosity = 0;    // at mu_max_deg (0 when not evaluated)
};
FrictionForPorosity find_preparation_friction(double target_porosity, double tolerance,
                                              double mu_max_deg,
                                              const std::function<double(double mu_deg)>& porosity_at,
                                              int max_evaluations = 10, double guess_deg = 0);
// d porosity / d preparation friction near a dense packing, to size the step from a guess:
// 0.0047-0.0085 per degree between 0 and 2 deg at the Labenne estimate (6000 spheres, seeds
// 1, 2 and 4); aimed with the middle value, a first miss of up to 0.006 lands within 0.002.
inline constexpr double kTypicalPorosityPerPreparationDeg = 0.0065;

// Runs the servo (all walls at the confinement, or lateral only) until the unbalanced-force
// ratio is below `unbalanced` and every servo stress is within 1 % of its target.
std::int64_t equilibrate(dem::Simulation& sim, const RunConfig& config, std::int64_t max_steps);

// Raises the servo walls' target from the mean stress the walls carry now to `target_Pa`, over
// kServoRampStepsPerDoubling steps per doubling (geometric in stress, smoothstep in time), when
// the target is at least kServoRampAbove times that stress; returns the steps run (0 if none).
// A target that jumps far above the walls' stress makes the servo drive the walls into the
// packing at their speed cap at once: from 200 to 1000 kPa at 1000 spheres the walls ran at
// 3.9 m/s, grains reached 3 m/s and the stress overshot by 4.5 % before it settled.
// prepare_sample ramps after a capped compaction. run_triaxial's re-equilibration still jumps:
// ramping it changes the DEM twins the loop's tests are built on (workflows/loop/README.md).
inline constexpr double kServoRampAbove = 1.5;
inline constexpr double kServoRampStepsPerDoubling = 1000;
std::int64_t ramp_servo_targets(dem::Simulation& sim, double target_Pa);

// prepare_sample compacts a cloud at no more than this fraction of K^n, with that stress's wall
// speed cap, then ramps it to the confinement. The walls close in at their cap (20 times the
// test's strain rate times the box, so it grows with sqrt(stress)) and hit the grains at it: at
// K^n = 9.6e8 Pa and 1000 spheres a compaction straight at 1000 kPa (1.04e-3 K^n) stopped at the
// overlap bound 0.1 at step 398; 400 and 600 kPa went through, 100 kPa stays below 0.03.
inline constexpr double kMaxCompactionStressPerKn = 4e-4;

// Called at every recorded row of the shear; `final` on the last one.
using ShearObserver =
    std::function<void(const dem::Simulation&, const dem::Curve&, bool final)>;

// Everything the shear needs besides the engine state to continue after a restart.
struct ShearProgress {
  double initial_height_m = 0;
  double initial_volume_m3 = 0;
  double next_record_strain = 0;
  std::int64_t steps_at_start = 0;
  double time_at_start_s = 0;  // the engine's clock as the shear began (the platens' ramp)
  double max_sigma3_deviation = 0;
  double porosity_before_shear = 0;
  double coordination_before_shear = 0;
  dem::Curve curve;
};

struct ShearHooks {
  ShearObserver observer;
  // Called every `checkpoint_every_strain` of axial strain (0 = never) and when stopped.
  std::function<void(const dem::Simulation&, const ShearProgress&)> checkpoint;
  double checkpoint_every_strain = 0;
  // Polled every step; when it turns true the shear checkpoints and throws Interrupted.
  const volatile std::sig_atomic_t* stop_requested = nullptr;
  // run_triaxial: called with the sample it prepared (not with a loaded one), before the
  // confinement and the shear touch it; what ensure_shared_sample would save.
  std::function<void(const dem::Simulation&)> prepared;
};

// Runs `job`: nullopt when it ran, else the message of what it threw. An interrupt is not a
// failed run and passes through, so a stop is never recorded as a verdict.
inline std::optional<std::string> failure_of(const std::function<void()>& job) {
  try {
    job();
  } catch (const Interrupted&) {
    throw;
  } catch (const std::exception& e) {
    return std::string(e.what());
  }
  return std::nullopt;
}

struct TriaxialResult {
  dem::Curve curve;
  MacroProperties macro;
  PreparationReport preparation;
  double porosity_before_shear = 0;
  double coordination_before_shear = 0;
  double max_sigma3_deviation = 0;    // largest |sigma_lateral / sigma3 - 1| over recorded rows
  double strain_rate_per_s = 0;
  double time_step_s = 0;             // at the start of shear
  double mean_time_step_s = 0;        // over the shear (the adaptive step varies)
  std::int64_t steps = 0;             // preparation + shear
  std::int64_t shear_steps = 0;
  double wall_s = 0;
  double shear_wall_s = 0;
  double particle_steps_per_s = 0;    // over the whole run
  bool ended_once_features_known = false;  // triaxial.end_after_features_strain ended it
};

// Shears a prepared, equilibrated sample (or continues `resume`). `sim` is left in its final
// state.
TriaxialResult shear(dem::Simulation& sim, const RunConfig& config, const ShearHooks& hooks,
                     bool quiet = false, const ShearProgress* resume = nullptr);

// Prepare (or load), set the test friction, equilibrate, shear.
struct TriaxialRun {
  std::unique_ptr<dem::Simulation> sim;
  TriaxialResult result;
};
TriaxialRun run_triaxial(const RunConfig& config, const ShearHooks& hooks = {},
                         bool quiet = false);

}  // namespace workflows
