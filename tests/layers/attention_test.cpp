// Tests for multi_head_attention: against a double-precision reference written out here, the
// gradient checker for self- and cross-attention under every mask, the KV cache, torch packing.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

#include "layer_test_util.hpp"
#include "vlat/layers/attention.hpp"
#include "vlat/layers/lora.hpp"

using namespace vlat;
using vlat::test::param_names;

namespace {

// y = MHA(x, src) in double with explicit loops; allowed(b, i, j) is the mask.
template <class Mha, class Allowed>
std::vector<double> reference_mha(const Mha& a, const std::vector<float>& x, const std::vector<float>& src, std::size_t B,
                                  std::size_t Tq, std::size_t Tk, Allowed allowed) {
    constexpr std::size_t D = Mha::in_dim, Dkv = Mha::kv_dim, H = Mha::n_heads, Dh = D / H;
    auto proj = [](const auto& lin, const std::vector<float>& in, std::size_t rows, std::size_t in_dim) {
        std::vector<double> out(rows * D);
        for (std::size_t r = 0; r < rows; ++r)
            for (std::size_t o = 0; o < D; ++o) {
                double s = lin.bias.value[o];
                for (std::size_t i = 0; i < in_dim; ++i) s += double(lin.weight.value[o * in_dim + i]) * in[r * in_dim + i];
                out[r * D + o] = s;
            }
        return out;
    };
    auto q = proj(a.q_proj, x, B * Tq, D), k = proj(a.k_proj, src, B * Tk, Dkv), v = proj(a.v_proj, src, B * Tk, Dkv);
    std::vector<float> att(B * Tq * D, 0.f);
    for (std::size_t b = 0; b < B; ++b)
        for (std::size_t h = 0; h < H; ++h)
            for (std::size_t i = 0; i < Tq; ++i) {
                std::vector<double> p(Tk, 0.0);
                double mx = -std::numeric_limits<double>::infinity();
                for (std::size_t j = 0; j < Tk; ++j) {
                    if (!allowed(b, i, j)) continue;
                    double s = 0;
                    for (std::size_t d = 0; d < Dh; ++d) s += q[(b * Tq + i) * D + h * Dh + d] * k[(b * Tk + j) * D + h * Dh + d];
                    p[j] = s / std::sqrt(double(Dh));
                    mx = std::max(mx, p[j]);
                }
                double z = 0;
                for (std::size_t j = 0; j < Tk; ++j) z += allowed(b, i, j) ? (p[j] = std::exp(p[j] - mx)) : (p[j] = 0);
                for (std::size_t d = 0; d < Dh; ++d) {
                    double o = 0;
                    for (std::size_t j = 0; j < Tk; ++j) o += p[j] * v[(b * Tk + j) * D + h * Dh + d];
                    att[(b * Tq + i) * D + h * Dh + d] = z > 0 ? float(o / z) : 0.f;
                }
            }
    auto y = proj(a.out_proj, att, B * Tq, D);
    return y;
}

struct mask_case {
    const char* name;
    kernels::attention_mask mask;
};

}  // namespace

TEST_CASE("multi_head_attention: self-attention matches the reference under each mask", "[layers][attention]") {
    constexpr std::size_t D = 8, H = 2, B = 2, T = 5;
    multi_head_attention<D, H> a;
    rng r(test::test_seed(40));
    a.init(r);
    auto x = test::random_vector(B * T * D, 41);
    const std::uint8_t ar[B * T] = {0, 0, 1, 0, 1, /**/ 0, 1, 1, 0, 0};
    const std::uint8_t valid[B * T] = {1, 1, 1, 0, 1, /**/ 1, 1, 1, 1, 0};
    const mask_case cases[] = {
        {"none", {}},
        {"causal", {kernels::mask_kind::causal}},
        {"prefix_lm", {kernels::mask_kind::prefix_lm, ar}},
        {"key padding", {kernels::mask_kind::none, nullptr, valid}},
        {"causal + padding", {kernels::mask_kind::causal, nullptr, valid}},
    };
    for (const auto& mc : cases) {
        INFO("mask " << mc.name);
        std::vector<float> y(B * T * D);
        workspace ws;
        decltype(a)::cache c;
        a.forward(matrix_view<const float, D>(x.data(), B * T), B, mc.mask, matrix_view<float, D>(y.data(), B * T), c, ws);
        const kernels::attention_shape s{B, H, T, T, D / H};
        auto want = reference_mha(a, x, x, B, T, T, [&](std::size_t b, std::size_t i, std::size_t j) {
            return mc.mask.allowed(s, b, i, j);
        });
        for (std::size_t i = 0; i < y.size(); ++i) CHECK(y[i] == Approx(want[i]).margin(1e-5));  // float32 GEMMs of depth 8
    }
}

TEST_CASE("multi_head_attention: gradient check, self-attention with each mask", "[layers][attention][grad]") {
    constexpr std::size_t D = 8, H = 2, B = 2, T = 4;
    const std::uint8_t ar[B * T] = {0, 0, 1, 1, /**/ 0, 1, 0, 1};
    const std::uint8_t valid[B * T] = {1, 0, 1, 1, /**/ 1, 1, 1, 0};
    const mask_case cases[] = {
        {"none", {}},
        {"causal", {kernels::mask_kind::causal}},
        {"prefix_lm", {kernels::mask_kind::prefix_lm, ar}},
        {"causal + padding", {kernels::mask_kind::causal, nullptr, valid}},
    };
    for (const auto& mc : cases) {
        INFO("mask " << mc.name);
        multi_head_attention<D, H> a;
        rng r(test::test_seed(50));
        a.init(r);
        auto x = test::random_vector(B * T * D, 51), dy = test::random_vector(B * T * D, 52);
        std::vector<float> y(B * T * D), dx(B * T * D);
        workspace ws;
        auto fwd = [&](decltype(a)::cache& c) {
            ws.reset();
            a.forward(matrix_view<const float, D>(x.data(), B * T), B, mc.mask, matrix_view<float, D>(y.data(), B * T), c, ws);
        };
        auto loss = [&] {
            decltype(a)::cache c;
            fwd(c);
            double s = 0;
            for (std::size_t i = 0; i < y.size(); ++i) s += double(dy[i]) * y[i];
            return s;
        };
        auto backward = [&] {
            decltype(a)::cache c;
            fwd(c);
            a.backward(c, matrix_view<const float, D>(dy.data(), B * T), matrix_view<float, D>(dx.data(), B * T), ws);
        };
        const grad_input in[] = {{"x", x, dx}};
        test::require_passed(check_gradients(a, loss, backward, std::span<const grad_input>(in)));
    }
}

TEST_CASE("multi_head_attention: cross-attention of another width, gradients to both inputs", "[layers][attention][grad]") {
    constexpr std::size_t D = 8, H = 4, Dkv = 6, B = 2, Tq = 3, Tk = 5;
    multi_head_attention<D, H, Dkv> a;
    rng r(test::test_seed(60));
    a.init(r);
    auto x = test::random_vector(B * Tq * D, 61), src = test::random_vector(B * Tk * Dkv, 62);
    auto dy = test::random_vector(B * Tq * D, 63);
    const std::uint8_t valid[B * Tk] = {1, 1, 0, 1, 1, /**/ 1, 1, 1, 1, 0};
    const kernels::attention_mask m{kernels::mask_kind::none, nullptr, valid};
    std::vector<float> y(B * Tq * D), dx(B * Tq * D), dsrc(B * Tk * Dkv);
    workspace ws;
    auto fwd = [&](decltype(a)::cache& c) {
        ws.reset();
        a.forward_cross(matrix_view<const float, D>(x.data(), B * Tq), matrix_view<const float, Dkv>(src.data(), B * Tk), B,
                        m, matrix_view<float, D>(y.data(), B * Tq), c, ws);
    };
    {
        decltype(a)::cache c;
        fwd(c);
        const kernels::attention_shape s{B, H, Tq, Tk, D / H};
        auto want = reference_mha(a, x, src, B, Tq, Tk, [&](std::size_t b, std::size_t i, std::size_t j) { return m.allowed(s, b, i, j); });
        for (std::size_t i = 0; i < y.size(); ++i) CHECK(y[i] == Approx(want[i]).margin(1e-5));
    }
    auto loss = [&] {
        decltype(a)::cache c;
        fwd(c);
        double s = 0;
        for (std::size_t i = 0; i < y.size(); ++i) s += double(dy[i]) * y[i];
        return s;
    };
    auto backward = [&] {
        decltype(a)::cache c;
        fwd(c);
        a.backward_cross(c, matrix_view<const float, D>(dy.data(), B * Tq), matrix_view<float, D>(dx.data(), B * Tq),
                         matrix_view<float, Dkv>(dsrc.data(), B * Tk), ws);
    };
    const grad_input in[] = {{"x", x, dx}, {"src", src, dsrc}};
    auto rep = check_gradients(a, loss, backward, std::span<const grad_input>(in));
    test::require_passed(rep);
    CHECK(rep.find("k_proj.weight") != nullptr);
    CHECK(test::param_shapes(a)["k_proj.weight"] == std::vector<std::size_t>{D, Dkv});
}

TEST_CASE("multi_head_attention: a projected KV cache reproduces cross-attention across calls", "[layers][attention]") {
    constexpr std::size_t D = 16, H = 4, Dkv = 12, B = 2, Tq = 8, Tk = 10;
    multi_head_attention<D, H, Dkv> a;
    rng r(70);
    a.init(r);
    auto src = test::random_vector(B * Tk * Dkv, 71);
    decltype(a)::kv_cache kv;
    workspace ws;
    a.project_kv(matrix_view<const float, Dkv>(src.data(), B * Tk), B, kv, ws);
    CHECK(kv.tokens == Tk);
    for (int step = 0; step < 3; ++step) {
        auto x = test::random_vector(B * Tq * D, 72 + step);
        std::vector<float> y1(B * Tq * D), y2(B * Tq * D);
        const std::size_t used = ws.used();
        a.forward_cached(matrix_view<const float, D>(x.data(), B * Tq), kv, {}, matrix_view<float, D>(y1.data(), B * Tq), ws);
        CHECK(ws.used() == used);  // scratch released
        decltype(a)::cache c;
        a.forward_cross(matrix_view<const float, D>(x.data(), B * Tq), matrix_view<const float, Dkv>(src.data(), B * Tk), B, {},
                        matrix_view<float, D>(y2.data(), B * Tq), c, ws);
        CHECK(test::max_abs_diff(y1, y2) == 0.0);  // identical arithmetic on identical operands
    }
}

TEST_CASE("multi_head_attention: names, torch in_proj packing, round trip, shape errors", "[layers][attention][io]") {
    constexpr std::size_t D = 4;
    multi_head_attention<D, 2> a, b;
    test::randomize_params(a, 80);
    CHECK(param_names(a) == std::vector<std::string>{"q_proj.weight", "q_proj.bias", "k_proj.weight", "k_proj.bias",
                                                     "v_proj.weight", "v_proj.bias", "out_proj.weight", "out_proj.bias"});
    std::vector<float> w(3 * D * D), bias(3 * D);
    join_in_proj(a, w.data(), bias.data());
    CHECK(w[D * D] == a.k_proj.weight.value[0]);
    CHECK(bias[2 * D + 1] == a.v_proj.bias.value[1]);
    split_in_proj(w.data(), bias.data(), b);
    b.out_proj = a.out_proj;
    CHECK(test::state_dict(a) == test::state_dict(b));
    multi_head_attention<D, 2> c;
    test::check_round_trip(a, c);
    // LoRA-wrapped projections exchange their base layers' weights.
    multi_head_attention<D, 2, D, lora_dense<lora_config{.rank = 2, .alpha = 2}>::type> la;
    split_in_proj(w.data(), bias.data(), la);
    CHECK(std::equal(w.begin() + D * D, w.begin() + 2 * D * D, la.k_proj.base_layer.weight.value.begin()));
    std::vector<float> w2(w.size()), b2(bias.size());
    join_in_proj(la, w2.data(), b2.data());
    CHECK(w2 == w);
    CHECK(b2 == bias);
    float x[12] = {}, y[12] = {};
    workspace ws;
    decltype(a)::cache cc;
    REQUIRE_THROWS_WITH(a.forward(matrix_view<const float, D>(x, 3), 2, {}, matrix_view<float, D>(y, 3), cc, ws),
                        Catch::Contains("multiples of batch 2"));
}
