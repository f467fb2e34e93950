#include "workflows/io/state_io.hpp"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <stdexcept>

#include "viz/files.hpp"
#include "workflows/io/version.hpp"

namespace workflows {
namespace {

constexpr const char* kWallColumns = "position_m,control,velocity_m_s,target_Pa,force_N,integral_m_s";

std::vector<double> flatten(const std::vector<dem::Vec3>& v) {
  std::vector<double> out(3 * v.size());
  for (std::size_t i = 0; i < v.size(); ++i)
    for (int c = 0; c < 3; ++c) out[3 * i + c] = v[i][c];
  return out;
}

std::vector<dem::Vec3> unflatten(const std::vector<double>& f, std::size_t expected,
                                 const std::string& what, const std::string& file) {
  if (f.size() != 3 * expected)
    throw std::runtime_error(file + ": dataset " + what + " has " + std::to_string(f.size()) +
                             " values, expected " + std::to_string(3 * expected));
  std::vector<dem::Vec3> out(expected);
  for (std::size_t i = 0; i < expected; ++i) out[i] = dem::Vec3(f[3 * i], f[3 * i + 1], f[3 * i + 2]);
  return out;
}

template <class List, class Get>
std::vector<double> history_scalar(const List& list, Get get) {
  std::vector<double> v(list.history.size());
  for (std::size_t k = 0; k < v.size(); ++k) v[k] = get(list.history[k]);
  return v;
}

// A per-contact scalar written by format 2; zeros when reading a format-1 file.
std::vector<double> optional_scalar(const H5File& f, const std::string& dataset, std::size_t expected) {
  if (!f.exists(dataset)) return std::vector<double>(expected, 0.0);
  std::vector<double> v = f.read_doubles(dataset);
  if (v.size() != expected)
    throw std::runtime_error(f.path() + ": dataset " + dataset + " has " + std::to_string(v.size()) +
                             " values, expected " + std::to_string(expected));
  for (double x : v)
    if (!std::isfinite(x)) throw std::runtime_error(f.path() + ": dataset " + dataset + " is not finite");
  return v;
}

template <class List, class Get>
std::vector<double> history_field(const List& list, Get get) {
  std::vector<dem::Vec3> v(list.history.size());
  for (std::size_t k = 0; k < v.size(); ++k) v[k] = get(list.history[k]);
  return flatten(v);
}

}  // namespace

void write_state(H5File& f, const std::string& g, const dem::Simulation& sim) {
  const dem::Particles& p = sim.particles();
  f.create_group(g);
  f.set_attribute(g, "format_version", double(kStateFormatVersion));
  f.set_attribute(g, "steps", double(sim.steps_done()));
  f.set_attribute(g, "time_s", sim.time_s());
  f.set_attribute(g, "time_step_s", sim.time_step_s());
  f.set_attribute(g, "time_step_overlap_ratio", sim.time_step_overlap_ratio());
  f.set_attribute(g, "last_step_s", sim.last_step_s());
  f.set_attribute(g, "friction_deg", sim.law().material().mu_deg);
  f.write(g + "/particles/position_m", flatten(p.position), 3);
  f.write(g + "/particles/velocity_m_s", flatten(p.velocity), 3);
  f.write(g + "/particles/angular_velocity_rad_s", flatten(p.angular_velocity), 3);
  f.write(g + "/particles/rotation_rad", flatten(p.rotation), 3);
  f.write(g + "/particles/radius_m", p.radius);
  f.write(g + "/particles/dissipated_J", p.dissipated_J);
  f.write(g + "/particles/id", p.id);

  const dem::PairList& pl = sim.pairs();
  std::vector<std::int64_t> ab(2 * pl.size());
  for (std::size_t q = 0; q < pl.size(); ++q) {
    ab[2 * q] = pl.a[q];
    ab[2 * q + 1] = pl.b[q];
  }
  f.write(g + "/contacts/pair", ab, 2);
  f.write(g + "/contacts/shear_force_N", history_field(pl, [](auto& h) { return h.shear_force; }), 3);
  f.write(g + "/contacts/rolling_moment_Nm", history_field(pl, [](auto& h) { return h.rolling_moment; }), 3);
  f.write(g + "/contacts/normal", history_field(pl, [](auto& h) { return h.normal; }), 3);
  f.write(g + "/contacts/twist_moment_Nm", history_scalar(pl, [](auto& h) { return h.twist_moment; }));
  f.write(g + "/contacts/stiffness_scale", history_scalar(pl, [](auto& h) { return h.stiffness_scale; }));
  f.write(g + "/contacts/bond", history_scalar(pl, [](auto& h) { return h.bond; }));

  const dem::WallContactList& wl = sim.wall_contacts();
  std::vector<std::int64_t> pw(2 * wl.size());
  for (std::size_t e = 0; e < wl.size(); ++e) {
    pw[2 * e] = wl.particle[e];
    pw[2 * e + 1] = wl.wall[e];
  }
  f.write(g + "/wall_contacts/particle_wall", pw, 2);
  f.write(g + "/wall_contacts/shear_force_N", history_field(wl, [](auto& h) { return h.shear_force; }), 3);
  f.write(g + "/wall_contacts/normal", history_field(wl, [](auto& h) { return h.normal; }), 3);
  f.write(g + "/wall_contacts/stiffness_scale", history_scalar(wl, [](auto& h) { return h.stiffness_scale; }));

  std::vector<double> walls;
  for (const dem::Wall& w : sim.walls().walls) {
    walls.insert(walls.end(), {w.position_m, double(int(w.control)), w.velocity_m_s,
                               w.target_stress_Pa, w.normal_force_N, w.servo_integral_m_s});
  }
  f.write(g + "/walls/" + kWallColumns, walls, 6);
  f.set_attribute(g + "/walls", "servo_gain", sim.walls().servo.gain);
  f.set_attribute(g + "/walls", "servo_integral_gain", sim.walls().servo.integral_gain);
  f.set_attribute(g + "/walls", "servo_max_speed_m_s", sim.walls().servo.max_speed_m_s);
  f.set_attribute(g + "/walls", "friction_tan", sim.walls().friction_tan);
  f.set_attribute(g, "complete", "yes");
}

dem::Simulation read_state(const H5File& f, const std::string& g, const RunConfig& config) {
  if (!f.exists(g) || !f.has_attribute(g, "complete"))
    throw std::runtime_error(f.path() + ": no complete state in group " + g +
                             " (not a demcal file, or written only in part)");
  const double version = f.number_attribute(g, "format_version");
  // Format 1 lacks the extensions' history (twist, stiffness scale, bond): read as zeros.
  if (version != kStateFormatVersion && version != 1)
    throw std::runtime_error(f.path() + ": state format version " + std::to_string(version) +
                             ", this demcal reads 1 to " + std::to_string(kStateFormatVersion));
  const std::vector<double> radius = f.read_doubles(g + "/particles/radius_m");
  const std::size_t n = radius.size();
  dem::Particles p;
  for (std::size_t i = 0; i < n; ++i) p.add(dem::Vec3::Zero(), radius[i], config.material.density_kg_m3);
  p.position = unflatten(f.read_doubles(g + "/particles/position_m"), n, "position_m", f.path());
  p.velocity = unflatten(f.read_doubles(g + "/particles/velocity_m_s"), n, "velocity", f.path());
  p.angular_velocity = unflatten(f.read_doubles(g + "/particles/angular_velocity_rad_s"), n,
                                 "angular_velocity", f.path());
  p.rotation = unflatten(f.read_doubles(g + "/particles/rotation_rad"), n, "rotation", f.path());
  p.dissipated_J = f.read_doubles(g + "/particles/dissipated_J");
  p.id = f.read_ints(g + "/particles/id");
  if (p.dissipated_J.size() != n || p.id.size() != n)
    throw std::runtime_error(f.path() + ": particle arrays of different lengths in " + g);
  for (std::size_t i = 0; i < n; ++i)
    if (!p.position[i].allFinite() || !p.velocity[i].allFinite() || !(radius[i] > 0))
      throw std::runtime_error(f.path() + ": particle " + std::to_string(i) +
                               " has a non-finite position/velocity or a non-positive radius");

  dem::WallBox box;
  const std::vector<double> walls = f.read_doubles(g + "/walls/" + kWallColumns);
  if (walls.size() != 36) throw std::runtime_error(f.path() + ": walls dataset must be 6 x 6");
  for (int k = 0; k < 6; ++k) {
    dem::Wall& w = box.walls[k];
    const double* row = &walls[6 * k];
    if (!(row[1] >= 0 && row[1] <= 2))
      throw std::runtime_error(f.path() + ": wall " + std::to_string(k) + " has an unknown control");
    w.position_m = row[0];
    w.control = dem::WallControl(int(row[1]));
    w.velocity_m_s = row[2];
    w.target_stress_Pa = row[3];
    w.normal_force_N = row[4];
    w.servo_integral_m_s = row[5];
  }
  box.servo.gain = f.number_attribute(g + "/walls", "servo_gain");
  // Files written before the integral gain was saved used the default.
  if (f.has_attribute(g + "/walls", "servo_integral_gain"))
    box.servo.integral_gain = f.number_attribute(g + "/walls", "servo_integral_gain");
  box.servo.max_speed_m_s = f.number_attribute(g + "/walls", "servo_max_speed_m_s");
  box.friction_tan = f.number_attribute(g + "/walls", "friction_tan");

  auto check = [&](bool ok, const std::string& what) {
    if (!ok) throw std::runtime_error(f.path() + ": " + what + " (corrupt or foreign state)");
  };
  for (int axis = 0; axis < 3; ++axis) {
    const double lo = box.low(axis).position_m, hi = box.high(axis).position_m;
    check(std::isfinite(lo) && std::isfinite(hi) && lo < hi,
          "walls of axis " + std::to_string(axis) + " are not finite with low < high");
  }
  for (const dem::Wall& w : box.walls)
    check(std::isfinite(w.velocity_m_s) && std::isfinite(w.target_stress_Pa) &&
              std::isfinite(w.servo_integral_m_s) && std::isfinite(w.normal_force_N),
          "a wall velocity, target, force or servo memory is not finite");
  check(box.servo.gain > 0 && box.servo.gain <= 1, "walls servo_gain must be in (0, 1]");
  check(box.servo.integral_gain >= 0 && box.servo.integral_gain <= 0.1,
        "walls servo_integral_gain must be in [0, 0.1]");
  check(box.servo.max_speed_m_s >= 0 && std::isfinite(box.servo.max_speed_m_s),
        "walls servo_max_speed_m_s must be finite and >= 0");
  check(box.friction_tan >= 0 && std::isfinite(box.friction_tan),
        "walls friction_tan must be finite and >= 0");
  dem::Material m = config.material;
  m.mu_deg = f.number_attribute(g, "friction_deg");
  check(m.mu_deg >= 0 && m.mu_deg < 90, "friction_deg must be in [0, 90)");
  const double steps = f.number_attribute(g, "steps"), time_s = f.number_attribute(g, "time_s");
  check(steps >= 0 && steps < 9e18 && time_s >= 0 && std::isfinite(time_s),
        "steps and time_s must be finite and >= 0");
  dem::Simulation sim(std::move(p), box, m, config.engine);

  // Springs: rebuild CSR lists from the saved (sorted) pairs.
  dem::PairList pl;
  const std::vector<std::int64_t> ab = f.read_ints(g + "/contacts/pair");
  const std::size_t pairs = ab.size() / 2;
  const auto fs = unflatten(f.read_doubles(g + "/contacts/shear_force_N"), pairs, "shear_force", f.path());
  const auto mr = unflatten(f.read_doubles(g + "/contacts/rolling_moment_Nm"), pairs, "rolling_moment", f.path());
  const auto nn = unflatten(f.read_doubles(g + "/contacts/normal"), pairs, "normal", f.path());
  const auto twist = optional_scalar(f, g + "/contacts/twist_moment_Nm", pairs);
  const auto scale = optional_scalar(f, g + "/contacts/stiffness_scale", pairs);
  const auto bond = optional_scalar(f, g + "/contacts/bond", pairs);
  pl.first.assign(n + 1, 0);
  for (std::size_t q = 0; q < pairs; ++q) {
    if (ab[2 * q] < 0 || ab[2 * q] >= std::int64_t(n) || ab[2 * q + 1] <= ab[2 * q] ||
        ab[2 * q + 1] >= std::int64_t(n) || (q > 0 && ab[2 * q] < ab[2 * q - 2]))
      throw std::runtime_error(f.path() + ": contact " + std::to_string(q) + " is malformed");
    pl.a.push_back(std::int32_t(ab[2 * q]));
    pl.b.push_back(std::int32_t(ab[2 * q + 1]));
    dem::ContactHistory h;
    h.shear_force = fs[q];
    h.rolling_moment = mr[q];
    h.normal = nn[q];
    h.twist_moment = twist[q];
    h.stiffness_scale = scale[q];
    h.bond = bond[q];
    pl.history.push_back(h);
    ++pl.first[ab[2 * q] + 1];
  }
  for (std::size_t i = 0; i < n; ++i) pl.first[i + 1] += pl.first[i];

  dem::WallContactList wl;
  const std::vector<std::int64_t> pw = f.read_ints(g + "/wall_contacts/particle_wall");
  const std::size_t entries = pw.size() / 2;
  const auto wfs = unflatten(f.read_doubles(g + "/wall_contacts/shear_force_N"), entries, "wall shear", f.path());
  const auto wn = unflatten(f.read_doubles(g + "/wall_contacts/normal"), entries, "wall normal", f.path());
  const auto wscale = optional_scalar(f, g + "/wall_contacts/stiffness_scale", entries);
  wl.first.assign(n + 1, 0);
  for (std::size_t e = 0; e < entries; ++e) {
    if (pw[2 * e] < 0 || pw[2 * e] >= std::int64_t(n) || pw[2 * e + 1] < 0 || pw[2 * e + 1] > 5)
      throw std::runtime_error(f.path() + ": wall contact " + std::to_string(e) + " is malformed");
    wl.particle.push_back(std::int32_t(pw[2 * e]));
    wl.wall.push_back(std::int8_t(pw[2 * e + 1]));
    dem::ContactHistory h;
    h.shear_force = wfs[e];
    h.normal = wn[e];
    h.stiffness_scale = wscale[e];
    wl.history.push_back(h);
    ++wl.first[pw[2 * e] + 1];
  }
  for (std::size_t i = 0; i < n; ++i) wl.first[i + 1] += wl.first[i];
  // States written before the adaptive step was saved restart at the bound's step.
  const double step_ratio = f.has_attribute(g, "time_step_overlap_ratio")
                                ? f.number_attribute(g, "time_step_overlap_ratio")
                                : 0.0;
  const double last_step_s =
      f.has_attribute(g, "last_step_s") ? f.number_attribute(g, "last_step_s") : 0.0;
  check(std::isfinite(step_ratio) && step_ratio >= 0 && std::isfinite(last_step_s) && last_step_s >= 0,
        "time_step_overlap_ratio and last_step_s must be finite and >= 0");
  sim.restore(pl, wl, std::int64_t(steps), time_s, step_ratio, last_step_s);
  return sim;
}

void write_provenance(H5File& f, const RunConfig& config) {
  f.set_attribute("/", "demcal_version", demcal_version());
  f.set_attribute("/", "seed", std::to_string(config.sample.seed));
  f.set_attribute("/", "config_json", to_json(config).dump());
  f.set_attribute("/", "units", "SI in the state; kPa for stresses in the curve; strains as fractions");
}

void write_hdf5_atomically(const std::string& path, const std::function<void(H5File&)>& fill) {
  const std::string tmp = path + ".tmp";
  try {
    H5File f(tmp, H5File::Mode::create);
    fill(f);
    f.close();
    viz::commit_file(tmp, path);
  } catch (...) {
    std::error_code ec;
    std::filesystem::remove(tmp, ec);  // a full disk gets its space back; `path` is untouched
    throw;
  }
}

void save_sample(const std::string& path, const dem::Simulation& sim, const RunConfig& config) {
  write_hdf5_atomically(path, [&](H5File& f) {
    write_provenance(f, config);
    f.set_attribute("/", "kind", "demcal prepared sample");
    write_state(f, "/state", sim);
  });
}

dem::Simulation load_sample(const std::string& path, const RunConfig& config) {
  H5File f(path, H5File::Mode::read);
  return read_state(f, "/state", config);
}

}  // namespace workflows
