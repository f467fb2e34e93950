#include "workflows/triaxial_output.hpp"

#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "workflows/state_io.hpp"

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

void write_text_file(const std::string& path, const std::string& text) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary);
    out << text;
    out.flush();
    if (!out) throw std::runtime_error(path + ": cannot write (disk full or not writable?)");
  }
  commit_file(tmp, path);
}

void write_curve_csv(const std::string& path, const Curve& c) {
  std::ostringstream s;
  s << "axial_strain,volumetric_strain,q_kPa,sigma1_kPa,sigma3_kPa\n" << std::setprecision(10);
  for (std::size_t i = 0; i < c.size(); ++i)
    s << c.axial_strain[i] << ',' << c.volumetric_strain[i] << ',' << c.q_kPa[i] << ','
      << c.sigma1_kPa[i] << ',' << c.sigma3_kPa[i] << '\n';
  write_text_file(path, s.str());
}

nlohmann::json macro_json(const TriaxialResult& r, const RunConfig& config, std::size_t particles) {
  const MacroProperties& m = r.macro;
  nlohmann::json j;
  j["E_MPa"] = m.E_MPa;
  j["E0_MPa"] = m.E0_MPa;
  j["nu"] = m.nu;
  j["phi_peak_deg"] = m.phi_peak_deg;
  j["psi_deg"] = m.psi_deg;
  j["q_peak_kPa"] = m.q_peak_kPa;
  j["q_residual_kPa"] = m.q_residual_kPa;
  j["axial_strain_at_peak"] = m.axial_strain_at_peak;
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
  j["confinement_kPa"] = config.triaxial.confinement_kPa;
  j["preparation"] = {{"porosity", r.preparation.porosity},
                      {"preparation_mu_deg", r.preparation.preparation_mu_deg},
                      {"steps", r.preparation.steps}};
  j["provenance"] = {{"demcal_version", DEMCAL_VERSION},
                     {"seed", config.sample.seed},
                     {"config", to_json(config)}};
  return j;
}

void write_triaxial_outputs(const std::string& dir, const RunConfig& config, const TriaxialRun& run) {
  const TriaxialResult& r = run.result;
  write_curve_csv(dir + "/curve.csv", r.curve);
  const nlohmann::json macro = macro_json(r, config, run.sim->particles().size());
  write_text_file(dir + "/macro.json", macro.dump(2) + "\n");

  const std::string path = dir + "/run.h5", tmp = path + ".tmp";
  {
    H5File f(tmp, H5File::Mode::create);
    write_provenance(f, config);
    f.set_attribute("/", "kind", "demcal triaxial run");
    const Curve& c = r.curve;
    f.write("/curve/axial_strain", c.axial_strain);
    f.write("/curve/volumetric_strain", c.volumetric_strain);
    f.write("/curve/q_kPa", c.q_kPa);
    f.write("/curve/sigma1_kPa", c.sigma1_kPa);
    f.write("/curve/sigma3_kPa", c.sigma3_kPa);
    f.set_attribute("/curve", "units", "strains as fractions (compression and contraction +); stresses kPa");
    f.create_group("/macro");
    for (const auto& [key, value] : macro.items())
      if (value.is_number()) f.set_attribute("/macro", key, value.get<double>());
    f.set_attribute("/macro", "units", "E_MPa, E0_MPa in MPa; angles deg; q kPa; wall_s s");
    write_state(f, "/state", *run.sim);
    f.set_attribute("/", "complete", "yes");
  }
  commit_file(tmp, path);
}

}  // namespace workflows
