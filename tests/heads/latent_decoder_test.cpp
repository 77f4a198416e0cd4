// latent_action_decoder (UniVLA): gradients, known value, save/load, learning.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstddef>

#include "head_test_util.hpp"
#include "vlat/heads/latent_action_decoder.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t D = 8, C = 4, A = 3;
using small_dec = latent_action_decoder<D, C, A, 2, 16>;
using train_dec = latent_action_decoder<D, C, A, 2, 32>;
static_assert(action_head<small_dec>);
}  // namespace

TEST_CASE("latent_action_decoder: gradients match finite differences", "[heads][latent]") {
    small_dec h;
    rng r(1);
    h.init(r);
    h.n_latent = 2;
    tensor<float, D> cond(2 * 5);
    tensor<float, A> target(2 * C);
    rng d(2);
    d.fill_uniform(cond.span(), -1.f, 1.f);
    d.fill_uniform(target.span(), -0.9f, 0.9f);
    grad_check_options o;
    o.eps = 1e-3;       // L1 kinks: see dense_heads_test
    o.abs_floor = 1e-2;
    test::require_passed(test::check_head_gradients(h, cond, target, 0, o));
}

TEST_CASE("latent_action_decoder: known value, visual/latent split, save/load", "[heads][latent]") {
    small_dec h;
    for (std::size_t i = 0; i < C * A; ++i) h.proj.fc2.bias.value[i] = 0.01f * float(i);  // weights 0
    tensor<float, D> cond(6);
    rng(3).fill_uniform(cond.span(), -1.f, 1.f);
    tensor<float, A> y(C);
    workspace ws;
    rng r(0);
    h.predict(cond.cview(), y.view(), ws, r);
    for (std::size_t i = 0; i < C * A; ++i) CHECK(y.data()[i] == Approx(std::tanh(0.01 * double(i))).margin(1e-7));
    h.n_latent = 6;  // no visual token left
    CHECK_THROWS_AS(h.predict(cond.cview(), y.view(), ws, r), vlat::error);
    small_dec a, b;
    test::randomize_params(a, 4);
    test::check_round_trip(a, b);
    tensor<float, A> ya(C), yb(C);
    a.predict(cond.cview(), ya.view(), ws, r);
    b.predict(cond.cview(), yb.view(), ws, r);
    CHECK(test::max_abs_diff(ya.span(), yb.span()) == 0.0);
    // The latent-action tokens matter: changing only them changes the chunk.
    cond(5, 0) += 1.f;
    a.predict(cond.cview(), yb.view(), ws, r);
    CHECK(test::max_abs_diff(ya.span(), yb.span()) > 1e-4);
}

TEST_CASE("latent_action_decoder learns the one-hot task from the latent-action tokens", "[heads][latent]") {
    // Visual tokens carry nothing (zeros); the class is only in the latent-action token.
    struct task_t {
        std::size_t classes = 4, n_cond = 3;
        void fill(std::size_t B, std::size_t first, tensor<float, D>& cond, tensor<float, A>& target) const {
            test::conditional_task<D, C, A> base{4, 1};
            tensor<float, D> one;
            base.fill(B, first, one, target);
            cond.resize(B * n_cond);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t j = 0; j < D; ++j) cond(b * n_cond + 2, j) = one(b, j);
        }
    };
    train_dec h;
    rng r(5);
    h.init(r);
    h.n_latent = 1;
    float first = 0;
    const float last = test::train_head(h, task_t{}, 8, 400, 3e-3f, 6, &first);
    INFO("L1 first " << first << " last " << last);
    CHECK(last < 0.05f);
    CHECK(test::max_prediction_error(h, task_t{}, 0) < 0.15);
}
