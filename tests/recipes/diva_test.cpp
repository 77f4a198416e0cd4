// DIVA: stage-1 tokenizer round trip, the three decoders through the policy's decode path
// (SGU one whole group per step, never re-masking; STU most confident first; PD one step;
// determinism under a seed), the three losses falling on a tiny model, gradient checks of the
// new backward paths (L_ce through the code rows, L_recon's three terms, both policy heads).
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/heads/action_tokenizer.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/recipes/diva.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/optim.hpp"

using namespace vlat;
using namespace vlat::test;

namespace {

// 8x8 frames in 4x4 patches, D = 16, 1 block, 3 words + 4 action positions, no CLS; chunk 4 x 7,
// 4 tokens over 8 codes (one step per token).
constexpr std::size_t Dm = 16, C = 4, A = 7, Lw = 3, La = 4, K = 8;
using bb_cfg = policies::backbone_config<Dm, 2, 32, 1, Lw + La, 0, 1, false, false, gelu_erf, 8, 4, 8>;
using bb_t = policies::backbone<bb_cfg>;
using tok_t = heads::action_tokenizer<C, A, La, K, 4, 8>;
using conv_t = heads::diva_conv_head<Dm, La, C, A, 8>;
using flow_t = heads::diva_flow_head<heads::flow_matching_head<Dm, C, A, 8, 2, 16, 1>>;
using conv_model = recipes::diva<bb_t, tok_t, conv_t, Lw>;
using flow_model = recipes::diva<bb_t, tok_t, flow_t, Lw>;

policies::word_tokenizer tiny_tokenizer() { return policies::word_tokenizer(std::vector<std::string>{"pick up the bowl", "open drawer"}); }

template <class M>
typename M::batch random_batch(std::size_t B, std::uint64_t seed) {
    typename M::batch b;
    b.resize(B);
    b.image = random_vector(b.image.size(), seed, 0.f, 1.f);
    b.proprio = random_vector(b.proprio.size(), seed + 1);
    b.actions = random_vector(b.actions.size(), seed + 2, -0.8f, 0.8f);
    for (std::size_t i = 0; i < b.text.size(); ++i) {
        b.text[i] = std::int32_t(2 + (i * 3 + seed) % 4);
        b.text_valid[i] = i % Lw != Lw - 1 || i % 2 == 0;
    }
    return b;
}

// 16 words (ids 2..15 besides <pad> and <unk>), for models whose K = 8 codes are words.
policies::word_tokenizer wide_tokenizer() {
    return policies::word_tokenizer(std::vector<std::string>{"pick up the bowl", "open drawer", "a b c d e f g h"});
}
// The instruction words random_batch uses (ids 2..5 of wide_tokenizer).
std::vector<std::string> batch_texts() {
    const auto tok = wide_tokenizer();
    std::string t;
    for (std::int32_t i = 2; i < 6; ++i) t += tok.word(i) + " ";
    return {t};
}

template <class M>
M make_model(std::uint64_t seed, recipes::diva_mode mode, bool word_codes = false) {
    recipes::diva_config dc;
    dc.mode = mode;
    if (word_codes) dc.code_words = recipes::least_used_words(wide_tokenizer(), batch_texts(), M::K);
    M m(word_codes ? wide_tokenizer() : tiny_tokenizer(), dc);
    rng r(seed);
    m.init(r);
    // Larger token rows and positions than the N(0, 0.02) default: their gradients then sit well
    // above the checker's absolute floor, and the code logits are far from uniform.
    r.fill_normal(m.backbone.pos_embed.value.span(), 0.f, 0.5f);
    r.fill_normal(m.backbone.text_embed.weight.value.span(), 0.f, 0.5f);
    r.fill_normal(m.backbone.lm_head_weight.value.span(), 0.f, 0.5f);
    r.fill_normal(m.action_tokenizer.vq.embed.value.span(), 0.f, 0.5f);
    m.freeze_tokenizer_encoder();
    return m;
}

template <class M>
grad_check_report check_model(M& m, const typename M::batch& b, double eps) {
    workspace ws;
    typename M::stop_gradient_sides sg;  // sg[H_A], sg[H'_A] held at the unperturbed point
    auto loss = [&] {
        ws.reset();
        rng noise(5);  // the same mask and flow draws in every evaluation: a fixed objective
        return double(m.eval_losses(b, ws, noise, sg).total);
    };
    loss();
    auto backward = [&] {
        ws.reset();
        rng noise(5);
        m.loss_and_backward(b, ws, noise);
    };
    grad_check_options o;
    o.eps = eps;
    o.abs_floor = 2e-2;
    return check_gradients(m, loss, backward, std::span<const grad_input>{}, o);
}

// Smooth chunks: a few prototypes (ramps and sines per dim) with small noise.
std::vector<float> smooth_chunks(std::size_t n, std::uint64_t seed) {
    rng r(seed);
    std::vector<float> x(n * C * A);
    for (std::size_t b = 0; b < n; ++b) {
        const std::size_t proto = b % 6;
        for (std::size_t c = 0; c < C; ++c)
            for (std::size_t a = 0; a < A; ++a)
                x[(b * C + c) * A + a] = 0.6f * std::sin(0.7f * float(proto + 1) * float(a + 1) + 0.4f * float(c) * float(proto % 3)) +
                                         0.02f * r.normal();
    }
    return x;
}

double softmax_max(const float* z, std::size_t V) {
    double mx = z[0], s = 0;
    for (std::size_t v = 1; v < V; ++v) mx = std::max(mx, double(z[v]));
    for (std::size_t v = 0; v < V; ++v) s += std::exp(double(z[v]) - mx);
    return 1.0 / s;
}

}  // namespace

TEST_CASE("diva: the stage-1 tokenizer reconstructs the chunks it was trained on", "[recipes]") {
    heads::action_tokenizer<C, A, La, 32, 8, 16> t;  // 32 codes: room for the 24 (prototype, step) vectors
    rng r(test_seed(1));
    t.init(r);
    const auto x = smooth_chunks(96, test_seed(2));
    recipes::tokenizer_training o;
    o.batch = 16;
    o.warmup = 100;
    o.min_steps = 300;
    o.max_steps = 1500;
    o.lr = 3e-3;
    const auto rep = recipes::train_action_tokenizer(t, matrix_view<const float, A>(x.data(), 96 * C), o, r);
    double var = 0;
    for (float v : x) var += double(v) * v / double(x.size());
    INFO("steps " << rep.steps << ", MSE " << rep.mse << ", data mean square " << var << ", bins MSE " << rep.bins_mse
                  << ", codes used " << rep.used_fraction);
    // 6 prototypes x 4 steps through 32 codes: well under a tenth of the data's mean square.
    CHECK(rep.mse < 0.1 * var);
    CHECK(rep.bins_mse < 1e-5);  // half an interval of 2/255 at most
    CHECK(rep.curve.size() >= 2);
}

TEST_CASE("diva: SGU commits exactly one whole group per step and never re-masks", "[recipes]") {
    auto m = make_model<conv_model>(test_seed(3), recipes::diva_mode::latent);
    const auto b = random_batch<conv_model>(1, test_seed(4));
    workspace ws;
    for (std::size_t G : {std::size_t(2), std::size_t(4)}) {
        heads::decode_options opt{heads::unmask_strategy::group, 0, G};
        std::vector<std::vector<std::int32_t>> seen;
        std::vector<std::int32_t> codes(La), step_of(La);
        const auto calls = m.decode_codes(b, 0, codes, opt, ws,
                                          [&](std::span<const std::int32_t> cur, dmatrix_view<const float>) {
                                              seen.emplace_back(cur.begin(), cur.end());
                                          },
                                          step_of);
        seen.push_back(codes);
        REQUIRE(calls == G);
        REQUIRE(seen.size() == G + 1);
        const std::size_t glen = La / G;
        for (std::size_t s = 0; s < G; ++s) {
            std::vector<std::size_t> changed;
            for (std::size_t i = 0; i < La; ++i) {
                if (seen[s][i] != std::int32_t(K)) CHECK(seen[s + 1][i] == seen[s][i]);  // never re-masked or changed
                if (seen[s][i] != seen[s + 1][i]) changed.push_back(i);
            }
            REQUIRE(changed.size() == glen);
            CHECK(changed.front() % glen == 0);
            CHECK(changed.back() == changed.front() + glen - 1);  // one whole consecutive group
        }
        for (std::size_t i = 0; i < La; ++i) {
            CHECK(codes[i] >= 0);
            CHECK(codes[i] < std::int32_t(K));
            CHECK(step_of[i] == step_of[i - i % glen]);
        }
    }
}

TEST_CASE("diva: STU commits the most confident masked token, PD finishes in one step", "[recipes]") {
    auto m = make_model<conv_model>(test_seed(5), recipes::diva_mode::latent);
    const auto b = random_batch<conv_model>(1, test_seed(6));
    workspace ws;
    heads::decode_options stu{heads::unmask_strategy::token, 0, 4};
    std::vector<std::vector<std::int32_t>> seen;
    std::vector<std::vector<double>> conf;
    std::vector<std::int32_t> codes(La);
    const auto calls = m.decode_codes(b, 0, codes, stu, ws, [&](std::span<const std::int32_t> cur, dmatrix_view<const float> z) {
        seen.emplace_back(cur.begin(), cur.end());
        std::vector<double> c(La);
        for (std::size_t i = 0; i < La; ++i) c[i] = softmax_max(z.row(i), K);
        conf.push_back(c);
    });
    seen.push_back(codes);
    REQUIRE(calls == La);
    for (std::size_t s = 0; s < La; ++s) {
        std::size_t j = La;
        for (std::size_t i = 0; i < La; ++i)
            if (seen[s][i] != seen[s + 1][i]) {
                REQUIRE(j == La);  // exactly one token per step
                j = i;
            }
        REQUIRE(j < La);
        for (std::size_t i = 0; i < La; ++i)
            if (seen[s][i] == std::int32_t(K)) CHECK(conf[s][j] >= conf[s][i]);
    }
    heads::decode_options pd{heads::unmask_strategy::parallel, 0, 4};
    std::vector<std::int32_t> one(La);
    CHECK(m.decode_codes(b, 0, one, pd, ws) == 1);
    for (auto c : one) CHECK(c != std::int32_t(K));
    // PD's tokens are the argmax of the all-MASK logits, which is also STU's first call.
    for (std::size_t i = 0; i < La; ++i)
        if (seen[0][i] == std::int32_t(K) && seen[1][i] != std::int32_t(K)) CHECK(one[i] == seen[1][i]);
}

TEST_CASE("diva: the three decoders are deterministic under a seed", "[recipes]") {
    auto m = make_model<flow_model>(test_seed(7), recipes::diva_mode::latent);
    const auto b = random_batch<flow_model>(2, test_seed(8));
    for (auto st : {heads::unmask_strategy::parallel, heads::unmask_strategy::token, heads::unmask_strategy::group}) {
        heads::decode_options opt{st, 0, 2};
        opt.temperature = 1.f;  // sampled candidates: the seed matters
        std::vector<float> y1(2 * C * A), y2(2 * C * A), y3(2 * C * A);
        workspace ws;
        rng r1(11), r2(11), r3(12);
        m.predict(b, {y1.data(), 2 * C}, ws, r1, 1.f, &opt);
        m.predict(b, {y2.data(), 2 * C}, ws, r2, 1.f, &opt);
        m.predict(b, {y3.data(), 2 * C}, ws, r3, 1.f, &opt);
        CHECK(y1 == y2);
        CHECK(y1 != y3);
    }
    // The tokens mode decodes through the tokenizer: deterministic with temperature 0.
    auto t = make_model<conv_model>(test_seed(9), recipes::diva_mode::tokens);
    const auto bt = random_batch<conv_model>(1, test_seed(10));
    std::vector<float> z1(C * A), z2(C * A);
    workspace ws;
    rng q1(1), q2(2);
    t.predict(bt, {z1.data(), C}, ws, q1);
    t.predict(bt, {z2.data(), C}, ws, q2);
    CHECK(z1 == z2);
}

TEST_CASE("diva: gradients of L_ce + L_recon + L_reg check end to end", "[recipes]") {
    SECTION("convolutional head") {
        auto m = make_model<conv_model>(test_seed(11), recipes::diva_mode::latent);
        const auto b = random_batch<conv_model>(2, test_seed(12));
        const auto rep = check_model(m, b, 1e-2);
        INFO(rep.str());
        CHECK(rep.passed());
        REQUIRE(rep.find("backbone.lm_head.weight"));
        REQUIRE(rep.find("backbone.text_embed.weight"));
        REQUIRE(rep.find("latent_proj.weight"));
        REQUIRE(rep.find("action_tokenizer.decoder.expand.weight"));
        REQUIRE(rep.find("head.conv.weight"));
        CHECK(!rep.find("action_tokenizer.encoder.conv1.weight"));  // frozen: the codes stay fixed
    }
    SECTION("diffusion-policy (flow) head") {
        auto m = make_model<flow_model>(test_seed(13), recipes::diva_mode::latent);
        const auto b = random_batch<flow_model>(2, test_seed(14));
        const auto rep = check_model(m, b, 1e-2);
        INFO(rep.str());
        CHECK(rep.passed());
        REQUIRE(rep.find("head.flow.action_in_proj.weight"));
    }
    SECTION("plain, tokens and the two ablation modes") {
        for (auto mode : {recipes::diva_mode::plain, recipes::diva_mode::tokens, recipes::diva_mode::tokens_reg,
                          recipes::diva_mode::tokens_recon}) {
            auto m = make_model<conv_model>(test_seed(15), mode);
            const auto b = random_batch<conv_model>(2, test_seed(16));
            const auto rep = check_model(m, b, 1e-2);
            INFO(recipes::diva_mode_name(mode) << "\n" << rep.str());
            CHECK(rep.passed());
        }
    }
}

TEST_CASE("diva: least_used_words takes the rarest words, ties to the higher id", "[recipes]") {
    const policies::word_tokenizer tok(std::vector<std::string>{"pick up the bowl", "open drawer"});
    const std::vector<std::string> texts{"pick up the bowl", "the bowl"};  // pick, up: once; the, bowl: twice
    std::vector<std::int32_t> unused;  // every other word (besides <pad>, <unk>) occurs never
    for (std::int32_t i = 2; i < std::int32_t(tok.size()); ++i)
        if (!(tok.word(i) == "pick" || tok.word(i) == "up" || tok.word(i) == "the" || tok.word(i) == "bowl")) unused.push_back(i);
    REQUIRE(unused.size() >= 3);
    // The two unused words of the highest ids.
    CHECK(recipes::least_used_words(tok, texts, 2) == std::vector<std::int32_t>{unused[unused.size() - 2], unused.back()});
    // Every unused word, then of the words used once the higher id ("up" > "pick").
    auto expect = unused;
    expect.push_back(tok.id("up"));
    std::sort(expect.begin(), expect.end());
    CHECK(recipes::least_used_words(tok, texts, unused.size() + 1) == expect);
    CHECK_THROWS_WITH(recipes::least_used_words(tok, texts, tok.size() - 1),
                      Catch::Contains(std::to_string(tok.size() - 1) + " words asked of a vocabulary of " + std::to_string(tok.size())));
}

TEST_CASE("diva: codes in the word vocabulary", "[recipes]") {
    using recipes::diva_mode;
    auto m = make_model<conv_model>(test_seed(30), diva_mode::latent, true);
    const auto V = wide_tokenizer().size();
    CHECK(m.vocab_size() == V + 1);  // the words and MASK: no code rows
    CHECK(m.backbone.vocab_size() == V + 1);
    CHECK(m.mask_token() == std::int32_t(V));
    for (std::int32_t k = 0; k < std::int32_t(K); ++k) CHECK((m.code_id(k) >= 6 && m.code_id(k) < std::int32_t(V)));  // not batch words
    SECTION("gradients check end to end (the LM-head rows of the code words)") {
        const auto b = random_batch<conv_model>(2, test_seed(31));
        const auto rep = check_model(m, b, 1e-2);
        INFO(rep.str());
        CHECK(rep.passed());
    }
    SECTION("only the code words' LM-head rows get the code gradient") {
        const auto b = random_batch<conv_model>(4, test_seed(32));
        auto t = make_model<conv_model>(test_seed(30), diva_mode::tokens, true);
        zero_grad(t);
        workspace ws;
        rng noise(3);
        t.loss_and_backward(b, ws, noise);
        const auto& g = t.backbone.lm_head_weight.grad;
        for (std::size_t w = 0; w < V + 1; ++w) {
            const bool code = std::find(t.cfg.code_words.begin(), t.cfg.code_words.end(), std::int32_t(w)) != t.cfg.code_words.end();
            const bool any = std::any_of(g.begin() + w * Dm, g.begin() + (w + 1) * Dm, [](float x) { return x != 0.f; });
            INFO("row " << w);
            CHECK(any == code);
        }
    }
    SECTION("bad code words are named") {
        recipes::diva_config dc;
        dc.code_words = {2, 3};
        CHECK_THROWS_WITH(conv_model(wide_tokenizer(), dc), Catch::Contains("code_words holds 2 word ids, the tokenizer has 8 codes"));
        dc.code_words = {2, 3, 4, 5, 6, 7, 8, 8};
        CHECK_THROWS_WITH(conv_model(wide_tokenizer(), dc), Catch::Contains("code_words[7] = 8 is not a distinct word id"));
    }
}

TEST_CASE("diva: a codebook tied to the embedding rows stays frozen through stage 1, and codes round-trip to embeddings", "[recipes]") {
    // Latent width = D = 16: the codebook can be the backbone's word rows.
    using tok16 = heads::action_tokenizer<C, A, La, K, Dm, 8>;
    using model16 = recipes::diva<bb_t, tok16, conv_t, Lw>;
    auto m = make_model<model16>(test_seed(33), recipes::diva_mode::latent, true);
    m.action_tokenizer.visit_params([](std::string_view, auto& p) { p.frozen = false; });  // stage 1 trains all but the codebook
    m.tie_codebook_to_embeddings();
    const auto& e = m.action_tokenizer.vq.embed;
    CHECK(e.frozen);
    auto row_of_word = [&](std::int32_t k) {
        const float* p = m.backbone.text_embed.weight.value.data() + std::size_t(m.code_id(k)) * Dm;
        return std::vector<float>(p, p + Dm);
    };
    for (std::int32_t k = 0; k < std::int32_t(K); ++k)
        CHECK(std::vector<float>(e.value.data() + std::size_t(k) * Dm, e.value.data() + std::size_t(k + 1) * Dm) == row_of_word(k));
    const std::vector<float> before(e.value.begin(), e.value.end());
    const auto x = smooth_chunks(48, test_seed(34));
    recipes::tokenizer_training o;
    o.batch = 8;
    o.warmup = 20;
    o.min_steps = 40;
    o.max_steps = 60;
    rng r(test_seed(35));
    const auto rep = recipes::train_action_tokenizer(m.action_tokenizer, matrix_view<const float, A>(x.data(), 48 * C), o, r);
    INFO("stage 1: " << rep.steps << " steps, MSE " << rep.mse);
    CHECK(std::vector<float>(e.value.begin(), e.value.end()) == before);  // no k-means, no restart, no AdamW step
    // decode(encode(x)) through the codebook equals the decoder on the code words' embedding rows.
    workspace ws;
    std::vector<std::int32_t> ids(La);
    m.action_tokenizer.encode(matrix_view<const float, A>(x.data(), C), ids, ws);
    std::vector<float> via_codes(C * A), via_rows(C * A), zq(La * Dm);
    m.action_tokenizer.decode(ids, {via_codes.data(), C}, ws);
    for (std::size_t t = 0; t < La; ++t) {
        const auto row = row_of_word(ids[t]);
        std::copy(row.begin(), row.end(), zq.begin() + t * Dm);
    }
    tok16::cache tc;
    m.action_tokenizer.decode_latents({zq.data(), La}, {via_rows.data(), C}, tc, ws);
    CHECK(via_codes == via_rows);
}

TEST_CASE("diva: each mode computes exactly its terms of L_total", "[recipes]") {
    using recipes::diva_mode;
    for (auto mode : {diva_mode::plain, diva_mode::tokens, diva_mode::latent, diva_mode::tokens_reg, diva_mode::tokens_recon}) {
        auto m = make_model<conv_model>(test_seed(19), mode);
        const auto b = random_batch<conv_model>(4, test_seed(20));
        workspace ws;
        rng noise(3);
        const auto l = m.eval_losses(b, ws, noise);
        INFO(recipes::diva_mode_name(mode) << ": ce " << l.ce << ", recon " << l.recon << ", reg " << l.reg);
        CHECK((l.ce > 0) == recipes::diva_uses_tokens(mode));
        CHECK((l.recon > 0) == recipes::diva_uses_recon(mode));
        CHECK((l.reg > 0) == recipes::diva_uses_reg(mode));
        CHECK(l.total == Approx(l.ce + l.recon + l.reg));
        // A term a mode does not train leaves its parameters without a gradient.
        zero_grad(m);
        rng noise2(3);
        m.loss_and_backward(b, ws, noise2);
        auto any = [](const auto& p) { return std::any_of(p.grad.begin(), p.grad.end(), [](float g) { return g != 0.f; }); };
        CHECK(any(m.head.conv.weight) == recipes::diva_uses_reg(mode));
        CHECK(any(m.latent_proj.weight) == recipes::diva_uses_recon(mode));
        CHECK(any(m.backbone.lm_head_weight) == recipes::diva_uses_tokens(mode));
        // Every mode decodes a finite chunk, deterministically at temperature 0.
        std::vector<float> y1(4 * C * A), y2(4 * C * A);
        rng r1(1), r2(2);
        m.predict(b, {y1.data(), 4 * C}, ws, r1);
        m.predict(b, {y2.data(), 4 * C}, ws, r2);
        CHECK(y1 == y2);
        CHECK(std::all_of(y1.begin(), y1.end(), [](float v) { return std::isfinite(v); }));
    }
}

TEST_CASE("diva: tokens_recon reads the chunk through D_lat from the final hidden states", "[recipes]") {
    // The chunk of tokens_recon is decode_latents(latent_proj(H'_A)) of the decoded sequence:
    // zeroing latent_proj leaves the decoder's response to an all-zero latent, whatever the
    // input; the tokens mode's chunk (the tokenizer's decoding of the codes) still depends on it.
    auto m = make_model<conv_model>(test_seed(21), recipes::diva_mode::tokens_recon);
    const auto b1 = random_batch<conv_model>(1, test_seed(22));
    const auto b2 = random_batch<conv_model>(1, test_seed(23));
    workspace ws;
    rng r(1);
    std::vector<float> y1(C * A), y2(C * A);
    m.predict(b1, {y1.data(), C}, ws, r);
    m.predict(b2, {y2.data(), C}, ws, r);
    CHECK(y1 != y2);
    std::fill(m.latent_proj.weight.value.begin(), m.latent_proj.weight.value.end(), 0.f);
    std::fill(m.latent_proj.bias.value.begin(), m.latent_proj.bias.value.end(), 0.f);
    m.predict(b1, {y1.data(), C}, ws, r);
    m.predict(b2, {y2.data(), C}, ws, r);
    CHECK(y1 == y2);
    std::vector<float> zero_latent(La * conv_model::Dz, 0.f), direct(C * A);
    conv_model::tokenizer_t::cache tc;
    m.action_tokenizer.decode_latents({zero_latent.data(), La}, {direct.data(), C}, tc, ws);
    CHECK(y1 == direct);
}

TEST_CASE("diva: a tiny model trains with all three losses falling", "[recipes]") {
    auto m = make_model<conv_model>(test_seed(17), recipes::diva_mode::latent);
    const auto b = random_batch<conv_model>(8, test_seed(18));
    train::adamw opt(m, train::adamw_config{.lr = 3e-3});
    workspace ws;
    conv_model::losses first, last;
    for (int s = 0; s < 150; ++s) {
        zero_grad(m);
        ws.reset();
        rng noise(21);
        const auto l = m.loss_and_backward(b, ws, noise);
        if (s == 0) first = l;
        last = l;
        opt.step(m);
    }
    INFO("ce " << first.ce << " -> " << last.ce << ", recon " << first.recon << " -> " << last.recon << ", reg " << first.reg
               << " -> " << last.reg);
    CHECK(last.ce < 0.7f * first.ce);
    CHECK(last.recon < 0.7f * first.recon);
    CHECK(last.reg < 0.7f * first.reg);
}

TEST_CASE("diva: the masking schedules follow their formulas", "[recipes]") {
    recipes::diva_config c;
    // Uniform (the default): p = (1 - eps) t + eps with t the generator's next uniform.
    REQUIRE(c.schedule == recipes::mask_schedule::uniform);
    rng r(test_seed(40)), twin(test_seed(40));
    double lo = 1, hi = 0;
    for (int i = 0; i < 2000; ++i) {
        const double p = c.mask_probability(r);
        CHECK(p == (1.0 - double(c.mask_eps)) * twin.uniform_d() + double(c.mask_eps));
        lo = std::min(lo, p);
        hi = std::max(hi, p);
    }
    CHECK(lo >= double(c.mask_eps));
    CHECK(lo < 0.01);
    CHECK(hi > 0.99);
    // Fixed (the paper's appendix, alpha = 0.5): p = alpha, and no draw from the generator.
    c.schedule = recipes::mask_schedule::fixed;
    rng before = r;
    CHECK(c.mask_probability(r) == 0.5);
    CHECK(r.uniform_d() == before.uniform_d());
    c.mask_ratio = 0.f;
    CHECK_THROWS_WITH(c.mask_probability(r), Catch::Contains("mask_ratio"));
    c.mask_ratio = 1.5f;
    CHECK_THROWS_WITH(c.mask_probability(r), Catch::Contains("mask_ratio"));

    // In training: the masked share of the action slot is alpha under the fixed schedule and
    // every token under alpha = 1; the plain mode masks by construction and counts nothing.
    auto m = make_model<conv_model>(test_seed(41), recipes::diva_mode::tokens);
    m.cfg.schedule = recipes::mask_schedule::fixed;
    const auto b = random_batch<conv_model>(64, test_seed(42));
    workspace ws;
    rng noise(test_seed(43));
    const auto half = m.eval_losses(b, ws, noise);
    REQUIRE(half.positions == 64 * La);
    const double share = double(half.masked) / double(half.positions);
    INFO("masked " << half.masked << " of " << half.positions);
    CHECK(std::abs(share - 0.5) < 4 * std::sqrt(0.25 / double(half.positions)));
    m.cfg.mask_ratio = 1.f;
    ws.reset();
    const auto all = m.eval_losses(b, ws, noise);
    CHECK(all.masked == all.positions);
    auto plain = make_model<conv_model>(test_seed(41), recipes::diva_mode::plain);
    ws.reset();
    CHECK(plain.eval_losses(b, ws, noise).positions == 0);
}
