#include "workflows/cli/calibration_cli.hpp"

#include <csignal>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "viz/files.hpp"
#include "workflows/calibration/calibration.hpp"
#include "workflows/calibration/mpi_team.hpp"
#include "workflows/calibration/noise_by_size.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/lab/triaxial_output.hpp"
#include "workflows/loop/loop.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;

volatile std::sig_atomic_t g_stop = 0;

extern "C" void on_interrupt(int) {
  g_stop = 1;
  std::signal(SIGINT, SIG_DFL);  // a second Ctrl-C kills at once
}

// SIGINT asks the sweep to stop after the current point while the guard lives.
struct InterruptGuard {
  InterruptGuard() {
    g_stop = 0;
    previous_ = std::signal(SIGINT, on_interrupt);
  }
  ~InterruptGuard() { std::signal(SIGINT, previous_); }
  InterruptGuard(const InterruptGuard&) = delete;
  InterruptGuard& operator=(const InterruptGuard&) = delete;

 private:
  void (*previous_)(int) = SIG_DFL;
};

[[noreturn]] void leave(int code) { throw CLI::RuntimeError(code); }

// Runs `body`, turning its exceptions into "demcal: error: ..." and exit code 2.
template <class Body>
void guarded(Body body) {
  int code = 0;
  try {
    code = body();
  } catch (const CLI::Error&) {
    throw;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "demcal: error: %s\n", e.what());
    code = 2;
  }
  if (code != 0) leave(code);
}

struct RunOptions {
  std::string config_path, out;
  std::vector<std::string> overrides;
  std::int64_t particles = 0;
  std::size_t points = 0;
  int threads = -1;
  bool retry_failed = false;
  bool no_plots = false;
  std::size_t side_by_side = 0;  // 0 = auto (SweepOptions::side_by_side)
};

void add_run_options(CLI::App* sub, RunOptions& o) {
  sub->add_option("--config", o.config_path, "calibrate config (TOML), e.g. data/labenne/calibrate.toml")
      ->required();
  sub->add_option("--out", o.out, "output folder (resumable: rerun to complete it)")->required();
  sub->add_option("--points", o.points, "design points (overrides [design] points)");
  sub->add_option("--particles", o.particles, "spheres per sample (overrides sample.particles)");
  sub->add_option("--threads", o.threads, "OpenMP threads per DEM run (0 = all)");
  sub->add_option("--side-by-side", o.side_by_side,
                  "DEM runs at once (0 = auto: as many as the cores hold at --threads, 1 thread "
                  "each by default; 1 = one at a time)");
  sub->add_option("--set", o.overrides,
                  "override a run config value: section.key=value (repeatable)");
}

CalibrationConfig load(const RunOptions& o) {
  std::vector<std::string> overrides = o.overrides;
  if (o.particles > 0) overrides.push_back("sample.particles=" + std::to_string(o.particles));
  if (o.threads >= 0) overrides.push_back("engine.threads=" + std::to_string(o.threads));
  CalibrationConfig c = load_calibration_config(o.config_path, overrides);
  if (o.points > 0) {
    if (c.design.kind == DesignKind::kOneAtATime)
      std::fprintf(stderr, "demcal: warning: --points does not apply to a one-at-a-time design "
                           "(its size is 1 + free parameters x levels)\n");
    c.design.points = o.points;
  }
  return c;
}

void print_plan(const CalibrationConfig& c, const SweepPlan& plan) {
  std::fprintf(stderr, "sweep: %zu %s points at %g kPa, %lld spheres; design %s\n",
               plan.points.size(), std::string(to_string(c.design.kind)).c_str(),
               c.run.triaxial.confinement_kPa, static_cast<long long>(c.run.sample.particles),
               plan.hash.c_str());
  for (const auto& d : c.space.dimensions) {
    if (d.is_fixed())
      std::fprintf(stderr, "  %-7s fixed at %g\n", d.name.c_str(), *d.fixed_value);
    else
      std::fprintf(stderr, "  %-7s [%g, %g] %s\n", d.name.c_str(), d.low, d.high,
                   std::string(surrogate::to_string(d.scale)).c_str());
  }
}

int sweep_command(const RunOptions& o) {
  const CalibrationConfig c = load(o);
  const SweepPlan plan = make_design_plan(c.space, c.design, c.run, base_point(c));
  // Under mpirun the ranks share the points; rank 0 alone writes the store and reports.
  const std::unique_ptr<SweepTeam> team = world_sweep_team();
  const bool root = !team || team->rank() == 0;
  if (root) print_plan(c, plan);
  if (team && root)
    std::fprintf(stderr, "sweep: %d MPI ranks share the points\n", team->size());
  const std::string sample = (fs::path(o.out) / "sample.h5").string();
  SweepOptions options;
  options.retry_failed = o.retry_failed;
  options.stop_requested = &g_stop;
  options.before_first_evaluation = [&] { ensure_shared_sample(c.run, sample, false); };
  options.team = team.get();
  options.side_by_side = o.side_by_side;
  SweepSummary s;
  {
    InterruptGuard guard;
    try {
      s = run_sweep(o.out, plan, c.run, dem_evaluator(c.run, sample), options);
    } catch (const std::exception& e) {
      if (!team || !root) throw;
      std::fprintf(stderr, "demcal: error: %s\n", e.what());
      team->abort_all(2);
    }
  }
  if (!root) return s.interrupted ? 130 : 0;
  std::printf("%zu points: %zu ok, %zu failed, %zu missing (%zu run now, %.0f s) -> %s\n",
              s.n_points, s.n_ok, s.n_failed, s.n_missing, s.n_evaluated, s.wall_s,
              s.store_path.c_str());
  if (s.interrupted) {
    std::fprintf(stderr, "sweep: interrupted; rerun the same command to complete the %zu "
                         "missing points\n", s.n_missing);
    return 130;
  }
  if (s.n_failed > 0) {
    const SweepStore store = read_sweep_store(o.out, false);
    int shown = 0;
    for (const auto& p : store.points)
      if (p.status == PointStatus::kFailed && shown++ < 5)
        std::fprintf(stderr, "  point %zu failed: %s\n", p.index, p.reason.c_str());
  }
  if (s.n_ok == 0) {
    std::fprintf(stderr, "demcal: error: no point of the sweep succeeded\n");
    return 1;
  }
  return 0;
}

int calibrate_command(const RunOptions& o) {
  const CalibrationConfig c = load(o);
  CalibrationHooks hooks;
  hooks.plots = !o.no_plots;
  hooks.stop_requested = &g_stop;
  hooks.side_by_side = o.side_by_side;
  CalibrationOutcome out;
  {
    InterruptGuard guard;
    out = calibrate(c, o.out, hooks);
  }
  if (out.interrupted) return 130;
  const auto& d = out.document;
  std::printf("calibrated parameters (%s):\n", out.verified ? "verified by the DEM" : "NOT verified");
  for (const auto& [name, value] : d["parameters"].items()) {
    const auto& sd = d["parameter_std"][name];
    std::printf("  %-7s %12.5g  +- %s\n", name.c_str(), value.get<double>(),
                sd.is_null() ? "undetermined" : std::to_string(sd.get<double>()).c_str());
  }
  for (const auto& check : d["checks"]) {
    const bool calibration = check["role"] == "calibration";
    const std::string judged =
        calibration ? (check["within_tolerance"].get<bool>() ? "within tolerance" : "NOT within tolerance")
                    : "prediction";
    std::printf("%s at %g kPa (mean of %zu seeds, %s):", check["role"].get<std::string>().c_str(),
                check["confinement_kPa"].get<double>(),
                check["replicates"]["n_ok"].get<std::size_t>(), judged.c_str());
    for (const char* key : {"E_MPa", "nu", "phi_peak_deg", "psi_deg", "q_peak_kPa"})
      if (check["dem"].contains(key) && check["dem"][key].is_number())
        std::printf("  %s %.4g", key, check["dem"][key].get<double>());
    std::printf("\n");
  }
  for (const auto& w : d["warnings"]) std::fprintf(stderr, "warning: %s\n", w.get<std::string>().c_str());
  std::printf("%zu DEM runs, %.0f s -> %s/calibration.json, %s/report/summary.md\n",
              d["dem_runs"].get<std::size_t>(), d["wall_s"].get<double>(), o.out.c_str(),
              o.out.c_str());
  std::printf("%s\n", d["verdict"].get<std::string>().c_str());  // the last line: the verdict
  return 0;
}

struct NoiseOptions {
  RunOptions run;
  NoiseBySizeSettings settings;
};

int noise_command(const NoiseOptions& o) {
  const CalibrationConfig c = load(o.run);
  CalibrationHooks hooks;
  hooks.stop_requested = &g_stop;
  hooks.side_by_side = o.run.side_by_side;
  nlohmann::json doc;
  {
    InterruptGuard guard;
    doc = measure_noise_by_size(c, o.settings, o.run.out, hooks);
  }
  for (const auto& s : doc["sizes"]) {
    std::printf("%6zu spheres:", s["particles"].get<std::size_t>());
    for (const char* p : {"E_MPa", "nu", "phi_peak_deg", "psi_deg"})
      if (s["properties"].contains(p) && s["properties"][p].contains("sd"))
        std::printf("  sd %s %.3g", p, s["properties"][p]["sd"].get<double>());
    std::printf("\n");
  }
  const std::string bias = doc["quiet_size"]["size_bias"].get<std::string>();
  std::printf("%s\n%s%soutputs: %s/{noise.json, noise.md}\n",
              doc["quiet_size"]["why"].get<std::string>().c_str(), bias.empty() ? "" : "note: ",
              bias.empty() ? "" : (bias + "\n").c_str(), o.run.out.c_str());
  return 0;
}

struct LoopOptions {
  RunOptions run;
  std::string manifest;
  LoopSettings settings;
};

int loop_command(const LoopOptions& o) {
  std::vector<std::string> overrides = o.run.overrides;
  if (o.run.particles > 0) overrides.push_back("sample.particles=" + std::to_string(o.run.particles));
  if (o.run.threads >= 0) overrides.push_back("engine.threads=" + std::to_string(o.run.threads));
  CalibrationConfig c =
      o.run.config_path.empty()
          ? parse_calibration_config(default_loop_config_text(), "demcal loop default config",
                                     ".", overrides)
          : load_calibration_config(o.run.config_path, overrides);
  if (o.run.points > 0) c.design.points = o.run.points;
  LoopHooks hooks;
  hooks.plots = !o.run.no_plots;
  hooks.stop_requested = &g_stop;
  hooks.side_by_side = o.run.side_by_side;
  nlohmann::json doc;
  try {
    InterruptGuard guard;
    doc = run_loop(o.manifest, c, o.settings, o.run.out, hooks);
  } catch (const Interrupted& e) {
    std::fprintf(stderr, "loop: %s\n", e.what());
    return 130;
  }
  std::printf("chosen effect: %s\n", doc["diagnosis"]["chosen"].get<std::string>().c_str());
  auto number = [](const nlohmann::json& j) { return j.is_number() ? j.get<double>() : NAN; };
  for (const auto& r : doc["diagnosis"]["ranking"])
    std::printf("  %-30s held-out gain over base_refit %+.2f +- %.2f%s\n", r["effect"].get<std::string>().c_str(),
                number(r["score"]), number(r["se"]), r["confirmed"].get<bool>() ? " (confirmed)" : "");
  std::printf("mean NRMSE of q over the predict tests: before %.4f, base_refit %.4f, after %.4f "
              "(%d DEM runs, %.0f s)\n",
              number(doc["predict_error_before"]), number(doc["predict_error_base_refit"]),
              number(doc["predict_error_after"]), doc["dem_runs"].get<int>(), doc["wall_s"].get<double>());
  for (const auto& line : doc["not_judged"]) std::printf("not judged: %s\n", line.get<std::string>().c_str());
  std::printf("outputs: %s/{loop.json, report/summary.md}\n", o.run.out.c_str());
  return 0;
}

}  // namespace

void add_calibration_commands(CLI::App& app) {
  // ---- sweep ----
  auto sweep_options = std::make_shared<RunOptions>();
  auto* sweep = app.add_subcommand(
      "sweep", "designed sweep of triaxial runs over the local parameters (resumable)");
  add_run_options(sweep, *sweep_options);
  sweep->add_flag("--retry-failed", sweep_options->retry_failed,
                  "rerun the points recorded as failed");
  sweep->callback([sweep_options] { guarded([&] { return sweep_command(*sweep_options); }); });

  // ---- fit ----
  struct FitArgs {
    std::string sweep, out, loss = "huber";
    int degree = 2;
  };
  auto fit_args = std::make_shared<FitArgs>();
  auto* fit = app.add_subcommand("fit", "fit a response surface per macro property to a sweep");
  fit->add_option("--sweep", fit_args->sweep, "sweep folder (holding sweep.h5)")->required();
  fit->add_option("--out", fit_args->out, "surrogates file (default SWEEP/surrogates.json)");
  fit->add_option("--degree", fit_args->degree, "polynomial degree (1 or 2)")
      ->check(CLI::Range(1, 2));
  fit->add_option("--loss", fit_args->loss, "robust loss: none, huber or cauchy");
  fit->callback([fit_args] {
    guarded([&] {
      const SweepStore store = read_sweep_store(fit_args->sweep, false);
      FitSettings settings;
      settings.degree = fit_args->degree;
      settings.loss = surrogate::parse_robust_loss(fit_args->loss);
      const SurrogateSet set = fit_store(store, settings);
      const std::string out = fit_args->out.empty()
                                  ? (fs::path(fit_args->sweep) / "surrogates.json").string()
                                  : fit_args->out;
      save_surrogates(set, out);
      std::printf("%s", surrogate_table(set).c_str());
      for (const auto& w : set.warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
      std::printf("-> %s\n", out.c_str());
      return 0;
    });
  });

  // ---- invert ----
  struct InvertArgs {
    std::string surrogates, targets, out;
    std::size_t starts = 16;
  };
  auto inv_args = std::make_shared<InvertArgs>();
  auto* inv = app.add_subcommand("invert", "local parameters that give target macro properties");
  inv->add_option("--surrogates", inv_args->surrogates, "surrogates file from `demcal fit`")
      ->required();
  inv->add_option("--targets", inv_args->targets, "targets (TOML, e.g. data/labenne/targets.toml)")
      ->required();
  inv->add_option("--out", inv_args->out, "result (JSON; default next to the surrogates)");
  inv->add_option("--starts", inv_args->starts, "multi-start points")->check(CLI::Range(1, 4096));
  inv->callback([inv_args] {
    guarded([&] {
      const SurrogateSet set = load_surrogates(inv_args->surrogates);
      const TargetSet targets = load_targets(inv_args->targets);
      if (targets.confinement_kPa &&
          std::abs(*targets.confinement_kPa - set.confinement_kPa) > 1e-9 * set.confinement_kPa)
        throw std::runtime_error(inv_args->targets + ": targets at " +
                                 std::to_string(*targets.confinement_kPa) +
                                 " kPa, but the surrogates were fitted at " +
                                 std::to_string(set.confinement_kPa) + " kPa");
      const InversionReport report = invert_targets(set, targets.targets, inv_args->starts);
      const std::string out =
          inv_args->out.empty()
              ? (fs::path(inv_args->surrogates).parent_path() / "inversion.json").string()
              : inv_args->out;
      viz::write_file_atomically(out, to_json(report).dump(2) + "\n");
      std::printf("%s-> %s\n", inversion_table(report).c_str(), out.c_str());
      return 0;
    });
  });

  // ---- calibrate ----
  auto cal_options = std::make_shared<RunOptions>();
  auto* cal = app.add_subcommand(
      "calibrate", "sweep, fit, invert, verify with the DEM, predict at other confinements");
  add_run_options(cal, *cal_options);
  cal->add_flag("--no-plots", cal_options->no_plots, "skip the PNG plots of the report");
  cal->callback([cal_options] { guarded([&] { return calibrate_command(*cal_options); }); });

  // ---- noise ----
  auto noise_options = std::make_shared<NoiseOptions>();
  auto* noise = app.add_subcommand(
      "noise", "one run's scatter between cloud seeds at several sample sizes (resumable)");
  noise->add_option("--config", noise_options->run.config_path,
                    "calibrate config (TOML): its base run, confinement and targets")
      ->required();
  noise->add_option("--out", noise_options->run.out, "output folder (resumable)")->required();
  noise->add_option("--threads", noise_options->run.threads, "OpenMP threads per DEM run (0 = all)");
  noise->add_option("--side-by-side", noise_options->run.side_by_side, "DEM runs at once (0 = auto)");
  noise->add_option("--set", noise_options->run.overrides, "override a run config value (repeatable)");
  noise->add_option("--sizes", noise_options->settings.particles,
                    "sample sizes [spheres], e.g. --sizes 1000 2000 4000")
      ->check(CLI::Range(std::size_t(8), std::size_t(10000000)));
  noise->add_option("--replicates", noise_options->settings.replicates, "cloud seeds per size")
      ->check(CLI::Range(std::size_t(2), std::size_t(100)));
  noise->add_option("--share", noise_options->settings.share,
                    "a size is quiet when one run's sd is at most this share of every target's sd")
      ->check(CLI::Range(0.01, 10.0));
  noise->callback([noise_options] { guarded([&] { return noise_command(*noise_options); }); });

  // ---- loop ----
  auto loop_options = std::make_shared<LoopOptions>();
  auto* loop = app.add_subcommand(
      "loop", "calibrate on measured tests, predict, diagnose a missing effect, add it, compare");
  loop->add_option("--measured", loop_options->manifest, "manifest of the measured tests (TOML)")
      ->required();
  loop->add_option("--config", loop_options->run.config_path,
                   "calibrate config without targets (default: the built-in one)");
  loop->add_option("--out", loop_options->run.out, "output folder")->required();
  loop->add_option("--points", loop_options->run.points, "design points of each calibration");
  loop->add_option("--particles", loop_options->run.particles, "spheres per sample");
  loop->add_option("--threads", loop_options->run.threads, "OpenMP threads per DEM run");
  loop->add_option("--set", loop_options->run.overrides, "override a run config value (repeatable)");
  loop->add_flag("--no-plots", loop_options->run.no_plots, "skip the PNG plots of the report");
  loop->add_option("--joint-points", loop_options->settings.joint_points,
                   "design points of each effect's joint fit (0: twice a quadratic's terms); base_refit gets "
                   "the same residual degrees of freedom")
      ->check(CLI::Range(0, 10000));
  loop->add_option("--joint-half-width", loop_options->settings.joint_half_width,
                   "half-width of every joint fit's box of base parameters around the calibrated "
                   "estimate, in unit coordinates of the parameter space (widen it when the "
                   "summary says a box does not reach the data)")
      ->check(CLI::Range(0.01, 0.5));
  loop->add_option("--joint-follow-rounds", loop_options->settings.joint_follow_rounds,
                   "more designs for a joint fit whose estimate is on its box's bound with targets "
                   "outside its design's range, each around its estimate (the same rule for every "
                   "model; 0: one design each)")
      ->check(CLI::Range(0, 10));
  loop->add_option("--seeds", loop_options->settings.noise_replicates,
                   "cloud seeds of each held-out run (the standard error of a gain needs 2 or more)")
      ->check(CLI::Range(2, 100));
  loop->callback([loop_options] { guarded([&] { return loop_command(*loop_options); }); });
}

}  // namespace workflows
