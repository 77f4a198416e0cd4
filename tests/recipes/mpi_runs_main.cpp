// run_jobs_resumable over the ranks of an MPI job (recipes/runs.hpp), run by ctest as
//   mpiexec -n 2 --oversubscribe vlat_mpi_runs DIR
// Each rank keeps its run store in its own directory DIR/rank<r> (as on machines without a shared
// disk). Checks, on every rank:
//   1. a fresh call computes each of the 7 runs exactly once over the ranks (counts summed with
//      allreduce), every rank returns all 7 results, and rank 0's store ends up complete while
//      rank 1's holds only the runs it computed;
//   2. the same call again computes nothing: rank 0 reads its store, the others receive the runs;
//   3. after three of rank 0's files are removed, only those three are computed, once each;
//   4. a run that throws on rank 1 makes the call throw on every rank, naming rank 1 and the error.
// Exit code 0 when every rank passes.
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/recipes/runs.hpp"
#include "vlat/train/mpi_comm.hpp"

namespace {

using vlat::io::json::value;
constexpr std::size_t n_runs = 7;

int failures = 0;
void check(bool ok, int rank, const std::string& what) {
    if (ok) return;
    ++failures;
    std::fprintf(stderr, "rank %d: FAILED: %s\n", rank, what.c_str());
}

value expected(std::size_t i) {
    value v = value::make_object();
    v.set("index", value::make_number(std::uint64_t(i)));
    v.set("square", value::make_number(double(i * i) / 4));
    return v;
}

// Runs the 7 runs; returns how often each index was computed, summed over the ranks.
std::vector<float> call(vlat::train::communicator& comm, const vlat::recipes::run_store& store, std::vector<value>& out,
                        int throw_on_rank = -1) {
    std::vector<float> computed(n_runs, 0.f);
    vlat::recipes::resume_options opt;
    opt.label = "mpi_runs";
    opt.comm = &comm;
    out = vlat::recipes::run_jobs_resumable(
        n_runs, 2, [](std::size_t i) { return "run" + std::to_string(i); }, store,
        [&](std::size_t i) {
            if (comm.rank() == throw_on_rank) throw std::runtime_error("run " + std::to_string(i) + " failed on purpose");
            computed[i] += 1.f;  // distinct i per thread: no race
            return expected(i);
        },
        opt);
    comm.allreduce_mean(computed);
    for (auto& c : computed) c *= float(comm.size());
    return computed;
}

bool all_equal(const std::vector<float>& counts, float v) {
    for (float c : counts)
        if (c != v) return false;
    return true;
}

}  // namespace

int main(int argc, char** argv) {
    vlat::train::mpi_session mpi(argc, argv);
    vlat::train::mpi_comm comm;
    const int rank = comm.rank();
    if (argc != 2) {
        std::fprintf(stderr, "usage: vlat_mpi_runs DIR\n");
        return 2;
    }
    vlat::kernels::set_default_threads(1);  // run_jobs with 2 jobs
    const std::string dir = std::string(argv[1]) + "/rank" + std::to_string(rank);
    std::filesystem::remove_all(dir);
    comm.barrier();
    const vlat::recipes::run_store store(dir, value::make_object());
    auto results_ok = [&](const std::vector<value>& got) {
        if (got.size() != n_runs) return false;
        for (std::size_t i = 0; i < n_runs; ++i)
            if (!vlat::recipes::json_equal(got[i], expected(i))) return false;
        return true;
    };
    auto stored = [&](std::size_t i) { return std::filesystem::exists(store.path_of("run" + std::to_string(i))); };
    try {
        std::vector<value> got;
        auto counts = call(comm, store, got);
        check(all_equal(counts, 1.f), rank, "fresh call: every run computed exactly once over the ranks");
        check(results_ok(got), rank, "fresh call: all 7 results on every rank");
        for (std::size_t i = 0; i < n_runs; ++i) {
            const bool ours = i % std::size_t(comm.size()) == std::size_t(rank);  // missing run j goes to rank j mod P
            if (rank == 0) check(stored(i), rank, "rank 0's store holds run " + std::to_string(i));
            else check(stored(i) == ours, rank, "rank 1's store holds exactly its own runs (run " + std::to_string(i) + ")");
        }

        counts = call(comm, store, got);
        check(all_equal(counts, 0.f), rank, "second call: nothing computed");
        check(results_ok(got), rank, "second call: all 7 results on every rank");

        if (rank == 0)
            for (std::size_t i : {1, 4, 5}) std::filesystem::remove(store.path_of("run" + std::to_string(i)));
        comm.barrier();
        counts = call(comm, store, got);
        for (std::size_t i = 0; i < n_runs; ++i)
            check(counts[i] == ((i == 1 || i == 4 || i == 5) ? 1.f : 0.f), rank,
                  "partial resume: run " + std::to_string(i) + " computed " + std::to_string(counts[i]) + " times");
        check(results_ok(got), rank, "partial resume: all 7 results on every rank");

        if (rank == 0)
            for (std::size_t i : {0, 2}) std::filesystem::remove(store.path_of("run" + std::to_string(i)));
        comm.barrier();
        std::string message;
        try {
            (void)call(comm, store, got, 1);
        } catch (const std::exception& e) {
            message = e.what();
        }
        check(message.find("rank 1") != std::string::npos && message.find("failed on purpose") != std::string::npos, rank,
              "a failing run on rank 1 throws on every rank naming it, got '" + message + "'");
    } catch (const std::exception& e) {
        check(false, rank, std::string("unexpected error: ") + e.what());
    }
    if (failures == 0) std::printf("rank %d/%d: all checks passed\n", rank, comm.size());
    return failures == 0 ? 0 : 1;
}
