#pragma once
// One model's DEM runs of the measured tests, judged against them: each test's curve errors and
// macro errors (relative or in the unit of the lab's repeatability), their JSON as loop.json
// lists them, the trends with confinement (residual.hpp) per model, and the predict error.
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/io/measured_data.hpp"
#include "workflows/lab/macro_properties.hpp"
#include "workflows/loop/loop.hpp"

namespace workflows {

// The errors of one simulated test against its measured curve.
struct TestEvaluation {
  const MeasuredTest* test = nullptr;
  SimulatedTest simulated;  // of a failed run, only the curve up to a stop in its shear (if any)
  CurveErrors errors;
  MacroProperties measured;                   // of the measured curve
  std::map<std::string, double> macro_error;  // relative (E, q) or absolute (deg, nu)
  std::map<std::string, double> macro_error_sd;  // (simulated - measured) / repeatability sd
  std::string failure;                        // why the DEM run failed; empty when it ran
  bool ok() const { return failure.empty(); }
};

// A model's evaluations, named as loop.json names them.
struct NamedModel {
  std::string name;
  const std::vector<TestEvaluation>* evaluations;
};

// What the trends are computed from: the base models and `after` (over the tests every one
// resolved), each confirmed effect at its joint estimate (null where it did not resolve one of
// those tests), the lab's repeatability and one DEM run's scatter between seeds in its sds.
struct TrendInputs {
  std::vector<NamedModel> models, effects;
  const Repeatability& repeatability;
  const std::map<std::string, double>& seed_sd_units;
};

// The mean NRMSE of q of each model (before, base_refit, after) over the same predict tests for
// all, so a failed run cannot make one look better; NaN when there are none. A test counts when
// every model ran it, or when the shears that stopped (ShearStopped: the linear law's overlap
// under a load too high for its stiffness) got past the measured peak: then every model is
// compared up to the strain where the first stopped. Past its peak a test has shown its
// stiffness and strength; a model that cannot carry the load further is said so in `partial`.
struct PredictError {
  std::vector<double> mean;          // per model, in the order given
  int tests = 0;                     // predict tests judged
  std::vector<std::string> partial;  // per test judged on part of its range: up to where, and why
};

// The macro properties of a measured curve, at its test's confinement.
MacroProperties measured_macro(const MeasuredTest& t);

// The lab's repeatability as the manifest names it.
nlohmann::json to_json(const Repeatability& r);

// A test whose DEM run failed: recorded with its reason (and a stopped shear's curve so far), its
// errors not a number, and the measured curve's properties as for a run that ran (they do not
// depend on the run), so the test keeps its targets where a model that can run it is credited. A
// measured curve they cannot be extracted from leaves every one unresolved, naming why.
TestEvaluation failed_test(const MeasuredTest& t, const std::string& why, dem::Curve so_far = {});

// The curve cut at max_strain: a measured one to the strain the DEM reaches, so both cover the
// same range.
dem::Curve curve_up_to(const dem::Curve& c, double max_strain);

// The simulated test against its measured curve (up to max_strain) and macro properties.
TestEvaluation evaluate_test(const MeasuredTest& t, const SimulatedTest& s, double max_strain,
                             const Repeatability& repeatability);

// loop.json's per-test list of one model; `refit` for base_refit and after (fitted on the
// calibrate and diagnose tests together).
nlohmann::json evaluations_json(const std::vector<TestEvaluation>& evs, bool refit);

// Each trend feature (residual.hpp), measured with its se from the repeatability, per model,
// and the se of a simulated trend from the seeds' scatter of one run per test.
nlohmann::json trends_json(const TrendInputs& in);

PredictError predict_error(const std::vector<NamedModel>& models);

}  // namespace workflows
