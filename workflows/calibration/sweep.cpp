#include "workflows/calibration/sweep.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <limits>
#include <set>
#include <sstream>
#include <stdexcept>
#include <omp.h>

#include "viz/files.hpp"
#include "workflows/calibration/side_by_side.hpp"
#include "workflows/io/hash.hpp"
#include "workflows/io/hdf5_file.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/io/whole_number.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr const char* kStoreKind = "demcal sweep";
constexpr const char* kPointKind = "demcal sweep point";
constexpr const char* kManifestFormat = "demcal.sweep";
constexpr auto kStorePointsMax = static_cast<std::int64_t>(kMaxSweepPoints);

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// The run config as far as it decides results: without its source, thread count (1 and 2
// threads give identical runs), the sample path (the store may move) and the output cadence.
json result_relevant_config(const json& config) {
  json j = config;
  j.erase("source");
  j.erase("output");
  if (j.contains("engine")) j["engine"].erase("threads");
  if (j.contains("sample")) j["sample"].erase("load_from");
  // Keys added after stores existed are dropped at the value that behaves as before they did
  // (no guess, the walls' compaction, the box's porosity, a test to its full strain), so the
  // stores and samples made then keep their identity; where the porosity is measured does not
  // matter without a target.
  struct AddedLater {
    const char* section;
    const char* key;
    json as_before;
  };
  const AddedLater added_later[] = {{"sample", "preparation_mu_guess_deg", 0.0},
                                    {"sample", "compaction", "walls"},
                                    {"sample", "porosity_region", "box"},
                                    {"triaxial", "end_after_features_strain", 0.0}};
  for (const auto& [section, key, as_before] : added_later)
    if (j.contains(section) && j[section].contains(key) && j[section][key] == as_before)
      j[section].erase(key);
  if (j.contains("sample") && j["sample"].value("target_porosity", 0.0) == 0)
    j["sample"].erase("porosity_region");
  return j;
}

}  // namespace

json parameter_space_json(const surrogate::ParameterSpace& space) {
  json dims = json::array();
  for (const auto& d : space.dimensions)
    dims.push_back({{"name", d.name},
                    {"low", d.low},
                    {"high", d.high},
                    {"scale", std::string(surrogate::to_string(d.scale))},
                    {"fixed", d.fixed_value ? json(*d.fixed_value) : json(nullptr)}});
  return dims;
}

surrogate::ParameterSpace parameter_space_from_json(const json& dims, const std::string& source) {
  surrogate::ParameterSpace space;
  try {
    for (const json& d : dims) {
      surrogate::Dimension dim;
      dim.name = d.at("name").get<std::string>();
      dim.low = d.at("low").get<double>();
      dim.high = d.at("high").get<double>();
      dim.scale = surrogate::parse_scale(d.at("scale").get<std::string>());
      if (!d.at("fixed").is_null()) dim.fixed_value = d.at("fixed").get<double>();
      space.dimensions.push_back(dim);
    }
  } catch (const std::exception& e) {
    throw std::runtime_error(source + ": malformed parameter list in the design (" + e.what() +
                             ")");
  }
  if (auto problem = space.validate()) throw std::runtime_error(source + ": " + *problem);
  return space;
}

namespace {

std::vector<std::string> names_of(const surrogate::ParameterSpace& space) {
  std::vector<std::string> names;
  for (const auto& d : space.dimensions) names.push_back(d.name);
  return names;
}

std::string join(const std::vector<std::string>& parts, const std::string& separator) {
  std::string out;
  for (const auto& p : parts) out += (out.empty() ? "" : separator) + p;
  return out;
}

std::vector<std::string> split(const std::string& text, char separator) {
  std::vector<std::string> parts;
  std::string part;
  std::istringstream in(text);
  while (std::getline(in, part, separator))
    if (!part.empty()) parts.push_back(part);
  return parts;
}

// Up to `max` leaf paths where a and b differ, "design.points: 10 vs 12".
void differences(const json& a, const json& b, const std::string& path,
                 std::vector<std::string>& out, std::size_t max) {
  if (out.size() >= max || a == b) return;
  const std::string here = path.empty() ? "(root)" : path;
  if (a.is_object() && b.is_object()) {
    for (const auto& [key, value] : a.items()) {
      const std::string sub = path.empty() ? key : path + "." + key;
      if (!b.contains(key)) {
        if (out.size() < max) out.push_back(sub + ": only in the store");
      } else {
        differences(value, b[key], sub, out, max);
      }
    }
    for (const auto& [key, value] : b.items())
      if (!a.contains(key) && out.size() < max)
        out.push_back((path.empty() ? key : path + "." + key) + ": only in this command");
    return;
  }
  if (a.is_array() && b.is_array() && a.size() == b.size()) {
    for (std::size_t i = 0; i < a.size(); ++i)
      differences(a[i], b[i], path + "[" + std::to_string(i) + "]", out, max);
    return;
  }
  if (a.is_array() && b.is_array()) {
    out.push_back(here + ": " + std::to_string(a.size()) + " entries in the store vs " +
                  std::to_string(b.size()) + " in this command");
    return;
  }
  out.push_back(here + ": " + a.dump() + " in the store vs " + b.dump() + " in this command");
}

std::string describe_differences(const json& stored, const json& wanted) {
  std::vector<std::string> diffs;
  differences(stored, wanted, "", diffs, 6);
  return diffs.empty() ? "(no visible difference)" : join(diffs, "; ");
}

std::string point_file_name(std::size_t index) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "point_%06zu.h5", index);
  return buffer;
}

std::string point_group(std::size_t index) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "/points/%06zu", index);
  return buffer;
}

SweepPlan finish_plan(surrogate::ParameterSpace space, std::vector<SweepPoint> points,
                      json identity, const RunConfig& run) {
  if (points.size() > kMaxSweepPoints)
    throw std::invalid_argument("a sweep of " + std::to_string(points.size()) +
                                " points exceeds the limit of one store (" +
                                std::to_string(kMaxSweepPoints) + " points)");
  json point_list = json::array();
  for (const SweepPoint& p : points) {
    json entry = {{"unit", p.unit}, {"confinement_kPa", p.confinement_kPa}};
    if (p.seed && *p.seed != run.sample.seed) entry["seed"] = *p.seed;  // the run's own: as before
    point_list.push_back(std::move(entry));
  }
  identity["format"] = kManifestFormat;
  identity["version"] = kSweepFormatVersion;
  identity["parameters"] = parameter_space_json(space);
  identity["points"] = std::move(point_list);
  identity["run"] = result_relevant_config(to_json(run));
  SweepPlan plan;
  plan.space = std::move(space);
  plan.points = std::move(points);
  plan.hash = fnv1a_hex(identity.dump());
  plan.identity = std::move(identity);
  return plan;
}

void check_space(const surrogate::ParameterSpace& space) {
  if (auto problem = space.validate()) throw std::invalid_argument("parameter space: " + *problem);
}

// ---- point files ---------------------------------------------------------------------------

void write_curve(H5File& f, const std::string& g, const dem::Curve& c) {
  if (c.size() == 0) return;
  f.write(g + "/curve/axial_strain", c.axial_strain);
  f.write(g + "/curve/volumetric_strain", c.volumetric_strain);
  f.write(g + "/curve/q_kPa", c.q_kPa);
  if (!c.sigma1_kPa.empty()) f.write(g + "/curve/sigma1_kPa", c.sigma1_kPa);
  if (!c.sigma3_kPa.empty()) f.write(g + "/curve/sigma3_kPa", c.sigma3_kPa);
}

dem::Curve read_curve(const H5File& f, const std::string& g) {
  dem::Curve c;
  if (!f.exists(g + "/curve")) return c;
  c.axial_strain = f.read_doubles(g + "/curve/axial_strain");
  c.volumetric_strain = f.read_doubles(g + "/curve/volumetric_strain");
  c.q_kPa = f.read_doubles(g + "/curve/q_kPa");
  if (f.exists(g + "/curve/sigma1_kPa")) c.sigma1_kPa = f.read_doubles(g + "/curve/sigma1_kPa");
  if (f.exists(g + "/curve/sigma3_kPa")) c.sigma3_kPa = f.read_doubles(g + "/curve/sigma3_kPa");
  return c;
}

void write_point(H5File& f, const std::string& g, const StoredPoint& p, const std::string& hash) {
  f.create_group(g);
  f.set_attribute(g, "status", std::string(to_string(p.status)));
  f.set_attribute(g, "reason", p.reason);
  f.set_attribute(g, "index", double(p.index));
  f.set_attribute(g, "seed", std::to_string(p.seed));
  f.set_attribute(g, "wall_s", p.wall_s);
  f.set_attribute(g, "confinement_kPa", p.confinement_kPa);
  f.set_attribute(g, "steps", double(p.steps));
  f.set_attribute(g, "design_hash", hash);
  f.write(g + "/unit", p.unit);
  f.write(g + "/physical", p.physical);
  std::vector<std::string> names;
  f.create_group(g + "/outputs");
  for (const auto& [name, value] : p.outputs) {
    names.push_back(name);
    f.set_attribute(g + "/outputs", name, value);
  }
  f.set_attribute(g + "/outputs", "names", join(names, ","));
  write_curve(f, g, p.curve);
  f.set_attribute(g, "complete", "yes");
}

PointStatus parse_status(const std::string& text, const std::string& where) {
  if (text == "ok") return PointStatus::kOk;
  if (text == "failed") return PointStatus::kFailed;
  if (text == "missing") return PointStatus::kMissing;
  throw std::runtime_error(where + ": unknown point status '" + text + "'");
}

StoredPoint read_point(const H5File& f, const std::string& g, bool with_curve) {
  const std::string where = f.path() + " " + g;
  if (!f.exists(g) || !f.has_attribute(g, "complete"))
    throw std::runtime_error(where + ": no complete sweep point (written only in part?)");
  StoredPoint p;
  p.status = parse_status(f.string_attribute(g, "status"), where);
  p.reason = f.string_attribute(g, "reason");
  p.index = static_cast<std::size_t>(f.whole_number_attribute(g, "index", 0, kStorePointsMax - 1));
  p.seed = std::stoull(f.string_attribute(g, "seed"));
  p.wall_s = f.number_attribute(g, "wall_s");
  p.confinement_kPa = f.number_attribute(g, "confinement_kPa");
  p.steps = f.whole_number_attribute(g, "steps", 0, kMaxExactCount);
  p.unit = f.read_doubles(g + "/unit");
  p.physical = f.read_doubles(g + "/physical");
  for (const std::string& name : split(f.string_attribute(g + "/outputs", "names"), ','))
    p.outputs[name] = f.number_attribute(g + "/outputs", name);
  if (with_curve) p.curve = read_curve(f, g);
  return p;
}

// ---- the store's identity ------------------------------------------------------------------

json read_manifest(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path.string() + ": cannot read the sweep's design file");
  try {
    json j = json::parse(in);
    if (!j.is_object() || j.value("format", "") != kManifestFormat || !j.contains("hash") ||
        !j.contains("identity"))
      throw std::runtime_error("not a demcal sweep design file");
    return j;
  } catch (const std::exception& e) {
    throw std::runtime_error(path.string() + ": corrupt or foreign sweep design file (" +
                             e.what() + "); cannot tell which design this store holds");
  }
}

// Makes `dir` a store of `plan`: a new store gets the manifest; a store of another design is
// refused or superseded.
void claim_store(const fs::path& dir, const SweepPlan& plan, const SweepOptions& options) {
  const fs::path manifest = dir / "sweep_design.json";
  std::optional<std::string> other_hash;
  std::string detail;
  if (fs::exists(manifest)) {
    const json stored = read_manifest(manifest);
    if (stored["hash"] == plan.hash) {
      fs::create_directories(dir / "points");
      return;
    }
    other_hash = stored["hash"].get<std::string>();
    detail = describe_differences(stored["identity"], plan.identity);
  } else if (fs::exists(dir / "sweep.h5") ||
             (fs::exists(dir / "points") && !fs::is_empty(dir / "points"))) {
    other_hash = "unknown";
    detail = "it has points but no sweep_design.json";
  }
  if (other_hash) {
    if (!options.supersede_foreign)
      throw std::runtime_error(dir.string() + " holds a sweep of another design (store " +
                               *other_hash + ", this command " + plan.hash + "): " + detail +
                               ". Points are not mixed across designs: choose another --out, or "
                               "rerun with the store's own settings");
    const fs::path aside = dir.string() + ".superseded-" + *other_hash;
    std::error_code ec;
    fs::remove_all(aside, ec);
    fs::rename(dir, aside);
    if (!options.quiet)
      std::fprintf(stderr, "%s: the design changed (%s); the old store is kept in %s\n",
                   options.label.c_str(), detail.c_str(), aside.string().c_str());
    ensure_output_dir(dir.string());
  }
  fs::create_directories(dir / "points");
  const json doc = {{"format", kManifestFormat},
                    {"version", kSweepFormatVersion},
                    {"hash", plan.hash},
                    {"identity", plan.identity}};
  viz::write_file_atomically(manifest.string(), doc.dump(1) + "\n");
}

struct ForeignPoint : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// The finished point at `path`, if it is one of this plan's: nullopt when the file is absent,
// and also when it is unreadable (then moved aside with a warning, to be recomputed).
std::optional<StoredPoint> committed_point(const fs::path& path, const SweepPlan& plan,
                                           std::size_t index, const SweepOptions& options) {
  if (!fs::exists(path)) return std::nullopt;
  try {
    H5File f(path.string(), H5File::Mode::read);
    if (!f.has_attribute("/", "kind") || f.string_attribute("/", "kind") != kPointKind)
      throw std::runtime_error("not a demcal sweep point");
    StoredPoint p = read_point(f, "/point", true);
    const std::string hash = f.string_attribute("/point", "design_hash");
    if (hash != plan.hash)
      throw ForeignPoint(path.string() + " belongs to another design (" + hash +
                             ", this store " + plan.hash +
                             "): points are not mixed across designs; remove the file");
    if (p.index != index)
      throw ForeignPoint(path.string() + " holds point " + std::to_string(p.index) +
                             ", not " + std::to_string(index) + "; remove the file");
    return p;
  } catch (const ForeignPoint&) {
    throw;
  } catch (const std::exception& e) {
    const fs::path aside = path.string() + ".corrupt";
    std::error_code ec;
    fs::rename(path, aside, ec);
    if (!options.quiet)
      std::fprintf(stderr, "%s: point %zu: %s is unreadable (%s); moved to %s, recomputing\n",
                   options.label.c_str(), index, path.string().c_str(), e.what(),
                   aside.string().c_str());
    return std::nullopt;
  }
}

void commit_point(const fs::path& path, const StoredPoint& p, const SweepPlan& plan,
                  const RunConfig& run) {
  write_hdf5_atomically(path.string(), [&](H5File& f) {
    write_provenance(f, run);
    f.set_attribute("/", "kind", kPointKind);
    write_point(f, "/point", p, plan.hash);
  });
}

// The wall time the earlier calls on this store spent (0 if none was recorded, or the file is
// not this plan's or unreadable: it is rewritten from the points' files either way).
double earlier_calls_wall_s(const std::string& path, const SweepPlan& plan) {
  if (!fs::exists(path)) return 0;
  try {
    H5File f(path, H5File::Mode::read);
    if (!f.has_attribute("/", "design_hash") || f.string_attribute("/", "design_hash") != plan.hash ||
        !f.has_attribute("/", "wall_s_all_calls"))
      return 0;
    const double s = f.number_attribute("/", "wall_s_all_calls");
    return std::isfinite(s) && s > 0 ? s : 0;
  } catch (const std::exception&) {
    return 0;
  }
}

void write_store(const fs::path& dir, const SweepPlan& plan, const RunConfig& run,
                 const std::vector<StoredPoint>& points, SweepSummary& summary) {
  const std::string path = (dir / "sweep.h5").string();
  summary.wall_s_all_calls = earlier_calls_wall_s(path, plan) + summary.wall_s;
  const std::vector<std::string> names = names_of(plan.space);
  std::vector<std::string> properties;
  for (const StoredPoint& p : points)
    for (const auto& [name, value] : p.outputs)
      if (std::find(properties.begin(), properties.end(), name) == properties.end())
        properties.push_back(name);
  write_hdf5_atomically(path, [&](H5File& f) {
    write_provenance(f, run);
    f.set_attribute("/", "kind", kStoreKind);
    f.set_attribute("/", "format_version", double(kSweepFormatVersion));
    f.set_attribute("/", "design_hash", plan.hash);
    f.set_attribute("/", "design_json", plan.identity.dump());
    f.set_attribute("/", "parameter_names", join(names, ","));
    f.set_attribute("/", "property_names", join(properties, ","));
    f.set_attribute("/", "n_points", double(points.size()));
    f.set_attribute("/", "n_ok", double(summary.n_ok));
    f.set_attribute("/", "n_failed", double(summary.n_failed));
    f.set_attribute("/", "n_missing", double(summary.n_missing));
    f.set_attribute("/", "wall_s_all_calls", summary.wall_s_all_calls);
    // Column tables beside the per-point groups, for h5py/pandas readers.
    std::vector<double> unit, physical, wall;
    std::vector<std::int64_t> status;
    std::map<std::string, std::vector<double>> columns;
    for (const StoredPoint& p : points) {
      write_point(f, point_group(p.index), p, plan.hash);
      unit.insert(unit.end(), p.unit.begin(), p.unit.end());
      physical.insert(physical.end(), p.physical.begin(), p.physical.end());
      wall.push_back(p.wall_s);
      status.push_back(p.status == PointStatus::kOk ? 1 : p.status == PointStatus::kFailed ? 0 : -1);
      for (const std::string& name : properties) {
        auto it = p.outputs.find(name);
        columns[name].push_back(p.status == PointStatus::kOk && it != p.outputs.end() ? it->second
                                                                                      : kNaN);
      }
    }
    f.write("/table/unit", unit, names.size());
    f.write("/table/physical", physical, names.size());
    f.write("/table/status", status);
    f.write("/table/wall_s", wall);
    for (const auto& [name, column] : columns) f.write("/table/" + name, column);
    f.set_attribute("/table", "columns", join(names, ","));
    f.set_attribute("/table", "status_codes", "1 ok, 0 failed, -1 missing");
    f.set_attribute("/", "complete", "yes");
  });
  summary.store_path = path;
}

std::string format_outputs(const std::map<std::string, double>& outputs) {
  std::ostringstream s;
  int shown = 0;
  for (const char* key : {"E_MPa", "nu", "phi_peak_deg", "psi_deg"}) {
    auto it = outputs.find(key);
    if (it == outputs.end()) continue;
    s << "  " << key << " " << std::setprecision(4) << it->second;
    ++shown;
  }
  for (auto it = outputs.begin(); shown == 0 && it != outputs.end() && shown < 3; ++it, ++shown)
    s << "  " << it->first << " " << std::setprecision(4) << it->second;
  return s.str();
}

}  // namespace

// ---- names ---------------------------------------------------------------------------------

std::string property_unit(std::string_view property) {
  auto ends_with = [&](std::string_view suffix) {
    return property.size() >= suffix.size() &&
           property.substr(property.size() - suffix.size()) == suffix;
  };
  if (ends_with("_MPa")) return "MPa";
  if (ends_with("_kPa")) return "kPa";
  if (ends_with("_Pa")) return "Pa";
  if (ends_with("_deg")) return "deg";
  if (property == "nu" || property == "porosity" || property == "alpha" || property == "beta_r" ||
      property == "eta_r" || ends_with("_strain") || ends_with("_strain_at_peak"))
    return "1";
  return "";
}

std::string_view to_string(DesignKind kind) {
  switch (kind) {
    case DesignKind::kLatinHypercube: return "lhs";
    case DesignKind::kSobol: return "sobol";
    case DesignKind::kOneAtATime: return "oat";
  }
  return "lhs";
}

DesignKind parse_design_kind(std::string_view text) {
  if (text == "lhs") return DesignKind::kLatinHypercube;
  if (text == "sobol") return DesignKind::kSobol;
  if (text == "oat") return DesignKind::kOneAtATime;
  throw std::invalid_argument("unknown design kind '" + std::string(text) +
                              "' (expected lhs, sobol or oat)");
}

std::string_view to_string(PointStatus status) {
  switch (status) {
    case PointStatus::kOk: return "ok";
    case PointStatus::kFailed: return "failed";
    case PointStatus::kMissing: return "missing";
  }
  return "missing";
}

double SweepPoint::value(std::string_view name) const {
  for (std::size_t i = 0; i < names.size(); ++i)
    if (names[i] == name) return physical.at(i);
  throw std::out_of_range("sweep point has no parameter '" + std::string(name) + "'");
}

std::size_t SweepStore::count(PointStatus status) const {
  return static_cast<std::size_t>(std::count_if(
      points.begin(), points.end(), [&](const StoredPoint& p) { return p.status == status; }));
}

// ---- plans ---------------------------------------------------------------------------------

SweepPlan make_design_plan(const surrogate::ParameterSpace& space, const DesignSpec& design,
                           const RunConfig& run, const std::vector<double>& base) {
  check_space(space);
  const std::size_t n_free = space.free_count();
  if (n_free == 0) throw std::invalid_argument("parameter space: every parameter is fixed");
  std::size_t n = design.points;
  if (design.kind == DesignKind::kOneAtATime) {
    if (design.levels < 2) throw std::invalid_argument("[design] levels must be at least 2");
    n = 1 + n_free * static_cast<std::size_t>(design.levels);
  }
  if (n == 0) throw std::invalid_argument("[design] points must be at least 1");
  if (n > kMaxSweepPoints)
    throw std::invalid_argument("a design of " + std::to_string(n) +
                                " points exceeds the limit of one store (" +
                                std::to_string(kMaxSweepPoints) + " points)");
  std::vector<surrogate::UnitPoint> unit;
  json design_json = {{"kind", std::string(to_string(design.kind))}, {"points", n}};
  switch (design.kind) {
    case DesignKind::kLatinHypercube: {
      surrogate::LatinHypercubeOptions o;
      o.n_points = n;
      o.seed = design.seed;
      unit = surrogate::latin_hypercube(space, o);
      design_json["seed"] = design.seed;
      break;
    }
    case DesignKind::kSobol:
      unit = surrogate::sobol(space, n);
      break;
    case DesignKind::kOneAtATime: {
      const std::vector<double> b = base.empty() ? space.centre_physical() : base;
      unit = surrogate::one_at_a_time(space, b, design.levels);
      design_json["levels"] = design.levels;
      design_json["base"] = b;
      break;
    }
  }
  std::vector<SweepPoint> points;
  const std::vector<std::string> names = names_of(space);
  for (std::size_t i = 0; i < unit.size(); ++i)
    points.push_back({i, names, unit[i], space.to_physical(unit[i]), run.triaxial.confinement_kPa,
                      std::nullopt});
  return finish_plan(space, std::move(points), {{"design", design_json}}, run);
}

SweepPlan make_point_plan(const surrogate::ParameterSpace& space,
                          const std::vector<std::vector<double>>& physical,
                          const std::vector<double>& confinements_kPa, const RunConfig& run,
                          const std::string& label, const std::vector<std::uint64_t>& seeds) {
  check_space(space);
  if (physical.size() != confinements_kPa.size())
    throw std::invalid_argument("make_point_plan: one confinement per point is needed");
  if (!seeds.empty() && seeds.size() != physical.size())
    throw std::invalid_argument("make_point_plan: one seed per point is needed");
  std::vector<SweepPoint> points;
  const std::vector<std::string> names = names_of(space);
  for (std::size_t i = 0; i < physical.size(); ++i) {
    if (physical[i].size() != space.size())
      throw std::invalid_argument("make_point_plan: point " + std::to_string(i) + " has " +
                                  std::to_string(physical[i].size()) + " values, expected " +
                                  std::to_string(space.size()));
    if (!(confinements_kPa[i] > 0))
      throw std::invalid_argument("make_point_plan: confinement must be > 0 kPa");
    points.push_back({i, names, space.to_unit(physical[i]), physical[i], confinements_kPa[i],
                      seeds.empty() ? std::nullopt : std::optional<std::uint64_t>(seeds[i])});
  }
  return finish_plan(space, std::move(points), {{"design", {{"kind", "points"}, {"label", label}}}},
                     run);
}

// ---- running -------------------------------------------------------------------------------

namespace {

// One evaluation as the store records it; an evaluator's std::exception makes a failed point.
StoredPoint evaluate_point(const SweepPoint& sp, const RunConfig& run,
                           const PointEvaluator& evaluate) {
  StoredPoint p;
  p.index = sp.index;
  p.unit = sp.unit;
  p.physical = sp.physical;
  p.confinement_kPa = sp.confinement_kPa;
  p.seed = sp.seed_or(run);
  const auto tp = std::chrono::steady_clock::now();
  try {
    PointResult r = evaluate(sp);
    p.status = PointStatus::kOk;
    p.outputs = std::move(r.outputs);
    p.curve = std::move(r.curve);
    p.steps = r.steps;
  } catch (const std::exception& e) {
    // An unstable or unequilibrated run is a result of the design, not of the sweep.
    p.status = PointStatus::kFailed;
    p.reason = e.what();
  }
  p.wall_s = seconds_since(tp);
  return p;
}

void print_progress(const std::string& label, std::size_t done, std::size_t total,
                    const StoredPoint& p, double eta_s) {
  if (p.status == PointStatus::kOk)
    std::fprintf(stderr, "%s [%zu/%zu] point %zu ok in %.1f s%s  (ETA %.0f s)\n", label.c_str(),
                 done, total, p.index, p.wall_s, format_outputs(p.outputs).c_str(), eta_s);
  else
    std::fprintf(stderr, "%s [%zu/%zu] point %zu FAILED in %.1f s: %s  (ETA %.0f s)\n",
                 label.c_str(), done, total, p.index, p.wall_s, p.reason.c_str(), eta_s);
  std::fflush(stderr);
}

// A result sent from a rank to rank 0: what the evaluation produced (the rest follows from the
// plan). JSON writes non-finite numbers as null; they come back as NaN.
std::string point_message(const StoredPoint& p) {
  const dem::Curve& c = p.curve;
  return json{{"index", p.index},
              {"status", std::string(to_string(p.status))},
              {"reason", p.reason},
              {"wall_s", p.wall_s},
              {"steps", p.steps},
              {"outputs", p.outputs},
              {"curve",
               {c.axial_strain, c.volumetric_strain, c.q_kPa, c.sigma1_kPa, c.sigma3_kPa}}}
      .dump();
}

double number_or_nan(const json& x) { return x.is_null() ? kNaN : x.get<double>(); }

std::vector<double> numbers_or_nan(const json& xs) {
  std::vector<double> out;
  for (const json& x : xs) out.push_back(number_or_nan(x));
  return out;
}

StoredPoint point_from_message(const json& m, const SweepPlan& plan, const RunConfig& run) {
  const std::size_t index = m.at("index").get<std::size_t>();
  if (index >= plan.points.size())
    throw std::runtime_error("a rank sent point " + std::to_string(index) + " of a " +
                             std::to_string(plan.points.size()) + "-point plan");
  const SweepPoint& sp = plan.points[index];
  StoredPoint p;
  p.index = index;
  p.unit = sp.unit;
  p.physical = sp.physical;
  p.confinement_kPa = sp.confinement_kPa;
  p.seed = sp.seed_or(run);
  p.status = parse_status(m.at("status").get<std::string>(), "point message");
  p.reason = m.at("reason").get<std::string>();
  p.wall_s = m.at("wall_s").get<double>();
  p.steps = m.at("steps").get<std::int64_t>();
  for (const auto& [name, value] : m.at("outputs").items()) p.outputs[name] = number_or_nan(value);
  const json& c = m.at("curve");
  p.curve = {numbers_or_nan(c.at(0)), numbers_or_nan(c.at(1)), numbers_or_nan(c.at(2)),
             numbers_or_nan(c.at(3)), numbers_or_nan(c.at(4))};
  return p;
}

// Rank 0's part before any evaluation: the store claimed, the points it holds read into
// `points`, the sample prepared. Returns the indices still to run.
std::vector<std::size_t> open_store(const fs::path& dir, const SweepPlan& plan,
                                    const SweepOptions& options, std::vector<StoredPoint>& points) {
  ensure_output_dir(dir.string());
  claim_store(dir, plan, options);
  std::vector<std::size_t> todo;
  for (const SweepPoint& sp : plan.points) {
    const fs::path path = dir / "points" / point_file_name(sp.index);
    if (auto p = committed_point(path, plan, sp.index, options);
        p && !(options.retry_failed && p->status == PointStatus::kFailed)) {
      points[sp.index] = std::move(*p);
    } else {
      todo.push_back(sp.index);
    }
  }
  if (!options.quiet && todo.size() < plan.points.size())
    std::fprintf(stderr, "%s: %zu of %zu points already in %s; %zu to run\n",
                 options.label.c_str(), plan.points.size() - todo.size(), plan.points.size(),
                 dir.string().c_str(), todo.size());
  if (!todo.empty() && options.before_first_evaluation) options.before_first_evaluation();
  return todo;
}

// Rank 0 tells the team what to run, or why it cannot start (then rethrows).
std::vector<std::size_t> share_todo(SweepTeam* team, const fs::path& dir, const SweepPlan& plan,
                                    const SweepOptions& options,
                                    std::vector<StoredPoint>& points) {
  if (team && team->rank() != 0) {
    const json start = json::parse(team->broadcast_from_root(""));
    if (start.contains("error"))
      throw std::runtime_error("rank 0 could not start the sweep: " +
                               start["error"].get<std::string>());
    return start.at("todo").get<std::vector<std::size_t>>();
  }
  std::vector<std::size_t> todo;
  try {
    todo = open_store(dir, plan, options, points);
  } catch (const std::exception& e) {
    if (team) team->broadcast_from_root(json{{"error", e.what()}}.dump());
    throw;
  }
  if (team) team->broadcast_from_root(json{{"todo", todo}}.dump());
  return todo;
}

}  // namespace

SweepSummary run_sweep(const std::string& dir_text, const SweepPlan& plan, const RunConfig& run,
                       const PointEvaluator& evaluate, const SweepOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path dir(dir_text);
  SweepTeam* team = options.team && options.team->size() > 1 ? options.team : nullptr;
  const std::size_t rank = team ? std::size_t(team->rank()) : 0;
  const std::size_t n_ranks = team ? std::size_t(team->size()) : 1;
  const std::string label =
      team ? options.label + " (rank " + std::to_string(rank) + ")" : options.label;

  SweepSummary summary;
  summary.n_points = plan.points.size();
  summary.store_path = (dir / "sweep.h5").string();
  std::vector<StoredPoint> points(plan.points.size());
  const std::vector<std::size_t> todo = share_todo(team, dir, plan, options, points);

  auto commit = [&](StoredPoint p) {
    commit_point(dir / "points" / point_file_name(p.index), p, plan, run);
    points[p.index] = std::move(p);
  };
  auto take_message = [&](const std::string& text, std::size_t& finished_ranks) {
    const json m = json::parse(text);
    if (m.contains("done")) {
      ++finished_ranks;
      summary.interrupted = summary.interrupted || m["interrupted"].get<bool>();
    } else {
      commit(point_from_message(m, plan, run));
      ++summary.n_evaluated;
    }
  };

  // Rank r takes the to-do points r, r + K, r + 2K, ...
  std::vector<std::size_t> mine;
  for (std::size_t k = rank; k < todo.size(); k += n_ranks) mine.push_back(todo[k]);
  std::size_t finished_ranks = 0;
  double evaluated_wall_s = 0;
  std::size_t done = 0;
  const std::size_t at_once =
      std::min(runs_side_by_side(options.side_by_side, run.threads), std::max<std::size_t>(mine.size(), 1));
  const int omp_threads = threads_of_each_run(at_once, run.threads);
  if (!options.quiet && at_once > 1 && !mine.empty())
    std::fprintf(stderr, "%s: %zu points side by side, %d OpenMP thread(s) each\n", label.c_str(),
                 at_once, omp_threads);
  // Results are committed here, in this thread (the store's files are written by one thread),
  // in the order they finish; the store is indexed by point, so the order does not matter.
  auto on_result = [&](std::size_t, StoredPoint p) {
    ++summary.n_evaluated;
    ++done;
    evaluated_wall_s += p.wall_s;
    if (!options.quiet)
      print_progress(label, done, mine.size(), p,
                     evaluated_wall_s / double(done) * double(mine.size() - done) / double(at_once));
    if (rank == 0) {
      commit(std::move(p));
      if (team)  // the other ranks' results so far, so that they reach the disk early
        while (auto m = team->receive_at_root(false)) take_message(*m, finished_ranks);
    } else {
      team->send_to_root(point_message(p));
    }
  };
  auto stopped = [&] { return options.stop_requested && *options.stop_requested; };
  summary.interrupted = !run_side_by_side<StoredPoint>(
      mine, at_once, omp_threads, stopped,
      [&](std::size_t i) { return evaluate_point(plan.points[i], run, evaluate); }, on_result);
  if (rank != 0) {
    team->send_to_root(json{{"done", true}, {"interrupted", summary.interrupted}}.dump());
    summary.wall_s = seconds_since(t0);
    return summary;
  }
  while (finished_ranks + 1 < n_ranks) take_message(*team->receive_at_root(true), finished_ranks);

  for (std::size_t i = 0; i < points.size(); ++i) {
    StoredPoint& p = points[i];
    if (p.status == PointStatus::kMissing) {  // not run (interrupted): listed as missing
      const SweepPoint& sp = plan.points[i];
      p.index = i;
      p.unit = sp.unit;
      p.physical = sp.physical;
      p.confinement_kPa = sp.confinement_kPa;
      p.seed = sp.seed_or(run);
      ++summary.n_missing;
    } else if (p.status == PointStatus::kOk) {
      ++summary.n_ok;
    } else {
      ++summary.n_failed;
    }
  }
  summary.wall_s = seconds_since(t0);  // the store's writing itself is not counted
  write_store(dir, plan, run, points, summary);
  return summary;
}

// ---- reading -------------------------------------------------------------------------------

SweepStore read_sweep_store(const std::string& dir_or_file, bool with_curves) {
  const fs::path given(dir_or_file);
  const fs::path path = fs::is_directory(given) ? given / "sweep.h5" : given;
  if (!fs::exists(path)) {
    std::string hint;
    if (fs::is_directory(given) && fs::exists(given / "points"))
      hint = " (the sweep was interrupted before its store was written: rerun the same sweep "
             "command to complete it)";
    throw std::runtime_error(path.string() + ": no sweep store" + hint);
  }
  H5File f(path.string(), H5File::Mode::read);
  if (!f.has_attribute("/", "kind") || f.string_attribute("/", "kind") != kStoreKind)
    throw std::runtime_error(path.string() + ": not a demcal sweep store (kind '" +
                             (f.has_attribute("/", "kind") ? f.string_attribute("/", "kind")
                                                           : std::string("none")) +
                             "')");
  if (!f.has_attribute("/", "complete"))
    throw std::runtime_error(path.string() + ": incomplete sweep store (written only in part)");
  const double version = f.number_attribute("/", "format_version");
  if (version != kSweepFormatVersion)
    throw std::runtime_error(path.string() + ": sweep store format " + std::to_string(version) +
                             ", this demcal reads " + std::to_string(kSweepFormatVersion));
  SweepStore store;
  store.path = path.string();
  store.hash = f.string_attribute("/", "design_hash");
  try {
    store.identity = json::parse(f.string_attribute("/", "design_json"));
    store.run_config = json::parse(f.string_attribute("/", "config_json"));
  } catch (const json::exception& e) {
    throw std::runtime_error(path.string() + ": corrupt design or config record (" + e.what() +
                             ")");
  }
  store.space = parameter_space_from_json(store.identity.value("parameters", json::array()), store.path);
  const auto n =
      static_cast<std::size_t>(f.whole_number_attribute("/", "n_points", 0, kStorePointsMax));
  for (std::size_t i = 0; i < n; ++i) {
    StoredPoint p = read_point(f, point_group(i), with_curves);
    if (p.unit.size() != store.space.size() || p.physical.size() != store.space.size())
      throw std::runtime_error(path.string() + ": point " + std::to_string(i) + " has " +
                               std::to_string(p.physical.size()) + " inputs, the space " +
                               std::to_string(store.space.size()));
    store.points.push_back(std::move(p));
  }
  return store;
}

// ---- the DEM -------------------------------------------------------------------------------

void set_local_parameter(dem::Material& m, std::string_view name, double value) {
  if (name == "kn_Pa") m.kn_Pa = value;
  else if (name == "alpha") m.alpha = value;
  else if (name == "mu_deg") m.mu_deg = value;
  else if (name == "beta_r") m.beta_r = value;
  else if (name == "eta_r") m.eta_r = value;
  else
    throw std::invalid_argument("'" + std::string(name) +
                                "' is not a local parameter (kn_Pa, alpha, mu_deg, beta_r, eta_r)");
}

std::map<std::string, double> point_outputs(const TriaxialResult& r) {
  std::map<std::string, double> out;
  const nlohmann::json macro = to_json(r.macro);  // items() must not outlive it
  for (const auto& [name, value] : macro.items()) out[name] = value.get<double>();
  // Its last quarter is not the residual, and a fit on the tests that ran to the end would be biased.
  if (r.ended_once_features_known) out.erase("q_residual_kPa");
  out["porosity"] = r.porosity_before_shear;
  out["core_porosity"] = r.preparation.core_porosity;  // as prepared or loaded, before the test friction
  // A loaded sample's preparation is not this run's.
  if (!r.preparation.loaded) out["preparation_mu_deg"] = r.preparation.preparation_mu_deg;
  return out;
}

namespace {
// What the preparation of a sample depends on.
json sample_identity(const json& config) {
  const json c = result_relevant_config(config);
  json t = json::object();
  for (const char* key : {"confinement_kPa", "inertial_number", "servo_gain"})
    if (c.contains("triaxial") && c["triaxial"].contains(key)) t[key] = c["triaxial"][key];
  return {{"sample", c.value("sample", json::object())},
          {"material", c.value("material", json::object())},
          {"engine", c.value("engine", json::object())},
          {"triaxial", t}};
}
}  // namespace

void ensure_shared_sample(const RunConfig& run, const std::string& sample_path, bool quiet) {
  RunConfig prep = run;
  prep.sample.load_from.clear();
  const json wanted = sample_identity(to_json(prep));
  if (fs::exists(sample_path)) {
    H5File f(sample_path, H5File::Mode::read);
    if (!f.has_attribute("/", "kind") ||
        f.string_attribute("/", "kind") != "demcal prepared sample" ||
        !f.has_attribute("/", "config_json"))
      throw std::runtime_error(sample_path + ": not a demcal prepared sample; remove it");
    json stored;
    try {
      stored = sample_identity(json::parse(f.string_attribute("/", "config_json")));
    } catch (const json::exception& e) {
      throw std::runtime_error(sample_path + ": corrupt provenance (" + e.what() + ")");
    }
    if (stored != wanted)
      throw std::runtime_error(sample_path + " was prepared with other settings (" +
                               describe_differences(stored, wanted) +
                               "); remove it or choose another output folder");
    return;
  }
  if (!quiet)
    std::fprintf(stderr, "preparing the shared sample (%lld spheres) -> %s\n",
                 static_cast<long long>(run.sample.particles), sample_path.c_str());
  PreparationReport report;
  dem::Simulation sim = prepare_sample(prep, report, quiet);
  save_sample(sample_path, sim, prep);
}

std::string sample_path_for_seed(const std::string& sample_path, const RunConfig& run,
                                 std::uint64_t seed) {
  if (seed == run.sample.seed) return sample_path;
  const fs::path p(sample_path);
  return (p.parent_path() / (p.stem().string() + "-seed" + std::to_string(seed) + ".h5")).string();
}

void ensure_samples_of_plan(const RunConfig& run, const std::string& sample_path,
                            const SweepPlan& plan, bool quiet) {
  std::set<std::uint64_t> seeds;
  for (const SweepPoint& p : plan.points) seeds.insert(p.seed_or(run));
  for (std::uint64_t seed : seeds) {
    RunConfig r = run;
    r.sample.seed = seed;
    // Nothing else runs before a stage's first point, so the preparation takes every core; it
    // is bit-identical at any thread count (ThreadIdentity tests).
    r.threads = std::max(1, omp_get_num_procs());
    ensure_shared_sample(r, sample_path_for_seed(sample_path, run, seed), quiet);
  }
}

namespace {
// `run` with the point's local parameters, confinement and cloud seed.
RunConfig point_config(const RunConfig& run, const SweepPoint& point) {
  RunConfig c = run;
  c.sample.seed = point.seed_or(run);
  c.triaxial.confinement_kPa = point.confinement_kPa;
  for (std::size_t i = 0; i < point.names.size(); ++i)
    set_local_parameter(c.material, point.names[i], point.physical[i]);
  return c;
}

PointResult run_point(const RunConfig& c) {
  TriaxialRun tr = run_triaxial(c, {}, /*quiet=*/true);
  PointResult r;
  r.outputs = point_outputs(tr.result);
  r.curve = std::move(tr.result.curve);
  r.steps = tr.result.steps;
  return r;
}
}  // namespace

PointEvaluator dem_evaluator(const RunConfig& run, const std::string& sample_path) {
  return [run, sample_path](const SweepPoint& point) {
    RunConfig c = point_config(run, point);
    c.sample.load_from = sample_path_for_seed(sample_path, run, c.sample.seed);
    return run_point(c);
  };
}

PointEvaluator own_sample_evaluator(const RunConfig& run) {
  return [run](const SweepPoint& point) {
    RunConfig c = point_config(run, point);
    c.sample.load_from.clear();
    return run_point(c);
  };
}

}  // namespace workflows
