// Fits y = sin(3 x1) * x2 on x ~ U[-1, 1]^2 with a GELU MLP (2 -> 64 -> 64 -> 1), AdamW and a
// linear-warmup + cosine schedule, gradient clipping and an EMA of the weights; prints the falling
// loss, saves a checkpoint and reloads it. Exits with 1 unless the test loss at least halves.
//     ./build/examples/train_mlp_regression [steps=2000] [seed=1]
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <unistd.h>

#include "common/cli.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/train.hpp"

namespace {

// Two hidden layers: mlp (fc1, fc2) followed by a linear head, named like a torch module.
struct regressor {
    vlat::mlp<2, 64, 64, vlat::gelu_tanh> body;
    vlat::linear<64, 1, true> head;
    struct cache {
        vlat::mlp<2, 64, 64, vlat::gelu_tanh>::cache body;
        vlat::linear<64, 1, true>::cache head;
        vlat::matrix_view<float, 64> h;  // (N, 64) body output before the head's GELU
        vlat::matrix_view<float, 64> a;  // (N, 64) gelu(h)
    };
    void init(vlat::rng& r) {
        body.init(r);
        head.init(r);
    }
    // x: (N, 2) -> y: (N, 1)
    void forward(vlat::matrix_view<const float, 2> x, vlat::matrix_view<float, 1> y, cache& c, vlat::workspace& ws) const {
        c.h = ws.alloc_matrix<float, 64>(x.rows());
        c.a = ws.alloc_matrix<float, 64>(x.rows());
        body.forward(x, c.h, c.body, ws);
        vlat::gelu_tanh::forward(c.h.data(), c.a.data(), c.h.size());
        head.forward(c.a, y, c.head, ws);
    }
    // dy: (N, 1); input gradient not needed
    void backward(const cache& c, vlat::matrix_view<const float, 1> dy, vlat::workspace& ws) {
        auto da = ws.alloc_matrix<float, 64>(dy.rows());
        head.backward(c.head, dy, da, ws);
        vlat::gelu_tanh::backward(c.h.data(), da.data(), da.data(), da.size());
        body.backward(c.body, da, {}, ws);
    }
    template <class F>
    void visit_params(F&& f) {
        vlat::visit_prefixed("body", body, f);
        vlat::visit_prefixed("head", head, f);
    }
};

struct dataset {
    vlat::tensor<float, 2> x;
    vlat::tensor<float, 1> y;
};

dataset make_data(std::size_t n, vlat::rng& r) {
    dataset d{vlat::tensor<float, 2>(n), vlat::tensor<float, 1>(n)};
    for (std::size_t i = 0; i < n; ++i) {
        d.x(i, 0) = r.uniform(-1.f, 1.f);
        d.x(i, 1) = r.uniform(-1.f, 1.f);
        d.y(i, 0) = std::sin(3.f * d.x(i, 0)) * d.x(i, 1);
    }
    return d;
}

float evaluate(const regressor& m, const dataset& d, vlat::workspace& ws) {
    ws.reset();
    regressor::cache c;
    vlat::tensor<float, 1> pred(d.x.rows());
    m.forward(d.x.view(), pred.view(), c, ws);
    return vlat::train::mse_loss(pred.view(), d.y.view());
}

const char* usage_text =
    "usage: train_mlp_regression [steps] [seed]\n"
    "  steps  AdamW steps of batch 64 (default 2000)\n"
    "  seed   seed of the data and the initialisation (default 1)\n";

}  // namespace

int main(int argc, char** argv) {
    vlat::examples::positional_args(argc, argv, 2, "train_mlp_regression", usage_text);
    const std::uint64_t steps =
        argc > 1 ? vlat::examples::positional_count<std::uint64_t>("train_mlp_regression", "steps", argv[1], 1, usage_text) : 2000;
    const std::uint64_t seed =
        argc > 2 ? vlat::examples::positional_count<std::uint64_t>("train_mlp_regression", "seed", argv[2], 0, usage_text) : 1;
    constexpr std::size_t batch = 64;
    vlat::rng r(seed);
    const dataset train = make_data(4096, r), test = make_data(1024, r);

    regressor model;
    model.init(r);
    vlat::train::adamw_config cfg;
    cfg.weight_decay = 1e-4;
    vlat::train::adamw opt(model, cfg);
    const vlat::train::warmup_cosine_schedule schedule(3e-3, steps / 20, steps, 3e-5);
    vlat::train::ema averaged(model, 0.99);
    vlat::workspace ws;

    std::printf("params %zu, batch %zu, steps %llu, seed %llu\n", vlat::train::count_params(model), batch,
                static_cast<unsigned long long>(steps), static_cast<unsigned long long>(seed));
    std::printf("%6s %10s %12s %12s %10s\n", "step", "lr", "train_mse", "test_mse", "grad_norm");
    vlat::tensor<float, 1> pred(batch), dpred(batch);
    vlat::tensor<float, 2> xb(batch);
    vlat::tensor<float, 1> yb(batch);
    double window = 0, norm = 0;
    float first_test = -1, last_test = -1;
    const std::uint64_t report_every = steps >= 10 ? steps / 10 : 1;
    for (std::uint64_t s = 0; s < steps; ++s) {
        for (std::size_t i = 0; i < batch; ++i) {
            const std::size_t k = r.below(train.x.rows());
            xb(i, 0) = train.x(k, 0);
            xb(i, 1) = train.x(k, 1);
            yb(i, 0) = train.y(k, 0);
        }
        ws.reset();
        regressor::cache c;
        model.forward(xb.view(), pred.view(), c, ws);
        window += vlat::train::mse_loss(pred.view(), yb.view(), dpred.view());
        vlat::train::zero_grad(model);
        model.backward(c, dpred.view(), ws);
        norm = vlat::train::clip_grad_norm(model, 1.0);
        opt.set_lr(schedule(s));
        opt.step(model);
        averaged.update(model);
        if ((s + 1) % report_every == 0 || s + 1 == steps) {
            const std::uint64_t n = (s + 1) % report_every == 0 ? report_every : (s + 1) % report_every;
            last_test = evaluate(model, test, ws);
            if (first_test < 0) first_test = last_test;
            std::printf("%6llu %10.2e %12.6f %12.6f %10.4f\n", static_cast<unsigned long long>(s + 1), schedule(s), window / double(n),
                        last_test, norm);
            window = 0;
        }
    }
    averaged.swap(model);
    const float ema_mse = evaluate(model, test, ws);
    averaged.swap(model);
    std::printf("test mse: live weights %.6f, EMA weights %.6f (variance of y: %.6f)\n", evaluate(model, test, ws), ema_mse,
                [&] {
                    double m = 0, v = 0;
                    for (std::size_t i = 0; i < test.y.rows(); ++i) m += test.y(i, 0);
                    m /= double(test.y.rows());
                    for (std::size_t i = 0; i < test.y.rows(); ++i) v += (test.y(i, 0) - m) * (test.y(i, 0) - m);
                    return v / double(test.y.rows());
                }());

    vlat::io::checkpoint_meta meta;
    meta.config.set("layers", vlat::io::json::parse(R"([2, 64, 64, 1])"));
    meta.config.set("activation", vlat::io::json::value::make_string("gelu_tanh"));
    const std::string path = "/tmp/train_mlp_regression_" + std::to_string(::getpid()) + ".safetensors";
    vlat::io::save_checkpoint(path, model, meta, opt);
    regressor restored;
    vlat::train::adamw opt2(restored, cfg);
    vlat::io::load_checkpoint(path, restored, opt2);
    std::printf("checkpoint %s reloaded: test mse %.6f\n", path.c_str(), evaluate(restored, test, ws));
    std::remove(path.c_str());
    // Exit status for the ctest run: the test loss must have fallen by at least half.
    if (!(last_test < 0.5f * first_test)) {
        std::printf("test mse did not fall: first %.6f, last %.6f\n", first_test, last_test);
        return 1;
    }
    return 0;
}
