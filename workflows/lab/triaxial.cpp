#include "workflows/lab/triaxial.hpp"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <numbers>
#include <sstream>

#include "dem/packing.hpp"
#include "workflows/io/state_io.hpp"

namespace workflows {
namespace {

constexpr int kLateral[2] = {0, 1};  // x and y walls hold sigma3; z is the axial direction
constexpr int kAxial = 2;
constexpr double kStressTolerance = 0.01;  // servo stresses within 1 % count as reached
constexpr double kQuasiStaticUnbalanced = 0.05;  // below it, the shear is near equilibrium

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void set_servo(dem::Simulation& sim, int axis, double stress_Pa) {
  for (int side = 0; side < 2; ++side) {
    dem::Wall& w = sim.walls().walls[dem::WallBox::index(axis, side)];
    w.control = dem::WallControl::servo;
    w.target_stress_Pa = stress_Pa;
    w.velocity_m_s = 0;
    w.servo_integral_m_s = 0;
  }
}

double servo_error(const dem::Simulation& sim) {
  double worst = 0;
  for (const dem::Wall& w : sim.walls().walls) {
    if (w.control != dem::WallControl::servo) continue;
    const double stress = w.normal_force_N / sim.walls().area_m2(w.axis);
    worst = std::max(worst, std::abs(stress / w.target_stress_Pa - 1));
  }
  return worst;
}

// Servo speed cap: the walls may move at most at this strain rate times the box size.
void set_servo_speed(dem::Simulation& sim, double strain_rate) {
  sim.walls().servo.max_speed_m_s = strain_rate * sim.walls().length_m(0);
}

// Fraction of the full platen speed at time t of a smooth start lasting ramp_s (smoothstep:
// no jump in speed or acceleration at either end; covers half the strain of full speed).
double platen_ramp(double t_s, double ramp_s) {
  if (t_s >= ramp_s) return 1;
  const double s = t_s / ramp_s;
  return s * s * (3 - 2 * s);
}

// Mean normal stress the six walls carry now [Pa].
double mean_wall_stress_Pa(const dem::Simulation& sim) {
  return (sim.walls().stress_Pa(0) + sim.walls().stress_Pa(1) + sim.walls().stress_Pa(2)) / 3;
}

// What the sample carried when the shear stopped: a static overlap (the load on a contact too
// soft for it) shows as a low unbalanced-force ratio, a shock as a high one. Static, the linear
// law's force-weighted mean overlap is about 8 sigma1/K^n and the largest 3-4.5 times that
// (tests/workflows/lab/test_overlap_bound.cpp), so the bound 0.1 is met near sigma1 = 3e-3 K^n.
std::string load_at_failure(const dem::Simulation& sim, double eps_a) {
  const double sigma1_Pa = sim.walls().stress_Pa(kAxial);
  const double kn_Pa = sim.law().material().kn_Pa, unbalanced = dem::unbalanced_force_ratio(sim);
  char text[480];
  int n = std::snprintf(text, sizeof text,
                        "during the shear at axial strain %.4f: sigma1 %.4g kPa = %.3g K^n, "
                        "force-weighted mean overlap %.3g of the radius, unbalanced-force ratio %.3g",
                        eps_a, sigma1_Pa / 1e3, sigma1_Pa / kn_Pa, dem::loaded_overlap_ratio(sim),
                        unbalanced);
  if (unbalanced < kQuasiStaticUnbalanced && n > 0 && n < int(sizeof text))
    std::snprintf(text + n, sizeof text - n,
                  " (quasi-static: the linear law's overlap under this load, not a shock; "
                  "K^n/sigma1 = %.0f, and the overlap scales as sigma1/K^n)",
                  kn_Pa / sigma1_Pa);
  return text;
}

}  // namespace

std::int64_t ramp_servo_targets(dem::Simulation& sim, double target_Pa) {
  const double from_Pa = mean_wall_stress_Pa(sim);
  if (!(from_Pa > 0) || target_Pa < kServoRampAbove * from_Pa) return 0;
  const double ratio = target_Pa / from_Pa;
  const auto steps = std::int64_t(std::ceil(kServoRampStepsPerDoubling * std::log2(ratio)));
  for (std::int64_t k = 1; k <= steps; ++k) {
    // Geometric in stress (each step the same fraction), with a smooth start and end.
    const double s = double(k) / double(steps);
    const double stress_Pa = from_Pa * std::pow(ratio, s * s * (3 - 2 * s));
    for (dem::Wall& w : sim.walls().walls)
      if (w.control == dem::WallControl::servo) w.target_stress_Pa = stress_Pa;
    sim.step();
  }
  for (dem::Wall& w : sim.walls().walls)
    if (w.control == dem::WallControl::servo) w.target_stress_Pa = target_Pa;
  return steps;
}

double strain_rate_per_s(const RunConfig& c) {
  const double p_Pa = c.triaxial.confinement_kPa * 1e3;
  return c.triaxial.inertial_number * std::sqrt(p_Pa / c.material.density_kg_m3) /
         (2 * c.sample.mean_radius_m);
}

std::int64_t equilibrate(dem::Simulation& sim, const RunConfig& config, std::int64_t max_steps) {
  constexpr std::int64_t kChunk = 200;
  std::int64_t done = 0;
  while (done < max_steps) {
    sim.run(kChunk);
    done += kChunk;
    if (servo_error(sim) < kStressTolerance &&
        dem::unbalanced_force_ratio(sim) < config.sample.equilibrium_unbalanced)
      return done;
  }
  std::ostringstream s;
  s << "no equilibrium after " << max_steps << " steps: unbalanced-force ratio "
    << dem::unbalanced_force_ratio(sim) << " (threshold [sample] equilibrium_unbalanced = "
    << config.sample.equilibrium_unbalanced << "), servo stress error " << servo_error(sim);
  throw std::runtime_error(s.str());
}

namespace {

// Compaction steps between renumberings of a large cloud (Simulation::sort_spatially_if_large).
constexpr std::int64_t kSortEverySteps = 10'000;

// The servo walls' speed cap while compacting, as a strain rate over the test's: the sample is
// re-equilibrated afterwards, so the rate only has to keep the compaction from ringing.
constexpr double kCompactionRatePerTestRate = 20;

// Moves every sphere's centre and every wall towards the box's centre by the factor `scale`.
void scale_about_centre(dem::Simulation& sim, double scale) {
  dem::WallBox& box = sim.walls();
  dem::Vec3 centre;
  for (int k = 0; k < 3; ++k) centre[k] = 0.5 * (box.low(k).position_m + box.high(k).position_m);
  for (dem::Vec3& x : sim.particles().position) x = centre + scale * (x - centre);
  for (dem::Wall& w : box.walls) w.position_m = centre[w.axis] + scale * (w.position_m - centre[w.axis]);
}

// [sample] compaction = "uniform": the walls (fixed) and every centre close in on the box's
// centre together, a step at a time, at `strain_rate_per_s` times the walls' miss of
// `stress_Pa` (a servo on the whole cloud, which backs off as it overshoots), until the miss is
// within kStressTolerance and the unbalanced-force ratio below `unbalanced`. The cloud jams
// everywhere at once. Walls closing in alone compact it from the outside in, and a rough cloud
// arches: at the Labenne estimate, 24 000 spheres so prepared held a centre at porosity 0.71
// under a shell at 0.38 (data/labenne/README.md). The step's own check of how far the spheres
// moved since the last list build sees the shift, as it sees the walls'. Counts the steps in
// `steps`.
void close_in_uniformly(dem::Simulation& sim, double strain_rate_per_s, double stress_Pa,
                        double unbalanced, std::int64_t max_steps, std::int64_t& steps,
                        const std::function<void()>& every_200_steps) {
  while (steps < max_steps) {
    const double miss = 1 - mean_wall_stress_Pa(sim) / stress_Pa;
    scale_about_centre(sim, 1 - std::clamp(miss, -1.0, 1.0) * strain_rate_per_s * sim.time_step_s());
    sim.step();
    if (++steps % 200 != 0) continue;
    every_200_steps();
    if (std::abs(miss) < kStressTolerance && dem::unbalanced_force_ratio(sim) < unbalanced) return;
  }
}

// The cloud of `config` compacted at the preparation friction `mu_deg`; `steps` gets the count.
// Throws Interrupted (state_saved false) once `*stop_requested` turns true.
dem::Simulation compact(const RunConfig& config, double mu_deg, bool quiet, std::int64_t& steps,
                        const volatile std::sig_atomic_t* stop_requested) {
  dem::CloudSpec cloud;
  cloud.particles = config.sample.particles;
  cloud.mean_radius_m = config.sample.mean_radius_m;
  cloud.radius_spread = config.sample.radius_spread;
  cloud.solid_fraction = config.sample.initial_solid_fraction;
  cloud.seed = config.sample.seed;
  double side_m = 0;
  dem::Particles particles = dem::random_cloud(cloud, config.material.density_kg_m3, side_m);
  dem::WallBox box = dem::cubic_box(side_m);
  box.servo.gain = config.triaxial.servo_gain;
  box.servo.integral_gain = config.triaxial.servo_integral_gain;
  dem::Material prep = config.material;
  prep.mu_deg = mu_deg;
  // The platens get their friction for the test, as the walls get theirs (run_triaxial).
  prep.extensions.platen_friction.enabled = false;
  dem::EngineSettings engine = config.engine;
  engine.damping = config.sample.preparation_damping;
  dem::Simulation sim(std::move(particles), box, prep, engine);

  // Compaction: servo walls at kCompactionRatePerTestRate times the test's strain rate, after a
  // uniform closing when [sample] compaction says so. The walls close in on the loose cloud at
  // their cap, which grows with sqrt(stress) and the box, and hit the grains at it: a cloud is
  // compacted at no more than kMaxCompactionStressPerKn K^n, then brought to the confinement
  // gradually.
  const double confinement_Pa = config.triaxial.confinement_kPa * 1e3;
  const double compaction_Pa =
      std::min(confinement_Pa, kMaxCompactionStressPerKn * config.material.kn_Pa);
  // The walls close in on the cloud at their cap, so the grains they meet are hit at that speed:
  // the cap is that of the compaction stress.
  RunConfig at_compaction = config;
  if (compaction_Pa < confinement_Pa) at_compaction.triaxial.confinement_kPa = compaction_Pa / 1e3;
  set_servo_speed(sim, kCompactionRatePerTestRate * strain_rate_per_s(at_compaction));
  char label[64];
  std::snprintf(label, sizeof label, "compaction (friction %.3g deg)", mu_deg);
  Progress progress(label, quiet);
  const double solid = dem::solid_volume_m3(sim.particles());
  const double v0 = sim.walls().volume_m3();
  // Progress by volume towards a typical dense packing (solid fraction ~0.62).
  const double v_dense = solid / 0.62;
  const std::int64_t max_steps = 4'000'000;
  steps = 0;
  // Every 200 steps: renumber a large cloud now and then, answer a stop, show the progress.
  auto after_block = [&] {
    // The cloud shrinks and mixes: a large one is renumbered in space now and then, and once
    // done, so that its spheres stay near their neighbours in memory (dem/README.md, cost against size).
    if (steps % kSortEverySteps == 0) sim.sort_spatially_if_large();
    if (stop_requested && *stop_requested) {
      Interrupted stop(std::string("interrupted during the ") + label + ", before the shear");
      stop.state_saved = false;
      throw stop;
    }
    const double frac = (v0 - sim.walls().volume_m3()) / (v0 - v_dense);
    progress.update(std::min(frac, 0.99), "porosity " + std::to_string(dem::porosity(sim)).substr(0, 5));
  };
  if (config.sample.compaction == "uniform")
    close_in_uniformly(sim, 2 * kCompactionRatePerTestRate * strain_rate_per_s(at_compaction),
                       compaction_Pa, config.sample.preparation_unbalanced, max_steps, steps,
                       after_block);
  for (int axis = 0; axis < 3; ++axis) set_servo(sim, axis, compaction_Pa);
  for (bool at_confinement = compaction_Pa == confinement_Pa;; at_confinement = true) {
    while (steps < max_steps) {
      sim.run(200);
      steps += 200;
      after_block();
      if (servo_error(sim) < kStressTolerance &&
          dem::unbalanced_force_ratio(sim) < config.sample.preparation_unbalanced)
        break;
    }
    if (at_confinement || steps >= max_steps) break;
    steps += ramp_servo_targets(sim, confinement_Pa);
  }
  if (steps >= max_steps) equilibrate(sim, config, 0);  // throws, naming what was not reached
  sim.sort_spatially_if_large();
  progress.finish("porosity " + std::to_string(dem::porosity(sim)));
  return sim;
}

std::string porosity_text(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4f", x);
  return buf;
}

// dem::core_porosity kCoreMarginRadii mean radii in from the walls.
double core_porosity_of(const dem::Simulation& sim, const RunConfig& config) {
  return dem::core_porosity(sim, kCoreMarginRadii * config.sample.mean_radius_m);
}

// The porosities of a prepared or loaded sample: the box's, the core's and by depth.
void measure_porosities(const dem::Simulation& sim, const RunConfig& config, PreparationReport& report) {
  report.porosity = dem::porosity(sim);
  report.core_porosity = core_porosity_of(sim, config);
  report.porosity_by_depth = dem::porosity_by_depth(sim, kDepthShellRadii * config.sample.mean_radius_m);
}

// The ends of the preparation-friction range that a search evaluated, for its error.
std::string reached_range(const FrictionForPorosity& found) {
  std::string text;
  if (found.densest_porosity > 0)
    text = "porosity " + porosity_text(found.densest_porosity) + " at preparation friction 0 deg";
  if (found.loosest_porosity > 0)
    text += (text.empty() ? "porosity " : " to ") + porosity_text(found.loosest_porosity) + " at " +
            porosity_text(kMaxPreparationMuDeg) + " deg";
  return text;
}

}  // namespace

double region_porosity(const dem::Simulation& sim, const RunConfig& config) {
  return config.sample.porosity_region == "core" ? core_porosity_of(sim, config)
                                                 : dem::porosity(sim);
}

FrictionForPorosity find_preparation_friction(double target, double tolerance, double mu_max_deg,
                                              const std::function<double(double)>& porosity_at,
                                              int max_evaluations, double guess_deg) {
  FrictionForPorosity best;
  double best_miss = std::numeric_limits<double>::infinity();
  auto miss_at = [&](double mu) {
    const double n = porosity_at(mu);
    ++best.evaluations;
    if (std::abs(n - target) < best_miss) {
      best_miss = std::abs(n - target);
      best.mu_deg = mu;
      best.porosity = n;
    }
    if (mu == 0) best.densest_porosity = n;
    if (mu == mu_max_deg) best.loosest_porosity = n;
    return n - target;
  };
  auto done = [&] {
    best.reached = best_miss <= tolerance;
    return best;
  };
  auto out_of_tries = [&] { return best.evaluations >= max_evaluations || best_miss <= tolerance; };
  // The bracket [a, b]: fa < 0 < fb, each end a friction evaluated.
  double a = 0, fa = 0, b = mu_max_deg, fb = 0;
  if (guess_deg > 0 && guess_deg < mu_max_deg) {
    // From the guess, steps towards the target until two tries bracket it: the first sized by
    // the typical slope, the next by the secant of the last two (aimed half as far again past
    // the target), an end of the range once the secant points away or runs past it.
    auto within_range = [&](double mu) { return std::clamp(mu, 0.0, mu_max_deg); };
    double x0 = guess_deg, f0 = miss_at(x0);
    if (out_of_tries()) return done();
    double x1 = within_range(x0 - f0 / kTypicalPorosityPerPreparationDeg), f1 = miss_at(x1);
    while ((f0 < 0) == (f1 < 0) && !out_of_tries()) {
      if (x1 == 0 || x1 == mu_max_deg) return done();  // the target is beyond this end
      const double slope = (f1 - f0) / (x1 - x0);
      const double next = slope > 0 ? x1 - 1.5 * f1 / slope : (f1 < 0 ? mu_max_deg : 0);
      x0 = x1, f0 = f1;
      x1 = within_range(next), f1 = miss_at(x1);
    }
    if (x0 > x1) std::swap(x0, x1), std::swap(f0, f1);
    a = x0, fa = f0, b = x1, fb = f1;
  } else {
    fa = miss_at(a);
    if (fa >= -tolerance || out_of_tries()) return done();  // dense enough
    fb = miss_at(b);
    if (fb <= tolerance) return done();  // reached, or the target is looser than mu_max gives
  }
  // Illinois: the end that stays put twice running has its miss halved, so the bracket closes
  // from both sides even on a curved porosity(mu).
  int kept = 0;  // +1: a kept twice in a row, -1: b
  while (!out_of_tries()) {
    const double c = (a * fb - b * fa) / (fb - fa);
    const double fc = miss_at(c);
    if (fc > 0) {
      b = c, fb = fc;
      if (kept == +1) fa /= 2;
      kept = +1;
    } else {
      a = c, fa = fc;
      if (kept == -1) fb /= 2;
      kept = -1;
    }
  }
  return done();
}

dem::Simulation prepare_sample(const RunConfig& config, PreparationReport& report, bool quiet,
                               const volatile std::sig_atomic_t* stop_requested) {
  // engine.threads holds for the preparation too (a sweep prepares its shared sample itself):
  // two spinning OpenMP threads of a small sample on a busy core were 70x slower.
  if (config.threads > 0) omp_set_num_threads(config.threads);
  const auto t0 = std::chrono::steady_clock::now();
  const double target = config.sample.target_porosity;
  const bool in_core = config.sample.porosity_region == "core";
  std::int64_t steps = 0;
  std::unique_ptr<dem::Simulation> kept;
  if (target <= 0) {
    kept = std::make_unique<dem::Simulation>(compact(config, config.sample.preparation_mu_deg, quiet, steps, stop_requested));
    report.preparation_mu_deg = config.sample.preparation_mu_deg;
    report.compactions = 1;
  } else {
    // Every try compacts the same cloud afresh, so the porosity is a function of the friction
    // alone (continuing a compaction at a lower friction would depend on the path).
    double kept_miss = std::numeric_limits<double>::infinity();
    const FrictionForPorosity found = find_preparation_friction(
        target, config.sample.porosity_tolerance, kMaxPreparationMuDeg, [&](double mu) {
          std::int64_t n_steps = 0;
          auto sim = std::make_unique<dem::Simulation>(compact(config, mu, quiet, n_steps, stop_requested));
          const double n = in_core ? core_porosity_of(*sim, config) : dem::porosity(*sim);
          if (std::abs(n - target) < kept_miss) kept_miss = std::abs(n - target), kept = std::move(sim), steps = n_steps;
          return n;
        },
        /*max_evaluations=*/10, config.sample.preparation_mu_guess_deg);
    if (!found.reached) {
      const bool too_dense = target < found.densest_porosity;
      const bool too_loose = found.loosest_porosity > 0 && target > found.loosest_porosity;
      if (too_dense || too_loose)
        throw ConfigError("[sample] target_porosity = " + porosity_text(target) + " (" +
                          config.sample.porosity_region + ") is outside what this cloud reaches: " +
                          reached_range(found) +
                          "; allowed within [sample] porosity_tolerance = " +
                          porosity_text(config.sample.porosity_tolerance) + " of that range");
      if (!quiet)
        std::fprintf(stderr, "warning: [sample] target_porosity = %.4f (%s) not met within %.4f "
                     "after %d compactions; keeping porosity %.4f (preparation friction %.3g deg)\n",
                     target, config.sample.porosity_region.c_str(), config.sample.porosity_tolerance,
                     found.evaluations, found.porosity, found.mu_deg);
    }
    report.preparation_mu_deg = found.mu_deg;
    report.compactions = found.evaluations;
  }
  dem::Simulation sim = std::move(*kept);
  sim.set_damping(config.engine.damping);
  measure_porosities(sim, config, report);
  report.coordination = dem::coordination_number(sim);
  report.steps = steps;
  report.wall_s = seconds_since(t0);
  return sim;
}

TriaxialResult shear(dem::Simulation& sim, const RunConfig& config, const ShearHooks& hooks,
                     bool quiet, const ShearProgress* resume) {
  const auto t0 = std::chrono::steady_clock::now();
  TriaxialResult r;
  const double sigma3_Pa = config.triaxial.confinement_kPa * 1e3;
  const double rate = strain_rate_per_s(config);
  r.strain_rate_per_s = rate;
  r.time_step_s = sim.time_step_s();

  ShearProgress sp;
  if (resume) {
    sp = *resume;  // walls, servo memory and springs come with the restored state
  } else {
    sp.steps_at_start = sim.steps_done();
    sp.time_at_start_s = sim.time_s();
    sp.porosity_before_shear = dem::porosity(sim);
    sp.coordination_before_shear = dem::coordination_number(sim);
    // Cemented sand: the contacts of the prepared sample are bonded as the shear starts.
    if (config.material.extensions.contact_cohesion.enabled) sim.bond_current_contacts();
    for (int axis : kLateral) set_servo(sim, axis, sigma3_Pa);
    sp.initial_height_m = sim.walls().length_m(kAxial);
    sp.initial_volume_m3 = sim.walls().volume_m3();
    for (int side = 0; side < 2; ++side)
      sim.walls().walls[dem::WallBox::index(kAxial, side)].control = dem::WallControl::velocity;
    // Lateral walls must be able to follow dilation at several times the axial rate.
    set_servo_speed(sim, 10 * rate);
  }
  const double h0 = sp.initial_height_m, v0 = sp.initial_volume_m3;
  const double eps_max = config.triaxial.max_axial_strain;
  const double record_every = config.triaxial.record_every_strain;
  const double steps_estimate = eps_max / (rate * sim.time_step_s());
  dem::Curve& c = sp.curve;
  auto record = [&](double eps_a) {
    const dem::WallBox& box = sim.walls();
    const double s1 = box.stress_Pa(kAxial) / 1e3;
    const double s3 = 0.5 * (box.stress_Pa(0) + box.stress_Pa(1)) / 1e3;
    c.axial_strain.push_back(eps_a);
    c.volumetric_strain.push_back((v0 - box.volume_m3()) / v0);
    c.q_kPa.push_back(s1 - s3);
    c.sigma1_kPa.push_back(s1);
    c.sigma3_kPa.push_back(s3);
    for (int axis : kLateral)
      sp.max_sigma3_deviation =
          std::max(sp.max_sigma3_deviation, std::abs(box.stress_Pa(axis) / sigma3_Pa - 1));
  };
  if (!resume) {
    record(0);
    sp.next_record_strain = std::min(record_every, 1e-4);
    if (hooks.observer) hooks.observer(sim, c, false);
  }
  MacroOptions mo;
  mo.confinement_kPa = config.triaxial.confinement_kPa;
  const double end_after = config.triaxial.end_after_features_strain;
  bool known = false;  // end_after > 0 and the curve holds every feature the test must give
  const double every = hooks.checkpoint_every_strain;
  double next_checkpoint = every > 0 ? (std::floor(c.axial_strain.back() / every) + 1) * every : 2;
  Progress progress("shear", quiet);
  double eps_a = c.axial_strain.back();
  // Platens start from rest and reach the test's rate over loading_ramp_strain: a sudden start
  // at I ~ 1e-3 sends a stress wave that the lateral servo cannot follow (sigma3 off by 3 %).
  const double ramp_s = 2 * config.triaxial.loading_ramp_strain / rate;
  auto set_platen_speed = [&] {
    const double t = sim.time_s() - sp.time_at_start_s;  // the step may vary (adaptive)
    const double speed = rate * h0 * platen_ramp(t, ramp_s);
    sim.walls().walls[dem::WallBox::index(kAxial, 0)].velocity_m_s = 0.5 * speed;
    sim.walls().walls[dem::WallBox::index(kAxial, 1)].velocity_m_s = -0.5 * speed;
  };
  while (eps_a < eps_max - 1e-12 && !known) {
    set_platen_speed();
    try {
      sim.step();
    } catch (const dem::InstabilityError& e) {
      throw ShearStopped(std::string(e.what()) + "; " + load_at_failure(sim, eps_a), c);
    }
    eps_a = (h0 - sim.walls().length_m(kAxial)) / h0;
    if (eps_a + 1e-12 >= sp.next_record_strain || eps_a >= eps_max - 1e-12) {
      record(eps_a);
      // Finer rows over the first 1 % of strain, where E0 and nu are measured.
      sp.next_record_strain += eps_a < 0.01 ? std::min(record_every, 1e-4) : record_every;
      known = end_after > 0 && features_known(c, mo, end_after);
      const bool final = known || eps_a >= eps_max - 1e-12;
      if (hooks.observer) hooks.observer(sim, c, final);
      if (hooks.checkpoint && eps_a >= next_checkpoint && !final) {
        hooks.checkpoint(sim, sp);
        next_checkpoint += every;
      }
      progress.update(double(sim.steps_done() - sp.steps_at_start) / steps_estimate,
                      "eps_a " + std::to_string(eps_a).substr(0, 6) + "  q " +
                          std::to_string(int(c.q_kPa.back())) + " kPa");
    }
    if (hooks.stop_requested && *hooks.stop_requested) {
      if (hooks.checkpoint) hooks.checkpoint(sim, sp);
      throw Interrupted("interrupted at axial strain " + std::to_string(eps_a));
    }
  }
  progress.finish();
  r.curve = c;
  r.macro = extract_macro_properties(c, mo);
  r.ended_once_features_known = known;
  if (known)
    r.macro.unresolved["q_residual_kPa"] =
        "the test ended at axial strain " + std::to_string(eps_a) + ", " +
        std::to_string(end_after) + " past its last feature (triaxial.end_after_features_strain)";
  r.max_sigma3_deviation = sp.max_sigma3_deviation;
  r.porosity_before_shear = sp.porosity_before_shear;
  r.coordination_before_shear = sp.coordination_before_shear;
  r.shear_steps = sim.steps_done() - sp.steps_at_start;
  r.mean_time_step_s = r.shear_steps > 0 ? (sim.time_s() - sp.time_at_start_s) / double(r.shear_steps) : 0;
  r.shear_wall_s = seconds_since(t0);
  return r;
}

TriaxialRun run_triaxial(const RunConfig& config, const ShearHooks& hooks, bool quiet) {
  if (config.threads > 0) omp_set_num_threads(config.threads);
  const auto t0 = std::chrono::steady_clock::now();
  TriaxialRun run;
  PreparationReport prep;
  if (!config.sample.load_from.empty()) {
    run.sim = std::make_unique<dem::Simulation>(load_sample(config.sample.load_from, config));
    prep.loaded = true;
    measure_porosities(*run.sim, config, prep);
  } else {
    run.sim = std::make_unique<dem::Simulation>(prepare_sample(config, prep, quiet, hooks.stop_requested));
    if (hooks.prepared) hooks.prepared(*run.sim);
  }
  dem::Simulation& sim = *run.sim;
  sim.walls().servo.gain = config.triaxial.servo_gain;
  sim.walls().servo.integral_gain = config.triaxial.servo_integral_gain;
  sim.walls().friction_tan = std::tan(config.triaxial.wall_friction_deg * std::numbers::pi / 180);
  sim.set_friction_deg(config.material.mu_deg);
  sim.set_platen_friction(config.material.extensions.platen_friction);
  const double confinement_Pa = config.triaxial.confinement_kPa * 1e3;
  for (int axis = 0; axis < 3; ++axis) set_servo(sim, axis, confinement_Pa);
  set_servo_speed(sim, 20 * strain_rate_per_s(config));
  // A sample prepared at a lower stress (another confinement, a stiffer material) is brought up
  // to this one gradually: a jump in the target sends the walls into it at their speed cap.
  prep.steps += ramp_servo_targets(sim, confinement_Pa);
  prep.steps += equilibrate(sim, config, 4'000'000);
  prep.coordination = dem::coordination_number(sim);
  run.result = shear(sim, config, hooks, quiet);
  run.result.preparation = prep;
  run.result.steps = sim.steps_done();
  run.result.wall_s = seconds_since(t0);
  run.result.particle_steps_per_s =
      double(sim.particles().size()) * double(run.result.steps) / run.result.wall_s;
  return run;
}

}  // namespace workflows
