// The communicator of data-parallel training (train/comm.hpp) and the trainer's use of it,
// without MPI: thread_comm runs P ranks as P threads of this process (a fixed-order sum, so the
// replicas are identical by construction). tests/train/mpi_trainer_main.cpp checks the same over
// Open MPI when it is installed.
#include <catch2/catch.hpp>

#include <barrier>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <string>
#include <thread>
#include <vector>

#include <unistd.h>

#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/train/comm.hpp"
#include "vlat/train/trainer.hpp"

namespace {

struct thread_group {
    explicit thread_group(int n) : size(n), sync(n), slots(std::size_t(n)) {}
    int size;
    std::barrier<> sync;
    std::vector<std::vector<float>> slots;
    std::vector<std::byte> bytes;
};

class thread_comm final : public vlat::train::communicator {
public:
    thread_comm(thread_group& g, int rank) : g_(g), rank_(rank) {}
    int rank() const noexcept override { return rank_; }
    int size() const noexcept override { return g_.size; }
    void allreduce_mean(std::span<float> x) override {
        g_.slots[std::size_t(rank_)].assign(x.begin(), x.end());
        g_.sync.arrive_and_wait();
        for (std::size_t i = 0; i < x.size(); ++i) {
            float s = 0;
            for (const auto& slot : g_.slots) s += slot[i];
            x[i] = s / float(g_.size);
        }
        g_.sync.arrive_and_wait();
    }
    void broadcast(std::span<std::byte> b, int root) override {
        if (rank_ == root) g_.bytes.assign(b.begin(), b.end());
        g_.sync.arrive_and_wait();
        if (rank_ != root) std::copy(g_.bytes.begin(), g_.bytes.end(), b.begin());
        g_.sync.arrive_and_wait();
    }
    void barrier() override { g_.sync.arrive_and_wait(); }

private:
    thread_group& g_;
    int rank_;
};

// y = w x + b on 3 inputs; the minibatch is 8 rows of a fixed set of 32.
struct affine {
    vlat::param<float, 1, 3> weight;
    vlat::param<float, 1> bias;
    template <class F>
    void visit_params(F&& f) {
        f("weight", weight);
        f("bias", bias);
    }
};
constexpr std::size_t global_batch = 8;

affine make_affine(std::uint64_t seed) {
    affine m;
    vlat::rng r(seed);
    for (std::size_t k = 0; k < 3; ++k) m.weight.value[k] = r.uniform(-1.f, 1.f);
    m.bias.value[0] = r.uniform(-1.f, 1.f);
    return m;
}

float mse_rows(affine& m, vlat::rng& r, vlat::train::shard_range rows) {
    static const auto data = [] {
        std::vector<float> d;
        vlat::rng g(3);
        for (int i = 0; i < 32 * 4; ++i) d.push_back(g.uniform(-1.f, 1.f));
        return d;
    }();
    std::size_t idx[global_batch];
    for (auto& i : idx) i = r.below(32);
    double loss = 0;
    const float scale = 1.f / float(rows.size());
    for (std::size_t b = rows.begin; b < rows.end; ++b) {
        const float* x = &data[idx[b] * 4];
        const float target = 0.5f * x[0] - 2.f * x[1] + x[2] * x[2];
        float y = m.bias.value[0];
        for (std::size_t k = 0; k < 3; ++k) y += m.weight.value[k] * x[k];
        const float err = y - target;
        loss += double(err) * err * scale;
        for (std::size_t k = 0; k < 3; ++k) m.weight.grad[k] += 2.f * err * scale * x[k];
        m.bias.grad[0] += 2.f * err * scale;
    }
    return float(loss);
}

std::vector<float> weights(affine& m) {
    return {m.weight.value[0], m.weight.value[1], m.weight.value[2], m.bias.value[0]};
}

vlat::train::trainer_config config(const std::string& out_dir) {
    vlat::train::trainer_config c;
    c.steps = 30;
    c.lr = 5e-2;
    c.warmup_steps = 3;
    c.clip_norm = 1.0;
    c.ema_decay = 0.8;
    c.checkpoint_every = 10;
    c.progress = false;
    c.seed = 9;
    c.out_dir = out_dir;
    return c;
}

}  // namespace

TEST_CASE("comm: local_comm is a no-op rank 0 of 1 and batch_shard splits minibatches evenly", "[train][comm]") {
    vlat::train::local_comm c;
    CHECK(c.rank() == 0);
    CHECK(c.size() == 1);
    CHECK(c.is_root());
    CHECK_FALSE(c.distributed());
    std::vector<float> x{1.5f, -2.f};
    c.allreduce_mean(x);
    CHECK(x == std::vector<float>{1.5f, -2.f});
    c.broadcast_values(std::span(x), 0);
    CHECK(x == std::vector<float>{1.5f, -2.f});
    CHECK_THROWS_WITH(c.broadcast_values(std::span(x), 1), Catch::Contains("root 1 outside [0, 1)"));
    const auto all = vlat::train::batch_shard(8, c);
    CHECK((all.begin == 0 && all.end == 8));

    thread_group g(2);
    thread_comm r1(g, 1);
    const auto second = vlat::train::batch_shard(8, r1);
    CHECK((second.begin == 4 && second.end == 8));
    CHECK_THROWS_WITH(vlat::train::batch_shard(7, r1), Catch::Contains("minibatch of 7 rows does not split evenly over 2 ranks"));
}

TEST_CASE("trainer: two data-parallel ranks equal one process on the combined minibatch", "[train][comm]") {
    const std::string base = "/tmp/vlat_train_comm_" + std::to_string(::getpid());
    thread_group g(2);
    std::vector<std::vector<float>> final_w(2), init_w(2);
    std::vector<std::string> errors(2);
    auto rank_main = [&](int rank) {
        try {
            thread_comm comm(g, rank);
            affine m = make_affine(20 + std::uint64_t(rank));  // rank 0's weights must win
            init_w[std::size_t(rank)] = weights(m);
            vlat::train::trainer<affine> tr(m, config(base + "/rank" + std::to_string(rank)), comm);
            tr.run([&](affine& mm, std::uint64_t, vlat::rng& r) { return mse_rows(mm, r, vlat::train::batch_shard(global_batch, comm)); });
            final_w[std::size_t(rank)] = weights(m);
        } catch (const std::exception& e) {
            errors[std::size_t(rank)] = e.what();
        }
    };
    std::thread t1(rank_main, 1);
    rank_main(0);
    t1.join();
    INFO(errors[0] << " | " << errors[1]);
    REQUIRE(errors[0].empty());
    REQUIRE(errors[1].empty());
    CHECK(init_w[0] != init_w[1]);
    CHECK(final_w[0] == final_w[1]);  // bitwise: the replicas take the same steps

    affine single = make_affine(20);
    vlat::train::trainer<affine> tr(single, config(base + "/single"));
    tr.run([&](affine& mm, std::uint64_t, vlat::rng& r) { return mse_rows(mm, r, {0, global_batch}); });
    const auto ref = weights(single);
    for (std::size_t k = 0; k < ref.size(); ++k) CHECK(final_w[0][k] == Approx(ref[k]).margin(1e-6));

    // Only rank 0 wrote files.
    CHECK(std::filesystem::exists(base + "/rank0/checkpoint.safetensors"));
    CHECK(std::filesystem::exists(base + "/rank0/loss.csv"));
    CHECK_FALSE(std::filesystem::exists(base + "/rank1"));
    std::filesystem::remove_all(base);
}

TEST_CASE("trainer: a non-finite gradient on one rank stops every rank at the same step", "[train][comm]") {
    thread_group g(2);
    std::vector<std::string> errors(2);
    auto rank_main = [&](int rank) {
        try {
            thread_comm comm(g, rank);
            affine m = make_affine(4);
            vlat::train::trainer<affine> tr(m, config(""), comm);
            tr.run([&](affine& mm, std::uint64_t s, vlat::rng& r) {
                const float loss = mse_rows(mm, r, vlat::train::batch_shard(global_batch, comm));
                if (s == 6 && rank == 1) mm.weight.grad[2] = std::numeric_limits<float>::quiet_NaN();
                return loss;
            });
        } catch (const vlat::error& e) {
            errors[std::size_t(rank)] = e.what();
        }
    };
    std::thread t1(rank_main, 1);
    rank_main(0);
    t1.join();
    for (const auto& msg : errors) {
        INFO(msg);
        CHECK(msg.find("step 6: non-finite gradient in 'weight' (element 2") != std::string::npos);
    }
}
