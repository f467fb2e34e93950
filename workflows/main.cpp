// demcal: calibrate a DEM model of sand with a rolling-moment law, and check its predictions.
#include <omp.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>

#include "workflows/bench.hpp"
#include "workflows/config.hpp"
#include "workflows/state_io.hpp"
#include "workflows/triaxial.hpp"
#include "workflows/triaxial_output.hpp"

namespace {

// Options every run shares: the config file and its overrides.
struct CommonOptions {
  std::string config_path;
  std::vector<std::string> overrides;
};

void add_common(CLI::App* app, CommonOptions& o) {
  app->add_option("--config", o.config_path, "TOML configuration file (defaults if omitted)");
  app->add_option("--set", o.overrides, "override a config value: section.key=value (repeatable)");
}

int run_triaxial_command(const CommonOptions& common, const std::string& out_dir,
                         const std::vector<std::string>& extra, bool save_sample) {
  std::vector<std::string> overrides = extra;
  overrides.insert(overrides.end(), common.overrides.begin(), common.overrides.end());
  const workflows::RunConfig config = workflows::load_config(common.config_path, overrides);
  workflows::ensure_output_dir(out_dir);
  workflows::ShearObserver observer;
  workflows::TriaxialRun run = workflows::run_triaxial(config, observer);
  if (save_sample) workflows::save_sample(out_dir + "/sample.h5", *run.sim, config);
  workflows::write_triaxial_outputs(out_dir, config, run);
  const auto& m = run.result.macro;
  std::printf(
      "E50 %.1f MPa  E0 %.1f MPa  nu %.3f  phi_peak %.2f deg  psi %.2f deg  q_peak %.1f kPa  "
      "q_residual %.1f kPa  porosity %.3f  (%lld steps, %.1f s, %.3g particle-steps/s)\n",
      m.E_MPa, m.E0_MPa, m.nu, m.phi_peak_deg, m.psi_deg, m.q_peak_kPa, m.q_residual_kPa,
      run.result.porosity_before_shear, (long long)run.result.steps, run.result.wall_s,
      run.result.particle_steps_per_s);
  std::printf("outputs: %s/{curve.csv, macro.json, run.h5}\n", out_dir.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"demcal: DEM triaxial tests, calibration and prediction for sands (moment law of "
               "Plassiard, Belheine & Donze)"};
  app.require_subcommand(1);
  app.set_version_flag("--version", DEMCAL_VERSION);

  // ---- triaxial ----
  CommonOptions tri_common;
  std::string tri_out;
  double confinement_kPa = 0, max_strain = 0;
  std::int64_t particles = 0;
  std::uint64_t seed = 0;
  int threads = 0;
  bool save_sample = false;
  auto* tri = app.add_subcommand("triaxial", "run one drained triaxial compression test");
  add_common(tri, tri_common);
  tri->add_option("--out", tri_out, "output folder")->required();
  auto* o_conf = tri->add_option("--confinement-kPa", confinement_kPa, "confining pressure [kPa]");
  auto* o_part = tri->add_option("--particles", particles, "number of spheres");
  auto* o_seed = tri->add_option("--seed", seed, "random seed of the sample");
  auto* o_thr = tri->add_option("--threads", threads, "OpenMP threads (0 = all)");
  auto* o_max = tri->add_option("--max-axial-strain", max_strain, "end of the shear (fraction)");
  tri->add_flag("--save-sample", save_sample, "also write the prepared sample to OUT/sample.h5");

  // ---- bench ----
  CommonOptions bench_common;
  workflows::BenchOptions bench_options;
  auto* bench = app.add_subcommand("bench", "particle-steps per second of the triaxial shear");
  add_common(bench, bench_common);
  bench->add_option("--particles", bench_options.particles, "number of spheres");
  bench->add_option("--steps", bench_options.steps, "timed steps");
  bench->add_option("--threads", bench_options.threads, "OpenMP threads");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }

  try {
    if (*tri) {
      std::vector<std::string> extra;
      if (*o_conf) extra.push_back("triaxial.confinement_kPa=" + std::to_string(confinement_kPa));
      if (*o_part) extra.push_back("sample.particles=" + std::to_string(particles));
      if (*o_seed) extra.push_back("sample.seed=" + std::to_string(seed));
      if (*o_thr) extra.push_back("engine.threads=" + std::to_string(threads));
      if (*o_max) extra.push_back("triaxial.max_axial_strain=" + std::to_string(max_strain));
      return run_triaxial_command(tri_common, tri_out, extra, save_sample);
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
