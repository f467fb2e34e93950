#include "workflows/loop/run_store.hpp"

#include <cmath>
#include <exception>
#include <fstream>
#include <limits>
#include <new>
#include <optional>
#include <stdexcept>

#include "viz/files.hpp"
#include "workflows/io/hash.hpp"
#include "workflows/io/version.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/lab/triaxial_output.hpp"

namespace workflows {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

json number_or_null(double x) { return std::isfinite(x) ? json(x) : json(nullptr); }
double number_of(const json& j) {
  return j.is_number() ? j.get<double>() : std::numeric_limits<double>::quiet_NaN();
}

// The kept outcome for `identity`, if `path` holds it.
std::optional<json> kept_outcome(const fs::path& path, const std::string& identity) {
  std::ifstream in(path);
  if (!in) return std::nullopt;
  try {
    json j = json::parse(in);
    if (j.value("identity", "") != identity) return std::nullopt;
    return j;
  } catch (const std::exception&) {
    return std::nullopt;  // a torn or foreign file: run again, and overwrite it
  }
}

json curve_json(const dem::Curve& c) {
  json out = json::object();
  for (const auto& [name, column] : dem::kCurveColumns) out[name] = c.*column;
  return out;
}

// Throws json::exception when a column is missing.
dem::Curve curve_from_json(const json& j) {
  dem::Curve c;
  for (const auto& [name, column] : dem::kCurveColumns)
    c.*column = j.at(name).get<std::vector<double>>();
  return c;
}

// A kept failure thrown again as it was first thrown: a shear stopped keeps its curve.
[[noreturn]] void throw_kept_failure(const json& kept, const fs::path& path) {
  const std::string reason = kept.value("reason", "");
  if (!kept.contains("curve_so_far")) throw std::runtime_error(reason);
  dem::Curve so_far;
  try {
    so_far = curve_from_json(kept.at("curve_so_far"));
  } catch (const json::exception& e) {
    throw std::runtime_error(reason + " (" + path.string() +
                             ": its curve_so_far is torn: " + e.what() + ")");
  }
  throw ShearStopped(reason, std::move(so_far));
}

}  // namespace

json to_json(const SimulatedTest& s) {
  json macro = json::object();
  for (const auto& [name, value] : s.macro) macro[name] = number_or_null(value);
  return {{"curve", curve_json(s.curve)},
          {"macro", macro},
          {"loaded_overlap_ratio", s.loaded_overlap_ratio}};
}

SimulatedTest simulated_test_from_json(const json& j, const std::string& source) {
  SimulatedTest s;
  try {
    s.curve = curve_from_json(j.at("curve"));
    for (const auto& [name, value] : j.at("macro").items()) s.macro[name] = number_of(value);
    s.loaded_overlap_ratio = j.at("loaded_overlap_ratio").get<double>();
  } catch (const json::exception& e) {
    throw std::runtime_error(source + ": not a kept DEM run (" + e.what() + ")");
  }
  return s;
}

RunIdentity loop_run_identity(const RunConfig& run, SampleOf sample_of) {
  return [run, sample_of](const std::map<std::string, double>& parameters, const MeasuredTest& test,
                          const std::vector<std::string>& overrides) {
    json config = to_json(test_run_config(run, sample_of(test), parameters, test, overrides));
    if (config.contains("engine")) config["engine"].erase("threads");
    return config.dump();
  };
}

TestSimulator stored_simulator(TestSimulator simulate, RunIdentity identity, fs::path dir,
                               const volatile std::sig_atomic_t* stop_requested) {
  return [simulate, identity, dir, stop_requested](const std::map<std::string, double>& parameters,
                                                   const MeasuredTest& test,
                                                   const std::vector<std::string>& overrides) {
    const std::string id = identity(parameters, test, overrides);
    const fs::path path = dir / (fnv1a_hex(id) + ".json");
    if (const auto kept = kept_outcome(path, id)) {
      if (kept->value("status", "") == "failed") throw_kept_failure(*kept, path);
      return simulated_test_from_json(kept->at("outcome"), path.string());
    }
    const std::string rerun =
        "rerun the same command to continue (finished DEM runs are kept in " + dir.string() + ")";
    if (stop_requested && *stop_requested) throw Interrupted("interrupted: " + rerun);
    json record = {{"identity", id}, {"demcal_version", demcal_version()}};
    SimulatedTest s;
    std::exception_ptr failure;  // a failed run fails the same way again: kept, then rethrown
    try {
      s = simulate(parameters, test, overrides);
      record["status"] = "ok";
      record["outcome"] = to_json(s);
    } catch (const Interrupted& e) {
      throw Interrupted(std::string(e.what()) + "; " + rerun);  // not an outcome: to be run again
    } catch (const std::bad_alloc&) {
      throw;
    } catch (const std::exception& e) {
      record["status"] = "failed";
      record["reason"] = e.what();
      if (const auto* stopped = dynamic_cast<const ShearStopped*>(&e))
        record["curve_so_far"] = curve_json(stopped->curve);
      failure = std::current_exception();
    }
    fs::create_directories(dir);
    viz::write_file_atomically(path.string(), record.dump() + "\n");
    if (failure) std::rethrow_exception(failure);
    return s;
  };
}

}  // namespace workflows
