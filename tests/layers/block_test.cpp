// Tests for transformer_block: gradient checks for each configuration (plain, cross-attention,
// FiLM, adaRMS, LoRA), context gradients, the KV-cache inference path, names.
#include <catch2/catch.hpp>

#include "layer_test_util.hpp"
#include "vlat/layers/transformer_block.hpp"

using namespace vlat;
using vlat::test::param_names;

namespace {

// Gradient check of a block over x, the cross source and the condition (whichever Cfg uses).
template <class Block>
grad_check_report check_block(Block& blk, std::size_t B, std::size_t T, std::size_t Tc, const kernels::attention_mask& mask,
                              std::uint64_t seed) {
    constexpr std::size_t D = Block::D, Dc = Block::cross_dim, Dk = Block::cond_dim;
    auto x = test::random_vector(B * T * D, seed), dy = test::random_vector(B * T * D, seed + 1);
    auto src = test::random_vector(B * Tc * Dc, seed + 2), cond = test::random_vector(B * Dk, seed + 3);
    std::vector<float> y(B * T * D), dx(x.size()), dsrc(src.size()), dcond(cond.size());
    workspace ws;
    auto fwd = [&](typename Block::cache& c) {
        ws.reset();
        typename Block::context ctx;
        ctx.batch = B;
        ctx.mask = mask;
        ctx.cross = matrix_view<const float, Dc>(src.data(), B * Tc);
        ctx.cond = matrix_view<const float, Dk>(cond.data(), B);
        blk.forward(matrix_view<const float, D>(x.data(), B * T), ctx, matrix_view<float, D>(y.data(), B * T), c, ws);
    };
    auto loss = [&] {
        typename Block::cache c;
        fwd(c);
        double s = 0;
        for (std::size_t i = 0; i < y.size(); ++i) s += double(dy[i]) * y[i];
        return s;
    };
    auto backward = [&] {
        typename Block::cache c;
        fwd(c);
        typename Block::context_grad g{matrix_view<float, Dc>(dsrc.data(), B * Tc), matrix_view<float, Dk>(dcond.data(), B)};
        blk.backward(c, matrix_view<const float, D>(dy.data(), B * T), matrix_view<float, D>(dx.data(), B * T), g, ws);
    };
    std::vector<grad_input> in{{"x", x, dx}};
    if constexpr (Block::has_cross) in.push_back({"cross", src, dsrc});
    if constexpr (Block::conditioned) in.push_back({"cond", cond, dcond});
    return check_gradients(blk, loss, backward, std::span<const grad_input>(in));
}

// Non-zero modulation so that FiLM/adaRMS terms are exercised (they are zero-initialised).
template <class Block>
void randomize(Block& b, std::uint64_t seed) {
    rng r(seed);
    b.init(r);
    test::randomize_params(b, seed + 1, -0.4f, 0.4f);
    b.visit_params([](std::string_view name, auto& p) {
        if (name.find("norm") != std::string_view::npos && name.ends_with(".weight") && name.find("film") == std::string_view::npos &&
            name.find("dense") == std::string_view::npos)
            for (std::size_t i = 0; i < p.size(); ++i) p.value[i] += 1.f;  // norm gains near 1
    });
}

}  // namespace

TEST_CASE("transformer_block: plain pre-LN block, gradient check and names", "[layers][block][grad]") {
    using cfg = block_config<8, 2, 16, gelu_tanh>;
    transformer_block<cfg> b;
    randomize(b, 100);
    STATIC_REQUIRE(trainable<transformer_block<cfg>>);
    test::require_passed(check_block(b, 2, 3, 1, {kernels::mask_kind::causal}, 101));
    test::require_passed(check_layer_gradients(b, 4, 102));
    CHECK(param_names(b) == std::vector<std::string>{
                                "norm1.weight", "norm1.bias", "attn.q_proj.weight", "attn.q_proj.bias", "attn.k_proj.weight",
                                "attn.k_proj.bias", "attn.v_proj.weight", "attn.v_proj.bias", "attn.out_proj.weight",
                                "attn.out_proj.bias", "norm2.weight", "norm2.bias", "mlp.fc1.weight", "mlp.fc1.bias",
                                "mlp.fc2.weight", "mlp.fc2.bias"});
    transformer_block<cfg> copy;
    test::check_round_trip(b, copy);
}

TEST_CASE("transformer_block: cross-attention with RMSNorm, gradients to the source", "[layers][block][grad]") {
    using cfg = block_config<8, 2, 12, silu, norm_kind::rms_norm, true, 6>;
    transformer_block<cfg> b;
    randomize(b, 110);
    test::require_passed(check_block(b, 2, 3, 4, {}, 111));
    auto names = param_names(b);
    CHECK(std::find(names.begin(), names.end(), "cross_attn.k_proj.weight") != names.end());
    CHECK(std::find(names.begin(), names.end(), "norm_cross.weight") != names.end());
}

TEST_CASE("transformer_block: FiLM conditioning, gradients to the condition", "[layers][block][grad]") {
    using cfg = block_config<8, 2, 12, gelu_erf, norm_kind::layer_norm, false, 8, conditioning::film, 5>;
    transformer_block<cfg> b;
    randomize(b, 120);
    test::require_passed(check_block(b, 2, 3, 1, {}, 121));
    CHECK(test::param_shapes(b)["norm1.film.weight"] == std::vector<std::size_t>{16, 5});
}

TEST_CASE("transformer_block: adaRMS (pi0.5) with cross-attention and LoRA", "[layers][block][grad]") {
    using cfg = block_config<8, 2, 12, gelu_tanh, norm_kind::rms_norm, true, 8, conditioning::ada_rms, 4,
                             lora_config{.rank = 2, .alpha = 4}>;
    transformer_block<cfg> b;
    randomize(b, 130);
    // LoRA leaves the base frozen: the check covers adapters, norms' modulation and inputs.
    test::require_passed(check_block(b, 2, 3, 5, {kernels::mask_kind::causal}, 131));
    auto shapes = test::param_shapes(b);
    CHECK(shapes["norm1.dense.weight"] == std::vector<std::size_t>{24, 4});
    CHECK(shapes.count("attn.q_proj.lora_A.weight") == 1);
    CHECK(shapes.count("mlp.fc2.base_layer.weight") == 1);
    CHECK(shapes.count("norm1.weight") == 0);  // adaRMS norms carry no affine weight
}

TEST_CASE("transformer_block: a zero-initialised condition leaves the plain block", "[layers][block]") {
    using plain = block_config<8, 2, 16>;
    using film = block_config<8, 2, 16, gelu_erf, norm_kind::layer_norm, false, 8, conditioning::film, 3>;
    transformer_block<plain> a;
    transformer_block<film> b;
    rng r(140);
    a.init(r);
    rng r2(141);
    b.init(r2);
    // Same weights except b's zero FiLM projections.
    auto s = test::state_dict(a);
    b.visit_params([&](std::string_view name, auto& p) {
        auto it = s.find(std::string(name));
        if (it != s.end()) std::copy(it->second.begin(), it->second.end(), p.value.begin());
    });
    auto x = test::random_vector(6 * 8, 142), cond = test::random_vector(2 * 3, 143);
    std::vector<float> ya(48), yb(48);
    workspace ws;
    decltype(a)::cache ca;
    decltype(b)::cache cb;
    decltype(a)::context xa;
    xa.batch = 2;
    a.forward(matrix_view<const float, 8>(x.data(), 6), xa, matrix_view<float, 8>(ya.data(), 6), ca, ws);
    decltype(b)::context xb;
    xb.batch = 2;
    xb.cond = matrix_view<const float, 3>(cond.data(), 2);
    b.forward(matrix_view<const float, 8>(x.data(), 6), xb, matrix_view<float, 8>(yb.data(), 6), cb, ws);
    CHECK(test::max_abs_diff(ya, yb) == 0.0);
}

TEST_CASE("transformer_block: KV-cache inference equals the full forward", "[layers][block]") {
    using cfg = block_config<16, 4, 32, gelu_tanh, norm_kind::layer_norm, true, 12, conditioning::ada_rms, 6>;
    transformer_block<cfg> b;
    randomize(b, 150);
    constexpr std::size_t B = 2, T = 8, Tc = 10;
    auto src = test::random_vector(B * Tc * 12, 151), cond = test::random_vector(B * 6, 152);
    decltype(b)::context ctx;
    ctx.batch = B;
    ctx.cross = matrix_view<const float, 12>(src.data(), B * Tc);
    ctx.cond = matrix_view<const float, 6>(cond.data(), B);
    workspace ws;
    decltype(b)::cross_t::kv_cache kv;
    b.project_cross(ctx.cross, B, kv, ws);
    for (int step = 0; step < 3; ++step) {
        auto x = test::random_vector(B * T * 16, 153 + step);
        std::vector<float> y1(x.size()), y2(x.size());
        const auto used = ws.used();
        b.forward_cached(matrix_view<const float, 16>(x.data(), B * T), ctx, kv, matrix_view<float, 16>(y1.data(), B * T), ws);
        CHECK(ws.used() == used);
        decltype(b)::cache c;
        b.forward(matrix_view<const float, 16>(x.data(), B * T), ctx, matrix_view<float, 16>(y2.data(), B * T), c, ws);
        CHECK(test::max_abs_diff(y1, y2) == 0.0);
    }
}

TEST_CASE("transformer_block: cached inference allocates nothing after the first call", "[layers][block]") {
    using cfg = block_config<16, 4, 32, gelu_tanh, norm_kind::rms_norm, true, 12, conditioning::ada_rms, 6>;
    transformer_block<cfg> b;
    rng r(160);
    b.init(r);
    constexpr std::size_t B = 1, T = 8, Tc = 20;
    auto src = test::random_vector(B * Tc * 12, 161), cond = test::random_vector(B * 6, 162), x = test::random_vector(B * T * 16, 163);
    std::vector<float> y(x.size());
    decltype(b)::context ctx;
    ctx.batch = B;
    ctx.cond = matrix_view<const float, 6>(cond.data(), B);
    workspace ws;
    decltype(b)::cross_t::kv_cache kv;
    b.project_cross(matrix_view<const float, 12>(src.data(), B * Tc), B, kv, ws);
    b.forward_cached(matrix_view<const float, 16>(x.data(), B * T), ctx, kv, matrix_view<float, 16>(y.data(), B * T), ws);
    ws.reset();
    const auto allocs = ws.block_allocations();
    for (int step = 0; step < 10; ++step)  // a flow head's 10 Euler steps
        b.forward_cached(matrix_view<const float, 16>(x.data(), B * T), ctx, kv, matrix_view<float, 16>(y.data(), B * T), ws);
    CHECK(ws.block_allocations() == allocs);
}
