// vlat/train/comm.hpp -- the communicator of data-parallel training: the few collectives the
// trainer needs, behind a small interface, and the single-process default.
//
//   rank(), size()            this process's index in [0, size) and the number of processes
//   allreduce_mean(x)         in place: every rank ends with the element-wise mean over the ranks
//                             (the same values on every rank)
//   broadcast(bytes, root)    in place: every rank ends with root's bytes
//   barrier()                 returns once every rank has entered it
//
// local_comm is the default: one process, rank 0 of 1, every call a no-op, so a trainer built
// without a communicator computes exactly what it computed before communicators existed.
// mpi_comm (train/mpi_comm.hpp, needs MPI) runs the same trainer on several processes.
//
// batch_shard(global, comm) is the rank's part of a minibatch of `global` rows: rows
// [rank * global / size, (rank + 1) * global / size). With equal shards (global divisible by
// size) the mean over ranks of the shard means is the mean over the whole minibatch, so data-
// parallel training equals single-process training on the combined batch up to float rounding.
#pragma once

#include <cstddef>
#include <span>

#include "vlat/core/assert.hpp"

namespace vlat::train {

class communicator {
public:
    virtual ~communicator() = default;
    virtual int rank() const noexcept = 0;
    virtual int size() const noexcept = 0;
    virtual void allreduce_mean(std::span<float> x) = 0;
    virtual void broadcast(std::span<std::byte> bytes, int root) = 0;
    virtual void barrier() = 0;

    bool is_root() const noexcept { return rank() == 0; }
    bool distributed() const noexcept { return size() > 1; }
    template <class T>
    void broadcast_values(std::span<T> x, int root) {
        broadcast(std::as_writable_bytes(x), root);
    }

protected:
    communicator() = default;
    communicator(const communicator&) = default;
    communicator& operator=(const communicator&) = default;
};

// One process: rank 0 of 1; the collectives leave their arguments as they are.
class local_comm final : public communicator {
public:
    int rank() const noexcept override { return 0; }
    int size() const noexcept override { return 1; }
    void allreduce_mean(std::span<float>) override {}
    void broadcast(std::span<std::byte>, int root) override {
        VLAT_CHECK(root == 0, "local_comm::broadcast: root " << root << " outside [0, 1)");
    }
    void barrier() override {}
};

// The process-wide local_comm the trainer uses when given none (stateless).
inline local_comm& default_comm() noexcept {
    static local_comm c;
    return c;
}

struct shard_range {
    std::size_t begin = 0, end = 0;
    std::size_t size() const noexcept { return end - begin; }
};

// Rows [begin, end) of a minibatch of `global` rows that this rank computes.
inline shard_range batch_shard(std::size_t global, const communicator& comm) {
    const auto p = static_cast<std::size_t>(comm.size()), r = static_cast<std::size_t>(comm.rank());
    VLAT_CHECK(global % p == 0, "batch_shard: minibatch of " << global << " rows does not split evenly over " << p
                                                             << " ranks (the gradient mean needs equal shards)");
    return {r * global / p, (r + 1) * global / p};
}

}  // namespace vlat::train
