#include "workflows/io/config.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <iomanip>
#include <limits>
#include <map>
#include <sstream>
#include <string_view>
#include <variant>

#include <toml.hpp>

namespace workflows {
namespace {

using Table = toml::basic_value<toml::discard_comments, std::map, std::vector>;

// The shortest text (from the stream's usual 6 digits up) that reads back as x: a bound such as
// 2^53 - 1 is shown exactly, 1e6 still as 1e+06.
std::string number_text(double x) {
  std::ostringstream s;
  for (int digits = 6; digits <= 17; ++digits) {
    s.str("");
    s << std::setprecision(digits) << x;
    if (std::strtod(s.str().c_str(), nullptr) == x) break;
  }
  return s.str();
}

// One config key: where it lives in RunConfig and its allowed range.
struct Key {
  std::variant<double*, std::int64_t*, std::uint64_t*, int*, bool*, std::string*> target;
  double low = -std::numeric_limits<double>::infinity();
  double high = std::numeric_limits<double>::infinity();
  bool low_open = false, high_open = false;
  std::string range_text() const {
    std::ostringstream s;
    s << (low_open ? "(" : "[") << number_text(low) << ", " << number_text(high)
      << (high_open ? ")" : "]");
    return s.str();
  }
};

using Registry = std::map<std::string, std::map<std::string, Key>>;

constexpr double inf = std::numeric_limits<double>::infinity();
// Values pass through a double, exact for integers up to 2^53 only (the largest JSON integer that
// every reader holds, too): so the seed read is the seed written, in TOML and in to_json's JSON.
constexpr double kMaxSeed = 9007199254740991.0;  // 2^53 - 1

Registry registry(RunConfig& c) {
  Registry r;
  auto& m = r["material"];
  m["kn_Pa"] = {&c.material.kn_Pa, 0, inf, true, true};
  m["alpha"] = {&c.material.alpha, 0, inf, true, true};
  m["mu_deg"] = {&c.material.mu_deg, 0, 90, false, true};
  m["beta_r"] = {&c.material.beta_r, 0, inf, false, true};
  m["eta_r"] = {&c.material.eta_r, 0, inf, false, true};
  m["density_kg_m3"] = {&c.material.density_kg_m3, 0, inf, true, true};
  auto& s = r["sample"];
  s["particles"] = {&c.sample.particles, 50, 1e8};
  s["mean_radius_m"] = {&c.sample.mean_radius_m, 0, 1, true, false};
  s["radius_spread"] = {&c.sample.radius_spread, 0, 0.9};
  s["initial_solid_fraction"] = {&c.sample.initial_solid_fraction, 0.01, 0.3};
  s["preparation_mu_deg"] = {&c.sample.preparation_mu_deg, 0, 90, false, true};
  s["compaction"] = {&c.sample.compaction};
  s["target_porosity"] = {&c.sample.target_porosity, 0, 0.9};
  s["porosity_tolerance"] = {&c.sample.porosity_tolerance, 0, 0.05, true, false};
  s["porosity_region"] = {&c.sample.porosity_region};
  s["preparation_mu_guess_deg"] = {&c.sample.preparation_mu_guess_deg, 0, kMaxPreparationMuDeg, false, true};
  s["equilibrium_unbalanced"] = {&c.sample.equilibrium_unbalanced, 0, 0.5, true, false};
  s["preparation_damping"] = {&c.sample.preparation_damping, 0, 1, false, true};
  s["preparation_unbalanced"] = {&c.sample.preparation_unbalanced, 0, 0.5, true, false};
  s["seed"] = {&c.sample.seed, 0, kMaxSeed};
  s["load_from"] = {&c.sample.load_from};
  auto& t = r["triaxial"];
  t["confinement_kPa"] = {&c.triaxial.confinement_kPa, 0, 1e6, true, false};
  t["max_axial_strain"] = {&c.triaxial.max_axial_strain, 0, 0.5, true, false};
  t["inertial_number"] = {&c.triaxial.inertial_number, 0, 0.1, true, false};
  t["record_every_strain"] = {&c.triaxial.record_every_strain, 0, 0.05, true, false};
  t["servo_gain"] = {&c.triaxial.servo_gain, 0, 1, true, false};
  t["servo_integral_gain"] = {&c.triaxial.servo_integral_gain, 0, 0.1};
  t["loading_ramp_strain"] = {&c.triaxial.loading_ramp_strain, 0, 0.05};
  t["wall_friction_deg"] = {&c.triaxial.wall_friction_deg, 0, 90, false, true};
  t["end_after_features_strain"] = {&c.triaxial.end_after_features_strain, 0, 0.5};
  auto& e = r["engine"];
  e["damping"] = {&c.engine.damping, 0, 1, false, true};
  e["time_step_safety"] = {&c.engine.time_step_safety, 0, 1, true, false};
  e["time_step_s"] = {&c.engine.time_step_s, 0, inf};
  e["skin_factor"] = {&c.engine.skin_factor, 0, 2, true, false};
  e["max_overlap_ratio"] = {&c.engine.max_overlap_ratio, 0, 1, true, false};
  e["threads"] = {&c.threads, 0, 1024};
  // The law's optional extensions (dem::LawExtensions), each off by default.
  dem::LawExtensions& x = c.material.extensions;
  auto& pds = r["pressure_dependent_stiffness"];
  pds["enabled"] = {&x.pressure_dependent_stiffness.enabled};
  pds["exponent"] = {&x.pressure_dependent_stiffness.exponent, 0, 2};
  pds["reference_overlap_ratio"] = {&x.pressure_dependent_stiffness.reference_overlap_ratio, 0, 1,
                                    true, false};
  auto& pf = r["platen_friction"];
  pf["enabled"] = {&x.platen_friction.enabled};
  pf["mu_deg"] = {&x.platen_friction.mu_deg, 0, 90, false, true};
  auto& tr = r["twisting_resistance"];
  tr["enabled"] = {&x.twisting_resistance.enabled};
  tr["beta_t"] = {&x.twisting_resistance.beta_t, 0, inf, false, true};
  tr["eta_t"] = {&x.twisting_resistance.eta_t, 0, inf, false, true};
  auto& cc = r["contact_cohesion"];
  cc["enabled"] = {&x.contact_cohesion.enabled};
  cc["normal_strength_Pa"] = {&x.contact_cohesion.normal_strength_Pa, 0, inf, false, true};
  cc["shear_strength_Pa"] = {&x.contact_cohesion.shear_strength_Pa, 0, inf, false, true};
  auto& o = r["output"];
  o["vtk_every_strain"] = {&c.output.vtk_every_strain, 0, 0.5};
  o["checkpoint_every_strain"] = {&c.output.checkpoint_every_strain, 0, 0.5};
  return r;
}

std::string where(const std::string& source, const std::string& section, const std::string& key) {
  return source + ": [" + section + "] " + key;
}

// Stores a TOML value into the key's target, checking type and range.
void assign(const Key& key, const Table& value, const std::string& name) {
  std::visit(
      [&](auto* target) {
        using T = std::remove_pointer_t<decltype(target)>;
        if constexpr (std::is_same_v<T, std::string>) {
          if (!value.is_string()) throw ConfigError(name + " must be a string");
          *target = value.as_string().str;
        } else if constexpr (std::is_same_v<T, bool>) {
          if (!value.is_boolean()) throw ConfigError(name + " must be true or false");
          *target = value.as_boolean();
        } else {
          double x;
          if (value.is_integer()) {
            x = double(value.as_integer());
          } else if (value.is_floating()) {
            x = value.as_floating();
            if constexpr (!std::is_same_v<T, double>) {
              if (x != std::floor(x)) throw ConfigError(name + " must be a whole number");
            }
          } else {
            throw ConfigError(name + " must be a number");
          }
          const bool below = key.low_open ? !(x > key.low) : !(x >= key.low);
          const bool above = key.high_open ? !(x < key.high) : !(x <= key.high);
          if (!std::isfinite(x) || below || above) {
            std::ostringstream s;
            s << name << " = " << number_text(x) << " is outside the allowed range "
              << key.range_text();
            throw ConfigError(s.str());
          }
          *target = static_cast<T>(x);
        }
      },
      key.target);
}

void apply_table(Registry& reg, const Table& root, const std::string& source) {
  if (!root.is_table()) throw ConfigError(source + ": not a TOML table");
  for (const auto& [section, table] : root.as_table()) {
    auto sec = reg.find(section);
    if (sec == reg.end()) {
      std::string known;
      for (const auto& [k, _] : reg) known += (known.empty() ? "" : ", ") + k;
      throw ConfigError(source + ": unknown section [" + section + "] (known: " + known + ")");
    }
    if (!table.is_table()) throw ConfigError(source + ": [" + section + "] must be a table");
    for (const auto& [key, value] : table.as_table()) {
      auto k = sec->second.find(key);
      if (k == sec->second.end()) {
        std::string known;
        for (const auto& [n, _] : sec->second) known += (known.empty() ? "" : ", ") + n;
        throw ConfigError(where(source, section, key) + ": unknown key (known in [" + section +
                          "]: " + known + ")");
      }
      assign(k->second, value, where(source, section, key));
    }
  }
}

// toml11 parses arrays and inline tables recursively: values nested thousands deep overflow the
// stack. No config nests this deep.
constexpr int kMaxNestingDepth = 64;

// Index just past the string whose opening quote is text[i], counting the newlines it spans.
// Basic strings ("...", """...""") have backslash escapes, literal ones ('...', '''...''') none;
// a multi-line string may end in up to two more quotes (TOML 1.0). An unterminated one-line
// string ends at its newline (toml11 rejects it).
std::size_t end_of_string(std::string_view text, std::size_t i, int& line) {
  const char quote = text[i];
  const bool escapes = quote == '"';
  const bool multi_line = text.substr(i, 3) == std::string(3, quote);
  for (i += multi_line ? 3 : 1; i < text.size();) {
    const char ch = text[i];
    if (escapes && ch == '\\' && i + 1 < text.size() && text[i + 1] != '\n') {
      i += 2;  // \" or \\ does not end the string
    } else if (ch == '\n') {
      if (!multi_line) return i;
      ++line;
      ++i;
    } else if (ch == quote && !multi_line) {
      return i + 1;
    } else if (ch == quote) {
      std::size_t run = 0;
      while (i + run < text.size() && text[i + run] == quote) ++run;
      if (run >= 3) return i + std::min<std::size_t>(run, 5);
      i += run;
    } else {
      ++i;
    }
  }
  return i;
}

// The line (from 1) where `text` first nests `[` and `{` deeper than max_depth, or 0 if it does
// not. Brackets in strings and comments do not count; `[table]` and `[[array]]` headers nest 2 at
// most. Unbalanced closing brackets do not lower the depth below 0.
int line_nested_too_deep(std::string_view text, int max_depth) {
  int depth = 0, line = 1;
  for (std::size_t i = 0; i < text.size();) {
    const char ch = text[i];
    if (ch == '"' || ch == '\'') {
      i = end_of_string(text, i, line);
      continue;
    }
    if (ch == '#') {
      i = std::min(text.find('\n', i), text.size());
      continue;
    }
    if (ch == '\n') ++line;
    if (ch == '[' || ch == '{') {
      if (++depth > max_depth) return line;
    }
    if (ch == ']' || ch == '}') depth = std::max(0, depth - 1);
    ++i;
  }
  return 0;
}

// Throws before toml11 would recurse too deep; `name` is the file or the --set override.
void check_nesting(std::string_view text, const std::string& name) {
  if (const int line = line_nested_too_deep(text, kMaxNestingDepth))
    throw ConfigError(name + ": line " + std::to_string(line) +
                      ": arrays or inline tables nested deeper than the allowed " +
                      std::to_string(kMaxNestingDepth) + " levels");
}

Table parse_text(const std::string& text, const std::string& name) {
  check_nesting(text, name);
  std::istringstream in(text);
  try {
    return toml::parse<toml::discard_comments, std::map, std::vector>(in, name);
  } catch (const std::exception& e) {
    throw ConfigError(name + ": malformed TOML: " + e.what());
  }
}

void apply_overrides(Registry& reg, const std::vector<std::string>& overrides) {
  for (const std::string& o : overrides) {
    const auto eq = o.find('=');
    const auto dot = o.find('.');
    if (eq == std::string::npos || dot == std::string::npos || dot > eq)
      throw ConfigError("--set " + o + ": expected section.key=value");
    const std::string section = o.substr(0, dot), key = o.substr(dot + 1, eq - dot - 1);
    std::string value = o.substr(eq + 1);
    check_nesting(value, "--set " + o);  // not to be retried below as a bare word
    Table t;
    try {
      t = parse_text("[" + section + "]\n" + key + " = " + value + "\n", "--set " + o);
    } catch (const ConfigError&) {
      // A bare word (a path, say) is taken as a string.
      std::string quoted = "\"";
      for (char ch : value) quoted += (ch == '"' || ch == '\\') ? std::string("\\") + ch : std::string(1, ch);
      t = parse_text("[" + section + "]\n" + key + " = " + quoted + "\"\n", "--set " + o);
    }
    apply_table(reg, t, "--set");
  }
}

}  // namespace

RunConfig parse_config(const std::string& toml_text, const std::string& name,
                       const std::vector<std::string>& overrides) {
  RunConfig c;
  c.source = name;
  Registry reg = registry(c);
  apply_table(reg, parse_text(toml_text, name), name);
  apply_overrides(reg, overrides);
  validate(c);
  return c;
}

RunConfig load_config(const std::string& path, const std::vector<std::string>& overrides) {
  if (path.empty()) return parse_config("", "(defaults)", overrides);
  std::ifstream in(path);
  if (!in) throw ConfigError(path + ": cannot read the config file");
  std::stringstream text;
  text << in.rdbuf();
  return parse_config(text.str(), path, overrides);
}

void validate(const RunConfig& c) {
  // Ranges of single keys are checked as they are read; here only what couples keys.
  if (c.sample.target_porosity > 0 && c.sample.target_porosity < 0.25)
    throw ConfigError("[sample] target_porosity = " + std::to_string(c.sample.target_porosity) +
                      " is below what random sphere packings reach; allowed [0.25, 0.9] or 0");
  if (c.sample.compaction != "walls" && c.sample.compaction != "uniform")
    throw ConfigError("[sample] compaction = \"" + c.sample.compaction +
                      "\" is not a way to compact; allowed \"walls\" or \"uniform\"");
  if (c.sample.porosity_region != "box" && c.sample.porosity_region != "core")
    throw ConfigError("[sample] porosity_region = \"" + c.sample.porosity_region +
                      "\" is not a region; allowed \"box\" or \"core\"");
}

nlohmann::json to_json(const RunConfig& c) {
  RunConfig copy = c;
  Registry reg = registry(copy);
  nlohmann::json j;
  for (const auto& [section, keys] : reg)
    for (const auto& [name, key] : keys)
      std::visit([&](auto* target) { j[section][name] = *target; }, key.target);
  j["source"] = c.source;
  return j;
}

RunConfig config_from_json(const nlohmann::json& j, const std::string& name,
                           const std::vector<std::string>& overrides) {
  std::vector<std::string> all;
  for (const auto& [section, keys] : j.items()) {
    if (!keys.is_object()) continue;  // "source"
    for (const auto& [key, value] : keys.items())
      all.push_back(section + "." + key + "=" + value.dump());
  }
  all.insert(all.end(), overrides.begin(), overrides.end());
  RunConfig c = parse_config("", name, all);
  if (j.contains("source") && j["source"].is_string()) c.source = j["source"].get<std::string>();
  return c;
}

RunConfig with_overrides(const RunConfig& config, const std::vector<std::string>& overrides) {
  if (overrides.empty()) return config;
  return config_from_json(to_json(config), config.source, overrides);
}

}  // namespace workflows
