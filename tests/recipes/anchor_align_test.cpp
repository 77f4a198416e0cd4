// Anchor-and-Align: ACL labels, the anchoring loss, CKA and ridge probes, and end-to-end gradients
// through the anchoring and alignment paths with the LM head and the base weights frozen.
#include <catch2/catch.hpp>

#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/analysis/acl.hpp"
#include "vlat/analysis/cka.hpp"
#include "vlat/analysis/probe.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/recipes/anchor_align.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/optim.hpp"

using namespace vlat;
using namespace vlat::test;

namespace {

// 8x8 frames in 4x4 patches (4 + 4 wrist patches), D = 8, 2 blocks, 4 text tokens, one CLS
// query, LoRA rank 2 (alpha 4) on every block linear; L1 regression head over C = 2 steps.
constexpr std::size_t C = 2, A = 7;
using bb_cfg = policies::backbone_config<8, 2, 16, 2, 4, 1, 1, true, false, gelu_erf, 8, 4, 8, lora_config{.rank = 2, .alpha = 4}>;
using plain_cfg = policies::backbone_config<8, 2, 16, 2, 4, 1, 1, true, false, gelu_erf, 8, 4, 8>;
using bb_t = policies::backbone<bb_cfg>;
using head_t = heads::regression_head<8, C, A, 8>;
using policy_t = policies::policy<bb_t, head_t>;
using model_t = recipes::anchor_align<policy_t>;

policies::word_tokenizer tiny_tokenizer() {
    return policies::word_tokenizer(std::vector<std::string>{"pick up the bowl", "front back left right up down yes no"});
}

policy_t::batch random_batch(std::size_t B, std::uint64_t seed, std::size_t vocab) {
    policy_t::batch b;
    b.resize(B);
    b.image = random_vector(b.image.size(), seed, 0.f, 1.f);
    b.wrist = random_vector(b.wrist.size(), seed + 3, 0.f, 1.f);
    b.proprio = random_vector(b.proprio.size(), seed + 1);
    b.actions = random_vector(b.actions.size(), seed + 2);
    for (std::size_t i = 0; i < B; ++i) {
        // Translation of sample i along axis i % 3, sign alternating: every sample is labelled.
        for (std::size_t c = 0; c < C; ++c) b.actions[(i * C + c) * A + i % 3] = (i % 2 ? -0.9f : 0.9f);
        for (std::size_t t = 0; t < 4; ++t) {
            b.text[i * 4 + t] = std::int32_t(2 + (i * 3 + t + seed) % (vocab - 2));
            b.text_valid[i * 4 + t] = t < 2 + i % 3;  // 2..4 words: the pre-action token moves
        }
    }
    return b;
}

model_t make_model(std::uint64_t seed, recipes::anchor_align_mode mode) {
    model_t m(tiny_tokenizer(), {.mode = mode, .lambda_anchor = 2.f, .lambda_align = 0.5f, .acl = {}});
    rng r(seed);
    m.init(r);
    return m;
}

std::vector<float> values_of(model_t& m, std::string_view name) {
    std::vector<float> v;
    m.visit_params([&](std::string_view n, auto& p) {
        if (n == name) v.assign(p.value.data(), p.value.data() + p.value.size());
    });
    REQUIRE(!v.empty());
    return v;
}

std::vector<float> chunk_of(std::array<float, 3> t, std::array<float, 3> rot = {}, float grip = -1.f, std::size_t steps = 4) {
    std::vector<float> c(steps * 7, 0.f);
    for (std::size_t s = 0; s < steps; ++s) {
        for (std::size_t k = 0; k < 3; ++k) {
            c[s * 7 + k] = t[k];
            c[s * 7 + 3 + k] = rot[k];
        }
        c[s * 7 + 6] = grip;
    }
    return c;
}

}  // namespace

TEST_CASE("acl: each direction word, the stationary filter, grasp, completion and orientation", "[recipes]") {
    using analysis::acl_direction;
    const auto& words = sim::vocab::direction_words;
    // front +x, back -x, left +y, right -y, up +z, down -z (the vocabulary's world frame).
    const std::array<std::pair<std::array<float, 3>, std::string_view>, 6> cases{{{{0.5f, 0.1f, -0.1f}, "front"},
                                                                                  {{-0.5f, 0.2f, 0.f}, "back"},
                                                                                  {{0.1f, 0.6f, 0.2f}, "left"},
                                                                                  {{0.f, -0.4f, 0.3f}, "right"},
                                                                                  {{0.2f, 0.f, 0.7f}, "up"},
                                                                                  {{0.f, 0.3f, -0.8f}, "down"}}};
    for (const auto& [t, w] : cases) {
        const int k = acl_direction(chunk_of(t));
        INFO(w);
        REQUIRE(k >= 0);
        CHECK(words[std::size_t(k)] == w);
    }
    // The mean over the chunk decides: +x then -x with more -x is "back".
    auto mixed = chunk_of({0.6f, 0.f, 0.f});
    for (std::size_t s = 1; s < 4; ++s) mixed[s * 7] = -0.5f;
    CHECK(words[std::size_t(acl_direction(mixed))] == "back");
    // Stationary: ||mean translation|| below tau_dir is masked out.
    CHECK(acl_direction(chunk_of({0.05f, 0.05f, 0.f})) == -1);
    CHECK(acl_direction(chunk_of({0.05f, 0.05f, 0.f}), 7, {.tau_dir = 0.05, .tau_rot = 0.1}) >= 0);
    CHECK(acl_direction(chunk_of({0.f, 0.f, 0.f})) == -1);
    // Grasp: the last gripper command (> 0 closes) -> yes / no.
    CHECK(analysis::acl_grasp(chunk_of({}, {}, 1.f)) == 0);
    CHECK(analysis::acl_grasp(chunk_of({}, {}, -1.f)) == 1);
    // Completion: still second half -> yes (0).
    auto ending = chunk_of({0.8f, 0.f, 0.f});
    for (std::size_t s = 2; s < 4; ++s) ending[s * 7] = 0.f;
    CHECK(analysis::acl_completion(ending) == 0);
    CHECK(analysis::acl_completion(chunk_of({0.8f, 0.f, 0.f})) == 1);
    // Orientation: dominant rotation axis; small rotations are masked out.
    CHECK(words[std::size_t(analysis::acl_orientation(chunk_of({}, {0.f, 0.f, -0.4f})))] == "down");
    CHECK(analysis::acl_orientation(chunk_of({0.5f, 0.f, 0.f}, {0.02f, 0.f, 0.f})) == -1);
    // Phases: near-terminal first, then a gripper change.
    const auto c = chunk_of({0.5f, 0.f, 0.f});
    const std::vector<float> steady{-1.f, -1.f, -1.f, -1.f}, closing{-1.f, -1.f, 1.f, 1.f};
    CHECK(analysis::acl_phase_of(95, 100, c, steady) == int(analysis::acl_phase::completion));
    CHECK(analysis::acl_phase_of(10, 100, c, closing) == int(analysis::acl_phase::grasp));
    CHECK(analysis::acl_phase_of(10, 100, c, steady) == int(analysis::acl_phase::direction));
    CHECK(analysis::acl_phase_of(70, 100, c, steady) == -1);
    CHECK_THROWS_WITH(acl_direction(std::vector<float>(5, 0.f)), Catch::Contains("action dim"));
}

TEST_CASE("anchor_align: the anchoring loss is 0 with zero adapters and positive after a step", "[recipes]") {
    auto m = make_model(test_seed(1), recipes::anchor_align_mode::anchor);
    const auto b = random_batch(3, test_seed(2), m.policy.tokenizer.size());
    workspace ws;
    rng r(1);
    auto L0 = m.eval_losses(b, ws, r);
    CHECK(L0.anchor == 0.f);  // B = 0: the adapted backbone computes the anchor exactly
    CHECK(L0.action > 0.f);
    train::zero_grad(m);
    m.loss_and_backward(b, ws, r);
    train::adamw_config ac;
    ac.lr = 1e-2;
    train::adamw opt(m, ac);
    opt.step(m);
    auto L1 = m.eval_losses(b, ws, r);
    CHECK(L1.anchor > 0.f);
    CHECK(L1.total == Approx(L1.action + 2.f * L1.anchor).epsilon(1e-5));
}

TEST_CASE("cka: 1 on itself, invariant to orthogonal transforms and isotropic scaling", "[recipes]") {
    const std::size_t n = 40, d = 4;
    const auto x = random_normal(n * d, test_seed(3));
    CHECK(analysis::linear_cka<float>(x, d, x, d) == Approx(1.0).epsilon(1e-9));
    // A rotation in the (0, 1) plane and a reflection of axis 3, then scale by 3.5.
    const double th = 0.7, cs = std::cos(th), sn = std::sin(th);
    std::vector<float> y(n * d);
    for (std::size_t i = 0; i < n; ++i) {
        const float* r = x.data() + i * d;
        y[i * d + 0] = float(3.5 * (cs * r[0] - sn * r[1]));
        y[i * d + 1] = float(3.5 * (sn * r[0] + cs * r[1]));
        y[i * d + 2] = float(3.5 * r[2]);
        y[i * d + 3] = float(-3.5 * r[3]);
    }
    CHECK(analysis::linear_cka<float>(x, d, y, d) == Approx(1.0).epsilon(1e-6));
    // Unrelated representations score well below 1; an anisotropic scaling changes the score.
    const auto z = random_normal(n * d, test_seed(4));
    CHECK(analysis::linear_cka<float>(x, d, z, d) < 0.5);
    std::vector<float> s = x;
    for (std::size_t i = 0; i < n; ++i) s[i * d] *= 10.f;
    CHECK(analysis::linear_cka<float>(x, d, s, d) < 0.99);
    CHECK_THROWS_WITH(analysis::linear_cka<float>(x, d, std::vector<float>(8, 0.f), d), Catch::Contains("same samples"));
}

TEST_CASE("ridge probe: R^2 ~ 1 on a linear problem, ~ 0 on noise", "[recipes]") {
    const std::size_t n = 200, d = 5, k = 2;
    const auto xf = random_normal(2 * n * d, test_seed(5));
    const auto nf = random_normal(2 * n * k, test_seed(6), 0.01f);
    std::vector<double> x(xf.begin(), xf.end()), y(2 * n * k), noise(2 * n * k);
    const double w[d][k] = {{1.0, -0.5}, {0.3, 2.0}, {0.0, 0.7}, {-1.2, 0.0}, {0.5, 0.5}};
    for (std::size_t i = 0; i < 2 * n; ++i)
        for (std::size_t q = 0; q < k; ++q) {
            double s = q == 0 ? 0.4 : -1.0;  // intercepts
            for (std::size_t p = 0; p < d; ++p) s += x[i * d + p] * w[p][q];
            y[i * k + q] = s + nf[i * k + q];
            noise[i * k + q] = nf[i * k + q];
        }
    const std::span<const double> X(x), Y(y), Nz(noise);
    const double r2 = analysis::ridge_probe_r2(X.first(n * d), Y.first(n * k), X.subspan(n * d), Y.subspan(n * k), d, k, 1e-3);
    CHECK(r2 > 0.999);
    const double r2n = analysis::ridge_probe_r2(X.first(n * d), Nz.first(n * k), X.subspan(n * d), Nz.subspan(n * k), d, k, 1.0);
    CHECK(r2n < 0.1);
    const auto m = analysis::fit_ridge(X.first(n * d), d, Y.first(n * k), k, 1e-3);
    CHECK(m.b[0] == Approx(0.4).margin(1e-2));
    CHECK(m.w[3 * k + 0] == Approx(-1.2).margin(1e-2));
}

TEST_CASE("anchor_align: gradients check through anchoring and alignment; LM head and anchor stay fixed", "[recipes]") {
    auto m = make_model(test_seed(7), recipes::anchor_align_mode::anchor_align);
    m.policy.head.loss_kind = heads::regression_loss_kind::mse;  // smooth, for finite differences
    rng r(test_seed(8));
    // Non-zero adapters (the anchoring term is non-trivial) and a W_proj away from the identity;
    // larger text rows than the N(0, 0.02) default so their gradients clear the checker's floor.
    m.visit_params([&](std::string_view n, auto& p) {
        if (n.find("lora_B") != std::string_view::npos) r.fill_normal(p.value.span(), 0.f, 0.3f);
        if (n == "w_proj.weight")
            for (std::size_t i = 0; i < p.value.size(); ++i) p.value.data()[i] += float(0.2 * (r.uniform_d() - 0.5));
    });
    r.fill_normal(m.policy.backbone.text_embed.weight.value.span(), 0.f, 0.5f);
    r.fill_normal(m.policy.backbone.lm_head_weight.value.span(), 0.f, 0.5f);
    const auto b = random_batch(3, test_seed(9), m.policy.tokenizer.size());
    workspace ws;
    {
        rng q(1);
        const auto L = m.eval_losses(b, ws, q);
        REQUIRE(L.labelled == 3);
        REQUIRE(L.anchor > 0.f);
        REQUIRE(L.align > 0.f);
    }
    auto loss = [&] {
        ws.reset();
        rng q(1);
        return double(m.eval_losses(b, ws, q).total);
    };
    auto backward = [&] {
        ws.reset();
        rng q(1);
        m.loss_and_backward(b, ws, q);
    };
    grad_check_options o;
    o.eps = 1e-2;
    // Two blocks with adapters, the anchor pass and the LM head: float32 rounding leaves ~2e-4 on
    // a central difference, so derivatives below 5e-2 are judged on absolute error (<= 5e-4).
    o.abs_floor = 5e-2;
    const auto rep = check_gradients(m, loss, backward, std::span<const grad_input>{}, o);
    INFO(rep.str());
    CHECK(rep.passed());
    REQUIRE(rep.find("w_proj.weight"));
    REQUIRE(rep.find("policy.backbone.blocks.0.attn.q_proj.lora_A.weight"));
    REQUIRE(rep.find("policy.backbone.blocks.1.mlp.fc2.lora_B.weight"));
    REQUIRE(rep.find("policy.head.queries"));
    CHECK(!rep.find("policy.backbone.lm_head.weight"));
    CHECK(!rep.find("policy.backbone.blocks.0.attn.q_proj.base_layer.weight"));

    // One optimizer step: the LM head, the base weights (the anchor) and the embeddings are unchanged.
    const auto lm0 = values_of(m, "policy.backbone.lm_head.weight");
    const auto base0 = values_of(m, "policy.backbone.blocks.1.attn.v_proj.base_layer.weight");
    const auto emb0 = values_of(m, "policy.backbone.text_embed.weight");
    const auto a0 = values_of(m, "policy.backbone.blocks.0.attn.q_proj.lora_A.weight");
    train::zero_grad(m);
    backward();
    for (float g : m.policy.backbone.lm_head_weight.grad) CHECK(g == 0.f);
    train::adamw opt(m);
    opt.step(m);
    CHECK(values_of(m, "policy.backbone.lm_head.weight") == lm0);
    CHECK(values_of(m, "policy.backbone.blocks.1.attn.v_proj.base_layer.weight") == base0);
    CHECK(values_of(m, "policy.backbone.text_embed.weight") == emb0);
    CHECK(values_of(m, "policy.backbone.blocks.0.attn.q_proj.lora_A.weight") != a0);
}

TEST_CASE("anchor_align: pretrained weights load into the LoRA backbone; modes route the gradients", "[recipes]") {
    policies::backbone<plain_cfg> pre(tiny_tokenizer().size());
    rng r(test_seed(10));
    pre.init(r);
    model_t m(tiny_tokenizer(), {.mode = recipes::anchor_align_mode::frozen});
    m.from_pretrained(pre, tiny_tokenizer(), r);
    CHECK(m.policy.backbone.blocks[1].ffn.fc1.base_layer.weight.value.data()[5] == pre.blocks[1].ffn.fc1.weight.value.data()[5]);
    const auto b = random_batch(2, test_seed(11), m.policy.tokenizer.size());
    workspace ws;
    // Frozen: no backbone parameter receives a gradient.
    train::zero_grad(m);
    m.loss_and_backward(b, ws, r);
    double bb_grad = 0;
    m.policy.backbone.visit_params([&](std::string_view, auto& p) {
        for (float g : p.grad) bb_grad += std::abs(g);
    });
    CHECK(bb_grad == 0.0);
    // The un-adapted LoRA backbone computes the pretrained one.
    {
        typename policies::backbone<plain_cfg>::cache c0;
        typename bb_t::cache c1;
        const auto in = m.policy.backbone_input(b);
        typename policies::backbone<plain_cfg>::input in0;
        in0.batch = in.batch;
        in0.image = in.image;
        in0.wrist = in.wrist;
        in0.proprio = in.proprio;
        in0.text = in.text;
        in0.text_valid = in.text_valid;
        pre.forward(in0, c0, ws);
        m.policy.backbone.forward(in, c1, ws);
        CHECK(max_abs_diff({c0.out.data(), c0.out.size()}, {c1.out.data(), c1.out.size()}) == 0.0);
    }
    // Knowledge insulation needs its VQA batch.
    m.cfg.mode = recipes::anchor_align_mode::knowledge_insulation;
    m.freeze();
    CHECK_THROWS_WITH(m.loss_and_backward(b, ws, r), Catch::Contains("VQA batch"));
}

TEST_CASE("acl: chance is the best constant answer; a constant language channel is flagged; counts pool", "[recipes]") {
    using analysis::acl_phase;
    analysis::acl_counts a;
    // Grasp: labels yes, yes, no; the language channel always says "yes" (index 0).
    a.add(acl_phase::grasp, 0, 0, 0);
    a.add(acl_phase::grasp, 0, 0, 1);
    a.add(acl_phase::grasp, 1, 0, 1);
    CHECK(a.n[std::size_t(acl_phase::grasp)] == 3);
    CHECK(a.language[std::size_t(acl_phase::grasp)] == 2);
    CHECK(a.chance(acl_phase::grasp) == Approx(2.0 / 3.0));
    CHECK(a.constant_language(acl_phase::grasp));
    CHECK(a.modal_answer(acl_phase::grasp) == 0);
    // Direction: two different answers, labels left and right.
    a.add(acl_phase::direction, 2, 2, 2);
    a.add(acl_phase::direction, 3, 1, 3);
    CHECK(a.distinct_answers(acl_phase::direction) == 2);
    CHECK_FALSE(a.constant_language(acl_phase::direction));
    CHECK(a.chance(acl_phase::direction) == Approx(0.5));
    CHECK(a.aligned[std::size_t(acl_phase::direction)] == 1);
    // A phase without samples is neither constant nor above chance.
    CHECK_FALSE(a.constant_language(acl_phase::orientation));
    CHECK(a.chance(acl_phase::orientation) == 0.0);
    CHECK(a.modal_answer(acl_phase::orientation) == -1);
    // A missing answer (-1) is a miss and no word.
    a.add(acl_phase::completion, 1, -1, 1);
    CHECK(a.distinct_answers(acl_phase::completion) == 0);
    CHECK(a.language[std::size_t(acl_phase::completion)] == 0);
    // Pooling doubles every count and keeps the shares.
    analysis::acl_counts b = a;
    b.merge(a);
    CHECK(b.n[std::size_t(acl_phase::grasp)] == 6);
    CHECK(b.truth_words[std::size_t(acl_phase::grasp)][0] == 4);
    CHECK(b.language_words[std::size_t(acl_phase::direction)][1] == 2);
    CHECK(b.chance(acl_phase::grasp) == Approx(2.0 / 3.0));
    // Labels outside the phase's words are rejected with the phase's name.
    CHECK_THROWS_WITH(a.add(acl_phase::grasp, 2, 0, 0), Catch::Contains("grasp"));
    CHECK_THROWS_WITH(a.add(acl_phase::direction, 0, 6, 0), Catch::Contains("direction"));
    // The questions: the completion one is the VQA task_done template.
    CHECK(analysis::acl_question(acl_phase::completion, "bowl on plate") == sim::vocab::q_task_done("bowl on plate"));
    CHECK(analysis::acl_question(acl_phase::direction) != analysis::acl_question(acl_phase::orientation));
}

namespace {
// A text slot of 8 words, so that every ACL question fits.
using q_cfg = policies::backbone_config<8, 2, 16, 2, 8, 1, 1, true, false, gelu_erf, 8, 4, 8, lora_config{.rank = 2, .alpha = 4}>;
using q_policy_t = policies::policy<policies::backbone<q_cfg>, head_t>;
using q_model_t = recipes::anchor_align<q_policy_t>;
}  // namespace

TEST_CASE("anchor_align: each phase's question is answered at its own last word through the LM head (constructed weights)",
          "[recipes]") {
    using analysis::acl_phase;
    const policies::word_tokenizer tok(
        std::vector<std::string>{"which way is the gripper to move turn closed next task done bowl", "front back left right up down yes no"});
    q_model_t m(tok, {.mode = recipes::anchor_align_mode::action_only});
    rng r(test_seed(30));
    m.init(r);
    const auto id = [&](std::string_view w) { return std::size_t(m.policy.tokenizer.id(w, true)); };
    // Every block is the identity (all its weights, biases and adapters 0, norms kept), positions
    // are 0, and only four words have an embedding: one-hot rows e0..e3. After the final LayerNorm
    // the last word's state is largest along its own axis, so the LM head rows below make the
    // answer of each question a known word: "move" -> left, "next" -> no, "bowl" -> yes, "turn" -> up.
    const std::array<std::pair<std::string_view, std::string_view>, 4> keyed{
        {{"move", "left"}, {"next", "no"}, {"bowl", "yes"}, {"turn", "up"}}};
    m.policy.backbone.visit_params([&](std::string_view n, auto& p) {
        const std::string name(n);
        const bool block = name.rfind("blocks.", 0) == 0;
        if (block && name.find("norm") == std::string::npos) p.value.fill(0.f);
        if (name == "pos_embed" || name == "text_embed.weight" || name == "lm_head.weight") p.value.fill(0.f);
        for (std::size_t k = 0; k < keyed.size(); ++k) {
            if (name == "text_embed.weight") p.value.data()[id(keyed[k].first) * 8 + k] = 1.f;
            if (name == "lm_head.weight") p.value.data()[id(keyed[k].second) * 8 + k] = 1.f;
        }
    });
    q_policy_t::batch b;
    b.resize(5);
    b.image = random_vector(b.image.size(), test_seed(31), 0.f, 1.f);
    b.wrist = random_vector(b.wrist.size(), test_seed(32), 0.f, 1.f);
    b.proprio = random_vector(b.proprio.size(), test_seed(33));
    b.actions = random_vector(b.actions.size(), test_seed(34));
    const std::array<acl_phase, 5> ph{acl_phase::direction, acl_phase::grasp, acl_phase::completion, acl_phase::orientation,
                                      acl_phase::direction};
    const std::array<std::string_view, 5> want{"left", "no", "yes", "up", "left"};
    const auto dir = m.direction_ids();
    const std::array<int, 2> yn{int(id("yes")), int(id("no"))};
    std::vector<std::span<const int>> cand;
    for (std::size_t i = 0; i < ph.size(); ++i) {
        m.set_text(b, i, analysis::acl_question(ph[i], "the bowl"));
        cand.push_back(analysis::acl_words(ph[i]).size() == 6 ? std::span<const int>(dir) : std::span<const int>(yn));
    }
    // The questions have 7, 5, 4, 7 and 7 words: each is read where it ends, not at a fixed slot.
    REQUIRE(b.text_valid[2 * 8 + 3] == 1);
    REQUIRE(b.text_valid[2 * 8 + 4] == 0);
    workspace ws;
    const auto ans = m.language_answers(b, cand, ws);
    REQUIRE(ans.size() == 5);
    for (std::size_t i = 0; i < ph.size(); ++i) {
        INFO("sample " << i << ", phase " << analysis::acl_phase_name(ph[i]));
        REQUIRE(ans[i] >= 0);
        CHECK(analysis::acl_words(ph[i])[std::size_t(ans[i])] == want[i]);
    }
    // The question counts, not the instruction: ending on another word changes the answer.
    m.set_text(b, 0, "which way is the gripper to turn");
    CHECK(analysis::acl_words(ph[0])[std::size_t(m.language_answers(b, cand, ws)[0])] == "up");
    // Questions that do not fit, and empty ones, are rejected with the text.
    CHECK_THROWS_WITH(m.set_text(b, 1, "which way is the gripper to move the bowl"), Catch::Contains("the text slot holds 8"));
    CHECK_THROWS_WITH(m.set_text(b, 1, ""), Catch::Contains("set_text"));
    CHECK_THROWS_WITH(m.language_answers(b, std::span(cand).first(4), ws), Catch::Contains("4 candidate lists"));
}
