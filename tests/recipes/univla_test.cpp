// UniVLA: gradient checks of the latent action model (encoder, VQ straight-through, decoder, in
// all three stages) and of the latent-token policy (L_ce through the code rows, L_1 through the
// latent action decoder, with and without visual queries); stage-2 freezing; the distractor
// video against the plain render; losses falling on a tiny configuration.
#include <catch2/catch.hpp>

#include <cmath>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/heads/latent_action_decoder.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/latent_action_model.hpp"
#include "vlat/policies/univla.hpp"
#include "vlat/sim/distractor_video.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/optim.hpp"

using namespace vlat;
using namespace vlat::test;

namespace {

// LAM: 3 feature tokens of width 6, D = 16, 2 heads, one block each side, language width 5,
// 2 queries over 4 codes of width 4.
using lam_t = policies::latent_action_model<policies::lam_config<3, 6, 16, 2, 32, 1, 1, 5, 2, 4, 4>>;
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

lam_t make_lam(std::uint64_t seed, policies::lam_stage s) {
    lam_t m;
    rng r(seed);
    m.init(r, s == policies::lam_stage::single ? s : policies::lam_stage::task_irrelevant);
    // Spread codes so that latents sit far from the Voronoi boundaries (no argmin flips under eps).
    r.fill_normal(m.vq_ti.embed.value.span(), 0.f, 1.f);
    r.fill_normal(m.enc_pos.value.span(), 0.f, 0.5f);
    r.fill_normal(m.dec_pos.value.span(), 0.f, 0.5f);
    if (s == policies::lam_stage::task_centric) {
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
using model_t = policies::univla<bb_t, dec_t, Lw, Kc, Qc>;

model_t make_model(std::uint64_t seed) {
    model_t m(policies::word_tokenizer(std::vector<std::string>{"pick up the bowl", "open drawer"}));
    rng r(seed);
    m.init(r);
    r.fill_normal(m.backbone.pos_embed.value.span(), 0.f, 0.5f);
    r.fill_normal(m.backbone.text_embed.weight.value.span(), 0.f, 0.5f);
    r.fill_normal(m.backbone.lm_head_weight.value.span(), 0.f, 0.5f);
    return m;
}

model_t::batch random_batch(std::size_t B, std::uint64_t seed) {
    model_t::batch b;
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

}  // namespace

TEST_CASE("univla: latent action model gradients in every stage (encoder, VQ straight-through, decoder)", "[recipes]") {
    for (auto s : {policies::lam_stage::single, policies::lam_stage::task_irrelevant, policies::lam_stage::task_centric}) {
        INFO("stage " << policies::lam_stage_name(s));
        lam_t m = make_lam(11, s);
        lam_data d(21);
        const auto rep = check_lam(m, d);
        INFO(rep.str());
        CHECK(rep.passed());
        // The paths are live: the encoder and the codebook(s) in use receive gradient.
        CHECK(rep.find("encoder.patch_proj.weight") != nullptr);
        if (s == policies::lam_stage::task_centric) {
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
        const auto b = random_batch(2, 9);
        workspace ws;
        const bool dec = variant > 0;
        auto loss = [&] {
            ws.reset();
            return double(dec ? m.eval_decoder_loss(b, ws).total : m.eval_latent_loss(b, ws).total);
        };
        auto backward = [&] {
            ws.reset();
            if (dec)
                m.decoder_loss_and_backward(b, ws);
            else
                m.latent_loss_and_backward(b, ws);
        };
        grad_check_options o;
        o.eps = 3e-3;
        const auto rep = check_gradients(m, loss, backward, std::span<const grad_input>{}, o);
        INFO(rep.str());
        CHECK(rep.passed());
    }
}

TEST_CASE("univla: stage 2 leaves the stage-1 codebook and the language projection bitwise unchanged", "[recipes]") {
    lam_t m = make_lam(3, policies::lam_stage::task_irrelevant);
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
        lam_t m = make_lam(7, policies::lam_stage::task_irrelevant);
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
