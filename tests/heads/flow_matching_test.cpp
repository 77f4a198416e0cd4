// flow_matching_head: gradients (MLP and adaRMS time fusion), the openpi loss and Euler
// integration on constructed velocities, KV cache vs recomputation, save/load, no allocation,
// learning the one-hot task and both modes of a bimodal task.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <thread>
#include <string_view>
#include <vector>

#include "head_test_util.hpp"
#include "vlat/core/param.hpp"
#include "vlat/heads/flow_matching.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t D = 8, C = 4, A = 3;
using small_mlp = flow_matching_head<D, C, A, 16, 2, 32, 2, time_fusion::mlp>;
using small_ada = flow_matching_head<D, C, A, 16, 2, 32, 2, time_fusion::ada_rms>;
using train_t = flow_matching_head<D, C, A, 32, 2, 64, 2, time_fusion::mlp>;
static_assert(action_head<small_mlp> && action_head<small_ada>);
static_assert(sliceable_action_head<small_mlp> && sliceable_action_head<small_ada>);
const test::conditional_task<D, C, A> task{4, 3};

template <class H>
void random_inputs(tensor<float, D>& cond, tensor<float, A>& target, std::size_t B, std::size_t n_cond, std::uint64_t s) {
    rng r(s);
    cond.resize(B * n_cond);
    target.resize(B * C);
    r.fill_uniform(cond.span(), -1.f, 1.f);
    r.fill_uniform(target.span(), -0.9f, 0.9f);
}
}  // namespace

TEMPLATE_TEST_CASE("flow_matching_head: gradients match finite differences", "[heads][flow]", small_mlp, small_ada) {
    TestType h;
    rng r(1);
    h.init(r);
    // adaRMS modulation starts at zero (an identity block); give it values so its path is tested.
    if constexpr (TestType::ada)
        for (auto& b : h.blocks) {
            rng m(2);
            m.fill_uniform(b.norm1.mod.weight.value.span(), -0.3f, 0.3f);
            m.fill_uniform(b.norm_cross.mod.weight.value.span(), -0.3f, 0.3f);
            m.fill_uniform(b.norm2.mod.weight.value.span(), -0.3f, 0.3f);
            m.fill_uniform(b.norm2.mod.bias.value.span(), 0.5f, 1.f);  // gates away from 0
        }
    tensor<float, D> cond;
    tensor<float, A> target;
    random_inputs<TestType>(cond, target, 2, 3, 3);
    grad_check_options o;
    o.abs_floor = 1e-2;  // float loss of O(1): central-difference rounding ~1e-5
    test::require_passed(test::check_head_gradients(h, cond, target, 7, o));
}

TEST_CASE("flow_matching_head: slices of a minibatch use the whole batch's draws (data-parallel shards)", "[heads][flow]") {
    // Two halves of a batch of 4, each from the same generator state as the whole batch: the mean
    // of their losses and the mean of their gradients are the whole batch's, and every call leaves
    // the generator where the whole batch's call leaves it.
    small_mlp h;
    rng init(3);
    h.init(init);
    constexpr std::size_t B = 4, n_cond = 3;
    tensor<float, D> cond;
    tensor<float, A> target;
    random_inputs<small_mlp>(cond, target, B, n_cond, 9);
    workspace ws;
    auto grads = [&](std::vector<float>& out) {
        out.clear();
        h.visit_params([&](std::string_view, auto& p) { out.insert(out.end(), p.grad.data(), p.grad.data() + p.size()); });
    };
    auto run = [&](std::size_t begin, std::size_t rows, std::uint64_t& after) {
        rng r(21);
        small_mlp::cache c;
        tensor<float, D> dcond(rows * n_cond);
        const auto cv = cond.cview().middle_rows(begin * n_cond, rows * n_cond);
        const auto tv = target.cview().middle_rows(begin * C, rows * C);
        const float l = begin == 0 && rows == B ? h.loss(cv, tv, c, ws, r) : h.loss(cv, tv, c, ws, r, batch_slice{B, begin});
        h.backward(c, dcond.view(), ws);
        after = r.next();
        ws.reset();
        return double(l);
    };
    std::uint64_t after_all = 0, after_lo = 0, after_hi = 0;
    zero_grad(h);
    const double whole = run(0, B, after_all);
    std::vector<float> g_all, g_halves;
    grads(g_all);
    zero_grad(h);
    const double lo = run(0, 2, after_lo), hi = run(2, 2, after_hi);
    grads(g_halves);
    CHECK((lo + hi) / 2 == Approx(whole).epsilon(1e-6));
    CHECK(after_lo == after_all);
    CHECK(after_hi == after_all);
    REQUIRE(g_all.size() == g_halves.size());
    double worst = 0;
    for (std::size_t k = 0; k < g_all.size(); ++k) worst = std::max(worst, double(std::abs(g_halves[k] / 2 - g_all[k])));
    CHECK(worst < 1e-5);
    rng r(21);
    small_mlp::cache c;
    CHECK_THROWS_WITH(h.loss(cond.cview().middle_rows(0, 2 * n_cond), target.cview().middle_rows(0, 2 * C), c, ws, r, batch_slice{B, 3}),
                      Catch::Contains("rows [3, 5) of a minibatch of 4"));
}

TEST_CASE("flow_matching_head: openpi loss and Euler integration on constructed velocities", "[heads][flow]") {
    small_mlp h;  // action_out_proj zero: v = bias everywhere
    tensor<float, D> cond;
    tensor<float, A> target;
    random_inputs<small_mlp>(cond, target, 2, 3, 4);
    workspace ws;
    SECTION("v = 0: loss = mean (eps - a)^2 with t, eps replayed from the rng") {
        rng replay(11);
        double s = 0;
        for (int b = 0; b < 2; ++b) (void)replay.beta(1.5f, 1.f);
        for (std::size_t i = 0; i < 2 * C * A; ++i) {
            const double u = replay.normal() - target.data()[i];
            s += u * u;
        }
        rng r(11);
        small_mlp::cache c;
        CHECK(h.loss(cond.cview(), target.cview(), c, ws, r) == Approx(s / double(2 * C * A)).epsilon(1e-6));
    }
    SECTION("v = b: N Euler steps from noise give noise - b; time t passed is 1, 0.9, ..., 0.1") {
        for (std::size_t j = 0; j < A; ++j) h.decoder.action_out_proj.bias.value[j] = 0.1f * float(j + 1);
        tensor<float, A> noise(2 * C), chunk(2 * C);
        rng(5).fill_normal(noise.span());
        std::array<small_mlp::kv_cache, 2> kv;
        for (std::size_t steps : {1, 4, 10}) {
            h.cfg.num_steps = steps;
            h.predict_from_noise(cond.cview(), noise.cview(), chunk.view(), kv, ws);
            for (std::size_t i = 0; i < 2 * C; ++i)
                for (std::size_t j = 0; j < A; ++j)
                    CHECK(chunk(i, j) == Approx(noise(i, j) - 0.1f * float(j + 1)).margin(1e-5));
        }
    }
    SECTION("t ~ Beta(1.5, 1) * 0.999 + 0.001 has mean 0.6 * 0.999 + 0.001") {
        rng r(6);
        double m = 0;
        const int n = 20000;
        for (int i = 0; i < n; ++i) m += r.beta(1.5f, 1.f) * 0.999 + 0.001;
        // Beta(1.5, 1) mean 0.6, variance 0.6 * 0.4 / 3.5 = 0.0686: standard error 0.0019.
        CHECK(m / n == Approx(0.6 * 0.999 + 0.001).margin(0.008));
    }
}

TEST_CASE("flow_matching_head: the KV cache gives the recomputed result; prediction is reproducible and allocation-free",
          "[heads][flow]") {
    small_ada h;
    test::randomize_params(h, 8, -0.3f, 0.3f);
    tensor<float, D> cond;
    tensor<float, A> target;
    random_inputs<small_ada>(cond, target, 2, 5, 9);
    tensor<float, A> noise(2 * C), a(2 * C), b(2 * C);
    rng(10).fill_normal(noise.span());
    workspace ws;
    std::array<small_ada::kv_cache, 2> kv;
    h.predict_from_noise(cond.cview(), noise.cview(), a.view(), kv, ws);
    h.predict_uncached(cond.cview(), noise.cview(), b.view(), ws);
    // Same arithmetic except the K/V projection is reused: equal up to float reassociation.
    CHECK(test::max_abs_diff(a.span(), b.span()) < 1e-5);
    rng r1(3), r2(3);
    h.predict(cond.cview(), a.view(), ws, r1);
    h.predict(cond.cview(), b.view(), ws, r2);
    CHECK(test::max_abs_diff(a.span(), b.span()) == 0.0);
    const auto n = ws.block_allocations();
    h.predict(cond.cview(), a.view(), ws, r1);
    CHECK(ws.block_allocations() == n);
}

TEST_CASE("flow_matching_head: predict from two threads with one workspace each gives the serial result",
          "[heads][flow]") {
    small_mlp h;
    test::randomize_params(h, 15, -0.3f, 0.3f);
    tensor<float, D> cond;
    tensor<float, A> target;
    random_inputs<small_mlp>(cond, target, 1, 4, 16);
    tensor<float, A> serial(C), t1(C), t2(C);
    {
        workspace ws;
        rng r(17);
        h.predict(cond.cview(), serial.view(), ws, r);
    }
    auto run = [&](tensor<float, A>* out) {
        workspace ws;
        for (int i = 0; i < 20; ++i) {
            rng r(17);
            h.predict(cond.cview(), out->view(), ws, r);
        }
    };
    std::thread a(run, &t1), b(run, &t2);
    a.join();
    b.join();
    CHECK(test::max_abs_diff(serial.span(), t1.span()) == 0.0);
    CHECK(test::max_abs_diff(serial.span(), t2.span()) == 0.0);
}

TEST_CASE("flow_matching_head: parameter names, save/load round trip, shared decoder", "[heads][flow]") {
    small_mlp a, b;
    test::randomize_params(a, 12);
    test::check_round_trip(a, b);
    const auto names = test::param_names(a);
    for (const char* n : {"action_in_proj.weight", "action_time_mlp_in.weight", "action_time_mlp_out.bias", "pos_embed",
                          "blocks.1.cross_attn.k_proj.weight", "final_norm.weight", "action_out_proj.weight"})
        CHECK(std::find(names.begin(), names.end(), n) != names.end());
    small_ada ada;
    const auto an = test::param_names(ada);
    CHECK(std::find(an.begin(), an.end(), "time_mlp_in.weight") != an.end());
    CHECK(std::find(an.begin(), an.end(), "blocks.0.norm1.dense.weight") != an.end());
    tensor<float, D> cond;
    tensor<float, A> target, ya(2 * C), yb(2 * C);
    random_inputs<small_mlp>(cond, target, 2, 2, 13);
    workspace ws;
    rng r1(1), r2(1);
    a.predict(cond.cview(), ya.view(), ws, r1);
    b.predict(cond.cview(), yb.view(), ws, r2);
    CHECK(test::max_abs_diff(ya.span(), yb.span()) == 0.0);
    // A second user of the decoder (ActAlign's alignment branch): its gradient adds to the head's.
    tensor<float, 16> feat(5);
    rng(14).fill_uniform(feat.span(), -1.f, 1.f);
    tensor<float, A> dy(5), y(5);
    dy.fill(1.f);
    typename flow_action_decoder<16, A>::cache dc;
    zero_grad(a);
    a.decoder.forward(feat.cview(), y.view(), dc, ws);
    a.decoder.backward(dc, dy.cview(), {}, ws);
    const float g1 = a.decoder.action_out_proj.bias.grad[0];
    a.decoder.backward(dc, dy.cview(), {}, ws);
    CHECK(g1 == Approx(5.f));
    CHECK(a.decoder.action_out_proj.bias.grad[0] == Approx(10.f));
}

TEST_CASE("flow_matching_head learns the one-hot task", "[heads][flow]") {
    train_t h;
    rng r(21);
    h.init(r);
    float first = 0;
    const float last = test::train_head(h, task, 16, 800, 3e-3f, 22, &first);
    INFO("loss first " << first << " last " << last);
    CHECK(last < 0.07f);
    // A point-mass target: every noise draw integrates to nearly the same chunk. Predicting the
    // class-blind mean (0) would give a mean |error| of ~0.5.
    tensor<float, D> cond;
    tensor<float, A> target, chunk;
    task.fill(task.classes, 0, cond, target);
    chunk.resize(target.rows());
    workspace ws;
    for (std::uint64_t seed : {0, 1, 2}) {
        rng s(seed);
        h.predict(cond.cview(), chunk.view(), ws, s);
        double mae = 0;
        for (std::size_t i = 0; i < chunk.size(); ++i) mae += std::fabs(chunk.data()[i] - target.data()[i]) / double(chunk.size());
        INFO("seed " << seed << " mean |error| " << mae << ", max " << test::max_abs_diff(chunk.span(), target.span()));
        CHECK(mae < 0.1);
        CHECK(test::max_abs_diff(chunk.span(), target.span()) < 0.45);
    }
}

TEST_CASE("flow_matching_head reproduces both modes of a bimodal task", "[heads][flow]") {
    // One condition; chunk all +0.5 or all -0.5 with equal probability (alternating samples).
    struct bimodal {
        std::size_t classes = 1, n_cond = 2;
        void fill(std::size_t B, std::size_t first, tensor<float, D>& cond, tensor<float, A>& target) const {
            cond.resize(B * n_cond);
            target.resize(B * C);
            for (std::size_t b = 0; b < B; ++b) {
                for (std::size_t n = 0; n < n_cond; ++n) cond(b * n_cond + n, 0) = 1.f;
                for (std::size_t i = 0; i < C * A; ++i) target.data()[b * C * A + i] = (first + b) % 2 ? 0.5f : -0.5f;
            }
        }
    };
    train_t h;
    rng r(23);
    h.init(r);
    const float last = test::train_head(h, bimodal{}, 16, 800, 3e-3f, 24);
    INFO("loss " << last);
    tensor<float, D> cond(2);
    cond(0, 0) = cond(1, 0) = 1.f;
    tensor<float, A> chunk(C);
    workspace ws;
    int pos = 0, neg = 0, other = 0;
    const int n = 40;
    for (std::uint64_t seed = 0; seed < std::uint64_t(n); ++seed) {
        rng s(seed);
        h.predict(cond.cview(), chunk.view(), ws, s);
        double mean = 0, spread = 0;
        for (float v : chunk.span()) mean += v / double(C * A);
        for (float v : chunk.span()) spread = std::max(spread, std::fabs(v - mean));
        // A mode: the whole chunk near +-0.5 (the regression mean would be 0).
        if (spread < 0.2 && std::fabs(mean - 0.5) < 0.2) ++pos;
        else if (spread < 0.2 && std::fabs(mean + 0.5) < 0.2) ++neg;
        else ++other;
    }
    INFO("+mode " << pos << ", -mode " << neg << ", neither " << other);
    CHECK(other <= n / 10);
    CHECK(pos >= n / 4);
    CHECK(neg >= n / 4);
}
