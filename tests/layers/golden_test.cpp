// Golden tests against PyTorch: fixtures written by scripts/golden/make_goldens.py (torch 1.13,
// fixed seeds) into tests/data/layers/. Each loads its parameters by name with io::load_params
// (strict, prefix "param."), runs forward and backward with L = sum(y * dy), and compares
//   rel = ||ours - torch||_2 / ||torch||_2
// with forward <= 1e-5 and gradients <= 1e-4. torch computes in float32 with its own summation
// order while vlat's reference kernels accumulate in double, so both sit within a few float32 ulps
// of the exact values; observed: forward <= 1.8e-7, gradients <= 4.4e-7 (worst over all fixtures),
// so the bounds leave a 50-200x margin.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "layer_test_util.hpp"
#include "vlat/io/params.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/layers/attention.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/lora.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/sequential.hpp"
#include "vlat/layers/time_embedding.hpp"
#include "vlat/layers/transformer_block.hpp"

using namespace vlat;

namespace {

constexpr double forward_tol = 1e-5, grad_tol = 1e-4;

double rel_l2(std::span<const float> a, std::span<const float> b) {
    REQUIRE(a.size() == b.size());
    return std::sqrt(test::nmse(a, b));
}

struct golden {
    io::safetensors_view file;
    explicit golden(const std::string& name)
        : file(io::safetensors_view::load(std::string(VLAT_TEST_DATA_DIR) + "/layers/" + name + ".safetensors")) {}
    std::vector<float> get(const std::string& name) const { return file.to_f32(name); }
    std::vector<std::uint8_t> flags(const std::string& name) const {
        auto v = get(name);
        return std::vector<std::uint8_t>(v.begin(), v.end());
    }
    template <class M>
    void load(M& m, std::vector<std::string> torch_only = {}) const {
        io::load_options o;
        o.prefix = "param.";
        o.ignore_prefixes = std::move(torch_only);
        auto rep = io::load_params(file, m, o);
        REQUIRE(rep.missing.empty());
    }
    // Every trainable parameter's grad against grad.<name>.
    template <class M>
    void check_param_grads(M& m) const {
        m.visit_params([&](std::string_view name, auto& p) {
            if (p.frozen) return;
            INFO("grad." << name);
            const auto want = get("grad." + std::string(name));
            if (name.ends_with("k_proj.bias")) {
                // Exactly zero: q . b_k shifts every score of a softmax row equally. Both sides are
                // rounding noise (torch's float32 sums leave up to ~1e-6), so compare absolutely.
                const std::vector<float> zero(want.size(), 0.f);
                CHECK(test::max_abs_diff(p.grad.span(), zero) <= 1e-5);
                CHECK(test::max_abs_diff(want, zero) <= 1e-5);
                return;
            }
            CHECK(rel_l2(p.grad.span(), want) <= grad_tol);
        });
    }
};

template <class L>
void check_row_layer(L& l, const golden& g) {
    constexpr std::size_t In = L::in_dim, Out = L::out_dim;
    auto x = g.get("input.x"), dy = g.get("input.dy");
    const std::size_t n = x.size() / In;
    std::vector<float> y(n * Out), dx(x.size());
    workspace ws;
    typename L::cache c;
    l.forward(matrix_view<const float, In>(x.data(), n), matrix_view<float, Out>(y.data(), n), c, ws);
    CHECK(rel_l2(y, g.get("output.y")) <= forward_tol);
    l.backward(c, matrix_view<const float, Out>(dy.data(), n), matrix_view<float, In>(dx.data(), n), ws);
    CHECK(rel_l2(dx, g.get("grad.x")) <= grad_tol);
    g.check_param_grads(l);
}

}  // namespace

TEST_CASE("golden: nn.Linear", "[layers][golden]") {
    golden g("linear");
    linear<6, 4> l;
    g.load(l);
    check_row_layer(l, g);
}

TEST_CASE("golden: nn.LayerNorm", "[layers][golden]") {
    golden g("layer_norm");
    layer_norm<8> l;
    g.load(l);
    check_row_layer(l, g);
}

TEST_CASE("golden: MLP with exact GELU", "[layers][golden]") {
    golden g("mlp");
    mlp<8, 16, 5, gelu_erf> m;
    g.load(m);
    check_row_layer(m, g);
}

TEST_CASE("golden: nn.Sequential names and values", "[layers][golden]") {
    golden g("sequential");
    sequential<linear<6, 10>, activation_layer<10, relu>, linear<10, 3>> s;
    g.load(s);
    check_row_layer(s, g);
}

TEST_CASE("golden: nn.MultiheadAttention self-attention under each mask", "[layers][golden][attention]") {
    golden g("attention");
    constexpr std::size_t D = 8, B = 2, T = 5;
    multi_head_attention<D, 2> a;
    g.load(a, {"param.in_proj_"});
    {
        multi_head_attention<D, 2> b;
        auto w = g.get("param.in_proj_weight"), bias = g.get("param.in_proj_bias");
        split_in_proj(w.data(), bias.data(), b);
        b.out_proj = a.out_proj;
        CHECK(test::state_dict(a) == test::state_dict(b));
    }
    auto x = g.get("input.x");
    auto ar = g.flags("input.ar"), valid = g.flags("input.valid");
    const std::pair<const char*, kernels::attention_mask> masks[] = {
        {"none", {}},
        {"causal", {kernels::mask_kind::causal}},
        {"prefix_lm", {kernels::mask_kind::prefix_lm, ar.data()}},
        {"padding", {kernels::mask_kind::none, nullptr, valid.data()}},
        {"causal_padding", {kernels::mask_kind::causal, nullptr, valid.data()}},
    };
    std::vector<float> dx_sum(x.size(), 0.f), dx(x.size()), y(x.size());
    workspace ws;
    for (const auto& [name, m] : masks) {
        INFO("mask " << name);
        decltype(a)::cache c;
        a.forward(matrix_view<const float, D>(x.data(), B * T), B, m, matrix_view<float, D>(y.data(), B * T), c, ws);
        CHECK(rel_l2(y, g.get(std::string("output.") + name)) <= forward_tol);
        auto dy = g.get(std::string("input.d") + name);
        a.backward(c, matrix_view<const float, D>(dy.data(), B * T), matrix_view<float, D>(dx.data(), B * T), ws);
        for (std::size_t i = 0; i < dx.size(); ++i) dx_sum[i] += dx[i];
    }
    CHECK(rel_l2(dx_sum, g.get("grad.x")) <= grad_tol);
    g.check_param_grads(a);  // accumulated over the five masks, as torch's one backward of the sum
}

TEST_CASE("golden: nn.MultiheadAttention cross-attention with kdim != embed_dim", "[layers][golden][attention]") {
    golden g("cross_attention");
    constexpr std::size_t D = 8, Dkv = 6, B = 2, Tq = 3, Tk = 6;
    multi_head_attention<D, 4, Dkv> a;
    g.load(a, {"param.in_proj_", "param.q_proj_weight", "param.k_proj_weight", "param.v_proj_weight"});
    auto x = g.get("input.x"), src = g.get("input.src"), dy = g.get("input.dy");
    auto valid = g.flags("input.valid");
    std::vector<float> y(x.size()), dx(x.size()), dsrc(src.size());
    workspace ws;
    decltype(a)::cache c;
    const kernels::attention_mask m{kernels::mask_kind::none, nullptr, valid.data()};
    a.forward_cross(matrix_view<const float, D>(x.data(), B * Tq), matrix_view<const float, Dkv>(src.data(), B * Tk), B, m,
                    matrix_view<float, D>(y.data(), B * Tq), c, ws);
    CHECK(rel_l2(y, g.get("output.y")) <= forward_tol);
    a.backward_cross(c, matrix_view<const float, D>(dy.data(), B * Tq), matrix_view<float, D>(dx.data(), B * Tq),
                     matrix_view<float, Dkv>(dsrc.data(), B * Tk), ws);
    CHECK(rel_l2(dx, g.get("grad.x")) <= grad_tol);
    CHECK(rel_l2(dsrc, g.get("grad.src")) <= grad_tol);
    g.check_param_grads(a);
}

TEST_CASE("golden: pre-LN transformer block with a causal mask", "[layers][golden][block]") {
    golden g("transformer_block");
    using blk_t = transformer_block<block_config<16, 4, 32, gelu_tanh>>;
    blk_t b;
    g.load(b, {"param.attn.in_proj_"});
    auto x = g.get("input.x"), dy = g.get("input.dy");
    std::vector<float> y(x.size()), dx(x.size());
    workspace ws;
    blk_t::cache c;
    blk_t::context ctx;
    ctx.batch = 2;
    ctx.mask = {kernels::mask_kind::causal};
    b.forward(matrix_view<const float, 16>(x.data(), 12), ctx, matrix_view<float, 16>(y.data(), 12), c, ws);
    CHECK(rel_l2(y, g.get("output.y")) <= forward_tol);
    b.backward(c, matrix_view<const float, 16>(dy.data(), 12), matrix_view<float, 16>(dx.data(), 12), {}, ws);
    CHECK(rel_l2(dx, g.get("grad.x")) <= grad_tol);
    g.check_param_grads(b);
}

TEST_CASE("golden: LoRA-wrapped linear with peft semantics", "[layers][golden][lora]") {
    golden g("lora_linear");
    lora_linear<6, 4, lora_config{.rank = 2, .alpha = 8}> l;
    g.load(l);
    check_row_layer(l, g);  // base layer frozen: only lora_A / lora_B grads are compared
    CHECK(l.base_layer.weight.grad[0] == 0.f);
}

TEST_CASE("golden: nn.Conv1d stride 2 padding 1", "[layers][golden][conv]") {
    golden g("conv1d");
    conv1d<3, 4, 3, 2, 1> cv;
    g.load(cv);
    auto x = g.get("input.x"), dy = g.get("input.dy");
    std::vector<float> y(2 * 4 * 4), dx(x.size());
    workspace ws;
    decltype(cv)::cache c;
    cv.forward(matrix_view<const float, 3>(x.data(), 16), 2, matrix_view<float, 4>(y.data(), 8), c, ws);
    CHECK(rel_l2(y, g.get("output.y")) <= forward_tol);
    cv.backward(c, matrix_view<const float, 4>(dy.data(), 8), matrix_view<float, 3>(dx.data(), 16), ws);
    CHECK(rel_l2(dx, g.get("grad.x")) <= grad_tol);
    g.check_param_grads(cv);
}

TEST_CASE("golden: patch embedding as Conv2d(kernel = stride = 4)", "[layers][golden][conv]") {
    golden g("patch_embedding");
    patch_embedding<3, 8, 8, 4, 8> pe;
    g.load(pe);
    auto img = g.get("input.img"), dy = g.get("input.dy");
    std::vector<float> y(2 * 4 * 8), dimg(img.size());
    workspace ws;
    decltype(pe)::cache c;
    pe.forward(matrix_view<const float, 192>(img.data(), 2), matrix_view<float, 8>(y.data(), 8), c, ws);
    CHECK(rel_l2(y, g.get("output.y")) <= forward_tol);
    pe.backward(c, matrix_view<const float, 8>(dy.data(), 8), matrix_view<float, 192>(dimg.data(), 2), ws);
    CHECK(rel_l2(dimg, g.get("grad.img")) <= grad_tol);
    g.check_param_grads(pe);
}

TEST_CASE("golden: openpi posemb_sincos", "[layers][golden][time]") {
    golden g("posemb_sincos");
    auto t = g.get("input.t");
    sinusoidal_time_embedding<16> te;
    std::vector<float> y(t.size() * 16);
    workspace ws;
    decltype(te)::cache c;
    te.forward(t, matrix_view<float, 16>(y.data(), t.size()), c, ws);
    CHECK(rel_l2(y, g.get("output.y")) <= forward_tol);
}
