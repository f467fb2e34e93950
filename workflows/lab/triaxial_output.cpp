#include "workflows/lab/triaxial_output.hpp"

#include <cmath>
#include <filesystem>
#include <functional>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>
#include <utility>

#include "viz/files.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/io/version.hpp"
#include "workflows/io/whole_number.hpp"

namespace workflows {

void ensure_output_dir(const std::string& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  const std::string probe = dir + "/.demcal-write-test";
  std::ofstream out(probe);
  if (ec || !out)
    throw std::runtime_error(dir + ": output folder cannot be created or written" +
                             (ec ? " (" + ec.message() + ")" : std::string()));
  out.close();
  std::filesystem::remove(probe, ec);
}

void write_curve_csv(const std::string& path, const dem::Curve& c) {
  std::ostringstream s;
  const char* sep = "";
  for (const auto& [name, column] : dem::kCurveColumns) s << std::exchange(sep, ",") << name;
  s << '\n' << std::setprecision(10);
  for (std::size_t i = 0; i < c.size(); ++i) {
    sep = "";
    for (const auto& [name, column] : dem::kCurveColumns) s << std::exchange(sep, ",") << (c.*column)[i];
    s << '\n';
  }
  viz::write_file_atomically(path, s.str());
}

nlohmann::json to_json(const MacroProperties& m) {
  nlohmann::json j = nlohmann::json::object();
  for (const MacroField& f : kMacroFields) j[f.key] = m.*f.value;
  return j;
}

nlohmann::json macro_json(const TriaxialResult& r, const RunConfig& config, std::size_t particles) {
  nlohmann::json j = to_json(r.macro);
  j["porosity"] = r.porosity_before_shear;
  j["coordination"] = r.coordination_before_shear;
  j["particles"] = particles;
  j["steps"] = r.steps;
  j["shear_steps"] = r.shear_steps;
  j["wall_s"] = r.wall_s;
  j["shear_wall_s"] = r.shear_wall_s;
  j["particle_steps_per_s"] = r.particle_steps_per_s;
  j["max_sigma3_deviation"] = r.max_sigma3_deviation;
  j["strain_rate_per_s"] = r.strain_rate_per_s;
  j["time_step_s"] = r.time_step_s;
  j["mean_time_step_s"] = r.mean_time_step_s;
  j["confinement_kPa"] = config.triaxial.confinement_kPa;
  j["ended_at_axial_strain"] = r.curve.axial_strain.empty() ? 0.0 : r.curve.axial_strain.back();
  if (!r.macro.unresolved.empty()) j["unresolved"] = r.macro.unresolved;
  nlohmann::json& prep = j["preparation"];
  prep = {{"porosity", r.preparation.porosity},
          {"core_porosity", r.preparation.core_porosity},
          {"porosity_by_depth", {{"shell_radii", kDepthShellRadii},
                                 {"from_the_walls_in", r.preparation.porosity_by_depth}}},
          {"steps", r.preparation.steps}};
  // A loaded sample was prepared elsewhere: its file holds that preparation's provenance.
  if (r.preparation.loaded) {
    prep["loaded_from"] = config.sample.load_from;
  } else {
    prep["preparation_mu_deg"] = r.preparation.preparation_mu_deg;
    prep["compactions"] = r.preparation.compactions;
  }
  j["provenance"] = {{"demcal_version", demcal_version()},
                     {"seed", config.sample.seed},
                     {"config", to_json(config)}};
  return j;
}

namespace {
// curve.csv, macro.json and run.h5, each at staged(name).
void write_staged_outputs(const std::function<std::string(const std::string&)>& staged,
                          const RunConfig& config, const TriaxialRun& run) {
  const TriaxialResult& r = run.result;
  write_curve_csv(staged("curve.csv"), r.curve);
  const nlohmann::json macro = macro_json(r, config, run.sim->particles().size());
  viz::write_file_atomically(staged("macro.json"), macro.dump(2) + "\n");

  write_hdf5_atomically(staged("run.h5"), [&](H5File& f) {
    write_provenance(f, config);
    f.set_attribute("/", "kind", "demcal triaxial run");
    for (const auto& [name, column] : dem::kCurveColumns) f.write(std::string("/curve/") + name, r.curve.*column);
    f.set_attribute("/curve", "units", "strains as fractions (compression and contraction +); stresses kPa");
    f.create_group("/macro");
    for (const auto& [key, value] : macro.items())
      if (value.is_number()) f.set_attribute("/macro", key, value.get<double>());
    f.set_attribute("/macro", "units", "E_MPa, E0_MPa in MPa; angles deg; q kPa; wall_s s");
    write_state(f, "/state", *run.sim);
    f.set_attribute("/", "complete", "yes");
  });
}
}  // namespace

void write_triaxial_outputs(const std::string& dir, const RunConfig& config, const TriaxialRun& run) {
  // All three or none: each is written under a staging name and renamed once all are written,
  // so that a failure (a full disk) leaves the folder's earlier results, or its checkpoint, as
  // they were, never a mix of two runs.
  const std::vector<std::string> names = {"curve.csv", "macro.json", "run.h5"};
  auto staged = [&](const std::string& name) { return dir + "/" + name + ".new"; };
  try {
    write_staged_outputs(staged, config, run);
  } catch (...) {
    std::error_code ec;
    for (const std::string& name : names) std::filesystem::remove(staged(name), ec);
    throw;
  }
  for (const std::string& name : names) viz::commit_file(staged(name), dir + "/" + name);
}

void write_checkpoint(const std::string& dir, const RunConfig& config, const dem::Simulation& sim,
                      const ShearProgress& p) {
  write_hdf5_atomically(dir + "/run.h5", [&](H5File& f) {
    write_provenance(f, config);
    f.set_attribute("/", "kind", "demcal triaxial checkpoint");
    f.set_attribute("/", "complete", "no");
    for (const auto& [name, column] : dem::kCurveColumns)
      f.write(std::string("/checkpoint/curve/") + name, p.curve.*column);
    const std::string g = "/checkpoint";
    f.set_attribute(g, "initial_height_m", p.initial_height_m);
    f.set_attribute(g, "initial_volume_m3", p.initial_volume_m3);
    f.set_attribute(g, "next_record_strain", p.next_record_strain);
    f.set_attribute(g, "steps_at_start", double(p.steps_at_start));
    f.set_attribute(g, "time_at_start_s", p.time_at_start_s);
    f.set_attribute(g, "max_sigma3_deviation", p.max_sigma3_deviation);
    f.set_attribute(g, "porosity_before_shear", p.porosity_before_shear);
    f.set_attribute(g, "coordination_before_shear", p.coordination_before_shear);
    write_state(f, "/checkpoint/state", sim);
  });
}

Checkpoint read_checkpoint(const std::string& dir) {
  const std::string path = dir + "/run.h5";
  H5File f(path, H5File::Mode::read);
  if (!f.exists("/checkpoint"))
    throw std::runtime_error(path + ": holds no checkpoint (the run finished, or was not started "
                             "with --checkpoint-every-strain and not interrupted)");
  Checkpoint c;
  c.config = config_from_json(nlohmann::json::parse(f.string_attribute("/", "config_json")), path);
  const std::string g = "/checkpoint";
  for (const auto& [name, column] : dem::kCurveColumns)
    c.progress.curve.*column = f.read_doubles(g + "/curve/" + name);
  if (c.progress.curve.size() == 0) throw std::runtime_error(path + ": checkpoint curve is empty");
  c.progress.initial_height_m = f.number_attribute(g, "initial_height_m");
  c.progress.initial_volume_m3 = f.number_attribute(g, "initial_volume_m3");
  c.progress.next_record_strain = f.number_attribute(g, "next_record_strain");
  c.progress.steps_at_start = f.whole_number_attribute(g, "steps_at_start", 0, kMaxExactCount);
  // Checkpoints written before the clock was kept had a fixed step: the start's time from it.
  c.progress.time_at_start_s =
      f.has_attribute(g, "time_at_start_s")
          ? f.number_attribute(g, "time_at_start_s")
          : f.number_attribute(g + "/state", "time_s") -
                (f.number_attribute(g + "/state", "steps") - double(c.progress.steps_at_start)) *
                    f.number_attribute(g + "/state", "time_step_s");
  if (!std::isfinite(c.progress.time_at_start_s))
    throw std::runtime_error(path + ": checkpoint time_at_start_s is not finite");
  c.progress.max_sigma3_deviation = f.number_attribute(g, "max_sigma3_deviation");
  c.progress.porosity_before_shear = f.number_attribute(g, "porosity_before_shear");
  c.progress.coordination_before_shear = f.number_attribute(g, "coordination_before_shear");
  c.sim = std::make_unique<dem::Simulation>(read_state(f, "/checkpoint/state", c.config));
  return c;
}

}  // namespace workflows
