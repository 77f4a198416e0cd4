// vlat/train/mpi_comm.hpp -- train/comm.hpp's communicator over MPI (the C API; MPI >= 3.0,
// tested with Open MPI 4.1). Optional: include it only in programs that link MPI. CMake:
// set(MPI_CXX_SKIP_MPICXX ON), find_package(MPI 3.0 COMPONENTS CXX), link MPI::MPI_CXX. The
// header defines OMPI_SKIP_MPICXX and MPICH_SKIP_MPICXX unless set, so mpi.h does not pull in
// the C++ bindings (removed in MPI-3). Not part of
// <vlat/vlat.hpp>; without <mpi.h> on the include path this header compiles to nothing.
//
//   vlat::train::mpi_session mpi(argc, argv);   // MPI_Init (unless already initialised) ... MPI_Finalize
//   vlat::train::mpi_comm comm;                 // MPI_COMM_WORLD
//   vlat::train::trainer<Model> tr(model, cfg, comm);
//
// allreduce_mean is MPI_Allreduce(MPI_SUM) in place, then a division by size(): one call per
// step for the whole gradient (the trainer packs it into one buffer). MPI does not fix the order
// of the sum, so results can differ from a single-process run in the last bits; Open MPI gives
// every rank the same result, which keeps the replicas identical. Counts above INT_MAX go in
// several calls. Every MPI error becomes a vlat::error naming the call.
#pragma once

#if __has_include(<mpi.h>)

#include <algorithm>
#include <climits>
#include <cstddef>
#include <span>
#include <string>

// The C API only: keep mpi.h from pulling in the C++ bindings (removed in MPI-3).
#ifndef OMPI_SKIP_MPICXX
#define OMPI_SKIP_MPICXX 1
#endif
#ifndef MPICH_SKIP_MPICXX
#define MPICH_SKIP_MPICXX 1
#endif
#include <mpi.h>

#include "vlat/core/assert.hpp"
#include "vlat/train/comm.hpp"

namespace vlat::train {

namespace detail {
inline void mpi_check(int rc, const char* call) {
    if (rc == MPI_SUCCESS) return;
    char msg[MPI_MAX_ERROR_STRING];
    int len = 0;
    if (MPI_Error_string(rc, msg, &len) != MPI_SUCCESS) len = 0;
    VLAT_CHECK(false, call << " failed: " << std::string(msg, static_cast<std::size_t>(len)));
}
}  // namespace detail

// Initialises MPI for the lifetime of the object (unless the program already did) and
// finalises it at the end when it was the one that initialised it.
class mpi_session {
public:
    mpi_session(int& argc, char**& argv) {
        int done = 0;
        detail::mpi_check(MPI_Initialized(&done), "MPI_Initialized");
        if (!done) {
            detail::mpi_check(MPI_Init(&argc, &argv), "MPI_Init");
            owner_ = true;
        }
    }
    mpi_session(const mpi_session&) = delete;
    mpi_session& operator=(const mpi_session&) = delete;
    ~mpi_session() {
        int finalized = 0;
        if (owner_ && MPI_Finalized(&finalized) == MPI_SUCCESS && !finalized) MPI_Finalize();
    }

private:
    bool owner_ = false;
};

class mpi_comm final : public communicator {
public:
    // comm: an intra-communicator, MPI_COMM_WORLD by default (not duplicated, not freed).
    explicit mpi_comm(MPI_Comm comm = MPI_COMM_WORLD) : comm_(comm) {
        int init = 0;
        detail::mpi_check(MPI_Initialized(&init), "MPI_Initialized");
        VLAT_CHECK(init, "mpi_comm: MPI is not initialised (create an mpi_session first)");
        detail::mpi_check(MPI_Comm_rank(comm_, &rank_), "MPI_Comm_rank");
        detail::mpi_check(MPI_Comm_size(comm_, &size_), "MPI_Comm_size");
    }

    int rank() const noexcept override { return rank_; }
    int size() const noexcept override { return size_; }

    void allreduce_mean(std::span<float> x) override {
        for (std::size_t at = 0; at < x.size(); at += max_count) {
            const int n = static_cast<int>(std::min(max_count, x.size() - at));
            detail::mpi_check(MPI_Allreduce(MPI_IN_PLACE, x.data() + at, n, MPI_FLOAT, MPI_SUM, comm_), "MPI_Allreduce");
        }
        if (size_ > 1)
            for (float& v : x) v /= static_cast<float>(size_);
    }

    void broadcast(std::span<std::byte> bytes, int root) override {
        VLAT_CHECK(root >= 0 && root < size_, "mpi_comm::broadcast: root " << root << " outside [0, " << size_ << ")");
        for (std::size_t at = 0; at < bytes.size(); at += max_count) {
            const int n = static_cast<int>(std::min(max_count, bytes.size() - at));
            detail::mpi_check(MPI_Bcast(bytes.data() + at, n, MPI_BYTE, root, comm_), "MPI_Bcast");
        }
    }

    void barrier() override { detail::mpi_check(MPI_Barrier(comm_), "MPI_Barrier"); }

    MPI_Comm native() const noexcept { return comm_; }

private:
    static constexpr std::size_t max_count = static_cast<std::size_t>(INT_MAX);
    MPI_Comm comm_;
    int rank_ = 0, size_ = 1;
};

}  // namespace vlat::train

#endif  // __has_include(<mpi.h>)
