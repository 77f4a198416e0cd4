// The example of docs/training.md, compiled and run.
#include <catch2/catch.hpp>

#include <cstdint>
#include <vector>

#include <vlat/core/param.hpp>
#include <vlat/train.hpp>

namespace {

// --- begin docs/training.md example
struct affine {  // y = x w + b, a model with two named parameters
    vlat::param<float, 1, 1> w;
    vlat::param<float, 1> b;
    template <class F> void visit_params(F&& f) { f("w", w); f("b", b); }
};

float fit_line() {
    affine m;
    vlat::train::adamw opt(m, {.lr = 0.1, .beta1 = 0.9, .beta2 = 0.999, .eps = 1e-8, .weight_decay = 0});
    const vlat::train::warmup_cosine_schedule lr(0.1, 20, 400, 1e-3);
    std::vector<float> x{-1, 0, 1, 2}, t{-1, 1, 3, 5}, y(4), dy(4);  // t = 2x + 1
    float loss = 0;
    for (std::uint64_t step = 0; step < 400; ++step) {
        for (int i = 0; i < 4; ++i) y[i] = m.w.value[0] * x[i] + m.b.value[0];
        loss = vlat::train::mse_loss({y.data(), 4, 1}, {t.data(), 4, 1}, {dy.data(), 4, 1});
        vlat::train::zero_grad(m);
        for (int i = 0; i < 4; ++i) { m.w.grad[0] += dy[i] * x[i]; m.b.grad[0] += dy[i]; }
        vlat::train::clip_grad_norm(m, 10.0);
        opt.set_lr(lr(step));
        opt.step(m);
    }
    return loss;  // < 1e-4: w -> 2, b -> 1
}
// --- end docs/training.md example

}  // namespace

TEST_CASE("docs/training.md example", "[train]") {
    CHECK(fit_line() < 1e-4f);
}
