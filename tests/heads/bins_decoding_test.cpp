// Bin tokenizer (OpenVLA) and masked-diffusion decoders (PD / STU / SGU) over fixed logits.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/masked_decoding.hpp"

using namespace vlat;
using heads::uniform_bins;

TEST_CASE("uniform_bins matches numpy digitize over linspace(-1, 1, 256)", "[heads][bins]") {
    // numpy: edges = linspace(-1, 1, 256); digitize(-1) = 1, digitize(1) = 256, digitize(0) = 128
    // (0 lies in [edges[127], edges[128]) = [-1/255, 1/255)); centers[127] = 0.0.
    CHECK(uniform_bins::encode(-1.f) == 0);
    CHECK(uniform_bins::encode(1.f) == 255);
    CHECK(uniform_bins::encode(0.f) == 127);
    CHECK(uniform_bins::encode(5.f) == 255);    // clipped
    CHECK(uniform_bins::encode(-5.f) == 0);
    CHECK(uniform_bins::decode(255) == uniform_bins::decode(254));  // 255 intervals, 255 centers
    CHECK(std::fabs(uniform_bins::decode(127)) < 1e-7);
    CHECK(uniform_bins::decode(0) == Approx(-1.0 + 1.0 / 255).margin(1e-7));
    // An edge value belongs to the bin on its right (right=False).
    const float e10 = static_cast<float>(uniform_bins::edge(10));
    const std::int32_t b = uniform_bins::encode(e10);
    CHECK((uniform_bins::edge(std::size_t(b)) <= double(e10) && double(e10) < uniform_bins::edge(std::size_t(b) + 1)));
    // OpenVLA vocabulary ids with Llama-2's 32000: 31744 .. 31999.
    CHECK(uniform_bins::to_vocab(0, 32000) == 31999);
    CHECK(uniform_bins::to_vocab(255, 32000) == 31744);
    CHECK(uniform_bins::from_vocab(31744, 32000) == 255);
    CHECK_THROWS_AS(uniform_bins::encode(std::nanf("")), vlat::error);
}

TEST_CASE("bin quantization error is at most half an interval and about a quarter on average", "[heads][bins]") {
    const auto v = test::random_vector(20000, test::test_seed(1), -1.f, 1.f);
    const auto e = heads::bin_quantization_error(v);
    // Worst case is half of the 2/255 interval (plus float rounding of the center).
    CHECK(e.max_abs <= 1.0 / 255 + 1e-6);
    // Uniform data: mean |error| = interval / 4 = 0.5/255; 20000 samples give ~1% sampling noise.
    CHECK(e.mean_abs == Approx(0.5 / 255).epsilon(0.03));
}

namespace {
// logits_fn returning fixed logits regardless of the current tokens, recording every call's input.
struct fixed_logits {
    const std::vector<float>* z;
    std::size_t V;
    std::vector<std::vector<std::int32_t>>* seen;
    void operator()(std::span<const std::int32_t> tok, dmatrix_view<float> out) const {
        if (seen) seen->emplace_back(tok.begin(), tok.end());
        for (std::size_t i = 0; i < out.rows(); ++i)
            for (std::size_t v = 0; v < V; ++v) out(i, v) = (*z)[i * V + v];
    }
};
// Position i has a peaked distribution on id (i % V) with a peak height set by peak[i].
std::vector<float> peaked_logits(const std::vector<float>& peak, std::size_t V) {
    std::vector<float> z(peak.size() * V, 0.f);
    for (std::size_t i = 0; i < peak.size(); ++i) z[i * V + i % V] = peak[i];
    return z;
}
}  // namespace

TEST_CASE("PD commits every masked token in one model call", "[heads][decoding]") {
    const std::size_t L = 8, V = 5;
    const auto z = peaked_logits({1, 2, 3, 4, 5, 6, 7, 8}, V);
    std::vector<std::int32_t> tok(L, std::int32_t(V)), step(L);
    workspace ws;
    heads::decode_options o;
    o.strategy = heads::unmask_strategy::parallel;
    const auto calls = heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws, step);
    CHECK(calls == 1);
    for (std::size_t i = 0; i < L; ++i) {
        CHECK(tok[i] == std::int32_t(i % V));
        CHECK(step[i] == 0);
    }
}

TEST_CASE("STU commits the highest-confidence masked tokens first", "[heads][decoding]") {
    const std::size_t L = 8, V = 4;
    const std::vector<float> peak{0.5f, 3.f, 1.f, 5.f, 0.1f, 2.f, 4.f, 1.5f};
    const auto z = peaked_logits(peak, V);
    std::vector<std::int32_t> tok(L, std::int32_t(V)), step(L);
    std::vector<std::vector<std::int32_t>> seen;
    workspace ws;
    heads::decode_options o;
    o.strategy = heads::unmask_strategy::token;  // steps = 0: one token per step
    const auto calls = heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, &seen}, o, ws, step);
    CHECK(calls == L);
    // Commit order = positions sorted by descending peak (confidence is monotone in the peak).
    std::vector<std::size_t> order(L);
    std::iota(order.begin(), order.end(), 0);
    std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return peak[a] > peak[b]; });
    for (std::size_t s = 0; s < L; ++s) CHECK(step[order[s]] == std::int32_t(s));

    SECTION("with 4 steps the linear schedule commits 2 per step, best 2 first") {
        std::fill(tok.begin(), tok.end(), std::int32_t(V));
        o.steps = 4;
        CHECK(heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws, step) == 4);
        for (std::size_t r = 0; r < L; ++r) CHECK(step[order[r]] == std::int32_t(r / 2));
    }
    SECTION("the cosine schedule commits few tokens early and many late") {
        std::fill(tok.begin(), tok.end(), std::int32_t(V));
        o.steps = 4;
        o.schedule = heads::unmask_schedule::cosine;
        heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws, step);
        std::vector<int> per_step(4, 0);
        for (auto s : step) ++per_step[std::size_t(s)];
        // keep after step t = floor(8 cos(pi/2 (t+1)/4)) = 7, 5, 3, 0 -> commits 1, 2, 2, 3.
        CHECK(per_step == std::vector<int>{1, 2, 2, 3});
    }
}

TEST_CASE("SGU unmasks exactly one whole group per step, best group first, never re-masking", "[heads][decoding]") {
    const std::size_t L = 8, V = 6, G = 4;
    // Group means of the peaks: g0 = 1, g1 = 4, g2 = 0.5, g3 = 2.5 -> order g1, g3, g0, g2.
    const std::vector<float> peak{1, 1, 4, 4, 0.5f, 0.5f, 2, 3};
    const auto z = peaked_logits(peak, V);
    std::vector<std::int32_t> tok(L, std::int32_t(V)), step(L);
    std::vector<std::vector<std::int32_t>> seen;
    workspace ws;
    heads::decode_options o;  // defaults: group strategy, G = 4
    const auto calls = heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, &seen}, o, ws, step);
    CHECK(calls == G);
    const std::vector<std::int32_t> expect_step{2, 2, 0, 0, 3, 3, 1, 1};
    CHECK(step == expect_step);
    // Each call sees exactly 2 more committed tokens, and committed tokens never change.
    REQUIRE(seen.size() == G);
    for (std::size_t s = 0; s < G; ++s) {
        std::size_t masked = 0;
        for (std::size_t i = 0; i < L; ++i) {
            masked += seen[s][i] == std::int32_t(V);
            if (s > 0 && seen[s - 1][i] != std::int32_t(V)) CHECK(seen[s][i] == seen[s - 1][i]);
        }
        CHECK(masked == L - 2 * s);
    }
    CHECK_THROWS_AS(([&] {
                        o.groups = 3;
                        std::fill(tok.begin(), tok.end(), std::int32_t(V));
                        heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws);
                    })(),
                    vlat::error);
}

TEST_CASE("Gumbel candidates sample softmax(z) at temperature 1 and are reproducible under a seed", "[heads][decoding]") {
    const std::size_t L = 3000, V = 3;
    std::vector<float> z(L * V);
    for (std::size_t i = 0; i < L; ++i) {
        z[i * V + 0] = 0.f;
        z[i * V + 1] = std::log(2.f);
        z[i * V + 2] = std::log(3.f);
    }
    workspace ws;
    heads::decode_options o;
    o.strategy = heads::unmask_strategy::parallel;
    o.temperature = 1.f;
    o.seed = 11;
    std::vector<std::int32_t> a(L, std::int32_t(V)), b(L, std::int32_t(V)), c(L, std::int32_t(V));
    heads::masked_decode(a, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws);
    heads::masked_decode(b, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws);
    o.seed = 12;
    heads::masked_decode(c, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws);
    CHECK(a == b);
    CHECK(a != c);
    std::vector<double> freq(V, 0);
    for (auto t : a) freq[std::size_t(t)] += 1.0 / L;
    // softmax = (1, 2, 3)/6; binomial std at n = 3000 is <= 0.0092, tolerance ~4 sigma.
    CHECK(freq[0] == Approx(1.0 / 6).margin(0.035));
    CHECK(freq[1] == Approx(2.0 / 6).margin(0.035));
    CHECK(freq[2] == Approx(3.0 / 6).margin(0.035));
}

TEST_CASE("masked_decode rejects bad tokens and allocates nothing after warm-up", "[heads][decoding]") {
    const std::size_t L = 8, V = 4;
    const auto z = peaked_logits({1, 2, 3, 4, 5, 6, 7, 8}, V);
    workspace ws;
    heads::decode_options o;
    std::vector<std::int32_t> tok(L, std::int32_t(V));
    tok[3] = 9;
    CHECK_THROWS_AS(heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws), vlat::error);
    std::fill(tok.begin(), tok.end(), std::int32_t(V));
    heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws);
    const auto n = ws.block_allocations();
    std::fill(tok.begin(), tok.end(), std::int32_t(V));
    heads::masked_decode(tok, V, std::int32_t(V), fixed_logits{&z, V, nullptr}, o, ws);
    CHECK(ws.block_allocations() == n);
    CHECK(heads::maskgit_cosine_ratio(0.f) == 1.f);
    CHECK(heads::maskgit_cosine_ratio(0.999999f) == Approx(1e-6).margin(1e-6));
}
