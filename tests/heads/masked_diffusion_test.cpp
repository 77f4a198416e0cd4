// masked_diffusion_head: gradients, the LLaDA loss on known logits, decoding, save/load,
// learning a one-hot task and a bimodal task (both modes reproduced, never mixed).
#include <catch2/catch.hpp>

#include <cmath>
#include <cstddef>
#include <set>
#include <vector>

#include "head_test_util.hpp"
#include "vlat/heads/masked_diffusion.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t D = 8, C = 2, A = 2;
using codec = bin_codec<C, A>;  // L = 4 tokens over 256 bins
using small_head = masked_diffusion_head<D, codec, 16, 2, 32, 2>;
using train_head_t = masked_diffusion_head<D, codec, 32, 2, 64, 1>;
static_assert(action_head<small_head>);
const test::conditional_task<D, C, A> task{4, 3};

// Bimodal: one condition, two equally likely chunks (all +0.5 or all -0.5); samples alternate so
// every even batch holds both modes equally.
struct bimodal_task {
    std::size_t classes = 1, n_cond = 2;
    void fill(std::size_t B, std::size_t first, tensor<float, D>& cond, tensor<float, A>& target) const {
        cond.resize(B * n_cond);
        target.resize(B * C);
        for (std::size_t b = 0; b < B; ++b) {
            for (std::size_t n = 0; n < n_cond; ++n) cond(b * n_cond + n, 0) = 1.f;
            const float v = (first + b) % 2 ? 0.5f : -0.5f;
            for (std::size_t c = 0; c < C; ++c)
                for (std::size_t j = 0; j < A; ++j) target(b * C + c, j) = v;
        }
    }
};
}  // namespace

TEST_CASE("masked_diffusion_head: gradients match finite differences", "[heads][diffusion]") {
    small_head h;
    rng r(1);
    h.init(r);
    tensor<float, D> cond(2 * 3);
    tensor<float, A> target(2 * C);
    rng d(2);
    d.fill_uniform(cond.span(), -1.f, 1.f);
    d.fill_uniform(target.span(), -0.9f, 0.9f);
    // Noise seed 5 masks some but not all tokens of each sample (checked below), so the CE, the
    // 1/p weights, the unmasked embeddings and the conditioning all carry gradient.
    grad_check_options o;
    o.abs_floor = 1e-2;  // float loss ~ 5: see dense_heads_test
    test::require_passed(test::check_head_gradients(h, cond, target, 5, o));
}

TEST_CASE("masked_diffusion_head: the loss is sum CE / p over masked tokens divided by B L", "[heads][diffusion]") {
    small_head h;  // zero lm_head: logits 0, CE = log 256 on every masked token
    rng r(3);
    tensor<float, D> cond(2 * 1);
    tensor<float, A> target(2 * C);
    workspace ws;
    for (std::uint64_t seed : {1, 2, 3, 4}) {
        // Replay the rng draws the loss makes: per sample one U for t, then L for the masks.
        rng replay(seed);
        double expect = 0;
        for (std::size_t b = 0; b < 2; ++b) {
            const double p = (1.0 - 1e-3) * replay.uniform_d() + 1e-3;
            for (std::size_t i = 0; i < small_head::L; ++i)
                if (replay.uniform_d() < p) expect += std::log(256.0) / p;
        }
        expect /= double(2 * small_head::L);
        rng noise(seed);
        small_head::cache c;
        ws.reset();
        CHECK(h.loss(cond.cview(), target.cview(), c, ws, noise) == Approx(expect).epsilon(1e-6));
    }
}

TEST_CASE("masked_diffusion_head: decoders run the stated number of model calls, deterministic under a seed",
          "[heads][diffusion]") {
    small_head h;
    rng r(4);
    h.init(r);
    tensor<float, D> cond(3);
    rng(5).fill_uniform(cond.span(), -1.f, 1.f);
    workspace ws;
    std::vector<std::int32_t> tok(small_head::L), step(small_head::L);
    decode_options pd{unmask_strategy::parallel};
    CHECK(h.decode_tokens(cond.cview(), 1, tok, pd, ws, step) == 1);
    decode_options stu{unmask_strategy::token, 2};
    CHECK(h.decode_tokens(cond.cview(), 1, tok, stu, ws, step) == 2);
    decode_options sgu{unmask_strategy::group, 0, 2};
    CHECK(h.decode_tokens(cond.cview(), 1, tok, sgu, ws, step) == 2);
    CHECK(step[0] == step[1]);
    CHECK(step[2] == step[3]);
    CHECK(step[0] != step[2]);
    for (auto t : tok) CHECK((t >= 0 && t < 256));
    // Gumbel sampling: the same rng seed gives the same chunk.
    h.decoding = {unmask_strategy::token, 4, 4, unmask_schedule::linear, 1.f};
    tensor<float, A> a(C), b(C);
    rng r1(9), r2(9);
    h.predict(cond.cview(), a.view(), ws, r1);
    h.predict(cond.cview(), b.view(), ws, r2);
    CHECK(test::max_abs_diff(a.span(), b.span()) == 0.0);
    const auto n = ws.block_allocations();
    h.predict(cond.cview(), a.view(), ws, r1);
    CHECK(ws.block_allocations() == n);
}

TEST_CASE("masked_diffusion_head: save/load round trip reproduces predictions", "[heads][diffusion]") {
    small_head a, b;
    test::randomize_params(a, 6);
    test::check_round_trip(a, b);
    tensor<float, D> cond(2 * 3);
    rng(7).fill_uniform(cond.span(), -1.f, 1.f);
    tensor<float, A> ya(2 * C), yb(2 * C);
    workspace ws;
    rng r(0);
    a.predict(cond.cview(), ya.view(), ws, r);
    b.predict(cond.cview(), yb.view(), ws, r);
    CHECK(test::max_abs_diff(ya.span(), yb.span()) == 0.0);
}

TEST_CASE("masked_diffusion_head learns the one-hot task; PD, STU and SGU all reproduce it", "[heads][diffusion]") {
    train_head_t h;
    rng r(11);
    h.init(r);
    float first = 0;
    const float last = test::train_head(h, task, 8, 300, 3e-3f, 12, &first);
    INFO("loss first " << first << " last " << last);
    CHECK(last < 0.3f);
    for (auto s : {unmask_strategy::parallel, unmask_strategy::token, unmask_strategy::group}) {
        h.decoding = {s, 0, 2};
        INFO("strategy " << int(s));
        // Right bin everywhere: within half a bin of the target.
        CHECK(test::max_prediction_error(h, task, 0) < 1.0 / 255 + 1e-5);
    }
}

TEST_CASE("masked_diffusion_head reproduces both modes of a bimodal task", "[heads][diffusion]") {
    train_head_t h;
    rng r(13);
    h.init(r);
    const bimodal_task bi;
    const float last = test::train_head(h, bi, 8, 300, 3e-3f, 14);
    INFO("loss " << last);
    // Sampling the first token picks a mode and the rest complete it. Random order: confidence-
    // first commits would favour whichever mode the model rates slightly higher.
    h.decoding = {unmask_strategy::token, 0, 4, unmask_schedule::linear, 1.f};
    h.decoding.random_order = true;
    tensor<float, D> cond(2);
    cond(0, 0) = cond(1, 0) = 1.f;
    tensor<float, A> chunk(C);
    workspace ws;
    int pos = 0, neg = 0, other = 0;
    const int n = 40;
    for (std::uint64_t seed = 0; seed < std::uint64_t(n); ++seed) {
        rng s(seed);
        h.predict(cond.cview(), chunk.view(), ws, s);
        // A pure mode: every value within half a bin of +0.5, or every value of -0.5.
        bool p = true, m = true;
        for (float v : chunk.span()) {
            p = p && std::fabs(v - 0.5f) < 1.0 / 255 + 1e-5;
            m = m && std::fabs(v + 0.5f) < 1.0 / 255 + 1e-5;
        }
        (p ? pos : m ? neg : other) += 1;
    }
    INFO("+mode " << pos << ", -mode " << neg << ", neither " << other);
    // Temperature-1 sampling draws from the model's tails too: allow a few impure chunks. Both
    // modes at least a quarter of the time (a fair coin gives < 10 of 40 with probability 1e-3).
    CHECK(other <= n / 10);
    CHECK(pos >= n / 4);
    CHECK(neg >= n / 4);
}
