#include "workflows/calibration/mpi_team.hpp"

#include <cstdlib>
#include <string>

#ifdef DEMCAL_WITH_MPI
#include <mpi.h>

#include <list>
#include <stdexcept>
#endif

namespace workflows {

#ifdef DEMCAL_WITH_MPI
namespace {

constexpr int kPointTag = 51;

bool started_by_mpi_launcher() {
  for (const char* variable : {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"})
    if (std::getenv(variable)) return true;
  return false;
}

void check(int code, const char* what) {
  if (code != MPI_SUCCESS) throw std::runtime_error(std::string("MPI: ") + what + " failed");
}

class MpiTeam final : public SweepTeam {
 public:
  MpiTeam(int rank, int size) : rank_(rank), size_(size) {}
  // Messages still in flight must reach rank 0 before MPI_Finalize.
  ~MpiTeam() override {
    for (Outgoing& o : outgoing_) MPI_Wait(&o.request, MPI_STATUS_IGNORE);
  }

  int rank() const override { return rank_; }
  int size() const override { return size_; }

  std::string broadcast_from_root(const std::string& text) override {
    unsigned long long length = text.size();
    check(MPI_Bcast(&length, 1, MPI_UNSIGNED_LONG_LONG, 0, MPI_COMM_WORLD), "MPI_Bcast");
    std::string out = rank_ == 0 ? text : std::string(length, '\0');
    check(MPI_Bcast(out.data(), static_cast<int>(length), MPI_CHAR, 0, MPI_COMM_WORLD),
          "MPI_Bcast");
    return out;
  }

  // Non-blocking, so this rank goes on computing while rank 0 is busy with its own point.
  void send_to_root(const std::string& text) override {
    outgoing_.remove_if([](Outgoing& o) {
      int done = 0;
      MPI_Test(&o.request, &done, MPI_STATUS_IGNORE);
      return done != 0;
    });
    Outgoing& o = outgoing_.emplace_back();
    o.text = text;
    check(MPI_Isend(o.text.data(), static_cast<int>(o.text.size()), MPI_CHAR, 0, kPointTag,
                    MPI_COMM_WORLD, &o.request),
          "MPI_Isend");
  }

  [[noreturn]] void abort_all(int exit_code) override {
    MPI_Abort(MPI_COMM_WORLD, exit_code);
    std::abort();  // MPI_Abort does not return; this tells the compiler so
  }

  std::optional<std::string> receive_at_root(bool wait) override {
    MPI_Status status;
    if (wait) {
      check(MPI_Probe(MPI_ANY_SOURCE, kPointTag, MPI_COMM_WORLD, &status), "MPI_Probe");
    } else {
      int arrived = 0;
      check(MPI_Iprobe(MPI_ANY_SOURCE, kPointTag, MPI_COMM_WORLD, &arrived, &status),
            "MPI_Iprobe");
      if (!arrived) return std::nullopt;
    }
    int length = 0;
    MPI_Get_count(&status, MPI_CHAR, &length);
    std::string text(static_cast<std::size_t>(length), '\0');
    check(MPI_Recv(text.data(), length, MPI_CHAR, status.MPI_SOURCE, kPointTag, MPI_COMM_WORLD,
                   MPI_STATUS_IGNORE),
          "MPI_Recv");
    return text;
  }

 private:
  struct Outgoing {
    std::string text;  // the buffer MPI reads until the request completes
    MPI_Request request = MPI_REQUEST_NULL;
  };
  int rank_, size_;
  std::list<Outgoing> outgoing_;  // a list: buffers must not move while in flight
};

}  // namespace

MpiSession::MpiSession(int& argc, char**& argv) {
  if (!started_by_mpi_launcher()) return;
  int provided = 0;  // MPI is called from the main thread only, outside the OpenMP regions
  initialised_ = MPI_Init_thread(&argc, &argv, MPI_THREAD_FUNNELED, &provided) == MPI_SUCCESS;
}

MpiSession::~MpiSession() {
  if (initialised_) MPI_Finalize();
}

std::unique_ptr<SweepTeam> world_sweep_team() {
  int initialised = 0;
  MPI_Initialized(&initialised);
  if (!initialised) return nullptr;
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  if (size < 2) return nullptr;
  return std::make_unique<MpiTeam>(rank, size);
}

#else  // built without MPI: one process

MpiSession::MpiSession(int&, char**&) {}
MpiSession::~MpiSession() = default;
std::unique_ptr<SweepTeam> world_sweep_team() { return nullptr; }

#endif

}  // namespace workflows
