// The train rows of docs/errors.md, each triggered once: losses, optimizers, schedules and the
// trainer configuration throw vlat::error naming the bad value.
#include <catch2/catch.hpp>

#include <cstdint>
#include <vector>

#include "vlat/layers/linear.hpp"
#include "vlat/train.hpp"

using namespace vlat;
using Catch::Contains;

TEST_CASE("errors: losses name the shapes, targets and options", "[train][errors]") {
    std::vector<float> s(64);
    const dmatrix_view<const float> pred(s.data(), 2, 3);
    REQUIRE_THROWS_WITH(train::mse_loss(pred, dmatrix_view<const float>(s.data(), 2, 4)),
                        Contains("mse_loss: target is 2x4, prediction is 2x3"));
    REQUIRE_THROWS_WITH(train::mse_loss(pred, pred, dmatrix_view<float>(s.data(), 3, 3)), Contains("mse_loss: grad is 3x3, prediction is 2x3"));
    REQUIRE_THROWS_WITH(train::mse_loss(dmatrix_view<const float>(s.data(), 0, 3), dmatrix_view<const float>(s.data(), 0, 3)),
                        Contains("mse_loss: empty prediction (0x3)"));
    REQUIRE_THROWS_WITH(train::huber_loss(pred, pred, {}, 0.f), Contains("huber_loss: delta must be > 0, got 0"));
    const int targets[] = {0, 3};
    REQUIRE_THROWS_WITH(train::cross_entropy(pred, targets), Contains("cross_entropy: target[1] = 3 outside [0, 3)"));
    REQUIRE_THROWS_WITH(train::cross_entropy(pred, std::span<const int>(targets, 1)), Contains("cross_entropy: 1 targets for 2 rows of logits"));
    const int ok[] = {0, 1};
    REQUIRE_THROWS_WITH(train::cross_entropy(pred, ok, {}, {.label_smoothing = 1.5f, .weights = {}}),
                        Contains("cross_entropy: label_smoothing 1.5 outside [0, 1]"));
}

TEST_CASE("errors: optimizers, clipping and schedules name the bad hyperparameter", "[train][errors]") {
    linear<2, 2> m;
    REQUIRE_THROWS_WITH(train::adamw(m, {.lr = -1}), Contains("adamw: lr must be >= 0, got -1"));
    REQUIRE_THROWS_WITH(train::adamw(m, {.beta1 = 1}), Contains("adamw: betas must be in [0, 1), got (1, 0.999)"));
    REQUIRE_THROWS_WITH(train::sgd(m, {.nesterov = true}), Contains("sgd: nesterov needs momentum > 0 and dampening 0"));
    REQUIRE_THROWS_WITH(train::clip_grad_norm(m, 0), Contains("clip_grad_norm: max_norm must be > 0, got 0"));
    REQUIRE_THROWS_WITH(train::warmup_cosine_schedule(1e-3, 10, 10),
                        Contains("warmup_cosine_schedule: decay_steps (10) must exceed warmup_steps (10)"));
}

TEST_CASE("errors: trainer configuration is checked before the first step", "[train][errors]") {
    linear<2, 2> m;
    // A valid configuration with one field changed by f.
    const auto make = [&](auto f) {
        train::trainer_config c;
        c.steps = 10;
        c.progress = false;
        f(c);
        return train::trainer<linear<2, 2>>(m, c);
    };
    using cfg = train::trainer_config;
    REQUIRE_THROWS_WITH(make([](cfg& c) { c.steps = 0; }), Contains("trainer: steps must be > 0"));
    REQUIRE_THROWS_WITH(make([](cfg& c) { c.warmup_frac = 1.0; }), Contains("trainer: warmup_frac 1 outside [0, 1)"));
    REQUIRE_THROWS_WITH(make([](cfg& c) { c.warmup_steps = 10; }), Contains("trainer: warmup_steps (10) must be below steps (10)"));
    REQUIRE_THROWS_WITH(make([](cfg& c) { c.clip_norm = -1; }), Contains("trainer: clip_norm must be >= 0 (0 = off), got -1"));
    REQUIRE_THROWS_WITH(make([](cfg& c) { c.ema_decay = 1; }), Contains("trainer: ema_decay 1 outside [0, 1) (0 = off)"));
    REQUIRE_THROWS_WITH(make([](cfg& c) { c.resume = true; }), Contains("trainer: resume needs out_dir"));
    REQUIRE_THROWS_WITH(make([](cfg& c) {
                            c.metrics = {"success"};
                            c.maximize = {"sucess"};
                        }),
                        Contains("trainer: maximize names 'sucess', which is not in metrics"));
}
