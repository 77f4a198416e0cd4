// The action-head study (recipes/action_heads.hpp): every head variant learns on a tiny
// configuration, the history tokens' gradients, the smoothness metrics and the bin round trip.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/action_heads.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/trainer.hpp"

using namespace vlat;
using namespace vlat::test;
using recipes::head_variant;

namespace {

// 8x8 frames in 4x4 patches (4 tokens per camera), wrist camera, proprio, 3 text tokens, 1 CLS:
// T = 13 tokens of width 16, 1 block; chunk 4 x 7, slot width 16, 8 expectation anchors.
using tiny_cfg = policies::backbone_config<16, 2, 32, 1, 3, 1, 1, true, false, gelu_erf, 8, 4, 8>;
using study = recipes::head_study<tiny_cfg, 4, 7, 16, 8>;
// Every slot head of the study reads the tokens through the same attention trunk (4 heads, MLP
// 4 x 16, 2 blocks), the flow head's network; the slot count is the head's own.
static_assert(std::is_same_v<study::regression_head::network::trunk_t, heads::attention_trunk<16, 4, 16, 4, 64, 2>>);
static_assert(std::is_same_v<study::bin_head::network::trunk_t, heads::attention_trunk<16, 4 * 7, 16, 4, 64, 2>>);
static_assert(std::is_same_v<study::flow_head, heads::flow_matching_head<16, 4, 7, 16, 4, 64, 2>>);

policies::word_tokenizer tiny_tokenizer() {
    const std::vector<std::string> corpus{"pick up the bowl", "place it on the plate"};
    return policies::word_tokenizer(corpus);
}

// A fixed batch of B samples: random frames and proprio, a 3-word instruction, random targets.
template <class P>
typename P::batch tiny_batch(const P& p, std::size_t B, std::uint64_t seed) {
    typename P::batch b;
    b.resize(B);
    b.image = random_vector(B * P::image_dim, seed, 0.f, 1.f);
    b.wrist = random_vector(B * P::image_dim, seed + 1, 0.f, 1.f);
    b.proprio = random_vector(B * P::P, seed + 2);
    for (std::size_t s = 0; s < B; ++s)
        policies::encode_text_slot(recipes::base_policy(p).tokenizer, s % 2 ? "pick up the bowl" : "place it on the plate",
                                   {b.text.data() + s * P::L, P::L}, {b.text_valid.data() + s * P::L, P::L});
    b.actions = random_vector(B * P::C * P::A, seed + 3, -0.8f, 0.8f);
    if constexpr (recipes::is_history_policy<P>) b.hist = random_vector(B * P::history_len * P::A, seed + 4, -0.9f, 0.9f);
    return b;
}

// 600 AdamW steps on one fixed batch; returns {first loss, mean of the last 5}.
template <class P>
std::pair<double, double> train_tiny(head_variant v, std::uint64_t seed) {
    P p(tiny_tokenizer());
    rng r(seed);
    p.init(r);
    recipes::set_head_variant(recipes::base_policy(p).head, v);
    const auto b = tiny_batch(p, 6, seed + 10);
    auto tc = recipes::recipe_trainer_config(600, 3e-3, seed);
    tc.progress = false;
    tc.ema_decay = 0;
    train::trainer<P> tr(p, tc);
    workspace ws;
    std::vector<double> losses;
    tr.run([&](P& m, std::uint64_t, rng& g) {
        ws.reset();
        const double l = m.loss_and_backward(b, ws, g);
        losses.push_back(l);
        return l;
    });
    double tail = 0;
    for (std::size_t i = losses.size() - 5; i < losses.size(); ++i) tail += losses[i] / 5;
    return {losses.front(), tail};
}

// The history parameters of a history_policy as a model of their own (the gradient check).
template <class HP>
struct history_only {
    HP* p;
    template <class F>
    void visit_params(F&& f) {
        vlat::visit_prefixed("history", p->history, f);
    }
};

template <class P>
void check_falls(head_variant v) {
    const auto [first, last] = train_tiny<P>(v, 3);
    INFO(recipes::head_variant_label(v) << ": first loss " << first << ", last " << last);
    REQUIRE(std::isfinite(last));
    CHECK(last < 0.75 * first);
}

}  // namespace

TEST_CASE("action heads: every head variant's loss falls on a tiny configuration", "[recipes][action_heads]") {
    check_falls<study::bin_policy>(head_variant::bins);
    for (auto v : {head_variant::mse, head_variant::rmse, head_variant::l1, head_variant::huber})
        check_falls<study::regression_policy>(v);
    check_falls<study::expectation_policy>(head_variant::expectation);
    check_falls<study::xval_policy>(head_variant::xval);
    check_falls<study::fone_policy>(head_variant::fone);
}

TEST_CASE("action heads: xVal reads proprio as numbers, and starts from a linear-proprio backbone", "[recipes][action_heads][xval]") {
    // Numbers in: the xVal policy's backbone has one [NUM] token per proprio number; every other
    // policy keeps Cfg's backbone (one linear proprio token).
    using xbb = study::xval_policy::backbone_t;
    STATIC_REQUIRE(std::is_same_v<study::regression_policy::backbone_t, policies::backbone<tiny_cfg>>);
    STATIC_REQUIRE(std::is_same_v<study::fone_policy::backbone_t, policies::backbone<tiny_cfg>>);
    STATIC_REQUIRE(xbb::xval_proprio);
    STATIC_REQUIRE(xbb::layout().proprio.size() == 8);
    STATIC_REQUIRE(study::xval_policy::T == study::regression_policy::T + 7);

    policies::pretrained_backbone<tiny_cfg> pre;
    pre.tokenizer = tiny_tokenizer();
    pre.model.set_vocab(pre.tokenizer.size());
    rng r(41);
    pre.model.init(r);
    study::xval_policy p(tiny_tokenizer());
    p.init(r);
    const auto num = p.backbone.proprio_xval.num_embed.value;
    recipes::load_backbone_weights(p, pre);
    CHECK(std::equal(pre.model.final_norm.weight.value.begin(), pre.model.final_norm.weight.value.end(),
                     p.backbone.final_norm.weight.value.begin()));
    CHECK(std::equal(pre.model.blocks[0].attn.q_proj.weight.value.begin(), pre.model.blocks[0].attn.q_proj.weight.value.end(),
                     p.backbone.blocks[0].attn.q_proj.weight.value.begin()));
    CHECK(std::equal(num.begin(), num.end(), p.backbone.proprio_xval.num_embed.value.begin()));  // new: as initialised
}

TEST_CASE("action heads: the history-conditioned policy learns (L1 and bins)", "[recipes][action_heads]") {
    check_falls<recipes::history_policy<study::regression_policy, 4>>(head_variant::l1);
    check_falls<recipes::history_policy<study::bin_policy, 4>>(head_variant::bins);
}

TEST_CASE("action heads: set_head_variant rejects a non-regression variant on the regression head", "[recipes][action_heads]") {
    study::regression_head h;
    recipes::set_head_variant(h, head_variant::huber);
    CHECK(h.loss_kind == heads::regression_loss_kind::huber);
    CHECK_THROWS_WITH(recipes::set_head_variant(h, head_variant::bins), Catch::Contains("not a regression loss"));
}

TEST_CASE("action heads: history tokens, analytic vs numeric gradients", "[recipes][action_heads][grad]") {
    SECTION("the layer alone (input, projection, positions)") {
        history_tokens<7, 16, 4> h;
        rng r(5);
        h.init(r);
        r.fill_normal(h.pos_embed.value.span(), 0.f, 0.5f);
        const auto rep = check_layer_gradients(h, 8, 11);
        INFO(rep.str());
        CHECK(rep.passed());
        CHECK(rep.find("pos_embed"));
        CHECK(rep.find("proj.weight"));
    }
    SECTION("through the head's loss (MSE regression) of the whole policy") {
        using hp_t = recipes::history_policy<study::regression_policy, 4>;
        hp_t p(tiny_tokenizer());
        rng r(7);
        p.init(r);
        p.base.head.loss_kind = heads::regression_loss_kind::mse;
        const auto b = tiny_batch(p, 3, 21);
        workspace ws;
        history_only<hp_t> view{&p};
        auto loss = [&]() -> double {
            ws.reset();
            rng g(1);
            return double(p.eval_loss(b, ws, g));
        };
        auto backward = [&]() {
            ws.reset();
            rng g(1);
            p.loss_and_backward(b, ws, g);
        };
        const auto rep = check_gradients(view, loss, backward, std::span<const grad_input>{});
        INFO(rep.str());
        CHECK(rep.passed());
        REQUIRE(rep.results.size() == 3);
        // The head reads the history tokens: their gradients are not all zero.
        double gsum = 0;
        for (float g : p.history.proj.weight.grad) gsum += std::fabs(g);
        CHECK(gsum > 0);
    }
}

TEST_CASE("action heads: history_demo_set takes the K previous demonstrated actions, zero-padded", "[recipes][action_heads]") {
    using hp_t = recipes::history_policy<study::regression_policy, 4>;
    hp_t p(tiny_tokenizer());
    sim::dataset d;
    sim::episode_record ep;
    ep.language = "pick up the bowl";
    for (int t = 0; t < 6; ++t) {
        sim::action a{};
        a[0] = 0.1f * float(t + 1);
        ep.actions.push_back(a);
        ep.proprio.push_back({});
        const sim::rgb_image img{8, 8, std::vector<std::uint8_t>(8 * 8 * 3, 128)};
        ep.agentview.push_back(img);
        ep.wrist.push_back(img);
    }
    d.episodes.push_back(ep);
    const recipes::history_demo_set<hp_t> data(d, p, {.shift = 0});
    REQUIRE(data.size() == 6);
    hp_t::batch b;
    b.resize(2);
    rng r(1);
    data.fill(b, 0, 2, r);  // step 2: history = [pad, pad, a_0, a_1]
    data.fill(b, 1, 5, r);  // step 5: history = [a_1, a_2, a_3, a_4]
    const std::size_t A = 7;
    CHECK(b.hist[0 * A] == 0.f);
    CHECK(b.hist[1 * A] == 0.f);
    CHECK(b.hist[2 * A] == Approx(0.1f));
    CHECK(b.hist[3 * A] == Approx(0.2f));
    CHECK(b.hist[(4 + 0) * A] == Approx(0.2f));
    CHECK(b.hist[(4 + 3) * A] == Approx(0.5f));
    // The runner's history follows the same convention.
    hp_t::session s;
    p.reset_history(s);
    p.push_executed(s, ep.actions[0]);
    p.push_executed(s, ep.actions[1]);
    CHECK(s.hist[0] == 0.f);
    CHECK(s.hist[2 * A] == Approx(0.1f));
    CHECK(s.hist[3 * A] == Approx(0.2f));
}

TEST_CASE("action heads: smoothness and jerk on hand-computed sequences", "[recipes][action_heads]") {
    SECTION("squares: deltas 1, 3, 5, 7 (variance 5), third difference 0") {
        const std::vector<float> x{0, 1, 4, 9, 16};
        const auto s = analysis::trajectory_smoothness(x, 1, 1);
        CHECK(s.delta_var == Approx(5.0));
        CHECK(s.rms_jerk == Approx(0.0).margin(1e-12));
    }
    SECTION("cubes: deltas 1, 7, 19, 37 (mean 16, variance 189), third difference 6") {
        const std::vector<float> x{0, 1, 8, 27, 64};
        const auto s = analysis::trajectory_smoothness(x, 1, 1);
        CHECK(s.delta_var == Approx(189.0));
        CHECK(s.rms_jerk == Approx(6.0));
    }
    SECTION("two measured columns of three: the third column is ignored") {
        // col 0: 0 1 2 3 (deltas 1 1 1, variance 0); col 1: 0 0 2 0 (deltas 0 2 -2, variance 8/3)
        // -> delta_var = (0 + 8/3) / 2 = 4/3; jerk: col 0 3 - 6 + 3 - 0 = 0, col 1 0 - 6 + 0 - 0 = -6
        // -> rms = sqrt(36 / 2) = sqrt(18).
        const std::vector<float> x{0, 0, 99, 1, 0, -99, 2, 2, 99, 3, 0, -99};
        const auto s = analysis::trajectory_smoothness(x, 3, 2);
        CHECK(s.delta_var == Approx(4.0 / 3.0));
        CHECK(s.rms_jerk == Approx(std::sqrt(18.0)));
    }
    SECTION("too short sequences give 0; bad shapes are rejected") {
        const std::vector<float> x{0, 1};
        CHECK(analysis::trajectory_smoothness(x, 1, 1).delta_var == 0);
        CHECK_THROWS_WITH(analysis::trajectory_smoothness(x, 3, 1), Catch::Contains("stride 3"));
    }
}

TEST_CASE("action heads: bin round-trip error against hand-computed values", "[recipes][action_heads]") {
    // Classes: 0 -> 127, centre 0 (error 0); 0.5 -> 191, centre -1 + 383/255 (error 0.5/255);
    // 1 -> 255, decoded as centre 254 = 1 - 1/255 (error 1/255); -1 -> 0, centre -1 + 1/255
    // (error 1/255). Mean 2.5 / 1020, max 1/255. The normalizer maps [-2, 2] to [-1, 1], so
    // action-unit errors are twice the normalized ones.
    policies::normalizer n = policies::normalizer::identity(1);
    n.q01 = {-2.f};
    n.q99 = {2.f};
    n.mask = {true};
    const std::vector<float> t{0.f, 0.5f, 1.f, -1.f};
    const auto e = recipes::bin_roundtrip_errors(t, 1, n);
    CHECK(e.values == 4);
    CHECK(e.mae_norm == Approx(2.5 / 1020.0).epsilon(1e-5));
    CHECK(e.mae_action == Approx(5.0 / 1020.0).epsilon(1e-4));
    CHECK(e.max_action == Approx(2.0 / 255.0).epsilon(1e-4));
}
