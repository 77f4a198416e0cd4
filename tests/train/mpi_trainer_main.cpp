// Data-parallel training over MPI (train/mpi_comm.hpp), run by ctest as
//   mpiexec -n 2 --oversubscribe vlat_mpi_trainer
// Checks, on every rank:
//   1. allreduce_mean of (rank + 1) gives (P + 1) / 2 everywhere; broadcast copies rank 0's bytes;
//   2. with different initial weights on each rank, P-rank training of a small MLP (AdamW, warmup
//      + cosine, clipping, EMA) ends with bitwise identical replicas;
//   3. it equals single-process training on the combined minibatch within 1e-6 (the sum order
//      of the allreduce differs from the single process's accumulation order);
//   4. only rank 0 writes: its out_dir has the checkpoint, which holds the final live weights;
//      the other ranks' out_dirs do not exist.
// Exit code 0 when every rank passes.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <unistd.h>

#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/train/comm.hpp"
#include "vlat/train/mpi_comm.hpp"
#include "vlat/train/trainer.hpp"

namespace {

constexpr std::size_t in_dim = 4, hidden = 8, out_dim = 2, samples = 64, global_batch = 8;

// y = fc2(tanh(fc1(x))), PyTorch layout (weight [out, in]).
struct mlp {
    vlat::param<float, hidden, in_dim> fc1_w;
    vlat::param<float, hidden> fc1_b;
    vlat::param<float, out_dim, hidden> fc2_w;
    vlat::param<float, out_dim> fc2_b;
    template <class F>
    void visit_params(F&& f) {
        f("fc1.weight", fc1_w);
        f("fc1.bias", fc1_b);
        f("fc2.weight", fc2_w);
        f("fc2.bias", fc2_b);
    }
};

mlp make_mlp(std::uint64_t seed) {
    mlp m;
    vlat::rng r(seed);
    m.visit_params([&](std::string_view, auto& p) {
        for (std::size_t k = 0; k < p.size(); ++k) p.value[k] = r.uniform(-0.5f, 0.5f);
    });
    return m;
}

std::vector<float> weights(mlp& m) {
    std::vector<float> w;
    m.visit_params([&](std::string_view, auto& p) { w.insert(w.end(), p.value.data(), p.value.data() + p.size()); });
    return w;
}

struct data_set {
    std::vector<float> x, y;  // (samples, in_dim), (samples, out_dim)
    data_set() {
        vlat::rng r(11);
        for (std::size_t i = 0; i < samples * in_dim; ++i) x.push_back(r.uniform(-1.f, 1.f));
        for (std::size_t i = 0; i < samples; ++i)
            for (std::size_t o = 0; o < out_dim; ++o) {
                float t = 0;
                for (std::size_t k = 0; k < in_dim; ++k) t += std::sin(float(o + 1) * x[i * in_dim + k] + float(k));
                y.push_back(0.3f * t);
            }
    }
};

// Loss (mean squared error over the rows [b, e) of the minibatch drawn from r) and its gradient,
// accumulated into m. Every rank draws the same whole minibatch and keeps its rows.
float step_rows(mlp& m, const data_set& d, vlat::rng& r, vlat::train::shard_range rows) {
    std::size_t idx[global_batch];
    for (auto& i : idx) i = r.below(samples);
    const float scale = 1.f / float(rows.size() * out_dim);
    double loss = 0;
    for (std::size_t b = rows.begin; b < rows.end; ++b) {
        const float* x = &d.x[idx[b] * in_dim];
        const float* y = &d.y[idx[b] * out_dim];
        float h[hidden], out[out_dim];
        for (std::size_t j = 0; j < hidden; ++j) {
            float a = m.fc1_b.value[j];
            for (std::size_t k = 0; k < in_dim; ++k) a += m.fc1_w.value[j * in_dim + k] * x[k];
            h[j] = std::tanh(a);
        }
        float dh[hidden] = {};
        for (std::size_t o = 0; o < out_dim; ++o) {
            float a = m.fc2_b.value[o];
            for (std::size_t j = 0; j < hidden; ++j) a += m.fc2_w.value[o * hidden + j] * h[j];
            out[o] = a;
            const float err = out[o] - y[o];
            loss += double(err) * err * scale;
            const float g = 2.f * err * scale;
            m.fc2_b.grad[o] += g;
            for (std::size_t j = 0; j < hidden; ++j) {
                m.fc2_w.grad[o * hidden + j] += g * h[j];
                dh[j] += g * m.fc2_w.value[o * hidden + j];
            }
        }
        for (std::size_t j = 0; j < hidden; ++j) {
            const float da = dh[j] * (1.f - h[j] * h[j]);
            m.fc1_b.grad[j] += da;
            for (std::size_t k = 0; k < in_dim; ++k) m.fc1_w.grad[j * in_dim + k] += da * x[k];
        }
    }
    return float(loss);
}

vlat::train::trainer_config config(const std::string& out_dir) {
    vlat::train::trainer_config c;
    c.steps = 40;
    c.lr = 3e-2;
    c.warmup_steps = 4;
    c.clip_norm = 1.0;
    c.ema_decay = 0.9;
    c.log_every = 10;
    c.checkpoint_every = 20;
    c.progress = false;
    c.seed = 5;
    c.out_dir = out_dir;
    return c;
}

int failures = 0;
void check(bool ok, int rank, const char* what) {
    if (!ok) {
        std::fprintf(stderr, "rank %d: FAILED: %s\n", rank, what);
        ++failures;
    }
}

}  // namespace

int main(int argc, char** argv) {
    vlat::train::mpi_session session(argc, argv);
    vlat::train::mpi_comm comm;
    const int rank = comm.rank(), size = comm.size();

    // 1. The collectives.
    std::vector<float> v(5, float(rank + 1));
    comm.allreduce_mean(v);
    for (float x : v) check(x == float(size + 1) / 2.f, rank, "allreduce_mean of rank + 1");
    std::vector<std::uint8_t> bytes(3, std::uint8_t(rank));
    if (rank == 0) bytes = {7, 8, 9};
    comm.broadcast_values(std::span(bytes), 0);
    check(bytes == std::vector<std::uint8_t>{7, 8, 9}, rank, "broadcast from rank 0");

    // The output directory: rank 0's name, under /tmp (the ranks share the machine).
    std::vector<std::uint64_t> pid{std::uint64_t(::getpid())};
    comm.broadcast_values(std::span(pid), 0);
    const std::string base = "/tmp/vlat_mpi_trainer_" + std::to_string(pid[0]);
    const std::string out_dir = base + "/rank" + std::to_string(rank);

    // 2. P ranks, each starting from its own weights (rank 0's win), each computing its rows.
    const data_set d;
    mlp m = make_mlp(100 + std::uint64_t(rank));
    mlp live;
    {
        vlat::train::trainer<mlp> tr(m, config(out_dir), comm);
        const auto sum = tr.run([&](mlp& mm, std::uint64_t, vlat::rng& r) { return step_rows(mm, d, r, vlat::train::batch_shard(global_batch, comm)); });
        check(sum.steps == 40, rank, "40 steps done");
        check(std::isfinite(sum.final_loss), rank, "finite loss");
        if (rank == 0) {
            live = make_mlp(0);
            vlat::io::load_options lo;
            lo.ignore_prefixes = {"ema."};
            vlat::io::load_checkpoint(tr.checkpoint_path(), live, lo);
        }
    }
    const std::vector<float> mine = weights(m);  // EMA weights (ema_into_model)
    std::vector<float> theirs = mine;
    comm.broadcast_values(std::span(theirs), 0);
    check(mine == theirs, rank, "replicas bitwise identical after training");

    // 3. One process on the whole minibatch, from rank 0's initial weights.
    mlp single = make_mlp(100);
    mlp single_live;
    {
        const std::string single_dir = base + "/single" + std::to_string(rank);
        vlat::train::trainer<mlp> tr(single, config(single_dir));
        tr.run([&](mlp& mm, std::uint64_t, vlat::rng& r) { return step_rows(mm, d, r, {0, global_batch}); });
        single_live = make_mlp(0);
        vlat::io::load_options lo;
        lo.ignore_prefixes = {"ema."};
        vlat::io::load_checkpoint(tr.checkpoint_path(), single_live, lo);
    }
    const std::vector<float> ref = weights(single);
    double max_diff = 0;
    for (std::size_t i = 0; i < ref.size(); ++i) max_diff = std::max(max_diff, double(std::fabs(ref[i] - mine[i])));
    std::printf("rank %d of %d: max |data-parallel - single process| over %zu EMA weights = %.3g\n", rank, size, ref.size(), max_diff);
    check(max_diff <= 1e-6, rank, "data parallel equals single-process training within 1e-6");

    // 4. Only rank 0 wrote, and its checkpoint holds the live weights of the run.
    if (rank == 0) {
        check(std::filesystem::exists(out_dir + "/checkpoint.safetensors"), rank, "rank 0 wrote the checkpoint");
        check(std::filesystem::exists(out_dir + "/loss.csv"), rank, "rank 0 wrote loss.csv");
        const std::vector<float> a = weights(live), b = weights(single_live);
        double dl = 0;
        for (std::size_t i = 0; i < a.size(); ++i) dl = std::max(dl, double(std::fabs(a[i] - b[i])));
        check(dl <= 1e-6, rank, "rank 0's checkpoint equals the single-process checkpoint within 1e-6");
    } else {
        check(!std::filesystem::exists(out_dir), rank, "ranks other than 0 write nothing");
    }

    std::vector<float> bad{float(failures)};
    comm.allreduce_mean(bad);
    comm.barrier();
    if (rank == 0) {
        std::error_code ec;
        std::filesystem::remove_all(base, ec);
        std::printf("%s\n", bad[0] == 0 ? "data-parallel training: all checks passed" : "data-parallel training: FAILED");
    }
    return bad[0] == 0 ? 0 : 1;
}
