// action_tokenizer (DIVA VQ-VAE): gradients, encode/decode consistency, save/load, learning to
// reconstruct clustered chunks, and use as the codec of masked_diffusion_head.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstddef>
#include <vector>

#include "head_test_util.hpp"
#include "vlat/heads/action_tokenizer.hpp"
#include "vlat/heads/masked_diffusion.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t C = 4, A = 3, L = 2;
using small_tok = action_tokenizer<C, A, L, 8, 4, 8>;
using train_tok = action_tokenizer<C, A, L, 16, 8, 32>;
static_assert(action_codec<small_tok> && action_codec<train_tok>);
// The tokenizer as the codec of the diffusion head (DIVA: diffusion over VQ action tokens).
using diva_head = masked_diffusion_head<8, small_tok, 16, 2, 32, 1>;
static_assert(action_head<diva_head>);

// 8 prototype chunks with per-element noise 0.02.
tensor<float, A> clustered_chunks(std::size_t B, std::uint64_t seed) {
    rng proto(99), r(seed);
    std::vector<float> p(8 * C * A);
    proto.fill_uniform(p, -0.8f, 0.8f);
    tensor<float, A> x(B * C);
    for (std::size_t b = 0; b < B; ++b) {
        const std::size_t k = r.below(8);
        for (std::size_t i = 0; i < C * A; ++i) x.data()[b * C * A + i] = p[k * C * A + i] + 0.02f * r.normal();
    }
    return x;
}
}  // namespace

TEST_CASE("action_tokenizer: decoder and codebook gradients match finite differences", "[heads][tokenizer]") {
    small_tok t;
    rng r(1);
    t.init(r);
    rng(2).fill_uniform(t.vq.embed.value.span(), -0.5f, 0.5f);
    auto x = clustered_chunks(3, 3);
    // The straight-through estimator sends d recon / d z_q to z instead of to the code, so finite
    // differences of the encoder and of the codebook measure a different quantity (ids do not
    // move under a small step): those are frozen here; the straight-through and codebook
    // gradients are tested in vq_test and the encoder layers in the layer tests.
    for (auto* p : {&t.vq.embed.frozen, &t.time_embed.frozen, &t.action_type_embed.weight.frozen, &t.enc_conv1.weight.frozen,
                    &t.enc_conv1.bias.frozen, &t.enc_conv2.weight.frozen, &t.enc_conv2.bias.frozen})
        *p = true;
    workspace ws;
    std::vector<std::int32_t> ids(3 * L);
    auto loss = [&]() -> double {
        ws.reset();
        small_tok::cache c;
        return t.forward(x.cview(), ids, c, ws).total;
    };
    auto backward = [&]() {
        ws.reset();
        small_tok::cache c;
        t.forward(x.cview(), ids, c, ws);
        t.backward(c, ws);
    };
    grad_check_options o;
    o.abs_floor = 1e-2;
    test::require_passed(check_gradients(t, loss, backward, std::span<const grad_input>{}, o));

    SECTION("with the quantizer bypassed (z_q = z) the whole encoder-decoder chain matches") {
        t.visit_params([](std::string_view, auto& p) { p.frozen = false; });
        t.vq.embed.frozen = true;  // unused when bypassed
        t.bypass_quantizer = true;
        test::require_passed(check_gradients(t, loss, backward, std::span<const grad_input>{}, o));
    }
}

TEST_CASE("action_tokenizer: encode/decode reproduce the training forward; save/load", "[heads][tokenizer]") {
    small_tok t, u;
    test::randomize_params(t, 4);
    auto x = clustered_chunks(2, 5);
    workspace ws;
    std::vector<std::int32_t> ids(2 * L), one(L);
    small_tok::cache c;
    const auto terms = t.forward(x.cview(), ids, c, ws);
    CHECK(terms.total == Approx(terms.recon + terms.codebook + t.vq.cfg.beta * terms.commitment));
    // encode gives the forward's ids; decode(ids) gives a chunk whose error is the recon term.
    double se = 0;
    tensor<float, A> y(C);
    for (std::size_t b = 0; b < 2; ++b) {
        t.encode(x.cview().middle_rows(b * C, C), one, ws);
        CHECK(one[0] == ids[b * L]);
        CHECK(one[1] == ids[b * L + 1]);
        t.decode(one, y.view(), ws);
        for (std::size_t i = 0; i < C * A; ++i) se += std::pow(double(y.data()[i]) - x.data()[b * C * A + i], 2);
    }
    CHECK(se / double(2 * C * A) == Approx(terms.recon).epsilon(1e-5));
    CHECK(t.reconstruction_error(x.cview(), ws) == Approx(terms.recon).epsilon(1e-5));
    test::check_round_trip(t, u);
    t.encode(x.cview().middle_rows(0, C), one, ws);
    std::vector<std::int32_t> two(L);
    u.encode(x.cview().middle_rows(0, C), two, ws);
    CHECK(one == two);
    CHECK_THROWS_AS(t.decode(std::vector<std::int32_t>{0, 99}, y.view(), ws), vlat::error);
}

TEST_CASE("action_tokenizer learns to reconstruct clustered chunks through L tokens", "[heads][tokenizer]") {
    train_tok t;
    rng r(6);
    t.init(r);
    t.vq.cfg.dead_threshold = 0.1f;  // revive codes the encoder has moved away from
    test::adam opt;
    opt.lr = 3e-3f;
    workspace ws;
    std::vector<std::int32_t> ids(16 * L);
    auto first = clustered_chunks(64, 7);
    t.vq.cfg.decay = 0.9f;
    float f0 = 0, last = 0;
    for (int s = 0; s < 400; ++s) {
        auto x = clustered_chunks(16, 100 + s);
        ws.reset();
        train_tok::cache c;
        const auto l = t.forward(x.cview(), ids, c, ws);
        if (s == 0) f0 = l.total;
        last = l.recon;
        t.backward(c, ws);
        opt.step(t);
        t.update(c, r);
    }
    const double rec = t.reconstruction_error(first.cview(), ws);
    INFO("loss first " << f0 << ", last recon " << last << ", held-out reconstruction MSE " << rec);
    // Data variance is ~0.21 (U(-0.8, 0.8)); 8 prototypes through 16^2 token pairs fit far below it.
    CHECK(rec < 0.01);
}

TEST_CASE("masked_diffusion_head runs over action_tokenizer tokens", "[heads][tokenizer]") {
    diva_head h;
    rng r(8);
    h.init(r);
    h.codec.init(r);
    h.decoding = {unmask_strategy::group, 0, 2};
    tensor<float, 8> cond(3);
    rng(9).fill_uniform(cond.span(), -1.f, 1.f);
    tensor<float, A> chunk(C), target(C);
    workspace ws;
    h.predict(cond.cview(), chunk.view(), ws, r);
    // The prediction is the tokenizer's decoding of the diffusion's tokens.
    std::vector<std::int32_t> ids(L);
    h.decode_tokens(cond.cview(), 1, ids, h.decoding, ws);
    h.codec.decode(ids, target.view(), ws);
    CHECK(test::max_abs_diff(chunk.span(), target.span()) == 0.0);
    for (auto id : ids) CHECK((id >= 0 && id < 8));
}
