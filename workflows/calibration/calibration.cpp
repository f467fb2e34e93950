#include "workflows/calibration/calibration.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <limits>
#include <map>
#include <set>
#include <sstream>
#include <stdexcept>
#include <toml.hpp>

#include "surrogate/fit.hpp"
#include "surrogate/surrogate_file.hpp"
#include "viz/files.hpp"
#include "workflows/calibration/calibration_report.hpp"
#include "workflows/io/version.hpp"
#include "workflows/io/whole_number.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using Table = toml::basic_value<toml::discard_comments, std::map, std::vector>;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr const char* kSurrogatesFormat = "demcal.surrogates";
constexpr int kSurrogatesVersion = 1;

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::string format_number(double x) {
  std::ostringstream s;
  s << x;
  return s.str();
}

std::string join(const std::vector<std::string>& parts, const std::string& separator) {
  std::string out;
  for (const auto& p : parts) out += (out.empty() ? "" : separator) + p;
  return out;
}

json number_or_null(double x) { return std::isfinite(x) ? json(x) : json(nullptr); }

// ---- TOML helpers --------------------------------------------------------------------------

Table parse_toml(const std::string& text, const std::string& name) {
  std::istringstream in(text);
  try {
    return toml::parse<toml::discard_comments, std::map, std::vector>(in, name);
  } catch (const std::exception& e) {
    throw ConfigError(name + ": malformed TOML: " + e.what());
  }
}

std::string read_file(const std::string& path, const std::string& what) {
  std::ifstream in(path);
  if (!in) throw ConfigError(path + ": cannot read the " + what);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// Rejects keys of `table` outside `known`, naming the first one and the known ones.
void reject_unknown(const Table& table, const std::string& where,
                    const std::vector<std::string>& known) {
  for (const auto& [key, value] : table.as_table())
    if (std::find(known.begin(), known.end(), key) == known.end())
      throw ConfigError(where + ": unknown key '" + key + "' (known: " + join(known, ", ") + ")");
}

const Table& as_table(const Table& value, const std::string& where) {
  if (!value.is_table()) throw ConfigError(where + " must be a table");
  return value;
}

double as_number(const Table& value, const std::string& where) {
  if (value.is_integer()) return static_cast<double>(value.as_integer());
  if (value.is_floating() && std::isfinite(value.as_floating())) return value.as_floating();
  throw ConfigError(where + " must be a finite number");
}

std::int64_t as_integer(const Table& value, const std::string& where, std::int64_t low,
                        std::int64_t high) {
  auto out_of_range = [&](const std::string& text) {
    return ConfigError(where + " = " + text + " is outside the allowed range [" +
                       std::to_string(low) + ", " + std::to_string(high) + "]");
  };
  if (value.is_integer()) {
    const std::int64_t n = value.as_integer();
    if (n < low || n > high) throw out_of_range(std::to_string(n));
    return n;
  }
  const double x = value.is_floating() ? value.as_floating() : kNaN;
  if (x != std::floor(x)) throw ConfigError(where + " must be a whole number");  // also NaN
  if (const auto n = whole_number_in(x, low, high)) return *n;
  throw out_of_range(format_number(x));
}

std::string as_string(const Table& value, const std::string& where) {
  if (!value.is_string()) throw ConfigError(where + " must be a string");
  return value.as_string().str;
}

const Table* find(const Table& table, const std::string& key) {
  const auto& t = table.as_table();
  auto it = t.find(key);
  return it == t.end() ? nullptr : &it->second;
}

std::string resolve(const std::string& base_dir, const std::string& path) {
  if (path.empty() || fs::path(path).is_absolute() || base_dir.empty()) return path;
  return (fs::path(base_dir) / path).lexically_normal().string();
}

std::vector<surrogate::Target> targets_from_table(const Table& table, const std::string& where) {
  std::vector<surrogate::Target> targets;
  for (const auto& [property, spec] : as_table(table, where).as_table()) {
    const std::string here = where.substr(0, where.size() - 1) + "." + property + "]";
    as_table(spec, here);
    reject_unknown(spec, here, {"value", "standard_deviation"});
    const Table* value = find(spec, "value");
    const Table* sd = find(spec, "standard_deviation");
    if (!value || !sd) throw ConfigError(here + ": needs both value and standard_deviation");
    surrogate::Target t;
    t.property = property;
    t.value = as_number(*value, here + " value");
    t.standard_deviation = as_number(*sd, here + " standard_deviation");
    if (!(t.standard_deviation > 0))
      throw ConfigError(here + " standard_deviation = " + format_number(t.standard_deviation) +
                        " must be > 0");
    targets.push_back(t);
  }
  if (targets.empty()) throw ConfigError(where + ": no targets");
  return targets;
}

// The range the run config allows for a material key, checked by the run config's own parser.
void check_material_value(const std::string& name, double value, const std::string& where) {
  std::ostringstream o;
  o.precision(17);
  o << "material." << name << "=" << value;
  try {
    parse_config("", "range check", {o.str()});
  } catch (const ConfigError& e) {
    std::string why = e.what();
    const auto at = why.find(" is outside");
    throw ConfigError(where + " = " + format_number(value) +
                      (at == std::string::npos ? ": " + why : why.substr(at)));
  }
}

bool is_log_property(const std::string& name) {
  return name == "E_MPa" || name == "E0_MPa" || name == "q_peak_kPa" || name == "q_residual_kPa";
}

}  // namespace

// ---- targets -------------------------------------------------------------------------------

TargetSet parse_targets(const std::string& toml_text, const std::string& name) {
  const Table root = parse_toml(toml_text, name);
  reject_unknown(root, name, {"confinement_kPa", "targets", "reported"});
  TargetSet set;
  set.source = name;
  if (const Table* c = find(root, "confinement_kPa")) {
    set.confinement_kPa = as_number(*c, name + ": confinement_kPa");
    if (!(*set.confinement_kPa > 0)) throw ConfigError(name + ": confinement_kPa must be > 0");
  }
  const Table* targets = find(root, "targets");
  if (!targets) throw ConfigError(name + ": no [targets] table");
  set.targets = targets_from_table(*targets, name + ": [targets]");
  return set;
}

TargetSet load_targets(const std::string& path) {
  return parse_targets(read_file(path, "targets file"), path);
}

// ---- the calibrate config ------------------------------------------------------------------

namespace {

// The run config the calibration varies: `run = "..."` plus `set = [...]`, then the caller's own
// overrides (which win).
RunConfig parse_base_run(const Table& root, const std::string& name, const std::string& base_dir,
                         const std::vector<std::string>& run_overrides) {
  std::string run_path;
  if (const Table* r = find(root, "run")) run_path = resolve(base_dir, as_string(*r, name + ": run"));
  std::vector<std::string> overrides;
  if (const Table* s = find(root, "set")) {
    if (!s->is_array()) throw ConfigError(name + ": set must be an array of \"section.key=value\"");
    for (const Table& o : s->as_array()) overrides.push_back(as_string(o, name + ": set entry"));
  }
  overrides.insert(overrides.end(), run_overrides.begin(), run_overrides.end());
  RunConfig run = load_config(run_path, overrides);
  if (!run.sample.load_from.empty())
    throw ConfigError(name + ": the run config's [sample] load_from is set; a calibration "
                             "prepares and shares its own sample");
  return run;
}

DesignSpec parse_design(const Table& d, const std::string& name) {
  const std::string where = name + ": [design]";
  as_table(d, where);
  reject_unknown(d, where, {"kind", "points", "seed", "levels", "samples"});
  DesignSpec design;
  if (const Table* v = find(d, "kind")) {
    try {
      design.kind = parse_design_kind(as_string(*v, where + " kind"));
    } catch (const std::invalid_argument& e) {
      throw ConfigError(where + " kind: " + e.what());
    }
  }
  if (const Table* v = find(d, "points"))
    design.points = static_cast<std::size_t>(
        as_integer(*v, where + " points", 1, static_cast<std::int64_t>(kMaxSweepPoints)));
  if (const Table* v = find(d, "seed"))
    design.seed = static_cast<std::uint64_t>(
        as_integer(*v, where + " seed", 0, std::numeric_limits<std::int64_t>::max()));
  if (const Table* v = find(d, "levels"))
    design.levels = static_cast<int>(as_integer(*v, where + " levels", 2, 1000));
  return design;
}

double material_value(const dem::Material& material, const std::string& p) {
  return p == "kn_Pa"    ? material.kn_Pa
         : p == "alpha"  ? material.alpha
         : p == "mu_deg" ? material.mu_deg
         : p == "beta_r" ? material.beta_r
                         : material.eta_r;
}

// One [parameters.NAME] table (or its absence: fixed at the run config's value `base`).
surrogate::Dimension parse_dimension(const std::string& p, const Table* spec, double base,
                                     const std::string& where) {
  surrogate::Dimension dim;
  dim.name = p;
  std::optional<double> low, high, fixed;
  if (spec) {
    as_table(*spec, where);
    reject_unknown(*spec, where, {"low", "high", "scale", "fixed"});
    if (const Table* v = find(*spec, "low")) low = as_number(*v, where + " low");
    if (const Table* v = find(*spec, "high")) high = as_number(*v, where + " high");
    if (const Table* v = find(*spec, "fixed")) fixed = as_number(*v, where + " fixed");
    if (const Table* v = find(*spec, "scale")) {
      try {
        dim.scale = surrogate::parse_scale(as_string(*v, where + " scale"));
      } catch (const std::invalid_argument& e) {
        throw ConfigError(where + " scale: " + e.what());
      }
    }
  } else {
    fixed = base;
  }
  if (low.has_value() != high.has_value())
    throw ConfigError(where + ": give both low and high (or only fixed)");
  if (!low && !fixed) throw ConfigError(where + ": needs low and high, or fixed");
  if (fixed) check_material_value(p, *fixed, where + " fixed");
  if (low) {
    check_material_value(p, *low, where + " low");
    check_material_value(p, *high, where + " high");
    if (!(*low < *high))
      throw ConfigError(where + ": low = " + format_number(*low) + " must be below high = " +
                        format_number(*high));
    if (dim.scale == surrogate::Scale::kLog && !(*low > 0))
      throw ConfigError(where + ": a log scale needs low > 0 (got " + format_number(*low) + ")");
    if (fixed && !(*fixed >= *low && *fixed <= *high))
      throw ConfigError(where + ": fixed = " + format_number(*fixed) + " lies outside [" +
                        format_number(*low) + ", " + format_number(*high) + "]");
    dim.low = *low;
    dim.high = *high;
  } else {
    // Bounds of a fixed dimension only label the surrogate files.
    dim.low = *fixed > 0 ? 0.5 * *fixed : *fixed - 1;
    dim.high = *fixed > 0 ? 2 * *fixed : *fixed + 1;
    if (dim.scale == surrogate::Scale::kLog && !(*fixed > 0))
      throw ConfigError(where + ": a log scale needs fixed > 0");
  }
  dim.fixed_value = fixed;
  return dim;
}

// The space, always in kLocalParameters order.
surrogate::ParameterSpace parse_space(const Table& root, const std::string& name,
                                      const dem::Material& material) {
  const Table* params = find(root, "parameters");
  if (params) {
    as_table(*params, name + ": [parameters]");
    reject_unknown(*params, name + ": [parameters]", kLocalParameters);
  }
  surrogate::ParameterSpace space;
  for (const std::string& p : kLocalParameters)
    space.dimensions.push_back(parse_dimension(p, params ? find(*params, p) : nullptr,
                                               material_value(material, p),
                                               name + ": [parameters." + p + "]"));
  if (auto problem = space.validate()) throw ConfigError(name + ": " + *problem);
  if (space.free_count() == 0)
    throw ConfigError(name + ": [parameters]: every parameter is fixed; nothing to calibrate");
  return space;
}

FitSettings parse_fit(const Table& f, const std::string& name) {
  const std::string where = name + ": [fit]";
  as_table(f, where);
  reject_unknown(f, where, {"degree", "loss", "properties"});
  FitSettings fit;
  if (const Table* v = find(f, "degree"))
    fit.degree = static_cast<int>(as_integer(*v, where + " degree", 1, 2));
  if (const Table* v = find(f, "loss")) {
    try {
      fit.loss = surrogate::parse_robust_loss(as_string(*v, where + " loss"));
    } catch (const std::invalid_argument& e) {
      throw ConfigError(where + " loss: " + e.what());
    }
  }
  if (const Table* v = find(f, "properties")) {
    if (!v->is_array() || v->as_array().empty())
      throw ConfigError(where + " properties must be a non-empty array of names");
    fit.properties.clear();
    for (const Table& p : v->as_array()) {
      const std::string prop = as_string(p, where + " properties entry");
      if (std::find(kPointProperties.begin(), kPointProperties.end(), prop) ==
          kPointProperties.end())
        throw ConfigError(where + " properties: unknown property '" + prop +
                          "' (known: " + join(kPointProperties, ", ") + ")");
      fit.properties.push_back(prop);
    }
  }
  return fit;
}

// [targets]: a file or inline tables, measured at the run's confinement if it says where.
TargetSet parse_target_section(const Table& t, const std::string& name,
                               const std::string& base_dir, double confinement_kPa) {
  const std::string where = name + ": [targets]";
  as_table(t, where);
  TargetSet targets;
  if (const Table* file = find(t, "file")) {
    if (t.as_table().size() != 1)
      throw ConfigError(where + ": give either file = \"...\" or inline [targets.PROPERTY] "
                                "tables, not both");
    targets = load_targets(resolve(base_dir, as_string(*file, where + " file")));
  } else {
    targets.source = name;
    targets.targets = targets_from_table(t, where);
  }
  if (targets.confinement_kPa &&
      std::abs(*targets.confinement_kPa - confinement_kPa) > 1e-9 * confinement_kPa)
    throw ConfigError(targets.source + ": targets measured at " +
                      format_number(*targets.confinement_kPa) +
                      " kPa, but the calibration runs at [triaxial] confinement_kPa = " +
                      format_number(confinement_kPa) + " kPa");
  return targets;
}

std::size_t parse_inversion_starts(const Table& i, const std::string& name, std::size_t starts) {
  const std::string where = name + ": [inversion]";
  as_table(i, where);
  reject_unknown(i, where, {"starts"});
  if (const Table* v = find(i, "starts"))
    starts = static_cast<std::size_t>(as_integer(*v, where + " starts", 1, 4096));
  return starts;
}

// A `samples` key ("own" or "shared"; `where` names its table): whether the runs prepare their
// own samples.
bool own_samples_of(const Table& x, const std::string& where) {
  const std::string text = x.is_string() ? std::string(x.as_string()) : std::string();
  if (text != "own" && text != "shared") throw ConfigError(where + " samples must be \"own\" or \"shared\"");
  return text == "own";
}

VerificationSettings parse_verification(const Table& v, const std::string& name) {
  const std::string where = name + ": [verification]";
  as_table(v, where);
  reject_unknown(v, where, {"tolerance_sd", "max_rounds", "refine_points", "shrink", "replicates",
                            "follow_estimate", "samples", "max_replicates"});
  VerificationSettings s;
  if (const Table* x = find(v, "samples")) s.own_samples = own_samples_of(*x, where);
  if (const Table* x = find(v, "replicates"))
    s.replicates = static_cast<std::size_t>(as_integer(*x, where + " replicates", 1, 100));
  s.max_replicates = 3 * s.replicates;
  if (const Table* x = find(v, "max_replicates"))
    s.max_replicates = static_cast<std::size_t>(
        as_integer(*x, where + " max_replicates", std::int64_t(s.replicates), 300));
  if (const Table* x = find(v, "follow_estimate")) {
    if (!x->is_boolean()) throw ConfigError(where + " follow_estimate must be true or false");
    s.follow_estimate = x->as_boolean();
  }
  if (const Table* x = find(v, "tolerance_sd")) {
    s.tolerance_sd = as_number(*x, where + " tolerance_sd");
    if (!(s.tolerance_sd > 0)) throw ConfigError(where + " tolerance_sd must be > 0");
  }
  if (const Table* x = find(v, "max_rounds"))
    s.max_rounds = static_cast<int>(as_integer(*x, where + " max_rounds", 0, 20));
  if (const Table* x = find(v, "refine_points"))
    s.refine_points = static_cast<std::size_t>(as_integer(*x, where + " refine_points", 0, 1000));
  if (const Table* x = find(v, "shrink")) {
    s.shrink = as_number(*x, where + " shrink");
    if (!(s.shrink > 0 && s.shrink <= 0.5))
      throw ConfigError(where + " shrink = " + format_number(s.shrink) +
                        " is outside the allowed range (0, 0.5]");
  }
  return s;
}

NoiseSettings parse_noise(const Table& n, const std::string& name) {
  const std::string where = name + ": [noise]";
  as_table(n, where);
  reject_unknown(n, where, {"replicates"});
  NoiseSettings s;
  if (const Table* x = find(n, "replicates"))
    s.replicates = static_cast<std::size_t>(as_integer(*x, where + " replicates", 0, 100));
  if (s.replicates == 1)
    throw ConfigError(where + " replicates = 1: one run has no scatter; give 0 (none) or 2 to 100");
  return s;
}

std::vector<double> parse_predict_confinements(const Table& p, const std::string& name) {
  const std::string where = name + ": [predict]";
  as_table(p, where);
  reject_unknown(p, where, {"confinements_kPa"});
  std::vector<double> confinements_kPa;
  if (const Table* v = find(p, "confinements_kPa")) {
    if (!v->is_array()) throw ConfigError(where + " confinements_kPa must be an array");
    for (const Table& x : v->as_array()) {
      const double kPa = as_number(x, where + " confinements_kPa entry");
      if (!(kPa > 0 && kPa <= 1e6))
        throw ConfigError(where + " confinements_kPa: " + format_number(kPa) +
                          " is outside the allowed range (0, 1e6]");
      confinements_kPa.push_back(kPa);
    }
  }
  return confinements_kPa;
}

// A test that ends once its features are known (end_after_features_strain) has no residual: a
// fit or a target on it would use the few tests that happened to run to the end.
void reject_residual_of_short_tests(const CalibrationConfig& c, const std::string& name) {
  const double end_after = c.run.triaxial.end_after_features_strain;
  if (!(end_after > 0)) return;
  const char* residual = "q_residual_kPa";
  const bool fitted = std::find(c.fit.properties.begin(), c.fit.properties.end(), residual) != c.fit.properties.end();
  const bool target = std::any_of(c.targets.targets.begin(), c.targets.targets.end(),
                                  [&](const surrogate::Target& t) { return t.property == residual; });
  if (fitted || target)
    throw ConfigError(name + ": " + (fitted ? "[fit] properties" : "[targets]") +
                      " name q_residual_kPa, but [triaxial] end_after_features_strain = " +
                      format_number(end_after) +
                      " ends each test before its residual: leave q_residual_kPa out, or set it to 0");
}

}  // namespace

CalibrationConfig parse_calibration_config(const std::string& toml_text, const std::string& name,
                                           const std::string& base_dir,
                                           const std::vector<std::string>& run_overrides) {
  const Table root = parse_toml(toml_text, name);
  if (find(root, "material") || find(root, "sample") || find(root, "triaxial"))
    throw ConfigError(name + ": this looks like a run config ([material], [sample], ...); a "
                             "calibrate config names it with run = \"...\" and has [design], "
                             "[parameters.NAME], [targets], ... (see data/labenne/calibrate.toml)");
  reject_unknown(root, name, {"run", "set", "design", "parameters", "fit", "targets", "inversion",
                              "noise", "verification", "predict"});
  CalibrationConfig c;
  c.source = name;
  c.run = parse_base_run(root, name, base_dir, run_overrides);
  if (const Table* d = find(root, "design")) {
    c.design = parse_design(*d, name);
    if (const Table* v = find(*d, "samples")) c.design_own_samples = own_samples_of(*v, name + ": [design]");
  }
  c.space = parse_space(root, name, c.run.material);
  if (const Table* f = find(root, "fit")) c.fit = parse_fit(*f, name);
  if (const Table* t = find(root, "targets"))
    c.targets = parse_target_section(*t, name, base_dir, c.run.triaxial.confinement_kPa);
  if (const Table* i = find(root, "inversion"))
    c.inversion_starts = parse_inversion_starts(*i, name, c.inversion_starts);
  if (const Table* n = find(root, "noise")) c.noise = parse_noise(*n, name);
  if (const Table* v = find(root, "verification")) c.verification = parse_verification(*v, name);
  if (const Table* p = find(root, "predict"))
    c.predict_confinements_kPa = parse_predict_confinements(*p, name);
  reject_residual_of_short_tests(c, name);
  return c;
}

CalibrationConfig load_calibration_config(const std::string& path,
                                          const std::vector<std::string>& run_overrides) {
  return parse_calibration_config(read_file(path, "calibrate config"), path,
                                  fs::path(path).parent_path().string(), run_overrides);
}

std::vector<double> base_point(const CalibrationConfig& config) {
  std::vector<double> base;
  const dem::Material& m = config.run.material;
  for (const auto& d : config.space.dimensions) {
    double v = d.name == "kn_Pa"    ? m.kn_Pa
               : d.name == "alpha"  ? m.alpha
               : d.name == "mu_deg" ? m.mu_deg
               : d.name == "beta_r" ? m.beta_r
                                    : m.eta_r;
    base.push_back(d.fixed_value ? *d.fixed_value : v);
  }
  return base;
}

// ---- fit -----------------------------------------------------------------------------------

std::size_t points_needed(std::size_t free, int degree) {
  return surrogate::PolynomialBasis{free, degree}.n_terms() + 2;
}

SurrogateSet fit_surrogates(const surrogate::ParameterSpace& space,
                            const std::vector<StoredPoint>& points, const FitSettings& settings) {
  SurrogateSet set;
  set.space = space;
  const std::size_t n_free = space.free_count();
  for (const StoredPoint& p : points)
    if (p.status == PointStatus::kOk) set.confinement_kPa = p.confinement_kPa;
  for (const std::string& property : settings.properties) {
    surrogate::TrainingSet data;
    for (const StoredPoint& p : points) {
      if (p.status != PointStatus::kOk) continue;
      auto it = p.outputs.find(property);
      if (it == p.outputs.end() || !std::isfinite(it->second)) continue;
      data.inputs_physical.push_back(p.physical);
      data.outputs.push_back(it->second);
    }
    const std::size_t n = data.outputs.size();
    if (n == 0) {
      set.warnings.push_back("property '" + property + "': no point has it; not fitted");
      continue;
    }
    surrogate::FitOptions options;
    options.loss = settings.loss;
    options.degree = settings.degree;
    options.transform = is_log_property(property) ? surrogate::OutputTransform::kLog
                                                  : surrogate::OutputTransform::kIdentity;
    if (options.transform == surrogate::OutputTransform::kLog &&
        *std::min_element(data.outputs.begin(), data.outputs.end()) <= 0) {
      options.transform = surrogate::OutputTransform::kIdentity;
      set.warnings.push_back("property '" + property +
                             "': some values are <= 0, fitted without the log transform");
    }
    auto fits = [&](int degree) { return n >= points_needed(n_free, degree); };
    if (options.degree == 2 && !fits(2)) {
      if (!fits(1)) {
        set.warnings.push_back("property '" + property + "': " + std::to_string(n) +
                               " points cannot carry even a linear surface in " +
                               std::to_string(n_free) + " parameters; not fitted");
        continue;
      }
      options.degree = 1;
      set.warnings.push_back("property '" + property + "': " + std::to_string(n) +
                             " points are too few for a quadratic surface (" +
                             std::to_string(points_needed(n_free, 2)) +
                             " needed); fitted linear");
    } else if (!fits(options.degree)) {
      set.warnings.push_back("property '" + property + "': " + std::to_string(n) +
                             " points are too few for a surface; not fitted");
      continue;
    }
    try {
      set.surfaces.push_back(
          surrogate::fit({property, property_unit(property)}, space, data, options));
    } catch (const std::invalid_argument& e) {
      set.warnings.push_back("property '" + property + "': not fitted (" + e.what() + ")");
    }
  }
  if (set.surfaces.empty())
    throw std::invalid_argument("no property could be fitted" +
                                (set.warnings.empty() ? std::string()
                                                      : ": " + join(set.warnings, "; ")));
  return set;
}

SurrogateSet fit_store(const SweepStore& store, const FitSettings& settings) {
  if (store.count(PointStatus::kOk) == 0)
    throw std::runtime_error(store.path + ": no successful point to fit (" +
                             std::to_string(store.count(PointStatus::kFailed)) + " failed, " +
                             std::to_string(store.count(PointStatus::kMissing)) + " missing)");
  SurrogateSet set = fit_surrogates(store.space, store.points, settings);
  set.sweep = store.path;
  set.design_hash = store.hash;
  if (std::size_t missing = store.count(PointStatus::kMissing))
    set.warnings.insert(set.warnings.begin(),
                        std::to_string(missing) + " design points are missing (an interrupted "
                                                  "sweep): rerun it to complete the store");
  return set;
}

json to_json(const SurrogateSet& set) {
  json properties = json::object(), order = json::array();
  for (const auto& s : set.surfaces) {
    order.push_back(s.property.name);
    json sens = json::array();
    for (const auto& x : surrogate::sensitivities(s))
      sens.push_back({{"parameter", x.parameter},
                      {"output_at_centre", x.output_at_centre},
                      {"range", x.range},
                      {"relative_range", number_or_null(x.relative_range)},
                      {"slope_at_centre", x.slope_at_centre}});
    properties[s.property.name] = {{"q2_loo", number_or_null(s.fit.q2_loo)},
                                   {"rmse", number_or_null(s.fit.rmse)},
                                   {"rmse_output", number_or_null(s.fit.rmse_output)},
                                   {"n_points", s.fit.n_points},
                                   {"degree", s.basis.degree},
                                   {"transform", std::string(surrogate::to_string(s.transform))},
                                   {"sensitivities", sens},
                                   {"surface", surrogate::to_json(s)}};
  }
  return {{"format", kSurrogatesFormat},
          {"version", kSurrogatesVersion},
          {"sweep", set.sweep},
          {"design_hash", set.design_hash},
          {"confinement_kPa", set.confinement_kPa},
          {"parameters", parameter_space_json(set.space)},
          {"warnings", set.warnings},
          {"property_order", order},
          {"properties", properties}};
}

SurrogateSet surrogates_from_json(const json& doc, const std::string& source) {
  if (!doc.is_object() || doc.value("format", "") != kSurrogatesFormat)
    throw std::runtime_error(source + ": not a demcal surrogates file (format '" +
                             std::string(doc.is_object() ? doc.value("format", "none") : "none") +
                             "', expected '" + kSurrogatesFormat + "')");
  if (doc.value("version", 0) != kSurrogatesVersion)
    throw std::runtime_error(source + ": surrogates format version " +
                             std::to_string(doc.value("version", 0)) + ", this demcal reads " +
                             std::to_string(kSurrogatesVersion));
  SurrogateSet set;
  try {
    set.sweep = doc.value("sweep", "");
    set.design_hash = doc.value("design_hash", "");
    set.confinement_kPa = doc.at("confinement_kPa").get<double>();
    set.space = parameter_space_from_json(doc.at("parameters"), source);
    set.warnings = doc.value("warnings", std::vector<std::string>{});
    const json& properties = doc.at("properties");
    std::vector<std::string> order = doc.value("property_order", std::vector<std::string>{});
    if (order.size() != properties.size()) {  // written by hand: any order will do
      order.clear();
      for (const auto& [name, entry] : properties.items()) order.push_back(name);
    }
    for (const std::string& name : order)
      set.surfaces.push_back(surrogate::surface_from_json(properties.at(name).at("surface"),
                                                          source + " property " + name));
  } catch (const json::exception& e) {
    throw std::runtime_error(source + ": malformed surrogates file (" + e.what() + ")");
  }
  if (set.surfaces.empty()) throw std::runtime_error(source + ": holds no surrogate");
  return set;
}

void save_surrogates(const SurrogateSet& set, const std::string& path) {
  viz::write_file_atomically(path, to_json(set).dump(2) + "\n");
}

SurrogateSet load_surrogates(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot read the surrogates file");
  json doc;
  try {
    doc = json::parse(in);
  } catch (const json::exception& e) {
    throw std::runtime_error(path + ": not JSON (" + e.what() + ")");
  }
  return surrogates_from_json(doc, path);
}

std::string surrogate_table(const SurrogateSet& set) {
  std::ostringstream s;
  std::vector<std::string> inputs;
  for (std::size_t i : set.space.free_indices()) inputs.push_back(set.space[i].name);
  char line[256];
  std::snprintf(line, sizeof line, "%-16s %4s %3s %-8s %8s %10s %11s", "property", "n", "deg",
                "fit of", "Q2_LOO", "RMSE(fit)", "RMSE(units)");
  s << line;
  for (const auto& name : inputs) {
    std::snprintf(line, sizeof line, " %9.9s", name.c_str());
    s << line;
  }
  s << "\n";
  for (const auto& surface : set.surfaces) {
    std::snprintf(line, sizeof line, "%-16s %4zu %3d %-8s %8.3f %10.3g %11.3g",
                  surface.property.name.c_str(), surface.fit.n_points, surface.basis.degree,
                  surface.transform == surrogate::OutputTransform::kLog ? "log" : "value",
                  surface.fit.q2_loo, surface.fit.rmse, surface.fit.rmse_output);
    s << line;
    for (const auto& x : surrogate::sensitivities(surface)) {
      std::snprintf(line, sizeof line, " %8.1f%%", 100 * x.relative_range);
      s << line;
    }
    s << "\n";
  }
  s << "(last columns: range of the property over each parameter's range, the others at the "
       "centre, relative to the centre value)\n";
  return s.str();
}

// ---- invert --------------------------------------------------------------------------------

InversionReport invert_targets(const SurrogateSet& set,
                               const std::vector<surrogate::Target>& targets, std::size_t n_starts,
                               const surrogate::ParameterSpace* space) {
  if (targets.empty()) throw std::invalid_argument("no targets to invert");
  std::vector<surrogate::ResponseSurface> used;
  std::vector<std::string> fitted;
  for (const auto& s : set.surfaces) fitted.push_back(s.property.name);
  for (const auto& t : targets) {
    auto it = std::find_if(set.surfaces.begin(), set.surfaces.end(),
                           [&](const auto& s) { return s.property.name == t.property; });
    if (it == set.surfaces.end())
      throw std::invalid_argument("target '" + t.property + "' has no surrogate (fitted: " +
                                  join(fitted, ", ") + ")");
    used.push_back(*it);
  }
  InversionReport report;
  report.space = space ? *space : set.space;
  report.targets = targets;
  surrogate::InversionOptions options;
  options.n_starts = n_starts;
  report.result = surrogate::invert(used, targets, report.space, options);
  return report;
}

json to_json(const InversionReport& r) {
  json parameters = json::object(), sd = json::object(), fixed = json::array();
  for (std::size_t i = 0; i < r.space.size(); ++i) {
    const auto& d = r.space[i];
    parameters[d.name] = r.result.parameters_physical[i];
    sd[d.name] = number_or_null(r.result.standard_deviation_physical(static_cast<Eigen::Index>(i)));
    if (d.is_fixed()) fixed.push_back(d.name);
  }
  json targets = json::object();
  for (std::size_t k = 0; k < r.targets.size(); ++k)
    targets[r.targets[k].property] = {
        {"value", r.targets[k].value},
        {"standard_deviation", r.targets[k].standard_deviation},
        {"surrogate", r.result.predictions[k]},
        {"normalised_residual", r.result.normalised_residuals[k]}};
  return {{"parameters", parameters},
          {"parameter_std", sd},
          {"fixed", fixed},
          {"bounds", parameter_space_json(r.space)},
          {"targets", targets},
          {"cost", r.result.cost},
          {"not_identifiable", r.result.not_identifiable},
          {"warnings", r.result.warnings}};
}

std::string inversion_table(const InversionReport& r) {
  std::ostringstream s;
  char line[256];
  std::snprintf(line, sizeof line, "%-10s %14s %12s  %s\n", "parameter", "value", "std dev",
                "range");
  s << line;
  for (std::size_t i = 0; i < r.space.size(); ++i) {
    const auto& d = r.space[i];
    const double sd = r.result.standard_deviation_physical(static_cast<Eigen::Index>(i));
    const bool unidentified =
        std::find(r.result.not_identifiable.begin(), r.result.not_identifiable.end(), d.name) !=
        r.result.not_identifiable.end();
    std::ostringstream note;
    if (d.is_fixed()) note << "fixed";
    else note << "[" << d.low << ", " << d.high << "]" << (unidentified ? "  NOT IDENTIFIABLE" : "");
    std::snprintf(line, sizeof line, "%-10s %14.5g %12s  %s\n", d.name.c_str(),
                  r.result.parameters_physical[i],
                  d.is_fixed() ? "-" : (std::isfinite(sd) ? format_number(sd).c_str() : "undetermined"),
                  note.str().c_str());
    s << line;
  }
  s << "\n";
  std::snprintf(line, sizeof line, "%-16s %10s %8s %10s %9s\n", "target", "value", "sd",
                "surrogate", "resid/sd");
  s << line;
  for (std::size_t k = 0; k < r.targets.size(); ++k) {
    std::snprintf(line, sizeof line, "%-16s %10.4g %8.3g %10.4g %9.2f\n",
                  r.targets[k].property.c_str(), r.targets[k].value,
                  r.targets[k].standard_deviation, r.result.predictions[k],
                  r.result.normalised_residuals[k]);
    s << line;
  }
  for (const auto& w : r.result.warnings) s << "warning: " << w << "\n";
  return s.str();
}

// ---- replicates and noise ----------------------------------------------------------------------

ReplicateSet summarise_replicates(std::vector<StoredPoint> runs) {
  ReplicateSet set;
  set.runs = std::move(runs);
  std::map<std::string, std::vector<double>> values;
  for (const auto& r : set.runs) {
    if (r.status != PointStatus::kOk) continue;
    ++set.n_ok;
    for (const auto& [name, v] : r.outputs)
      if (std::isfinite(v)) values[name].push_back(v);
  }
  for (const auto& [name, vs] : values) {
    double mean = 0;
    for (double v : vs) mean += v / double(vs.size());
    set.mean[name] = mean;
    if (vs.size() < 2) continue;
    double ss = 0;
    for (double v : vs) ss += (v - mean) * (v - mean);
    set.sd[name] = std::sqrt(ss / double(vs.size() - 1));
  }
  return set;
}

std::map<std::string, NoiseEstimate> pooled_noise(const std::vector<const ReplicateSet*>& sets) {
  std::map<std::string, double> sum_squares;
  std::map<std::string, NoiseEstimate> out;
  for (const ReplicateSet* set : sets) {
    for (const auto& [name, sd] : set->sd) {
      std::size_t n = 0;  // the ok runs that gave this property
      for (const auto& r : set->runs)
        if (r.status == PointStatus::kOk && r.outputs.count(name) && std::isfinite(r.outputs.at(name))) ++n;
      sum_squares[name] += double(n - 1) * sd * sd;
      out[name].replicates += n;
      out[name].dof += n - 1;
    }
  }
  for (auto& [name, e] : out) e.sd = std::sqrt(sum_squares[name] / double(e.dof));
  return out;
}

std::vector<std::uint64_t> replicate_seeds(const RunConfig& run, std::size_t replicates,
                                           std::size_t first) {
  std::vector<std::uint64_t> seeds;
  for (std::size_t k = first; k < first + replicates; ++k) seeds.push_back(run.sample.seed + k);
  return seeds;
}

// ---- calibrate -----------------------------------------------------------------------------

namespace {

struct StageInterrupted {};

// The box of half-width h (unit coordinates of `space`) around `centre_unit`, shifted inside
// [0, 1] rather than clipped so it keeps its size at a bound.
surrogate::ParameterSpace shrunken_box(const surrogate::ParameterSpace& space,
                                       const std::vector<double>& centre_unit, double h) {
  surrogate::ParameterSpace box = space;
  for (std::size_t i : space.free_indices()) {
    const auto& d = space[i];
    const double lo = std::clamp(centre_unit[i] - h, 0.0, 1.0 - 2 * h);
    box.dimensions[i].low = d.to_physical(lo);
    box.dimensions[i].high = d.to_physical(lo + 2 * h);
  }
  return box;
}

bool inside(const surrogate::ParameterSpace& box, const std::vector<double>& physical) {
  for (std::size_t i : box.free_indices()) {
    const double u = box[i].to_unit(physical[i]);
    if (u < -1e-9 || u > 1 + 1e-9) return false;
  }
  return true;
}

json outputs_json(const std::map<std::string, double>& outputs) {
  json j = json::object();
  for (const auto& [k, v] : outputs) j[k] = number_or_null(v);
  return j;
}

json space_values(const surrogate::ParameterSpace& space, const std::vector<double>& values) {
  json j = json::object();
  for (std::size_t i = 0; i < space.size(); ++i) j[space[i].name] = number_or_null(values[i]);
  return j;
}

}  // namespace

namespace {

void check_targets_are_fitted(const CalibrationConfig& config) {
  if (config.targets.targets.empty())
    throw ConfigError(config.source + ": calibrate needs targets ([targets] file or tables)");
  for (const auto& t : config.targets.targets)
    if (std::find(config.fit.properties.begin(), config.fit.properties.end(), t.property) ==
        config.fit.properties.end())
      throw ConfigError(config.source + ": target '" + t.property +
                        "' is not among the fitted properties ([fit] properties = " +
                        join(config.fit.properties, ", ") + ")");
}

// What the stages of one calibration share: where they write, how they evaluate a point, the
// table of stages for calibration.json, and the pool of every ok point at the calibration
// confinement.
struct CalibrationRun {
  const CalibrationConfig& config;
  fs::path dir;
  const CalibrationHooks& hooks;
  PointEvaluator evaluate;      // on the shared clouds
  std::string sample_path;  // the design's cloud; the replicates' clouds beside it
  // The preparation friction the last stage of own samples found (median), where the next one's
  // friction search starts ([sample] preparation_mu_guess_deg; 0 = from 0, as the first stage).
  double preparation_mu_guess_deg = 0;
  json stages = json::array();
  // Wall time by kind of work [s]: the clouds' preparation, the DEM runs (re-equilibration and
  // shear; each point's own time is in its store), fitting and inversion, the report.
  std::map<std::string, double> wall_s = {
      {"preparation", 0}, {"dem_runs", 0}, {"fit_and_inversion", 0}, {"report", 0}};
  std::vector<StoredPoint> pool;
  ReportData report;

  CalibrationRun(const CalibrationConfig& c, const fs::path& d, const CalibrationHooks& h)
      : config(c), dir(d), hooks(h), sample_path((d / "sample.h5").string()) {
    evaluate = hooks.evaluate ? hooks.evaluate : dem_evaluator(config.run, sample_path);
    report.config = &config;
  }

  // The run config of a replicate stage's runs (and so of its plan's identity): the guess stays
  // 0 unless a stage of own samples has run.
  RunConfig replicate_run() const {
    RunConfig r = config.run;
    r.sample.preparation_mu_guess_deg = preparation_mu_guess_deg;
    return r;
  }

  void say(const std::string& text) const {
    if (!hooks.quiet) std::fprintf(stderr, "calibrate: %s\n", text.c_str()), std::fflush(stderr);
  }

  // Whether the replicate stages (noise, verification, predictions) prepare their own samples.
  bool own_samples() const { return config.verification.own_samples; }

  // One DEM stage: a resumable sweep store at DIR/sub; throws StageInterrupted on a stop. With
  // `own_samples` every run prepares its sample itself; else the stage's clouds are made first.
  SweepStore run_stage(const std::string& sub, const SweepPlan& plan, const std::string& label,
                       bool derived, bool own_samples = false) {
    SweepOptions options;
    options.quiet = hooks.quiet;
    options.supersede_foreign = derived;
    options.stop_requested = hooks.stop_requested;
    options.label = label;
    double preparation_s = 0;
    if (!hooks.evaluate && !own_samples)  // every cloud the stage needs, before its first point
      options.before_first_evaluation = [&] {
        const auto t0 = std::chrono::steady_clock::now();
        ensure_samples_of_plan(config.run, sample_path, plan, hooks.quiet);
        preparation_s = seconds_since(t0);
      };
    options.side_by_side = hooks.evaluate ? 1 : hooks.side_by_side;  // a test's evaluator: serial
    const RunConfig stage_run = own_samples ? replicate_run() : config.run;
    const SweepSummary summary = run_sweep(
        (dir / sub).string(), plan, stage_run,
        own_samples && !hooks.evaluate ? own_sample_evaluator(stage_run) : evaluate, options);
    if (summary.interrupted) throw StageInterrupted{};
    SweepStore store = read_sweep_store((dir / sub).string());
    if (own_samples) start_next_search_from(store);
    double dem_wall = 0;
    for (const auto& p : store.points) dem_wall += p.wall_s;
    wall_s["preparation"] += preparation_s;
    wall_s["dem_runs"] += summary.wall_s - preparation_s;
    stages.push_back({{"stage", label},
                      {"wall_s", summary.wall_s},
                      {"wall_s_all_calls", summary.wall_s_all_calls},
                      {"preparation_wall_s", preparation_s},
                      {"store", (dir / sub).string()},
                      {"points", summary.n_points},
                      {"ok", summary.n_ok},
                      {"failed", summary.n_failed},
                      {"evaluated_now", summary.n_evaluated},
                      {"dem_wall_s", dem_wall}});
    return store;
  }

  // The median of the frictions a stage's own preparations found: the next stage's runs are at
  // nearby parameters, so their searches start there and mostly need one compaction.
  void start_next_search_from(const SweepStore& store) {
    std::vector<double> found;
    for (const auto& p : store.points)
      if (p.status == PointStatus::kOk && p.outputs.count("preparation_mu_deg"))
        found.push_back(p.outputs.at("preparation_mu_deg"));
    if (found.empty()) return;
    std::sort(found.begin(), found.end());
    const std::size_t m = found.size() / 2;
    preparation_mu_guess_deg = found.size() % 2 ? found[m] : (found[m - 1] + found[m]) / 2;
  }

  void add_ok(const SweepStore& s) {
    for (const auto& p : s.points)
      if (p.status == PointStatus::kOk) pool.push_back(p);
  }
};

// A replicate stage's label, which its store's identity holds: samples of their own or shared.
std::string samples_label(const CalibrationRun& run, const std::string& label) {
  return run.own_samples() ? label + ", samples of their own" : label;
}

// R runs of each of `physical` (at the matching confinement), one per cloud seed, all in one
// plan so that one stage runs them side by side; point i's runs are entries [i R, (i + 1) R).
SweepPlan replicate_plan(const CalibrationRun& run, const surrogate::ParameterSpace& space,
                         const std::vector<std::vector<double>>& physical,
                         const std::vector<double>& confinements_kPa, std::size_t replicates,
                         const std::string& label, std::size_t first_seed = 0) {
  std::vector<std::vector<double>> at;
  std::vector<double> conf;
  std::vector<std::uint64_t> seeds;
  for (std::size_t i = 0; i < physical.size(); ++i)
    for (std::uint64_t seed : replicate_seeds(run.config.run, replicates, first_seed)) {
      at.push_back(physical[i]);
      conf.push_back(confinements_kPa[i]);
      seeds.push_back(seed);
    }
  return make_point_plan(space, at, conf, run.replicate_run(), label, seeds);
}

// The ReplicateSet of each block of `replicates` consecutive points of a stage's store.
std::vector<ReplicateSet> replicate_sets(const SweepStore& store, std::size_t replicates) {
  std::vector<ReplicateSet> sets;
  for (std::size_t i = 0; i + replicates <= store.points.size(); i += replicates)
    sets.push_back(summarise_replicates(
        {store.points.begin() + std::ptrdiff_t(i), store.points.begin() + std::ptrdiff_t(i + replicates)}));
  return sets;
}

// The noise floor: replicates at the centre of the design box, before anything is fitted.
void run_noise_stage(CalibrationRun& run) {
  const std::size_t r = run.config.noise.replicates;
  if (r < 2) return;
  const auto& space = run.config.space;
  run.say("noise floor: " + std::to_string(r) + " cloud seeds at the centre of the design box");
  const SweepStore store = run.run_stage(
      "noise", replicate_plan(run, space, {space.centre_physical()},
                              {run.config.run.triaxial.confinement_kPa}, r,
                              samples_label(run, "noise floor")),
      "noise", true, run.own_samples());
  run.report.noise_replicates = replicate_sets(store, r).at(0);
}

// Round 0's DEM points: the design over the whole box. Throws when every point failed.
SweepStore run_design_sweep(CalibrationRun& run) {
  const CalibrationConfig& config = run.config;
  run.say("sweep over " + std::to_string(config.space.free_count()) + " free parameters at " +
          format_number(config.run.triaxial.confinement_kPa) + " kPa");
  const SweepStore sweep = run.run_stage(
      "sweep", make_design_plan(config.space, config.design, config.run, base_point(config)),
      "sweep", false, config.design_own_samples);
  run.add_ok(sweep);
  if (run.pool.empty()) {
    std::string reason;
    for (const auto& p : sweep.points)
      if (p.status == PointStatus::kFailed) {
        reason = p.reason;
        break;
      }
    throw std::runtime_error("every sweep point failed (first reason: " + reason + ")");
  }
  return sweep;
}

// Within 2 % of the range of a bound: the estimate asks for more room there.
constexpr double kAtBoundUnit = 0.02;

bool on_a_bound(const surrogate::ParameterSpace& box, const std::vector<double>& physical) {
  for (std::size_t i : box.free_indices()) {
    const double u = box[i].to_unit(physical[i]);
    if (u <= kAtBoundUnit || u >= 1 - kAtBoundUnit) return true;
  }
  return false;
}

// `space` extended by half its range past each bound the estimate sits on, up to the physical
// limits; names each move in `notes`. Log dimensions extend by half their range in log.
surrogate::ParameterSpace extended_past_bounds(const surrogate::ParameterSpace& space,
                                               const std::vector<double>& estimate,
                                               std::vector<std::string>& notes) {
  surrogate::ParameterSpace out = space;
  for (std::size_t i : space.free_indices()) {
    const auto& d = space[i];
    const double u = d.to_unit(estimate[i]);
    const auto [lo_limit, hi_limit] = physical_limits(d.name);
    auto& e = out.dimensions[i];
    const bool log = d.scale == surrogate::Scale::kLog;
    const double half = log ? std::sqrt(d.high / d.low) : 0.5 * (d.high - d.low);
    if (u <= kAtBoundUnit && d.low > lo_limit) {
      e.low = std::max(log ? d.low / half : d.low - half, lo_limit);
      notes.push_back(d.name + " at its lower bound: box extended to " + format_number(e.low));
    } else if (u >= 1 - kAtBoundUnit && d.high < hi_limit) {
      e.high = std::min(log ? d.high * half : d.high + half, hi_limit);
      notes.push_back(d.name + " at its upper bound: box extended to " + format_number(e.high));
    }
  }
  return out;
}

// A refinement round r > 0: the design space follows the estimate past a bound it reached; new
// DEM points in a box around `centre`'s estimate, and the local fit's box, points and degree
// when the box holds enough of them (else the points of the whole space).
void refine_around(CalibrationRun& run, const RoundRecord& centre, int r, RoundRecord& round,
                   std::vector<StoredPoint>& training, FitSettings& fit) {
  const CalibrationConfig& config = run.config;
  const bool follow = config.verification.follow_estimate;
  round.space = follow ? extended_past_bounds(centre.space, centre.estimate_physical, round.notes)
                       : centre.space;
  round.box = round.space;
  const std::size_t n_free = config.space.free_count();
  // The box halves every round, but not after an estimate that sat on its box's bound: the
  // answer lies beyond, and a smaller box would only creep towards it.
  double h = config.verification.shrink / std::pow(2.0, r - 1);
  if (follow && centre.index > 0 && on_a_bound(centre.box, centre.estimate_physical))
    h = std::max(h, centre.half_width);
  round.half_width = h;
  const auto box = shrunken_box(round.space, round.space.to_unit(centre.estimate_physical), h);
  const std::size_t n_refine = config.verification.refine_points > 0
                                   ? config.verification.refine_points
                                   : 2 * (n_free + 1);
  run.say("round " + std::to_string(r) + ": " + std::to_string(n_refine) +
          " DEM points in a box of half-width " + format_number(h) +
          " (unit coordinates) around the bias-corrected estimate of round " + std::to_string(centre.index));
  DesignSpec refine{DesignKind::kLatinHypercube, n_refine, config.design.seed + r, 2};
  run.add_ok(run.run_stage("round-" + std::to_string(r) + "/refine",
                           make_design_plan(box, refine, config.run),
                           "refine " + std::to_string(r), true, run.config.design_own_samples));
  std::vector<StoredPoint> local;
  for (const auto& p : run.pool)
    if (inside(box, p.physical)) local.push_back(p);
  const auto terms = [&](int degree) { return surrogate::PolynomialBasis{n_free, degree}.n_terms(); };
  int degree = 0;
  if (local.size() >= terms(2) + 2) degree = std::min(2, config.fit.degree);
  else if (local.size() >= terms(1) + 2) degree = 1;
  if (degree > 0) {
    round.box = box;
    round.local_fit = true;
    training = local;
    fit.degree = degree;
  } else {
    round.notes.push_back("too few points in the box for a local surface; refit on the whole space");
  }
}

// The targets less the cloud bias measured so far: the design's points share one cloud, whose
// own deviation the replicate mean does not have.
std::vector<surrogate::Target> bias_corrected(const std::vector<surrogate::Target>& targets,
                                              const std::map<std::string, double>& bias) {
  std::vector<surrogate::Target> out = targets;
  for (auto& t : out)
    if (auto it = bias.find(t.property); it != bias.end() && std::isfinite(it->second))
      t.value -= it->second;
  return out;
}

// Fits the round's surrogates on `training`, inverts them for the (bias-corrected) targets
// within its box, and saves both under DIR/round-R.
void fit_and_invert(CalibrationRun& run, const SweepStore& sweep,
                    const std::vector<StoredPoint>& training, const FitSettings& fit,
                    const std::map<std::string, double>& bias, RoundRecord& round) {
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path round_dir = run.dir / ("round-" + std::to_string(round.index));
  round.pool_size_at_fit = run.pool.size();
  round.surrogates = fit_surrogates(round.box, training, fit);
  round.surrogates.sweep = (run.dir / "sweep").string();
  round.surrogates.design_hash = sweep.hash;
  round.inversion = invert_targets(round.surrogates, bias_corrected(run.config.targets.targets, bias),
                                   run.config.inversion_starts, &round.box);
  round.estimate_physical = round.inversion.result.parameters_physical;
  for (const auto& s : round.surrogates.surfaces)
    round.surrogate_at_estimate[s.property.name] = s.predict(round.estimate_physical);
  ensure_output_dir(round_dir.string());
  save_surrogates(round.surrogates, (round_dir / "surrogates.json").string());
  viz::write_file_atomically((round_dir / "inversion.json").string(),
                             to_json(round.inversion).dump(2) + "\n");
  run.wall_s["fit_and_inversion"] += seconds_since(t0);
}

// The largest |DEM - target| / sd over the targets (inf for a missing property), and where.
std::pair<double, std::string> max_error_sd(const std::vector<surrogate::Target>& targets,
                                            const std::map<std::string, double>& dem) {
  double worst = 0;
  std::string where;
  for (const auto& t : targets) {
    auto it = dem.find(t.property);
    const double e = it == dem.end() ? std::numeric_limits<double>::infinity()
                                     : std::abs(it->second - t.value) / t.standard_deviation;
    if (e > worst || where.empty()) worst = e, where = t.property;
  }
  return {worst, where};
}

// The estimate's run on the design's own cloud: it joins the training pool, and the replicate
// mean less it is the bias (that cloud's own deviation and, with samples of their own, the
// preparation's) the next round's inversion corrects for. Without samples of their own, or
// with design points of their own too, it is the verification's first replicate (the seed the
// design ran at).
StoredPoint estimate_on_design_cloud(CalibrationRun& run, const RoundRecord& round,
                                     const SweepStore& verify) {
  if (!run.own_samples() || run.config.design_own_samples) return verify.points.at(0);
  const std::string r = std::to_string(round.index);
  return run
      .run_stage("round-" + r + "/design-cloud",
                 make_point_plan(round.space, {round.estimate_physical},
                                 {run.config.run.triaxial.confinement_kPa}, run.config.run,
                                 "estimate on the design cloud, round " + r),
                 "design cloud " + r, true)
      .points.at(0);
}

// One run's scatter at the estimates: pooled over the verifications' replicates, with the noise
// floor's set added only for a property they give under 2 degrees of freedom. The centre of the
// box can scatter quite differently (Labenne: E50 31 MPa +- 0.7 there, 103 +- 3.3 at the
// estimate), so it is a fallback, not a part.
std::map<std::string, NoiseEstimate> noise_at_estimates(
    const ReplicateSet& noise_floor, std::vector<const ReplicateSet*> verifications) {
  std::map<std::string, NoiseEstimate> out = pooled_noise(verifications);
  verifications.push_back(&noise_floor);
  for (const auto& [name, e] : pooled_noise(verifications))
    if (!out.count(name) || out[name].dof < 2) out[name] = e;
  return out;
}

// The two-sided 95 % quantile of Student's t at `dof` degrees of freedom: "about twice the
// standard error" for a mean whose noise is itself estimated from a few runs (at 5 dof, 2.57;
// 1.96 as dof grows). A table to 9, then the Cornish-Fisher series (within 0.003 from 10 on).
double t_quantile_95(std::size_t dof) {
  static constexpr double kTable[] = {12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262};
  if (dof == 0) return std::numeric_limits<double>::infinity();
  if (dof <= 9) return kTable[dof - 1];
  const double n = double(dof);
  return 1.96 + 2.37 / n + 2.82 / (n * n);
}

// Whether the verdict on `set`'s mean stands above the noise: every target inside the
// tolerance by more than t_quantile_95 standard errors of the mean (pooled noise / sqrt(n_ok)),
// or one outside it by more. A property without a mean or a noise estimate decides nothing more.
bool decided_above_noise(const std::vector<surrogate::Target>& targets, const ReplicateSet& set,
                         const std::map<std::string, NoiseEstimate>& noise, double tolerance_sd) {
  if (set.n_ok == 0) return true;
  bool all_inside = true;
  for (const auto& t : targets) {
    const auto mean = set.mean.find(t.property);
    if (mean == set.mean.end()) return true;
    const auto e = noise.find(t.property);
    const bool known = e != noise.end() && std::isfinite(e->second.sd) && e->second.dof > 0;
    const double margin =
        known ? t_quantile_95(e->second.dof) * e->second.sd / std::sqrt(double(set.n_ok)) /
                    t.standard_deviation
              : 0;
    const double miss = std::abs(mean->second - t.value) / t.standard_deviation;
    if (miss - margin > tolerance_sd) return true;  // missed above the noise
    if (miss + margin > tolerance_sd) all_inside = false;
  }
  return all_inside;
}

// The round's replicates at its estimate: `replicates` cloud seeds, then as many more at a time
// while their mean's verdict is not decided above the noise at the estimates, up to
// max_replicates. Returns the first stage's store.
SweepStore run_replicates_at_estimate(CalibrationRun& run, RoundRecord& round) {
  const CalibrationConfig& config = run.config;
  const std::string r = std::to_string(round.index);
  const std::size_t n = config.verification.replicates;
  std::vector<StoredPoint> runs;
  SweepStore first;
  for (std::size_t batch = 0;; ++batch) {
    const std::string sub = batch == 0 ? "verify" : "verify-" + std::to_string(batch + 1);
    const SweepStore store = run.run_stage(
        "round-" + r + "/" + sub,
        replicate_plan(run, round.space, {round.estimate_physical},
                       {config.run.triaxial.confinement_kPa}, n,
                       samples_label(run, "verification round " + r), batch * n),
        sub + " " + r, true, run.own_samples());
    if (batch == 0) first = store;
    runs.insert(runs.end(), store.points.begin(), store.points.end());
    round.replicates = summarise_replicates(runs);
    std::vector<const ReplicateSet*> verifications = {&round.replicates};
    for (const auto& earlier : run.report.rounds) verifications.push_back(&earlier.replicates);
    round.decided = decided_above_noise(
        config.targets.targets, round.replicates,
        noise_at_estimates(run.report.noise_replicates, verifications), config.verification.tolerance_sd);
    if (round.decided || (batch + 2) * n > config.verification.max_replicates) break;
    run.say("round " + r + ": the verdict on the mean of " + std::to_string(round.replicates.n_ok) +
            " seeds leaves the tolerance inside a target's 95 % interval; " + std::to_string(n) +
            " more seeds");
  }
  return first;
}

// R DEM runs (or more: run_replicates_at_estimate) at the round's estimate, one per cloud seed,
// judged on their mean against the targets; the estimate's run on the design cloud joins the
// training pool.
void verify_estimate(CalibrationRun& run, RoundRecord& round) {
  const CalibrationConfig& config = run.config;
  const std::string r = std::to_string(round.index);
  run.say("round " + r + ": verification at the estimate, " +
          std::to_string(config.verification.replicates) + " cloud seeds" +
          (run.own_samples() ? ", each sample prepared with the estimate" : ""));
  const SweepStore verify = run_replicates_at_estimate(run, round);
  const std::size_t n = round.replicates.runs.size();
  const StoredPoint design_cloud = estimate_on_design_cloud(run, round, verify);
  round.verification = design_cloud;
  round.verification.outputs = round.replicates.mean;
  round.max_error_sd = std::numeric_limits<double>::infinity();
  if (design_cloud.status == PointStatus::kOk) {
    run.pool.push_back(design_cloud);
    for (const auto& [name, mean] : round.replicates.mean)
      if (design_cloud.outputs.count(name)) round.cloud_bias[name] = mean - design_cloud.outputs.at(name);
  }
  if (round.replicates.n_ok > 0) {
    round.verification.status = PointStatus::kOk;
    std::tie(round.max_error_sd, round.max_error_property) =
        max_error_sd(config.targets.targets, round.replicates.mean);
  } else {
    round.notes.push_back("every verification run failed: " + verify.points.at(0).reason);
  }
  if (round.replicates.n_ok < n)
    round.notes.push_back(std::to_string(n - round.replicates.n_ok) + " of " + std::to_string(n) +
                          " verification runs failed; the mean is of the others");
  if (!round.decided)
    round.notes.push_back("undecided: after " + std::to_string(n) + " seeds the tolerance still "
                          "lies inside a target mean's 95 % interval");
  round.verified = round.decided && round.max_error_sd <= config.verification.tolerance_sd;
  run.say("round " + r + ": largest |mean - target| = " + format_number(round.max_error_sd) +
          " sd (" + round.max_error_property + "; tolerance " +
          format_number(config.verification.tolerance_sd) + ")" +
          (round.verified ? ": verified" : round.decided ? ": not verified" : ": undecided within the noise"));
}

// `best` with its estimate moved to where its surrogates put the bias-corrected targets, within
// its design space: the next refinement box is centred there, so that it holds the answer when
// the bias is large (a box around the uncorrected estimate may not).
RoundRecord bias_corrected_centre(const CalibrationRun& run, const RoundRecord& best,
                                  const std::map<std::string, double>& bias) {
  RoundRecord centre = best;
  if (bias.empty()) return centre;
  const InversionReport moved = invert_targets(
      best.surrogates, bias_corrected(run.config.targets.targets, bias), run.config.inversion_starts,
      &best.space);
  centre.estimate_physical = moved.result.parameters_physical;
  return centre;
}

// Rounds of fit -> invert -> verify until one is verified or the rounds run out; sets the best.
void run_rounds(CalibrationRun& run, const SweepStore& sweep) {
  ReportData& report = run.report;
  std::size_t best = 0;
  for (int r = 0; r <= run.config.verification.max_rounds; ++r) {
    RoundRecord round;
    round.index = r;
    round.space = run.config.space;
    round.box = round.space;
    std::vector<StoredPoint> training = run.pool;
    FitSettings fit = run.config.fit;
    std::map<std::string, double> bias;
    if (r > 0) {
      bias = report.rounds.back().cloud_bias;
      refine_around(run, bias_corrected_centre(run, report.rounds[best], bias), r, round,
                    training, fit);
    }
    fit_and_invert(run, sweep, training, fit, bias, round);
    verify_estimate(run, round);
    report.rounds.push_back(std::move(round));
    const RoundRecord& done = report.rounds.back();
    if (done.max_error_sd < report.rounds[best].max_error_sd) best = report.rounds.size() - 1;
    if (done.verified) break;
  }
  report.best = best;
}

// R DEM runs at each other confinement with the best round's estimate.
void run_predictions(CalibrationRun& run) {
  const CalibrationConfig& config = run.config;
  if (config.predict_confinements_kPa.empty()) return;
  const std::size_t n = config.verification.replicates;
  run.say("predictions at " + std::to_string(config.predict_confinements_kPa.size()) +
          " confinements, " + std::to_string(n) + " cloud seeds each");
  std::vector<std::vector<double>> at(config.predict_confinements_kPa.size(),
                                      run.report.rounds[run.report.best].estimate_physical);
  const SweepStore store = run.run_stage(
      "predict",
      replicate_plan(run, run.report.rounds[run.report.best].space, at,
                     config.predict_confinements_kPa, n, samples_label(run, "predictions")),
      "predict", true, run.own_samples());
  run.report.predictions = replicate_sets(store, n);
}

// The replicate sets' scatter at the calibration confinement (the design centre and every
// verification), pooled: the noise floor the sample size is read against; and at the estimates
// alone, which the verdict's standard errors use. The predictions are at other confinements,
// where the scatter differs, so they stay out.
void estimate_noise(ReportData& report) {
  std::vector<const ReplicateSet*> sets = {&report.noise_replicates};
  std::vector<const ReplicateSet*> verifications;
  for (const auto& r : report.rounds) sets.push_back(&r.replicates), verifications.push_back(&r.replicates);
  report.noise = pooled_noise(sets);
  report.noise_at_estimates = noise_at_estimates(report.noise_replicates, verifications);
}

// How a property changes with each free parameter at `at`, per unit range of its dimension.
std::vector<std::pair<std::string, double>> local_slopes(const surrogate::ResponseSurface& s,
                                                         const surrogate::ParameterSpace& space,
                                                         const std::vector<double>& at) {
  std::vector<std::pair<std::string, double>> slopes;
  const std::vector<double> unit = space.to_unit(at);
  for (std::size_t i : space.free_indices()) {
    constexpr double h = 0.05;
    std::vector<double> lo = unit, hi = unit;
    lo[i] = std::clamp(unit[i] - h, 0.0, 1.0);
    hi[i] = std::clamp(unit[i] + h, 0.0, 1.0);
    slopes.push_back({space[i].name, (s.predict(space.to_physical(hi)) -
                                      s.predict(space.to_physical(lo))) / (hi[i] - lo[i])});
  }
  return slopes;
}

// For each target: met, missed, or unattainable within the physical limits (the parameter
// that moves it most sits on its limit in the direction it must go), the nearest DEM value
// of any point, and what moves it.
void judge_attainability(CalibrationRun& run) {
  const CalibrationConfig& config = run.config;
  const RoundRecord& chosen = run.report.rounds[run.report.best];
  for (const auto& t : config.targets.targets) {
    Attainability a;
    a.property = t.property;
    a.target = t.value;
    a.noise_sd = run.report.noise.count(t.property) ? run.report.noise.at(t.property).sd : kNaN;
    a.nearest_dem = kNaN;
    for (const auto& p : run.pool)
      if (auto it = p.outputs.find(t.property); it != p.outputs.end() && std::isfinite(it->second))
        if (!std::isfinite(a.nearest_dem) || std::abs(it->second - t.value) < std::abs(a.nearest_dem - t.value))
          a.nearest_dem = it->second;
    const auto mean = chosen.replicates.mean.find(t.property);
    const double value = mean == chosen.replicates.mean.end() ? kNaN : mean->second;
    if (std::isfinite(value) && std::abs(value - t.value) <= config.verification.tolerance_sd * t.standard_deviation) {
      a.status = "met";
      run.report.attainability.push_back(a);
      continue;
    }
    a.status = "missed";
    const surrogate::ResponseSurface* surface = nullptr;
    for (const auto& s : chosen.surrogates.surfaces)
      if (s.property.name == t.property) surface = &s;
    if (surface && std::isfinite(value)) {
      auto slopes = local_slopes(*surface, chosen.box, chosen.estimate_physical);
      std::sort(slopes.begin(), slopes.end(), [](const auto& x, const auto& y) {
        return std::abs(x.second) > std::abs(y.second);
      });
      const auto& [name, slope] = slopes.front();
      const bool raise = (t.value > value) == (slope > 0);
      a.moved_by = name;
      const std::size_t i = std::size_t(std::find(kLocalParameters.begin(), kLocalParameters.end(), name) -
                                        kLocalParameters.begin());
      const auto [lo, hi] = physical_limits(name);
      const double x = chosen.estimate_physical[i];
      const double span = chosen.space[i].high - chosen.space[i].low;
      const bool at_limit = raise ? hi - x <= kAtBoundUnit * span : x - lo <= kAtBoundUnit * span;
      if (at_limit) a.status = "unattainable";
      a.note = t.property + " = " + format_number(value) + " against " + format_number(t.value) +
               " (nearest of any DEM run " + format_number(a.nearest_dem) + ", one run's noise " +
               format_number(a.noise_sd) + "); " + (raise ? "raising " : "lowering ") + name +
               " moves it most" +
               (at_limit ? ", and " + name + " is at its physical limit: unattainable with this law "
                           "at this sample density"
                         : ", within the limits: more rounds or a wider box may reach it") +
               "; the sample's density (sample.target_porosity) moves it too";
    }
    run.report.attainability.push_back(a);
  }
}

// ---- calibration.json ----

json targets_json(const CalibrationConfig& config) {
  json tj = json::object();
  for (const auto& t : config.targets.targets)
    tj[t.property] = {{"value", t.value}, {"standard_deviation", t.standard_deviation}};
  return {{"confinement_kPa", config.run.triaxial.confinement_kPa},
          {"source", config.targets.source},
          {"values", tj}};
}

// Each surface's fit, with one run's noise beside its RMSE: no surrogate can beat the noise.
json surrogates_summary_json(const SurrogateSet& set, const std::map<std::string, NoiseEstimate>& noise) {
  json surrogates = json::object();
  for (const auto& s : set.surfaces)
    surrogates[s.property.name] = {{"q2_loo", number_or_null(s.fit.q2_loo)},
                                   {"rmse", number_or_null(s.fit.rmse)},
                                   {"rmse_output", number_or_null(s.fit.rmse_output)},
                                   {"noise_sd", noise.count(s.property.name)
                                                    ? number_or_null(noise.at(s.property.name).sd)
                                                    : json(nullptr)},
                                   {"n_points", s.fit.n_points},
                                   {"degree", s.basis.degree},
                                   {"transform", std::string(surrogate::to_string(s.transform))}};
  return surrogates;
}

json target_errors_json(const std::vector<surrogate::Target>& targets,
                        const std::map<std::string, double>& dem) {
  json e = json::object();
  for (const auto& t : targets) {
    auto it = dem.find(t.property);
    if (it == dem.end()) continue;
    e[t.property] = {{"target", t.value},
                     {"standard_deviation", t.standard_deviation},
                     {"dem", it->second},
                     {"difference", it->second - t.value},
                     {"relative", (it->second - t.value) / t.value},
                     {"normalised", (it->second - t.value) / t.standard_deviation}};
  }
  return e;
}

json replicates_json(const ReplicateSet& set) {
  json runs = json::array();
  for (const auto& r : set.runs)
    runs.push_back({{"seed", r.seed},
                    {"status", std::string(to_string(r.status))},
                    {"reason", r.reason},
                    {"dem", outputs_json(r.outputs)}});
  return {{"n", set.runs.size()}, {"n_ok", set.n_ok}, {"mean", outputs_json(set.mean)},
          {"sd", outputs_json(set.sd)}, {"runs", runs}};
}

// The standard error of a replicate mean: the pooled noise over sqrt(n_ok).
json standard_errors_json(const ReplicateSet& set, const std::map<std::string, NoiseEstimate>& noise) {
  json se = json::object();
  for (const auto& [name, e] : noise)
    if (set.n_ok > 0) se[name] = number_or_null(e.sd / std::sqrt(double(set.n_ok)));
  return se;
}

// The verification of the chosen round (the replicates' mean), then each prediction.
json checks_json(const CalibrationConfig& config, const ReportData& report) {
  const RoundRecord& chosen = report.rounds[report.best];
  const StoredPoint& v = chosen.verification;
  json checks = json::array();
  checks.push_back({{"confinement_kPa", config.run.triaxial.confinement_kPa},
                    {"role", "calibration"},
                    {"status", std::string(to_string(v.status))},
                    {"reason", v.reason},
                    {"dem", outputs_json(v.outputs)},
                    {"dem_is", "mean of the replicates"},
                    {"dem_standard_error", standard_errors_json(chosen.replicates, report.noise_at_estimates)},
                    {"replicates", replicates_json(chosen.replicates)},
                    {"surrogate", outputs_json(chosen.surrogate_at_estimate)},
                    {"error", target_errors_json(config.targets.targets, v.outputs)},
                    {"max_error_sd", number_or_null(chosen.max_error_sd)},
                    {"max_error_property", chosen.max_error_property},
                    {"within_tolerance", chosen.verified}});
  for (const auto& p : report.predictions)
    checks.push_back({{"confinement_kPa", p.runs.empty() ? 0.0 : p.runs.front().confinement_kPa},
                      {"role", "prediction"},
                      {"status", p.n_ok > 0 ? "ok" : "failed"},
                      {"reason", p.n_ok > 0 || p.runs.empty() ? "" : p.runs.front().reason},
                      {"dem", outputs_json(p.mean)},
                      {"dem_is", "mean of the replicates"},
                      {"dem_sd", outputs_json(p.sd)},
                      {"replicates", replicates_json(p)},
                      // The surrogates are fitted at the calibration confinement only.
                      {"surrogate", nullptr},
                      {"error", json::object()}});
  return checks;
}

json noise_json(const std::map<std::string, NoiseEstimate>& noise, std::int64_t particles) {
  json j = json::object();
  for (const auto& [name, e] : noise)
    j[name] = {{"sd", number_or_null(e.sd)}, {"replicates", e.replicates}, {"dof", e.dof},
               {"particles", particles}};
  return j;
}

json attainability_json(const ReportData& report) {
  json j = json::array();
  for (const auto& a : report.attainability)
    j.push_back({{"property", a.property}, {"status", a.status}, {"target", a.target},
                 {"nearest_dem", number_or_null(a.nearest_dem)},
                 {"noise_sd", number_or_null(a.noise_sd)}, {"moved_by", a.moved_by},
                 {"note", a.note}});
  return j;
}

std::size_t points_inside(const std::vector<StoredPoint>& points, const surrogate::ParameterSpace& box) {
  return std::size_t(std::count_if(points.begin(), points.end(),
                                   [&](const StoredPoint& p) { return inside(box, p.physical); }));
}

json rounds_json(const std::vector<surrogate::Target>& targets, const ReportData& report) {
  json rounds = json::array();
  for (const auto& r : report.rounds) {
    json errors = json::object();
    for (const auto& t : targets) {
      auto it = r.verification.outputs.find(t.property);
      if (it != r.verification.outputs.end())
        errors[t.property] = (it->second - t.value) / t.standard_deviation;
    }
    rounds.push_back({{"round", r.index},
                      {"space", parameter_space_json(r.space)},
                      {"box", parameter_space_json(r.box)},
                      {"points_in_box", points_inside(report.training, r.box)},
                      {"training_points", r.surrogates.surfaces.front().fit.n_points},
                      {"estimate", space_values(r.box, r.estimate_physical)},
                      {"verification_status", std::string(to_string(r.verification.status))},
                      {"normalised_errors", errors},
                      {"max_error_sd", number_or_null(r.max_error_sd)},
                      {"verified", r.verified},
                      {"decided_above_noise", r.decided},
                      {"replicates", r.replicates.runs.size()},
                      {"design_cloud_bias", r.cloud_bias},
                      {"notes", r.notes}});
  }
  return rounds;
}

// DEM runs, failures and DEM wall time over every stage.
void add_stage_totals(const json& stages, json& doc) {
  std::size_t runs = 0, failed = 0;
  double dem_wall = 0;
  for (const auto& s : stages) {
    runs += s["ok"].get<std::size_t>() + s["failed"].get<std::size_t>();
    failed += s["failed"].get<std::size_t>();
    dem_wall += s["dem_wall_s"].get<double>();
  }
  doc["dem_runs"] = runs;
  doc["dem_runs_failed"] = failed;
  doc["dem_wall_s"] = dem_wall;
  doc["stages"] = stages;
}

// "verified" or "NOT verified", with the largest miss in sd: the first line of the summary
// and the last of the console say the same.
std::string verdict_line(const CalibrationConfig& config, const RoundRecord& chosen) {
  std::ostringstream s;
  s << (chosen.verified ? "verified" : "NOT verified")
    << (chosen.decided ? "" : " (undecided: the tolerance lies inside a target mean's 95 % interval)")
    << ": largest |mean - target| "
    << std::setprecision(3) << chosen.max_error_sd << " sd (" << chosen.max_error_property
    << ") against a tolerance of " << config.verification.tolerance_sd << " sd, mean of "
    << chosen.replicates.n_ok << " cloud seeds at " << config.run.sample.particles << " spheres";
  return s.str();
}

std::vector<std::string> calibration_warnings(const CalibrationConfig& config,
                                              const ReportData& report) {
  const RoundRecord& chosen = report.rounds[report.best];
  std::vector<std::string> warnings = chosen.inversion.result.warnings;
  for (const auto& w : chosen.surrogates.warnings) warnings.push_back("fit: " + w);
  if (!chosen.verified)
    warnings.push_back("the DEM verification misses the targets by " +
                       format_number(chosen.max_error_sd) + " sd (tolerance " +
                       format_number(config.verification.tolerance_sd) + ") after " +
                       std::to_string(report.rounds.size() - 1) +
                       " refinement rounds; the best estimate is reported");
  for (const auto& t : config.targets.targets)  // the noise where the verdict is read
    if (auto it = report.noise_at_estimates.find(t.property);
        it != report.noise_at_estimates.end() && it->second.sd > 0.5 * t.standard_deviation)
      warnings.push_back("one run's noise in " + t.property + " (sd " + format_number(it->second.sd) +
                         " between cloud seeds at the estimates) exceeds half its target's sd (" +
                         format_number(t.standard_deviation) + "): a larger sample.particles "
                         "makes single runs, and the surrogates, sharper");
  for (const auto& a : report.attainability)
    if (a.status == "unattainable") warnings.push_back("unattainable: " + a.note);
  return warnings;
}

json calibration_document(const CalibrationRun& run) {
  const CalibrationConfig& config = run.config;
  const RoundRecord& chosen = run.report.rounds[run.report.best];
  json doc;
  doc["format"] = "demcal.calibration";
  doc["version"] = 1;
  doc["parameters"] = space_values(chosen.inversion.space, chosen.estimate_physical);
  json sd = json::object();
  for (std::size_t i = 0; i < chosen.inversion.space.size(); ++i)
    sd[chosen.inversion.space[i].name] = number_or_null(
        chosen.inversion.result.standard_deviation_physical(static_cast<Eigen::Index>(i)));
  doc["parameter_std"] = sd;
  doc["not_identifiable"] = chosen.inversion.result.not_identifiable;
  doc["surrogates"] = surrogates_summary_json(chosen.surrogates, run.report.noise);
  doc["noise"] = noise_json(run.report.noise, config.run.sample.particles);
  doc["noise_at_estimates"] = noise_json(run.report.noise_at_estimates, config.run.sample.particles);
  doc["attainability"] = attainability_json(run.report);
  doc["targets"] = targets_json(config);
  doc["checks"] = checks_json(config, run.report);
  doc["rounds"] = rounds_json(config.targets.targets, run.report);
  doc["verified"] = chosen.verified;
  doc["verdict"] = verdict_line(config, chosen);
  doc["best_round"] = chosen.index;
  doc["tolerance_sd"] = config.verification.tolerance_sd;
  add_stage_totals(run.stages, doc);
  doc["warnings"] = calibration_warnings(config, run.report);
  doc["provenance"] = {{"demcal_version", demcal_version()},
                       {"config", config.source},
                       {"run_config", to_json(config.run)}};
  return doc;
}

}  // namespace

CalibrationOutcome calibrate(const CalibrationConfig& config, const std::string& dir_text,
                             const CalibrationHooks& hooks) {
  const auto t0 = std::chrono::steady_clock::now();
  check_targets_are_fitted(config);
  ensure_output_dir(dir_text);
  CalibrationRun run(config, fs::path(dir_text), hooks);
  try {
    run_noise_stage(run);
    const SweepStore sweep = run_design_sweep(run);
    run_rounds(run, sweep);
    run_predictions(run);
    estimate_noise(run.report);
    judge_attainability(run);
    run.report.global = run.report.rounds.front().surrogates;
    run.report.training = run.pool;
  } catch (const StageInterrupted&) {
    run.say("interrupted: every finished DEM run is stored; rerun the same command to go on");
    CalibrationOutcome out;
    out.interrupted = true;
    return out;
  }

  const RoundRecord& chosen = run.report.rounds[run.report.best];
  save_surrogates(chosen.surrogates, (run.dir / "surrogates.json").string());
  json doc = calibration_document(run);
  doc["wall_s"] = seconds_since(t0);
  run.report.warnings = doc["warnings"].get<std::vector<std::string>>();
  run.report.document = &doc;
  const auto report_t0 = std::chrono::steady_clock::now();
  write_report((run.dir / "report").string(), run.report, hooks.plots);
  run.wall_s["report"] = seconds_since(report_t0);
  doc["wall_s"] = seconds_since(t0);
  json by_work = run.wall_s;  // and the rest: config checks, reading stores, surrogates' files
  double accounted = 0;
  for (const auto& [work, seconds] : run.wall_s) accounted += seconds;
  by_work["other"] = std::max(0.0, doc["wall_s"].get<double>() - accounted);
  doc["wall_s_by_work"] = by_work;
  // A resumed calibration: this call's time outside its stages, plus every stage's time over
  // all the calls that ran it.
  double stages_now = 0, stages_all = 0;
  for (const auto& s : doc["stages"])
    stages_now += s["wall_s"].get<double>(), stages_all += s["wall_s_all_calls"].get<double>();
  doc["wall_s_all_calls"] = doc["wall_s"].get<double>() - stages_now + stages_all;
  viz::write_file_atomically((run.dir / "calibration.json").string(), doc.dump(2) + "\n");

  CalibrationOutcome out;
  out.verified = chosen.verified;
  out.document = std::move(doc);
  return out;
}

std::pair<double, double> physical_limits(const std::string& name) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  if (name == "mu_deg") return {0.0, 89.0};
  return {0.0, inf};  // kn_Pa and alpha > 0 (log scales keep them so), beta_r, eta_r >= 0
}

}  // namespace workflows
