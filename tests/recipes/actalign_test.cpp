// ActAlign: end-to-end gradients (the alignment gradient reaches the backbone and the shared
// decoder), the sharing switch, training lowers both losses, and the saved policy is the plain one.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/recipes/actalign.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/optim.hpp"

using namespace vlat;
using namespace vlat::test;

namespace {

// 8x8 frames in 4x4 patches, D = 8, 1 block, 3 text tokens, one CLS query repeated to the chunk
// length C = 2; flow head of width 8, one block, with either decoder.
constexpr std::size_t C = 2, A = 7;
using bb_cfg = policies::backbone_config<8, 2, 16, 1, 3, 1, C, false, false, gelu_erf, 8, 4, 8>;
using bb_t = policies::backbone<bb_cfg>;
using mlp_head = heads::flow_matching_head<8, C, A, 8, 2, 16, 1, heads::time_fusion::mlp, heads::flow_mlp_decoder<8, 8, A>>;
using lin_head = heads::flow_matching_head<8, C, A, 8, 2, 16, 1>;
using mlp_policy = policies::policy<bb_t, mlp_head>;
using lin_policy = policies::policy<bb_t, lin_head>;

policies::word_tokenizer tiny_tokenizer() { return policies::word_tokenizer(std::vector<std::string>{"pick up the bowl", "open drawer"}); }

template <class Policy>
typename Policy::batch random_batch(std::size_t B, std::uint64_t seed, std::size_t vocab) {
    typename Policy::batch b;
    b.resize(B);
    b.image = random_vector(b.image.size(), seed, 0.f, 1.f);
    b.proprio = random_vector(b.proprio.size(), seed + 1);
    b.actions = random_vector(b.actions.size(), seed + 2);
    for (std::size_t i = 0; i < b.text.size(); ++i) {
        b.text[i] = std::int32_t(2 + (i * 3 + seed) % (vocab - 2));
        b.text_valid[i] = 1;
    }
    return b;
}

template <class Policy>
recipes::actalign<Policy> make_model(std::uint64_t seed, recipes::actalign_config cfg) {
    recipes::actalign<Policy> m(tiny_tokenizer(), cfg);
    rng r(seed);
    m.init(r);
    // Larger positions, CLS and text rows than the N(0, 0.02) default: their gradients then sit
    // well above the checker's absolute floor.
    r.fill_normal(m.policy.backbone.pos_embed.value.span(), 0.f, 0.5f);
    r.fill_normal(m.policy.backbone.cls_token.value.span(), 0.f, 0.5f);
    r.fill_normal(m.policy.backbone.text_embed.weight.value.span(), 0.f, 0.5f);
    return m;
}

template <class Model>
grad_check_report check_model(Model& m, const typename Model::policy_t::batch& b, double eps) {
    workspace ws;
    auto loss = [&] {
        ws.reset();
        rng noise(5);  // the same t and eps in every evaluation: a fixed objective
        return double(m.eval_losses(b, ws, noise).total);
    };
    auto backward = [&] {
        ws.reset();
        rng noise(5);
        m.loss_and_backward(b, ws, noise);
    };
    grad_check_options o;
    o.eps = eps;
    o.abs_floor = 2e-2;  // as the backbone's check: a few hundred rows through several stages
    return check_gradients(m, loss, backward, std::span<const grad_input>{}, o);
}

template <class Model>
std::vector<float> grads_of(Model& m, const std::string& name, const typename Model::policy_t::batch& b) {
    zero_grad(m);
    workspace ws;
    rng noise(5);
    m.loss_and_backward(b, ws, noise);
    std::vector<float> g;
    m.visit_params([&](std::string_view n, auto& p) {
        if (n == name) g.assign(p.grad.begin(), p.grad.end());
    });
    REQUIRE(!g.empty());
    return g;
}

double max_abs_diff(const std::vector<float>& a, const std::vector<float>& b) {
    double d = 0;
    for (std::size_t i = 0; i < a.size(); ++i) d = std::max(d, double(std::abs(a[i] - b[i])));
    return d;
}

}  // namespace

TEST_CASE("actalign: gradients of L_flow + lambda L_align check end to end (linear decoder)", "[recipes]") {
    auto m = make_model<lin_policy>(test_seed(1), {.align = true, .share_decoder = true, .lambda = 0.5f});
    const auto b = random_batch<lin_policy>(2, test_seed(2), m.policy.tokenizer.size());
    const auto rep = check_model(m, b, 1e-2);
    INFO(rep.str());
    CHECK(rep.passed());
    REQUIRE(rep.find("align_proj.weight"));
    REQUIRE(rep.find("head.action_out_proj.weight"));
    REQUIRE(rep.find("backbone.cls_token"));
}

TEST_CASE("actalign: gradients check with the two-layer decoder, shared and separate", "[recipes]") {
    for (bool share : {true, false}) {
        auto m = make_model<mlp_policy>(test_seed(3), {.align = true, .share_decoder = share, .lambda = 0.5f});
        const auto b = random_batch<mlp_policy>(2, test_seed(4), m.policy.tokenizer.size());
        // eps 1e-3: the ReLU inside the decoder has kinks a 1e-2 step may cross.
        const auto rep = check_model(m, b, 1e-3);
        INFO("share " << share << "\n" << rep.str());
        CHECK(rep.passed());
        CHECK((rep.find("align_decoder.action_decoder.layer1.weight") != nullptr) == !share);
    }
}

TEST_CASE("actalign: the alignment gradient reaches the backbone and only the decoder it uses", "[recipes]") {
    const auto b = random_batch<mlp_policy>(3, test_seed(5), tiny_tokenizer().size());
    auto off = make_model<mlp_policy>(test_seed(6), {.align = false});
    auto shared = make_model<mlp_policy>(test_seed(6), {.align = true, .share_decoder = true});
    auto separate = make_model<mlp_policy>(test_seed(6), {.align = true, .share_decoder = false});
    const std::string dec = "head.action_decoder.layer2.weight", cls = "backbone.cls_token";
    // Alignment on: the CLS query and the shared decoder receive extra gradient.
    CHECK(max_abs_diff(grads_of(off, cls, b), grads_of(shared, cls, b)) > 1e-6);
    CHECK(max_abs_diff(grads_of(off, dec, b), grads_of(shared, dec, b)) > 1e-6);
    // Separate decoder: the head's decoder sees only L_flow; the backbone still gets L_align.
    CHECK(max_abs_diff(grads_of(off, dec, b), grads_of(separate, dec, b)) == 0);
    CHECK(max_abs_diff(grads_of(off, cls, b), grads_of(separate, cls, b)) > 1e-6);
    // Alignment off: the loss is the flow loss alone.
    workspace ws;
    rng n1(5), n2(5);
    const auto l_off = off.eval_losses(b, ws, n1);
    ws.reset();
    const float l_plain = off.policy.eval_loss(b, ws, n2);
    CHECK(l_off.total == l_plain);
    CHECK(l_off.align == 0.f);
}

TEST_CASE("actalign: training on one batch lowers both losses", "[recipes]") {
    // lambda 1: the random targets of one batch are memorised through the CLS path in few steps.
    auto m = make_model<mlp_policy>(test_seed(7), {.align = true, .share_decoder = true, .lambda = 1.f});
    const auto b = random_batch<mlp_policy>(8, test_seed(8), m.policy.tokenizer.size());
    train::adamw opt(m, train::adamw_config{.lr = 3e-3});
    workspace ws;
    recipes::actalign<mlp_policy>::losses first, last;
    for (int s = 0; s < 120; ++s) {
        zero_grad(m);
        ws.reset();
        rng noise(11);
        const auto l = m.loss_and_backward(b, ws, noise);
        if (s == 0) first = l;
        last = l;
        opt.step(m);
    }
    INFO("flow " << first.flow << " -> " << last.flow << ", align " << first.align << " -> " << last.align);
    CHECK(last.flow < 0.7f * first.flow);
    CHECK(last.align < 0.7f * first.align);
}

TEST_CASE("actalign: the saved policy is the plain policy (no alignment tensors)", "[recipes][io]") {
    auto m = make_model<mlp_policy>(test_seed(9), {.align = true, .share_decoder = false});
    const auto dir = std::filesystem::temp_directory_path() / ("vlat_actalign_" + std::to_string(test_seed(10)));
    std::filesystem::create_directories(dir);
    const std::string path = (dir / "policy.safetensors").string();
    policies::save_policy(path, m.policy);
    const auto f = io::safetensors_view::load(path);
    REQUIRE(f.contains("head.action_decoder.layer1.weight"));
    for (const auto& e : f.entries()) {
        INFO(e.name);
        CHECK(e.name.rfind("align", 0) != 0);
    }
    mlp_policy plain(tiny_tokenizer());
    policies::load_policy(path, plain);
    const auto b = random_batch<mlp_policy>(2, test_seed(11), plain.tokenizer.size());
    std::vector<float> y1(2 * C * A), y2(2 * C * A);
    workspace ws;
    rng r1(3), r2(3);
    m.policy.predict(b, {y1.data(), 2 * C}, ws, r1, 0.f);
    ws.reset();
    plain.predict(b, {y2.data(), 2 * C}, ws, r2, 0.f);
    CHECK(y1 == y2);
    std::filesystem::remove_all(dir);
}
