// UniVLA: gradient checks of the latent action model (encoder, VQ straight-through, decoder, in
// all three stages) and of the latent-token policy (L_ce through the code rows, L_1 through the
// latent action decoder, with and without visual queries); stage-2 freezing; the distractor
// video against the plain render; losses falling on a tiny configuration; the LAM's reconstruction
// falling on rendered distractor video; and the two-stage decoupling on a feature stream with
// known factors (held-out code probes: the task-centric codes carry the action, the
// task-irrelevant ones the distractor); the autoregressive decoder (gradients, greedy decoding
// against teacher forcing, a memorised chunk, the latent-pretrained backbone carried over).
#include <catch2/catch.hpp>

#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/analysis/probe.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/latent_action_decoder.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/recipes/latent_action_model.hpp"
#include "vlat/recipes/univla.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/sim/distractor_video.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/optim.hpp"

using namespace vlat;
using namespace vlat::test;

namespace {

// LAM: 3 feature tokens of width 6, D = 16, 2 heads, one block each side, language width 5,
// 2 queries over 4 codes of width 4.
using lam_t = recipes::latent_action_model<recipes::lam_config<3, 6, 16, 2, 32, 1, 1, 5, 2, 4, 4>>;
constexpr std::size_t Bl = 2;

struct lam_data {
    std::vector<float> ft, fk, lang, dft, dfk, dlang;
    explicit lam_data(std::uint64_t seed)
        : ft(random_vector(Bl * lam_t::N * lam_t::F, seed)),
          fk(random_vector(Bl * lam_t::N * lam_t::F, seed + 1)),
          lang(random_vector(Bl * lam_t::Dl, seed + 2)),
          dft(ft.size()),
          dfk(fk.size()),
          dlang(lang.size()) {}
    lam_t::input input() const {
        lam_t::input in;
        in.batch = Bl;
        in.f_t = {ft.data(), Bl * lam_t::N};
        in.f_k = {fk.data(), Bl * lam_t::N};
        in.lang = {lang.data(), Bl};
        return in;
    }
    lam_t::input_grad grads() {
        return {{dft.data(), Bl * lam_t::N}, {dfk.data(), Bl * lam_t::N}, {dlang.data(), Bl}};
    }
};

lam_t make_lam(std::uint64_t seed, recipes::lam_stage s) {
    lam_t m;
    rng r(seed);
    m.init(r, s == recipes::lam_stage::single ? s : recipes::lam_stage::task_irrelevant);
    // Spread codes so that latents sit far from the Voronoi boundaries (no argmin flips under eps).
    r.fill_normal(m.vq_ti.embed.value.span(), 0.f, 1.f);
    r.fill_normal(m.enc_pos.value.span(), 0.f, 0.5f);
    r.fill_normal(m.dec_pos.value.span(), 0.f, 0.5f);
    if (s == recipes::lam_stage::task_centric) {
        m.begin_task_centric(r);
        r.fill_normal(m.vq_tc.embed.value.span(), 0.f, 1.f);
    }
    return m;
}

grad_check_report check_lam(lam_t& m, lam_data& d) {
    workspace ws;
    lam_t::held_quantization held;
    auto loss = [&] {
        ws.reset();
        lam_t::cache c;
        return double(m.forward(d.input(), c, ws, &held).total);
    };
    loss();
    auto backward = [&] {
        ws.reset();
        lam_t::cache c;
        m.forward(d.input(), c, ws, &held);
        m.backward(c, ws, d.grads());
    };
    std::vector<grad_input> inputs = {{"f_t", std::span<float>(d.ft), std::span<const float>(d.dft)},
                                      {"f_k", std::span<float>(d.fk), std::span<const float>(d.dfk)}};
    if (m.has_lang()) inputs.push_back({"lang", std::span<float>(d.lang), std::span<const float>(d.dlang)});
    grad_check_options o;
    o.eps = 3e-3;
    return check_gradients(m, loss, backward, std::span<const grad_input>(inputs), o);
}

// Policy: 8x8 frames in 4x4 patches, D = 16, 1 block, 3 words + 2 history + 3 action positions,
// no proprio, no CLS; decoder over chunks of 2 x 7; 4 codes, 2 queries.
constexpr std::size_t Dm = 16, Lw = 3, Kc = 4, Qc = 2;
using bb_cfg = policies::backbone_config<Dm, 2, 32, 1, Lw + 2 * Qc + 1, 0, 1, false, false, gelu_erf, 8, 4, 0>;
using bb_t = policies::backbone<bb_cfg>;
using dec_t = heads::latent_action_decoder<Dm, 2, 7, 2, 32>;
using model_t = recipes::univla<bb_t, dec_t, Lw, Kc, Qc>;

// The same policy with the autoregressive decoder: 2 x 7 = 14 more text positions, 256 bin rows.
using bb_ar_t = policies::backbone<policies::backbone_config<Dm, 2, 32, 1, Lw + 2 * Qc + 1 + 2 * 7, 0, 1, false, false, gelu_erf, 8, 4, 0>>;
using ar_t = recipes::univla<bb_ar_t, recipes::autoregressive_action_tokens<2, 7>, Lw, Kc, Qc>;

template <class Model = model_t>
Model make_model(std::uint64_t seed) {
    Model m(policies::word_tokenizer(std::vector<std::string>{"pick up the bowl", "open drawer"}));
    rng r(seed);
    m.init(r);
    r.fill_normal(m.backbone.pos_embed.value.span(), 0.f, 0.5f);
    r.fill_normal(m.backbone.text_embed.weight.value.span(), 0.f, 0.5f);
    r.fill_normal(m.backbone.lm_head_weight.value.span(), 0.f, 0.5f);
    return m;
}

template <class Model = model_t>
typename Model::batch random_batch(std::size_t B, std::uint64_t seed) {
    typename Model::batch b;
    b.resize(B);
    b.image = random_vector(b.image.size(), seed, 0.f, 1.f);
    b.actions = random_vector(b.actions.size(), seed + 2, -0.9f, 0.9f);
    rng r(seed + 3);
    for (std::size_t i = 0; i < b.text.size(); ++i) {
        b.text[i] = std::int32_t(2 + r.below(4));
        b.text_valid[i] = i % Lw != Lw - 1 || i % 2 == 0;
    }
    for (std::size_t i = 0; i < b.latents.size(); ++i) {
        b.latents[i] = std::int32_t(r.below(Kc));
        b.history[i] = i < Qc ? -1 : std::int32_t(r.below(Kc));  // sample 0 without history
    }
    return b;
}

// Finite-difference check of every parameter of a latent-token policy on batch b: the latent
// pretraining loss, or (decoder_stage) the decoder stage's.
template <class Model>
grad_check_report policy_gradients(Model& m, const typename Model::batch& b, bool decoder_stage, double eps) {
    workspace ws;
    auto loss = [&] {
        ws.reset();
        return double(decoder_stage ? m.eval_decoder_loss(b, ws).total : m.eval_latent_loss(b, ws).total);
    };
    auto backward = [&] {
        ws.reset();
        if (decoder_stage)
            m.decoder_loss_and_backward(b, ws);
        else
            m.latent_loss_and_backward(b, ws);
    };
    grad_check_options o;
    o.eps = eps;
    return check_gradients(m, loss, backward, std::span<const grad_input>{}, o);
}

}  // namespace

TEST_CASE("univla: latent action model gradients in every stage (encoder, VQ straight-through, decoder)", "[recipes]") {
    for (auto s : {recipes::lam_stage::single, recipes::lam_stage::task_irrelevant, recipes::lam_stage::task_centric}) {
        INFO("stage " << recipes::lam_stage_name(s));
        lam_t m = make_lam(11, s);
        lam_data d(21);
        const auto rep = check_lam(m, d);
        INFO(rep.str());
        CHECK(rep.passed());
        // The paths are live: the encoder and the codebook(s) in use receive gradient.
        CHECK(rep.find("encoder.patch_proj.weight") != nullptr);
        if (s == recipes::lam_stage::task_centric) {
            CHECK(rep.find("vq_task._codebook.embed") != nullptr);
            CHECK(rep.find("vq._codebook.embed") == nullptr);  // frozen: not checked, never updated
        } else {
            CHECK(rep.find("vq._codebook.embed") != nullptr);
        }
    }
}

TEST_CASE("univla: latent-token policy gradients (L_ce, L_1 through the latent action decoder)", "[recipes]") {
    for (int variant = 0; variant < 3; ++variant) {
        INFO("variant " << variant << " (0 latent pretraining, 1 decoder stage, 2 decoder stage w/o visual queries)");
        model_t m = make_model(5);
        m.decoder.use_visual = variant != 2;
        const auto rep = policy_gradients(m, random_batch(2, 9), variant > 0, 3e-3);
        INFO(rep.str());
        CHECK(rep.passed());
    }
}

TEST_CASE("univla: stage 2 leaves the stage-1 codebook and the language projection bitwise unchanged", "[recipes]") {
    lam_t m = make_lam(3, recipes::lam_stage::task_irrelevant);
    rng r(4);
    m.begin_task_centric(r);
    m.vq_ti.cfg.dead_threshold = m.vq_tc.cfg.dead_threshold = 100.f;  // every code "dead": restarts are exercised
    const std::vector<float> cb(m.vq_ti.embed.value.begin(), m.vq_ti.embed.value.end());
    const std::vector<float> lw(m.lang_proj.weight.value.begin(), m.lang_proj.weight.value.end());
    const std::vector<float> lb(m.lang_proj.bias.value.begin(), m.lang_proj.bias.value.end());
    const std::vector<float> enc(m.enc_in.weight.value.begin(), m.enc_in.weight.value.end());
    const std::vector<float> tc(m.vq_tc.embed.value.begin(), m.vq_tc.embed.value.end());
    train::adamw opt(m, train::adamw_config{.lr = 1e-2});
    workspace ws;
    for (int step = 0; step < 5; ++step) {
        lam_data d(100 + std::uint64_t(step));
        zero_grad(m);
        ws.reset();
        lam_t::cache c;
        m.forward(d.input(), c, ws);
        m.backward(c, ws);
        m.update_codebooks(c, r);
        opt.step(m);
    }
    CHECK(std::vector<float>(m.vq_ti.embed.value.begin(), m.vq_ti.embed.value.end()) == cb);
    CHECK(std::vector<float>(m.lang_proj.weight.value.begin(), m.lang_proj.weight.value.end()) == lw);
    CHECK(std::vector<float>(m.lang_proj.bias.value.begin(), m.lang_proj.bias.value.end()) == lb);
    CHECK(std::vector<float>(m.enc_in.weight.value.begin(), m.enc_in.weight.value.end()) != enc);  // the encoder trains
    CHECK(std::vector<float>(m.vq_tc.embed.value.begin(), m.vq_tc.embed.value.end()) != tc);       // so does the new codebook
    std::size_t frozen = 0;
    m.visit_params([&](std::string_view, auto& p) { frozen += p.frozen; });
    CHECK(frozen == 3);  // vq._codebook.embed, decoder.lang_proj.{weight,bias}
}

TEST_CASE("univla: distractor video differs from the plain render, the task state does not", "[recipes]") {
    const std::vector<sim::episode_spec> specs{{sim::suite::spatial, 0, 50, {}}};
    const auto plain = sim::record_video(specs, sim::embodiment::panda(), sim::distractor_settings::none());
    const auto dist = sim::record_video(specs, sim::embodiment::panda(), sim::distractor_settings{});
    REQUIRE(plain.size() == 1);
    REQUIRE(dist.size() == 1);
    REQUIRE(plain[0].size() == dist[0].size());
    REQUIRE(plain[0].size() > 20);
    CHECK(plain[0].proprio == dist[0].proprio);
    CHECK(plain[0].success == dist[0].success);
    std::size_t differ = 0;
    for (std::size_t t = 0; t < plain[0].size(); ++t) differ += plain[0].agentview[t].pixels != dist[0].agentview[t].pixels;
    CHECK(differ == plain[0].size());
    // Without distractors the frames are the world's ordinary render, bit for bit.
    sim::world w;
    sim::make_init_state(w, sim::get_task(sim::suite::spatial, 0), 50);
    sim::observer ob;
    sim::rgb_image ag, wr;
    ob.render(w, {}, ag, wr);
    CHECK(ag.pixels == plain[0].agentview[0].pixels);
    CHECK(wr.pixels == plain[0].wrist[0].pixels);
    // The second embodiment's video shows other arm colours.
    const auto b = sim::record_video(specs, sim::embodiment::panda_b(), sim::distractor_settings::none());
    CHECK(b[0].agentview[0].pixels != plain[0].agentview[0].pixels);
}

TEST_CASE("univla: losses fall on a tiny configuration", "[recipes]") {
    {
        lam_t m = make_lam(7, recipes::lam_stage::task_irrelevant);
        lam_data d(8);
        train::adamw opt(m, train::adamw_config{.lr = 3e-3, .weight_decay = 0.0});
        workspace ws;
        float first = 0, last = 0;
        for (int step = 0; step < 60; ++step) {
            zero_grad(m);
            ws.reset();
            lam_t::cache c;
            const auto L = m.forward(d.input(), c, ws);
            m.backward(c, ws);
            opt.step(m);
            (step == 0 ? first : last) = L.recon;
        }
        INFO("LAM reconstruction " << first << " -> " << last);
        CHECK(last < 0.5f * first);
    }
    {
        model_t m = make_model(3);
        const auto b = random_batch(4, 2);
        train::adamw opt(m, train::adamw_config{.lr = 3e-3, .weight_decay = 0.0});
        workspace ws;
        float ce0 = 0, ce1 = 0, l10 = 0, l11 = 0;
        for (int step = 0; step < 40; ++step) {
            zero_grad(m);
            ws.reset();
            const auto L = m.latent_loss_and_backward(b, ws);
            opt.step(m);
            (step == 0 ? ce0 : ce1) = L.ce;
        }
        for (int step = 0; step < 40; ++step) {
            zero_grad(m);
            ws.reset();
            const auto L = m.decoder_loss_and_backward(b, ws);
            opt.step(m);
            (step == 0 ? l10 : l11) = L.l1;
        }
        INFO("CE " << ce0 << " -> " << ce1 << ", L1 " << l10 << " -> " << l11);
        CHECK(ce1 < 0.5f * ce0);
        CHECK(l11 < 0.8f * l10);
        // Decoding reproduces the memorised codes of the batch.
        std::vector<float> chunk(b.size * model_t::C * 7);
        std::vector<std::int32_t> codes(b.size * Qc);
        ws.reset();
        m.predict(b, {chunk.data(), b.size * model_t::C}, ws, codes);
        CHECK(codes == b.latents);
    }
}

TEST_CASE("univla: the autoregressive decoder's gradients (CE over the codes, then over the chunk's bin tokens)", "[recipes]") {
    STATIC_REQUIRE(ar_t::autoregressive && !model_t::autoregressive);
    STATIC_REQUIRE(ar_t::act_len == Qc + 1 + 14 && ar_t::bin_begin == model_t::act_begin + Qc);
    for (int stage = 0; stage < 2; ++stage) {
        INFO("stage " << stage << " (0 latent pretraining, 1 decoder stage)");
        ar_t m = make_model<ar_t>(5);
        REQUIRE(m.vocab_size() == m.words() + Kc + 1 + 256);
        const auto b = random_batch<ar_t>(2, 9);
        // The loss (two CEs, one over 256 classes) is about 7 in float: a wider step keeps its
        // rounding (~1e-6) out of the difference quotient.
        const auto rep = policy_gradients(m, b, stage == 1, 1e-2);
        INFO(rep.str());
        CHECK(rep.passed());
        workspace ws;
        const auto L = m.eval_decoder_loss(b, ws);
        // Each bin's CE starts near log 256 on a random head, and the codes' CE is there too.
        CHECK(L.bin_ce > 2.f);
        CHECK(L.ce > 0.1f);
        CHECK(L.total == Approx(L.bin_ce + L.ce).epsilon(1e-6));
    }
    ar_t m = make_model<ar_t>(5);
    m.cfg.train_backbone = false;
    const auto b = random_batch<ar_t>(2, 9);
    workspace ws;
    CHECK_THROWS_WITH(m.decoder_loss_and_backward(b, ws), Catch::Contains("needs train_backbone"));
}

TEST_CASE("univla: greedy decoding of the bin tokens agrees with teacher forcing, and a memorised chunk decodes back", "[recipes]") {
    ar_t m = make_model<ar_t>(7);
    auto b = random_batch<ar_t>(3, 4);
    workspace ws;
    std::vector<float> chunk(b.size * ar_t::C * 7);
    std::vector<std::int32_t> codes(b.size * Qc);
    m.predict(b, {chunk.data(), b.size * ar_t::C}, ws, codes);
    for (float v : chunk) CHECK(v == heads::uniform_bins::decode(heads::uniform_bins::encode(v)));  // bin centres
    // Fed back as the target (with the decoded codes), the teacher-forced argmax of every
    // position is the greedy choice.
    auto fed = b;
    fed.actions = chunk;
    fed.latents = codes;
    ws.reset();
    CHECK(m.eval_decoder_loss(fed, ws).l1 == 0.f);
    // Trained on the batch, it decodes the target chunk to within one bin.
    train::adamw opt(m, train::adamw_config{.lr = 1e-2, .weight_decay = 0.0});
    float ce0 = 0, ce1 = 0;
    for (int step = 0; step < 120; ++step) {
        zero_grad(m);
        ws.reset();
        const auto L = m.decoder_loss_and_backward(b, ws);
        opt.step(m);
        (step == 0 ? ce0 : ce1) = L.bin_ce;
    }
    INFO("bin CE " << ce0 << " -> " << ce1);
    CHECK(ce1 < 0.1f * ce0);
    ws.reset();
    m.predict(b, {chunk.data(), b.size * ar_t::C}, ws);
    double worst = 0;
    for (std::size_t i = 0; i < chunk.size(); ++i) worst = std::max(worst, std::fabs(double(chunk[i]) - double(b.actions[i])));
    CHECK(worst <= 1.0 / 255 + 1e-6);
}

TEST_CASE("univla: a latent-pretrained backbone carries over to the autoregressive decoder's layout", "[recipes]") {
    const model_t src = make_model(11);
    ar_t dst = make_model<ar_t>(12);
    policies::copy_backbone_prefix(dst.backbone, src.backbone);
    const auto bs = random_batch(3, 13);
    auto bd = random_batch<ar_t>(3, 13);
    REQUIRE(bd.latents == bs.latents);
    workspace ws;
    // The bin positions come after the latent positions and are causal: the latent CE and the
    // greedy codes are the source's.
    const float ce_s = model_t(src).eval_latent_loss(bs, ws).ce;
    ws.reset();
    const float ce_d = dst.eval_latent_loss(bd, ws).ce;
    CHECK(ce_d == Approx(ce_s).epsilon(1e-5));
    for (std::size_t i = 0; i < bs.size; ++i) {
        std::array<std::int32_t, Qc> cs{}, cd{};
        ws.reset();
        src.decode_latents(bs, i, cs, ws);
        ws.reset();
        dst.decode_latents(bd, i, cd, ws);
        CHECK(cs == cd);
    }
}

namespace {
// Frozen features: 64x64 agentview in 16x16 patches through a random D = 16 backbone: 16 x 16.
using vfx_bb = policies::backbone<policies::backbone_config<16, 2, 32, 1, 1, 0, 1, false, false, gelu_erf, 64, 16, 0>>;
using vfx_t = recipes::backbone_patch_features<vfx_bb>;
using vlam_t = recipes::latent_action_model<recipes::lam_config<vfx_t::tokens, vfx_t::dim, 32, 2, 64, 1, 1, vfx_t::dim, 2, 8, 4>>;
}  // namespace

TEST_CASE("univla: the latent action model's reconstruction falls on rendered distractor video", "[recipes]") {
    constexpr std::size_t NF = vfx_t::tokens * vfx_t::dim, gap = 8, B = 16;
    const std::vector<sim::episode_spec> specs{{sim::suite::spatial, 0, 50, {}}, {sim::suite::spatial, 1, 51, {}}};
    const auto video = sim::record_video(specs, sim::embodiment::panda(), sim::distractor_settings{});
    const auto tok = policies::world_tokenizer();
    vfx_t fx;
    rng r(5);
    fx.backbone.set_vocab(tok.size());
    fx.backbone.init(r);
    workspace ws;
    std::vector<std::vector<float>> feat, lang;
    for (const auto& v : video) {
        feat.emplace_back(v.size() * NF);
        for (std::size_t t = 0; t < v.size(); ++t) {
            ws.reset();
            fx.extract(v.agentview[t], {feat.back().data() + t * NF, NF}, ws);
        }
        lang.emplace_back(vfx_t::dim);
        recipes::instruction_embedding(fx.backbone, tok, v.language, lang.back());
    }
    vlam_t m;
    m.init(r, recipes::lam_stage::task_irrelevant);
    train::adamw opt(m, train::adamw_config{.lr = 2e-3, .weight_decay = 0.0});
    std::vector<float> ft(B * NF), fk(B * NF), lb(B * vfx_t::dim);
    const vlam_t::input in{B, {ft.data(), B * vfx_t::tokens}, {fk.data(), B * vfx_t::tokens}, {lb.data(), B}};
    double first = 0, last = 0, copy = 0;
    constexpr int steps = 200, window = 20;
    for (int step = 0; step < steps; ++step) {
        for (std::size_t b = 0; b < B; ++b) {
            const std::size_t e = r.below(video.size()), T = video[e].size(), t = r.below(T), k = std::min(t + gap, T - 1);
            std::copy_n(feat[e].data() + t * NF, NF, ft.data() + b * NF);
            std::copy_n(feat[e].data() + k * NF, NF, fk.data() + b * NF);
            std::copy_n(lang[e].data(), vfx_t::dim, lb.data() + b * vfx_t::dim);
        }
        zero_grad(m);
        ws.reset();
        vlam_t::cache c;
        const auto L = m.forward(in, c, ws);
        m.backward(c, ws);
        m.update_codebooks(c, r);
        opt.step(m);
        if (step < window) first += L.recon / window;
        if (step >= steps - window) {
            last += L.recon / window;
            double s = 0;
            for (std::size_t i = 0; i < ft.size(); ++i) s += double(fk[i] - ft[i]) * double(fk[i] - ft[i]);
            copy += s / double(ft.size()) / window;
        }
    }
    INFO("feature MSE: first " << window << " steps " << first << ", last " << window << " steps " << last
                               << ", predicting f_t itself " << copy);
    CHECK(last < 0.5 * first);
    CHECK(last < 0.8 * copy);
}

namespace {
// A feature stream with known factors. Each pair (f_t, f_k) comes from one of 4 tasks; its
// instruction embedding is a fixed random vector per task, and the task fixes the "action" a (one
// of 4 planar directions). Independently of the task a distractor moves by d ~ U(-1, 1)^2:
//   f_k = f_t + P_a a + P_d d + 0.05 n,   f_t, n ~ N(0, 1)
// with fixed random maps P_a, P_d of equal gain. Language explains a, nothing explains d.
using dlam_t = recipes::latent_action_model<recipes::lam_config<4, 8, 32, 2, 64, 1, 1, 8, 2, 8, 4>>;
constexpr std::size_t DN = dlam_t::N, DF = dlam_t::F, DNF = DN * DF;

struct factor_stream {
    std::vector<float> Pa, Pd, lang;  // (2, NF), (2, NF), (4, Dl)
    explicit factor_stream(std::uint64_t seed)
        : Pa(random_vector(2 * DNF, seed, -1.f, 1.f)), Pd(random_vector(2 * DNF, seed + 1, -1.f, 1.f)),
          lang(random_vector(4 * dlam_t::Dl, seed + 2, -1.f, 1.f)) {}
    static std::array<float, 2> action(int task) {
        constexpr float dirs[4][2] = {{1, 0}, {0, 1}, {-1, 0}, {0, -1}};
        return {dirs[task][0], dirs[task][1]};
    }
    struct batch {
        std::vector<float> ft, fk, lang;
        std::vector<std::array<float, 2>> a, d;
        dlam_t::input input() const {
            const std::size_t B = a.size();
            return {B, {ft.data(), B * DN}, {fk.data(), B * DN}, {lang.data(), B}};
        }
    };
    batch sample(std::size_t B, rng& r) const {
        batch b;
        b.ft.resize(B * DNF);
        b.fk.resize(B * DNF);
        b.lang.resize(B * dlam_t::Dl);
        for (std::size_t i = 0; i < B; ++i) {
            const int task = int(r.below(4));
            const auto a = action(task);
            const std::array<float, 2> d{r.uniform(-1.f, 1.f), r.uniform(-1.f, 1.f)};
            for (std::size_t j = 0; j < DNF; ++j) {
                const float f = r.normal(0.f, 1.f);
                b.ft[i * DNF + j] = f;
                b.fk[i * DNF + j] = f + Pa[j] * a[0] + Pa[DNF + j] * a[1] + Pd[j] * d[0] + Pd[DNF + j] * d[1] +
                                    0.05f * r.normal(0.f, 1.f);
            }
            std::copy_n(lang.data() + std::size_t(task) * dlam_t::Dl, dlam_t::Dl, b.lang.data() + i * dlam_t::Dl);
            b.a.push_back(a);
            b.d.push_back(d);
        }
        return b;
    }
};

double train_stage(dlam_t& m, const factor_stream& s, int steps, rng& r) {
    train::adamw opt(m, train::adamw_config{.lr = 1e-3, .weight_decay = 0.0});
    workspace ws;
    double tail = 0;
    for (int step = 0; step < steps; ++step) {
        const auto b = s.sample(32, r);
        zero_grad(m);
        ws.reset();
        dlam_t::cache c;
        const auto L = m.forward(b.input(), c, ws);
        m.backward(c, ws);
        m.update_codebooks(c, r);
        opt.step(m);
        if (step >= steps - 20) tail += L.recon / 20.0;
    }
    return tail;
}

// Held-out R^2 of ridge probes from a model's one-hot policy codes to a and to d.
std::array<double, 2> code_r2(const dlam_t& m, const factor_stream& s, std::uint64_t seed) {
    rng r(seed);
    std::vector<double> x[2], ya[2], yd[2];
    workspace ws;
    for (int part = 0; part < 2; ++part) {
        const auto b = s.sample(512, r);
        std::vector<std::int32_t> ids(512 * dlam_t::Q);
        ws.reset();
        m.labels(b.input(), ids, ws);
        for (std::size_t i = 0; i < 512; ++i) {
            for (std::size_t q = 0; q < dlam_t::Q; ++q)
                for (std::size_t k = 0; k < dlam_t::K; ++k) x[part].push_back(ids[i * dlam_t::Q + q] == std::int32_t(k));
            ya[part].insert(ya[part].end(), {b.a[i][0], b.a[i][1]});
            yd[part].insert(yd[part].end(), {b.d[i][0], b.d[i][1]});
        }
    }
    constexpr std::size_t d = dlam_t::Q * dlam_t::K;
    return {analysis::ridge_probe_r2(x[0], ya[0], x[1], ya[1], d, 2, 1.0),
            analysis::ridge_probe_r2(x[0], yd[0], x[1], yd[1], d, 2, 1.0)};
}
}  // namespace

TEST_CASE("univla: with a distractor present, task-centric codes carry the action and task-irrelevant ones do not",
          "[recipes]") {
    const std::uint64_t seed = GENERATE(1, 2, 3);
    INFO("seed " << seed);
    const factor_stream s(100 + seed);
    rng r(seed);
    dlam_t ti;
    ti.init(r, recipes::lam_stage::task_irrelevant);
    const double recon1 = train_stage(ti, s, 800, r);
    dlam_t tc = ti;
    tc.begin_task_centric(r);
    const double recon2 = train_stage(tc, s, 800, r);
    const auto r2_ti = code_r2(ti, s, 1000 + seed);
    const auto r2_tc = code_r2(tc, s, 1000 + seed);
    INFO("feature MSE over the last 20 steps: stage 1 " << recon1 << ", stage 2 " << recon2);
    INFO("R2 codes -> action: task-irrelevant " << r2_ti[0] << ", task-centric " << r2_tc[0]);
    INFO("R2 codes -> distractor: task-irrelevant " << r2_ti[1] << ", task-centric " << r2_tc[1]);
    // Stage 1 spends the codes on what the instruction does not explain (the distractor); stage 2,
    // without language, has to put the action into the new codebook. Seeds 1..10 of this
    // configuration gave action R2 0.40..0.99 (task-centric) against -0.03..0.09 (task-irrelevant),
    // distractor R2 0.37..0.80 against -0.03..0.37.
    CHECK(r2_tc[0] > 0.3);
    CHECK(r2_ti[0] < 0.2);
    CHECK(r2_tc[0] > r2_ti[0] + 0.2);
    CHECK(r2_ti[1] > r2_tc[1]);
}
