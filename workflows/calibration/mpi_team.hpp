#pragma once
// MPI for `mpirun -np K demcal sweep ...`: the ranks share the points of one sweep (see
// SweepTeam in workflows/calibration/sweep.hpp). Optional: without MPI at build time (DEMCAL_WITH_MPI unset)
// or when not started by an MPI launcher, demcal is one process and these do nothing.
#include <memory>

#include "workflows/calibration/sweep.hpp"

namespace workflows {

// MPI_Init / MPI_Finalize around main, only when an MPI launcher started this process: a
// singleton MPI_Init would start an MPI runtime for every plain `demcal` call.
class MpiSession {
 public:
  MpiSession(int& argc, char**& argv);
  ~MpiSession();
  MpiSession(const MpiSession&) = delete;
  MpiSession& operator=(const MpiSession&) = delete;

 private:
  bool initialised_ = false;
};

// The ranks of MPI_COMM_WORLD as a sweep team; nullptr for a single process.
std::unique_ptr<SweepTeam> world_sweep_team();

}  // namespace workflows
