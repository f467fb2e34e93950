#pragma once
// A designed sweep: one evaluation (a triaxial DEM run in production, any function in tests) per
// point of a design over the local parameters, kept in a resumable store.
//
// Store layout (DIR):
//   sweep_design.json       the design's identity (space, design, points, run config) and its
//                           hash, written before the first point; a rerun with another identity
//                           is refused (or, for derived stores, superseded) instead of mixed
//   points/point_NNNNNN.h5  one small HDF5 file per finished point (ok or failed), written to
//                           a temporary name and renamed: a crash mid-point leaves at most a
//                           stray .tmp, never a half point, so every committed point survives
//   sweep.h5                rebuilt from points/ at the end of every run (also an interrupted
//                           one): the file `demcal fit` reads
// A point file and its /points/NNNNNN group in sweep.h5 share one layout:
//   attrs  status ("ok" | "failed" | "missing"), reason, index, seed, wall_s, confinement_kPa,
//          steps, design_hash
//   unit, physical           datasets, one value per dimension (parameter_names order)
//   outputs                  group whose attributes are the properties (E_MPa, nu, ...)
//   curve/{axial_strain, volumetric_strain, q_kPa, sigma1_kPa, sigma3_kPa}
// sweep.h5's root carries kind = "demcal sweep", format_version, design_hash, design_json,
// parameter_names, n_points, n_ok, n_failed, n_missing and the provenance of write_provenance.
#include <csignal>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "dem/curve.hpp"
#include "surrogate/design.hpp"
#include "surrogate/parameter_space.hpp"
#include "workflows/io/config.hpp"
#include "workflows/lab/triaxial.hpp"

namespace workflows {

// The local parameters of the moment law, named as in [material].
inline const std::vector<std::string> kLocalParameters = {"kn_Pa", "alpha", "mu_deg", "beta_r",
                                                          "eta_r"};
// The properties a DEM point reports (MacroProperties plus the porosity before shear).
inline const std::vector<std::string> kPointProperties = {
    "E_MPa",          "E0_MPa",    "nu", "phi_peak_deg", "psi_deg", "q_peak_kPa",
    "q_residual_kPa", "porosity", "axial_strain_at_peak", "volumetric_strain_at_peak"};
// Unit of a property from its name ("MPa", "kPa", "deg", "1"); "" when unknown.
std::string property_unit(std::string_view property);

inline constexpr int kSweepFormatVersion = 1;
// The most points one store holds: beyond this a design is a mistake (or needs MPI and a
// database), and every rebuild of sweep.h5 would take minutes.
inline constexpr std::size_t kMaxSweepPoints = 10000;

enum class DesignKind { kLatinHypercube, kSobol, kOneAtATime };
std::string_view to_string(DesignKind kind);
DesignKind parse_design_kind(std::string_view text);  // "lhs" | "sobol" | "oat"; else throws

struct DesignSpec {
  DesignKind kind = DesignKind::kLatinHypercube;
  std::size_t points = 20;  // lhs, sobol
  std::uint64_t seed = 1;   // lhs
  int levels = 5;           // oat: levels per free parameter around the base
};

// One point to evaluate.
struct SweepPoint {
  std::size_t index = 0;
  std::vector<std::string> names;  // the dimensions, space order
  std::vector<double> unit;        // in the plan's space, one per dimension
  std::vector<double> physical;    // the run's inputs, one per dimension
  double confinement_kPa = 0;
  // The cloud's seed ([sample] seed) when it is not the run's own: one per replicate of the same
  // parameters (make_point_plan's `seeds`), so replicates sample the scatter between clouds.
  std::optional<std::uint64_t> seed;
  std::uint64_t seed_or(const RunConfig& run) const { return seed.value_or(run.sample.seed); }

  // The physical value of the dimension `name`; throws std::out_of_range when there is none.
  double value(std::string_view name) const;
};

// What an evaluation gives back. An evaluator signals a failed point by throwing a
// std::exception (its what() becomes the recorded reason); anything else escapes the sweep.
struct PointResult {
  std::map<std::string, double> outputs;  // property name -> value
  dem::Curve curve;                            // may be empty
  std::int64_t steps = 0;
};
using PointEvaluator = std::function<PointResult(const SweepPoint&)>;

// Everything that decides what a store holds.
struct SweepPlan {
  surrogate::ParameterSpace space;
  std::vector<SweepPoint> points;
  nlohmann::json identity;  // space, design, points, run config (without paths and threads)
  std::string hash;         // 16 hex digits, FNV-1a 64 of identity.dump()
};

// A design over `space` at `confinement_kPa`; `base` (OAT only) is the base point, physical,
// full length. Throws std::invalid_argument for an invalid space (naming the dimension, e.g.
// low >= high), no free dimension, or more than kMaxSweepPoints points.
SweepPlan make_design_plan(const surrogate::ParameterSpace& space, const DesignSpec& design,
                           const RunConfig& run, const std::vector<double>& base = {});
// Given points (verification and prediction runs): one per (physical, confinement) pair, on
// the cloud of seeds[i] (empty: the run's seed for every point).
SweepPlan make_point_plan(const surrogate::ParameterSpace& space,
                          const std::vector<std::vector<double>>& physical,
                          const std::vector<double>& confinements_kPa, const RunConfig& run,
                          const std::string& label, const std::vector<std::uint64_t>& seeds = {});

// Processes sharing one sweep (the MPI ranks of `mpirun -np K demcal sweep`; workflows/mpi_team
// implements it). Rank 0 alone reads and writes DIR and prepares the sample; rank r evaluates the
// points k of rank 0's to-do list with k % size == r and sends each result to rank 0, which
// commits it: the store is the one a single process would have written.
class SweepTeam {
 public:
  virtual ~SweepTeam() = default;
  virtual int rank() const = 0;
  virtual int size() const = 0;
  // Collective: every rank gets rank 0's `text` (the others' argument is ignored).
  virtual std::string broadcast_from_root(const std::string& text) = 0;
  // From a rank > 0 to rank 0, without waiting for rank 0 to take it.
  virtual void send_to_root(const std::string& text) = 0;
  // On rank 0: the next message sent to it; nullopt when none is there and `wait` is false.
  virtual std::optional<std::string> receive_at_root(bool wait) = 0;
  // Ends every rank with `exit_code` (MPI_Abort): for rank 0 failing mid-sweep, since the other
  // ranks would otherwise wait forever for it to take their results.
  [[noreturn]] virtual void abort_all(int exit_code) = 0;
};

struct SweepOptions {
  bool quiet = false;         // no progress lines
  bool retry_failed = false;  // rerun points recorded as failed (default: keep them)
  // A store of another design: refuse (throw), or move it aside to DIR.superseded-<hash> and
  // start afresh (calibrate's derived stores, whose design follows from the data before them).
  bool supersede_foreign = false;
  // Polled between points; when nonzero the sweep stops after the current point.
  const volatile std::sig_atomic_t* stop_requested = nullptr;
  std::string label = "sweep";  // prefix of the progress lines
  // Called once, after the store checks and before the first evaluation, and only when some
  // point is to be evaluated (e.g. preparing the shared sample). Its exceptions propagate.
  std::function<void()> before_first_evaluation;
  SweepTeam* team = nullptr;  // nullptr: this process alone
  // Points evaluated at once in this process, each with its share of the cores: 1 = one at a
  // time (the default; the evaluator need not be thread-safe); 0 = as many as the cores hold at
  // the run's engine.threads (the DEM commands' default).
  std::size_t side_by_side = 1;
};

struct SweepSummary {
  std::string store_path;  // DIR/sweep.h5
  std::size_t n_points = 0, n_ok = 0, n_failed = 0, n_missing = 0;
  std::size_t n_evaluated = 0;  // by this call (the rest were already in the store)
  double wall_s = 0;            // of this call
  // Of this call and the earlier ones on the same store (sweep.h5 keeps the sum): what the
  // stage cost, however often it was resumed. Stores written before the sum was kept start at 0.
  double wall_s_all_calls = 0;
  bool interrupted = false;
};

// Runs the points missing from DIR (creating it), then rebuilds DIR/sweep.h5. With a team of
// several ranks, every rank calls it; the summary is complete on rank 0 only (the others count
// their own evaluations). `run` goes into every file's provenance. Throws std::runtime_error for a foreign or corrupt store (unless
// superseded) and whatever the evaluator throws that is not a std::exception.
SweepSummary run_sweep(const std::string& dir, const SweepPlan& plan, const RunConfig& run,
                       const PointEvaluator& evaluate, const SweepOptions& options = {});

// A parameter space as JSON ([{"name", "low", "high", "scale", "fixed"}]) and back; the reader
// throws std::runtime_error naming `source`.
nlohmann::json parameter_space_json(const surrogate::ParameterSpace& space);
surrogate::ParameterSpace parameter_space_from_json(const nlohmann::json& dims,
                                                    const std::string& source);

// ---- reading a store -------------------------------------------------------------------------

enum class PointStatus { kOk, kFailed, kMissing };
std::string_view to_string(PointStatus status);

struct StoredPoint {
  std::size_t index = 0;
  PointStatus status = PointStatus::kMissing;
  std::string reason;  // failed points
  std::vector<double> unit, physical;
  double confinement_kPa = 0;
  std::uint64_t seed = 0;
  double wall_s = 0;
  std::int64_t steps = 0;
  std::map<std::string, double> outputs;
  dem::Curve curve;
};

struct SweepStore {
  std::string path;
  std::string hash;
  nlohmann::json identity;
  surrogate::ParameterSpace space;
  nlohmann::json run_config;  // the resolved base run config (provenance)
  std::vector<StoredPoint> points;
  std::size_t count(PointStatus status) const;
};

// Reads DIR/sweep.h5 (or a path to the file itself). Throws std::runtime_error naming the file
// when it is missing, not HDF5, not a demcal sweep, of another format version or incomplete.
SweepStore read_sweep_store(const std::string& dir_or_file, bool with_curves = true);

// ---- the DEM as an evaluator -------------------------------------------------------------------

// Sets the material field called `name` (one of kLocalParameters); throws for any other name.
void set_local_parameter(dem::Material& material, std::string_view name, double value);

// Prepares the sample `run` describes and saves it to `sample_path`, unless a sample prepared
// with the same [sample], [material] and confinement is already there (reused). Throws when a
// different sample sits at that path.
void ensure_shared_sample(const RunConfig& run, const std::string& sample_path, bool quiet);

// Where the sample of cloud `seed` lives: `sample_path` for the run's own seed, else
// "<stem>-seed<S>.h5" beside it.
std::string sample_path_for_seed(const std::string& sample_path, const RunConfig& run,
                                 std::uint64_t seed);
// ensure_shared_sample for the cloud of every seed the plan's points use.
void ensure_samples_of_plan(const RunConfig& run, const std::string& sample_path,
                            const SweepPlan& plan, bool quiet);

// One triaxial run per point on the shared sample of its cloud: `run` with the point's local
// parameters and confinement, [sample] load_from = sample_path_for_seed(...). The sample is re-equilibrated at the point's
// parameters (and confinement) inside run_triaxial. Every point starts from the same fabric, so
// the differences between points come from the parameters alone, not from sample-to-sample
// scatter, and the surrogates see a smooth map.
PointEvaluator dem_evaluator(const RunConfig& run, const std::string& sample_path);

// One triaxial run per point on a sample of its own: `run` with the point's local parameters,
// confinement and cloud seed, prepared with those parameters to the run's porosity, as
// `demcal triaxial` does. A preparation per point costs more than the run itself at 6000
// spheres, but the fabric is the one those parameters make: porosity alone does not fix it
// (workflows/calibration/README.md, samples).
PointEvaluator own_sample_evaluator(const RunConfig& run);

// The properties of a triaxial result, by kPointProperties name.
std::map<std::string, double> point_outputs(const TriaxialResult& result);

}  // namespace workflows
