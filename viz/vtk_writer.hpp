#pragma once
// VTK dumps of a run for ParaView: spheres, contact forces (force chains) and walls, one set of
// XML PolyData files per written step, plus .pvd collections whose time is the axial strain.
//
// Files in the dump folder (all written to a temporary name, then renamed):
//   particles_NNNN.vtp  one vertex per sphere; point data radius, velocity, angular_velocity,
//                       displacement (since set_reference), rotation, coordination, id
//   forces_NNNN.vtp     one line per contact in contact, each with its own two end points;
//                       cell data normal_force, shear_force, rolling_moment, sliding,
//                       rolling_plastic, wall; normal_force and wall also as point data (on both
//                       ends), which ParaView's Tube "Vary Radius" needs
//   walls_NNNN.vtp      the six walls as quads; cell data normal_stress_kPa, normal_force_N,
//                       contacts, wall
//   particles.pvd, forces.pvd, walls.pvd   the series, timestep = axial strain
//   reference.vtp       the displacement reference (id and position), kept for resumed runs
//   *_<name>.vtp        named snapshots outside the series (the observer's "peak")
// Every .vtp carries field data axial_strain, step and time_s.
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "dem/curve.hpp"
#include "dem/simulation.hpp"

namespace viz {

// The contacts of a state with the forces the engine applied at its last step.
//
// The leapfrog step evaluates forces at x, then moves x += dt v (walls: p += dt v_wall), so a
// state after step() holds forces of the configuration x - dt v. The contact set and the forces
// are evaluated there: they are then the forces behind Particles::force and Wall::normal_force_N
// (the sum of normal_force over a wall's contacts is that wall's normal_force_N to round-off),
// and a contact at its Coulomb cap reads as sliding. Before any step the current configuration
// is used. Lines are drawn between the current centres. A wall whose control or velocity was
// changed after the last step (workflows::shear before its first row) is placed back with the
// new velocity: off by the change x dt, a tiny error at that one dump.
//   pairs (overlap u = r_a + r_b - d > 0):  F_n = k_n u, k_n from ContactLaw::pair
//   walls (u = r - gap > 0):                F_n = k_n u, k_n from ContactLaw::wall
//   sliding:         |F_s| >= |F_n| tan(mu) (1 - 1e-9)
//   rolling_plastic: |M|   >= eta_r r |F_n| (1 - 1e-9)
// A contact with no capacity (frictionless wall, walls for rolling) is never flagged.
struct ContactForces {
  // One entry per contact: sphere pairs first (in PairList order), then wall contacts (in
  // WallContactList order).
  std::vector<std::int32_t> a;         // sphere index
  std::vector<std::int32_t> b;         // sphere index, -1 for a wall contact
  std::vector<std::int32_t> wall;      // WallBox index, -1 for a sphere pair
  std::vector<dem::Vec3> end;          // current centre of b, or the contact point on the wall
  std::vector<double> normal_force_N;  // |F_n|
  std::vector<dem::Vec3> shear_force_N;     // history.shear_force (on b / on the wall)
  std::vector<double> rolling_moment_Nm;    // |history.rolling_moment|
  std::vector<std::uint8_t> sliding;        // 0/1
  std::vector<std::uint8_t> rolling_plastic;  // 0/1
  std::vector<std::int32_t> coordination;   // per sphere: sphere-sphere contacts in contact

  std::size_t size() const { return a.size(); }
  std::size_t pair_count() const;  // entries with wall == -1
};

inline constexpr double kCapTolerance = 1e-9;  // relative slack of the sliding/rolling flags

ContactForces contact_forces(const dem::Simulation& sim);

// One step of the series.
struct DumpEntry {
  double axial_strain = 0;
  std::int64_t index = 0;  // NNNN of its file names
};

class VtkDumper {
 public:
  // Writes into `folder` (created if needed). If the folder already holds a series (a resumed
  // run), its entries are read back from the .pvd files (those listed in all three whose files
  // exist) and kept, and so is reference.vtp. Throws std::runtime_error if the folder cannot be
  // created or a .pvd there cannot be parsed.
  explicit VtkDumper(std::string folder);

  // Displacements are measured from these positions (matched by id); also saved to
  // reference.vtp. Without a reference, displacement is zero.
  void set_reference(const dem::Particles& particles);
  bool has_reference() const { return !reference_.empty(); }

  // Writes step files and rewrites the three .pvd files. Entries with a strain >= axial_strain
  // (a resumed run going over old ground) are dropped, and their files removed once the .pvd
  // no longer lists them. Indices are never reused. Returns the index written.
  std::int64_t dump(const dem::Simulation& sim, double axial_strain);
  // Writes particles_<name>.vtp, forces_<name>.vtp, walls_<name>.vtp, outside the series.
  void dump_named(const dem::Simulation& sim, const std::string& name, double axial_strain);

  const std::vector<DumpEntry>& entries() const { return entries_; }
  const std::string& folder() const { return folder_; }
  // Path of a step file: kind is "particles", "forces" or "walls".
  std::string step_path(const std::string& kind, std::int64_t index) const;

 private:
  void write_files(const dem::Simulation& sim, const std::string& suffix, double axial_strain);
  void write_collections() const;
  void read_collections();
  void read_reference();

  std::string folder_;
  std::vector<DumpEntry> entries_;  // increasing strain
  std::int64_t next_index_ = 0;
  std::vector<std::pair<std::int64_t, dem::Vec3>> reference_;  // sorted by id
};

struct ObserverOptions {
  // Dump a series step whenever the axial strain crosses a multiple of this (fraction, > 0);
  // the first call (start of the shear, or of a resumed shear) and the final call always dump.
  double every_strain = 0.01;
  // Also keep a "peak" snapshot: written when q reaches a new maximum at least every_strain/4
  // of strain after the previous peak snapshot (and at the final row if it is the maximum), so
  // it lies within every_strain/4 (plus one row) before the true peak of q.
  bool peak = true;
};

// The ShearObserver of workflows/lab/triaxial.hpp (same signature; viz does not link workflows).
using Observer = std::function<void(const dem::Simulation&, const dem::Curve&, bool)>;

// Dumps the run as ObserverOptions says; the strain and q are the last row of the curve.
Observer observer(std::shared_ptr<VtkDumper> dumper, ObserverOptions options = {});

}  // namespace viz
