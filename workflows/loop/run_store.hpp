#pragma once
// Every DEM run of the loop kept on disk, so that a loop stopped (Ctrl-C, a kill, a crash) and
// started again with the same command runs only what it had not finished.
//
// DIR/<hash>.json holds one run: its identity (the run's config as JSON, without its thread
// count), the demcal version that ran it, and its outcome (the curve, the macro properties and
// the loaded overlap ratio; or the failure's message, with a stopped shear's curve so far: a run
// that failed fails the same way again). A file whose identity is not the run asked for (a hash
// collision, a torn file) is run again and overwritten. As with the sweep stores, the version is
// provenance, not identity: a new version reads the runs an older one kept, so a changed engine
// needs a new DIR. Files are written whole (temporary name, then rename).
#include <csignal>
#include <filesystem>
#include <functional>
#include <string>

#include <nlohmann/json.hpp>

#include "workflows/loop/loop.hpp"

namespace workflows {

// What decides a run's outcome, as text: equal texts give equal runs.
using RunIdentity = std::function<std::string(const std::map<std::string, double>& parameters,
                                              const MeasuredTest& test,
                                              const std::vector<std::string>& overrides)>;

// The identity of a loop run: `run`'s config as dem_test_simulator completes it, without the
// thread count (1 and 2 threads give identical runs).
RunIdentity loop_run_identity(const RunConfig& run, SampleOf sample_of);

// `simulate`, with each outcome kept in `dir` and read back instead of run again. When
// `*stop_requested` is set, a run not yet kept throws Interrupted instead of starting.
TestSimulator stored_simulator(TestSimulator simulate, RunIdentity identity, std::filesystem::path dir,
                               const volatile std::sig_atomic_t* stop_requested);

// One run's outcome as the store keeps it, and back (NaN macro values as null).
nlohmann::json to_json(const SimulatedTest& s);
SimulatedTest simulated_test_from_json(const nlohmann::json& j, const std::string& source);

}  // namespace workflows
