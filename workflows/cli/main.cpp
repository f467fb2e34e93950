// demcal: calibrate a DEM model of sand with a rolling-moment law, and check its predictions.
#include <omp.h>

#include <CLI/CLI.hpp>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <optional>

#include "viz/plot.hpp"
#include "viz/vtk_writer.hpp"
#include "workflows/calibration/mpi_team.hpp"
#include "workflows/cli/bench.hpp"
#include "workflows/cli/calibration_cli.hpp"
#include "workflows/io/config.hpp"
#include "workflows/io/measured_data.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/io/version.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace {

namespace fs = std::filesystem;

// Set by SIGINT/SIGTERM; the shear loop polls it, checkpoints and stops cleanly.
volatile std::sig_atomic_t stop_requested = 0;
extern "C" void on_stop_signal(int) { stop_requested = 1; }

// Options every run shares: the config file and its overrides.
struct CommonOptions {
  std::string config_path;
  std::vector<std::string> overrides;
};

void add_common(CLI::App* app, CommonOptions& o) {
  app->add_option("--config", o.config_path, "TOML configuration file (defaults if omitted)");
  app->add_option("--set", o.overrides, "override a config value: section.key=value (repeatable)");
}

// Refuses --sizes that could not give a table of cost against size, before any child runs:
// each size goes through the config's own check of sample.particles.
void check_bench_sizes(const CommonOptions& common, const std::vector<std::int64_t>& sizes) {
  for (std::size_t k = 1; k < sizes.size(); ++k)
    if (sizes[k] <= sizes[k - 1])
      throw std::invalid_argument("bench --sizes must be increasing (" +
                                  std::to_string(sizes[k - 1]) + " then " +
                                  std::to_string(sizes[k]) + ")");
  for (const std::int64_t n : sizes) {
    std::vector<std::string> overrides = common.overrides;
    overrides.push_back("sample.particles=" + std::to_string(n));
    if (!workflows::load_config(common.config_path, overrides).sample.load_from.empty())
      throw std::invalid_argument(
          "bench --sizes prepares each size: sample.load_from must be unset");
  }
}

// This demcal's bench with the options every size shares, the scaling table's preparation
// first; the size is added per child.
std::vector<std::string> bench_command(const CommonOptions& common,
                                       const workflows::BenchOptions& options) {
  std::vector<std::string> command = {fs::read_symlink("/proc/self/exe").string(), "bench",
                                      "--steps", std::to_string(options.steps),
                                      "--threads", std::to_string(options.threads),
                                      "--repeats", std::to_string(options.repeats)};
  if (options.kernel) command.push_back("--kernel");
  if (!common.config_path.empty()) command.insert(command.end(), {"--config", common.config_path});
  for (const std::string& o : workflows::scaling_preparation_overrides())
    command.insert(command.end(), {"--set", o});
  for (const std::string& o : common.overrides) command.insert(command.end(), {"--set", o});
  return command;
}

void print_summary(const workflows::TriaxialResult& r, const std::string& out_dir, bool plotted) {
  const auto& m = r.macro;
  std::printf(
      "E50 %.1f MPa  E0 %.1f MPa  nu %.3f  phi_peak %.2f deg  psi %.2f deg  q_peak %.1f kPa  "
      "q_residual %.1f kPa  porosity %.3f  max sigma3 deviation %.2f %%  (%lld steps, %.1f s, "
      "%.3g particle-steps/s)\n",
      m.E_MPa, m.E0_MPa, m.nu, m.phi_peak_deg, m.psi_deg, m.q_peak_kPa, m.q_residual_kPa,
      r.porosity_before_shear, 100 * r.max_sigma3_deviation, (long long)r.steps, r.wall_s,
      r.particle_steps_per_s);
  std::printf("outputs: %s/{curve.csv, macro.json, run.h5%s}\n", out_dir.c_str(),
              plotted ? ", curves.png" : "");
}

struct TriaxialCommand {
  CommonOptions common;
  std::string out_dir, resume_dir;
  std::vector<std::string> extra;  // overrides from the dedicated flags
  bool save_sample = false;
  double checkpoint_every_strain = 0;
  double vtk_every_strain = 0;
};

// Whether curves.png was written (a plot is optional: without it the run still succeeds).
bool write_plot(const workflows::TriaxialResult& r, const std::string& out_dir) {
  viz::PlotMarks marks;
  marks.title = "triaxial, sigma3 = " + std::to_string(int(r.curve.sigma3_kPa.front() + 0.5)) + " kPa";
  marks.E50_MPa = r.macro.E_MPa;
  marks.q_peak_kPa = r.macro.q_peak_kPa;
  marks.axial_strain_at_peak = r.macro.axial_strain_at_peak;
  marks.q_residual_kPa = r.macro.q_residual_kPa;
  marks.psi_deg = r.macro.psi_deg;
  std::string error;
  const std::string png = out_dir + "/curves.png";
  if (viz::write_curve_plot(png, r.curve, marks, &error)) return true;
  std::error_code ec;  // a plot of an earlier run there would not match this one
  const bool stale = fs::remove(png, ec);
  std::fprintf(stderr, "demcal: %s%s\n", error.c_str(),
               stale ? " (the earlier curves.png there is removed)" : "");
  return false;
}

int run_triaxial_command(const TriaxialCommand& cmd) {
  std::signal(SIGINT, on_stop_signal);
  std::signal(SIGTERM, on_stop_signal);
  const bool resuming = !cmd.resume_dir.empty();
  const std::string out_dir = resuming ? cmd.resume_dir : cmd.out_dir;
  if (out_dir.empty()) throw std::invalid_argument("triaxial needs --out DIR (or --resume DIR)");
  workflows::ensure_output_dir(out_dir);

  workflows::RunConfig config;
  workflows::Checkpoint checkpoint;
  if (resuming) {
    checkpoint = workflows::read_checkpoint(out_dir);
    config = checkpoint.config;
  } else {
    std::vector<std::string> overrides = cmd.extra;
    overrides.insert(overrides.end(), cmd.common.overrides.begin(), cmd.common.overrides.end());
    config = workflows::load_config(cmd.common.config_path, overrides);
  }
  workflows::ShearHooks hooks;
  hooks.checkpoint_every_strain = cmd.checkpoint_every_strain > 0 ? cmd.checkpoint_every_strain
                                                                  : config.output.checkpoint_every_strain;
  hooks.checkpoint = [&](const dem::Simulation& sim, const workflows::ShearProgress& p) {
    workflows::write_checkpoint(out_dir, config, sim, p);
  };
  hooks.stop_requested = &stop_requested;
  const double vtk_every = cmd.vtk_every_strain > 0 ? cmd.vtk_every_strain : config.output.vtk_every_strain;
  if (vtk_every > 0) {
    auto dumper = std::make_shared<viz::VtkDumper>(out_dir + "/vtk");
    auto dump = viz::observer(dumper, {vtk_every, true});
    // Displacements are measured from the start of shear (kept across a resume).
    hooks.observer = [dumper, dump](const dem::Simulation& sim, const dem::Curve& c, bool final) {
      if (!dumper->has_reference()) dumper->set_reference(sim.particles());
      dump(sim, c, final);
    };
  }
  try {
    workflows::TriaxialRun run;
    if (resuming) {
      if (config.threads > 0) omp_set_num_threads(config.threads);
      run.sim = std::move(checkpoint.sim);
      run.result = workflows::shear(*run.sim, config, hooks, false, &checkpoint.progress);
      run.result.steps = run.sim->steps_done();
      run.result.wall_s = run.result.shear_wall_s;
      run.result.particle_steps_per_s =
          double(run.sim->particles().size()) * double(run.result.shear_steps) / run.result.wall_s;
    } else {
      // The sample as prepared, before the shear strains it (a sheared one is not a sample).
      if (cmd.save_sample)
        hooks.prepared = [&](const dem::Simulation& sim) {
          workflows::save_sample(out_dir + "/sample.h5", sim, config);
        };
      run = workflows::run_triaxial(config, hooks);
    }
    workflows::write_triaxial_outputs(out_dir, config, run);
    print_summary(run.result, out_dir, write_plot(run.result, out_dir));
  } catch (const workflows::Interrupted& e) {
    if (e.state_saved)
      std::fprintf(stderr,
                   "demcal: %s; the state is saved in %s/run.h5.\n"
                   "        resume with: demcal triaxial --resume %s\n",
                   e.what(), out_dir.c_str(), out_dir.c_str());
    else
      std::fprintf(stderr, "demcal: %s; nothing was saved (a run resumes from its shear)\n", e.what());
    return 130;
  }
  return 0;
}

// `demcal macro --end-after-features S`: where a test would have ended, and what it gave there.
nlohmann::json ended_early_json(const dem::Curve& curve, const workflows::MacroOptions& options,
                                double margin_strain) {
  nlohmann::json j = {{"margin_strain", margin_strain}};
  const std::optional<std::size_t> rows = workflows::rows_when_features_known(curve, options, margin_strain);
  if (!rows) {
    j["ended_at_axial_strain"] = nullptr;  // it would have run to the curve's end
    return j;
  }
  j["ended_at_axial_strain"] = curve.axial_strain[*rows - 1];
  j["rows"] = *rows;
  j["properties"] = workflows::to_json(
      workflows::extract_macro_properties(dem::first_rows(curve, *rows), options));
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  const workflows::MpiSession mpi(argc, argv);  // a no-op unless started by mpirun
  CLI::App app{"demcal: DEM triaxial tests, calibration and prediction for sands (moment law of "
               "Plassiard, Belheine & Donze)"};
  app.require_subcommand(1);
  app.set_version_flag("--version", workflows::demcal_version());

  // ---- triaxial ----
  TriaxialCommand tri_cmd;
  double confinement_kPa = 0, max_strain = 0;
  std::int64_t particles = 0;
  std::uint64_t seed = 0;
  int threads = 0;
  auto* tri = app.add_subcommand("triaxial", "run one drained triaxial compression test");
  add_common(tri, tri_cmd.common);
  tri->add_option("--out", tri_cmd.out_dir, "output folder");
  tri->add_option("--resume", tri_cmd.resume_dir, "continue the interrupted run in this folder");
  auto* o_conf = tri->add_option("--confinement-kPa", confinement_kPa, "confining pressure [kPa]");
  auto* o_part = tri->add_option("--particles", particles, "number of spheres");
  auto* o_seed = tri->add_option("--seed", seed, "random seed of the sample");
  auto* o_thr = tri->add_option("--threads", threads, "OpenMP threads (0 = all)");
  auto* o_max = tri->add_option("--max-axial-strain", max_strain, "end of the shear (fraction)");
  tri->add_option("--checkpoint-every-strain", tri_cmd.checkpoint_every_strain,
                  "write a restartable checkpoint to OUT/run.h5 every X of axial strain");
  tri->add_option("--vtk-every-strain", tri_cmd.vtk_every_strain,
                  "write ParaView files (OUT/vtk/) every X of axial strain, at the peak and the end");
  tri->add_flag("--save-sample", tri_cmd.save_sample, "also write the prepared sample to OUT/sample.h5");

  // ---- sweep, fit, invert, calibrate ----
  workflows::add_calibration_commands(app);

  // ---- macro: the properties of any curve (a measured test, another code's output) ----
  std::string macro_curve, macro_format = "infer";
  double macro_confinement_kPa = 0;
  auto* macro = app.add_subcommand(
      "macro", "macro properties (E50, E0, nu, phi_peak, psi, q_peak, q_residual) of a curve file");
  macro->add_option("--curve", macro_curve, "curve file: csv (axial_strain, volumetric_strain, "
                                            "q_kPa[, sigma3_kPa]) or kfs")->required();
  macro->add_option("--format", macro_format, "csv | kfs | infer");
  macro->add_option("--confinement-kPa", macro_confinement_kPa,
                    "sigma3 [kPa] when the file has no sigma3 column");
  double macro_end_after = 0;
  macro->add_option("--end-after-features", macro_end_after,
                    "also where a test with triaxial.end_after_features_strain = S would have "
                    "ended, and its properties there")
      ->check(CLI::Range(0.0, 0.5));

  // ---- bench ----
  CommonOptions bench_common;
  workflows::BenchOptions bench_options;
  auto* bench = app.add_subcommand("bench", "particle-steps per second of the triaxial shear");
  add_common(bench, bench_common);
  bench->add_option("--particles", bench_options.particles, "number of spheres");
  bench->add_option("--steps", bench_options.steps, "timed steps");
  bench->add_option("--threads", bench_options.threads, "OpenMP threads");
  bench->add_option("--repeats", bench_options.repeats,
                    "timed segments of --steps steps, one after the other; the median is reported");
  bench->add_flag("--kernel", bench_options.kernel,
                  "also time the bare kernel of the law (fixed contacts, no search, no walls) "
                  "in segments alternating with the engine's");
  bench->add_option("--save-sample", bench_options.save_sample_to,
                    "save the prepared packing here; reuse it with --set sample.load_from=FILE");
  std::vector<std::int64_t> bench_sizes;
  auto* o_sizes = bench->add_option("--sizes", bench_sizes,
                                    "increasing sizes, e.g. 1000,10000,100000: one child process "
                                    "each, all prepared alike (dem/README.md), then a Markdown table of "
                                    "cost against size")
                      ->delimiter(',')
                      ->excludes("--particles")
                      ->excludes("--save-sample");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }

  try {
    if (*tri) {
      auto& extra = tri_cmd.extra;
      if (*o_conf) extra.push_back("triaxial.confinement_kPa=" + std::to_string(confinement_kPa));
      if (*o_part) extra.push_back("sample.particles=" + std::to_string(particles));
      if (*o_seed) extra.push_back("sample.seed=" + std::to_string(seed));
      if (*o_thr) extra.push_back("engine.threads=" + std::to_string(threads));
      if (*o_max) extra.push_back("triaxial.max_axial_strain=" + std::to_string(max_strain));
      return run_triaxial_command(tri_cmd);
    }
    if (*macro) {
      const workflows::MeasuredCurve m =
          workflows::read_measured_curve(macro_curve, workflows::parse_data_format(macro_format));
      workflows::MacroOptions options;
      options.confinement_kPa = macro_confinement_kPa;
      nlohmann::json j;
      try {
        j = workflows::to_json(workflows::extract_macro_properties(m.curve, options));
      } catch (const std::invalid_argument& e) {  // the extraction's message, with the file
        const bool no_sigma3 = m.curve.sigma3_kPa.empty() && !(macro_confinement_kPa > 0);
        throw std::invalid_argument(macro_curve + ": " + e.what() +
                                    (no_sigma3 ? " (the file has no sigma3_kPa: give --confinement-kPa)" : ""));
      }
      if (macro_end_after > 0) j["end_after_features"] = ended_early_json(m.curve, options, macro_end_after);
      j["source"] = macro_curve;
      std::cout << j.dump(2) << std::endl;
      return 0;
    }
    if (*bench && *o_sizes) {
      check_bench_sizes(bench_common, bench_sizes);
      const auto runs =
          workflows::run_bench_sizes(bench_command(bench_common, bench_options), bench_sizes);
      std::cout << workflows::scaling_table_markdown(runs) << std::flush;
      return 0;
    }
    if (*bench) {
      const workflows::RunConfig config =
          workflows::load_config(bench_common.config_path, bench_common.overrides);
      const auto j = workflows::run_bench(config, bench_options, false);
      std::cout << j.dump() << std::endl;
      return 0;
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "demcal: error: %s\n", e.what());
    return 2;
  }
  return 0;
}
