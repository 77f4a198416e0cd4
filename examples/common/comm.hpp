// examples/common/comm.hpp -- the communicator of an example: the ranks of an MPI job when the
// program was started by mpiexec, else one process.
//
//   examples::launch run(argc, argv);   // first thing in main
//   run.comm()                          // train::communicator&: rank(), size(), collectives
//   root_first(comm, f)                 // f() on rank 0, then on the others (e.g. a cache that
//                                       // rank 0 builds and the others then read)
//
// Built with MPI (examples/CMakeLists.txt defines VLAT_EXAMPLES_MPI and links MPI::MPI_CXX when
// CMake finds MPI), a program started by a launcher (Open MPI's mpiexec sets
// OMPI_COMM_WORLD_SIZE; MPICH's Hydra and PMIx launchers set PMI_SIZE or PMIX_RANK) initialises
// MPI and uses MPI_COMM_WORLD; started directly, it never calls into MPI, so the binary behaves
// exactly as one built without it. Started by a launcher but built without MPI, it refuses to run
// (every rank would redo the whole job) and says how to build with MPI.
#pragma once

#include <cstdlib>
#include <memory>
#include <string>

#include "vlat/core/assert.hpp"
#include "vlat/train/comm.hpp"
#if defined(VLAT_EXAMPLES_MPI)
#include "vlat/train/mpi_comm.hpp"
#endif

namespace vlat::examples {

// The launcher's environment variable naming the job's size, or "" when none is set.
inline std::string mpi_launcher_variable() {
    for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"})
        if (const char* e = std::getenv(v); e != nullptr && *e != '\0') return v;
    return {};
}

class launch {
public:
    launch(int& argc, char**& argv) {
        const std::string var = mpi_launcher_variable();
#if defined(VLAT_EXAMPLES_MPI)
        if (!var.empty()) {
            session_ = std::make_unique<train::mpi_session>(argc, argv);
            mpi_ = std::make_unique<train::mpi_comm>();
        }
#else
        (void)argc;
        (void)argv;
        VLAT_CHECK(var.empty(), "started by an MPI launcher (" << var << " is set) but built without MPI: install an MPI "
                                "(Debian: libopenmpi-dev openmpi-bin) and configure the build again, or start the "
                                "program directly");
#endif
    }
    launch(const launch&) = delete;
    launch& operator=(const launch&) = delete;

    train::communicator& comm() noexcept {
#if defined(VLAT_EXAMPLES_MPI)
        if (mpi_) return *mpi_;
#endif
        return train::default_comm();
    }
    bool is_root() noexcept { return comm().is_root(); }

private:
#if defined(VLAT_EXAMPLES_MPI)
    std::unique_ptr<train::mpi_session> session_;  // destroyed after mpi_ (declared first)
    std::unique_ptr<train::mpi_comm> mpi_;
#endif
};

// f() on rank 0 first, then (after a barrier) on every other rank: the result of a cached
// computation (the pretrained mini-VLM) is produced once and read by the rest.
template <class F>
auto root_first(train::communicator& comm, F&& f) {
    if (!comm.distributed()) return f();
    if (comm.is_root()) {
        auto r = f();
        comm.barrier();
        return r;
    }
    comm.barrier();
    return f();
}

}  // namespace vlat::examples
