// Optimizers, clipping, freezing, schedules and EMA: hand-computed steps and PyTorch goldens
// (tests/data/optim_*.safetensors from scripts/golden/make_optim_goldens.py, torch 1.13).
#include <catch2/catch.hpp>

#include <cmath>
#include <string>
#include <vector>

#include "train_fixture.hpp"
#include "vlat/io/json.hpp"
#include "vlat/train.hpp"

using Catch::Matchers::Contains;
using vlat::test::two_param_model;

namespace {

vlat::train::adamw_config adamw_from_json(const std::string& s) {
    const auto j = vlat::io::json::parse(s);
    vlat::train::adamw_config c;
    c.lr = j.at("lr").as_double();
    c.beta1 = j.at("beta1").as_double();
    c.beta2 = j.at("beta2").as_double();
    c.eps = j.at("eps").as_double();
    c.weight_decay = j.at("weight_decay").as_double();
    return c;
}

template <class Opt, class Cfg>
void check_golden(const vlat::io::safetensors_view& g, const std::string& tag, const Cfg& cfg, double tol) {
    two_param_model m;
    vlat::test::assign(m.p, g.to_f32(tag + ".p.init"));
    vlat::test::assign(m.b, g.to_f32(tag + ".b.init"));
    const auto gp = g.to_f32(tag + ".p.grads"), gb = g.to_f32(tag + ".b.grads");
    const auto ap = g.to_f32(tag + ".p.after"), ab = g.to_f32(tag + ".b.after");
    Opt opt(m, cfg);
    const std::size_t steps = std::stoul(g.metadata().at("steps"));
    for (std::size_t s = 0; s < steps; ++s) {
        vlat::test::assign_grad(m.p, gp, s * 12);
        vlat::test::assign_grad(m.b, gb, s * 5);
        opt.step(m);
        INFO(tag << " step " << s + 1);
        CHECK(vlat::test::max_diff(m.p, ap, s * 12) <= tol);
        CHECK(vlat::test::max_diff(m.b, ab, s * 5) <= tol);
    }
}

struct other_model {
    vlat::param<float, 3, 4> p;
    vlat::param<float, 6> c;
    template <class F>
    void visit_params(F&& f) {
        f("p", p);
        f("c", c);
    }
};

}  // namespace

TEST_CASE("adamw: first step matches the update equation computed by hand", "[train]") {
    two_param_model m;
    for (std::size_t i = 0; i < 12; ++i) {
        m.p.value[i] = 0.1f * float(i) - 0.5f;
        m.p.grad[i] = (i % 3 == 0 ? -1.f : 1.f) * 0.01f * float(i + 1);
    }
    m.b.frozen = true;
    m.b.value.fill(3.f);
    m.b.grad.fill(1.f);
    vlat::train::adamw_config c;
    c.lr = 0.1;
    c.weight_decay = 0.5;
    vlat::train::adamw opt(m, c);
    const two_param_model before = m;
    opt.step(m);
    for (std::size_t i = 0; i < 12; ++i) {
        // t = 1: m = (1-b1) g, v = (1-b2) g^2, bias-corrected m/(sqrt v + eps) = g/(|g| + eps/sqrt(1-b2)... )
        const double g = before.p.grad[i];
        const double mh = (1 - 0.9) * g / (1 - 0.9), vh = (1 - 0.999) * g * g / (1 - 0.999);
        const double want = double(before.p.value[i]) * (1 - 0.1 * 0.5) - 0.1 * mh / (std::sqrt(vh) + 1e-8);
        CHECK(m.p.value[i] == Approx(want).margin(1e-6));  // float arithmetic on O(1) values
    }
    for (std::size_t i = 0; i < 5; ++i) CHECK(m.b.value[i] == 3.f);  // frozen: untouched
    CHECK(opt.slots()[1].step == 0);
    CHECK(opt.slots()[0].step == 1);
}

TEST_CASE("adamw: five steps match torch.optim.AdamW for three configurations", "[train]") {
    const auto g = vlat::test::fixture("optim_adamw.safetensors");
    for (const char* tag : {"custom", "defaults", "openpi"}) {
        const auto cfg = adamw_from_json(g.metadata().at(tag));
        // Same float32 operations as torch; fused multiply-adds under -march=native and a
        // different rounding order leave at most 1 ulp (1.2e-7) on O(1) values after five steps
        // (measured); 5e-7 allows 4 ulps.
        check_golden<vlat::train::adamw>(g, tag, cfg, 5e-7);
    }
    // The defaults in the fixture are torch's, which are ours.
    const auto d = adamw_from_json(g.metadata().at("defaults"));
    const vlat::train::adamw_config ours;
    CHECK(d.lr == ours.lr);
    CHECK(d.beta1 == ours.beta1);
    CHECK(d.beta2 == ours.beta2);
    CHECK(d.eps == ours.eps);
    CHECK(d.weight_decay == ours.weight_decay);
    // The optimizer state after five steps matches torch's exp_avg / exp_avg_sq.
    two_param_model m;
    vlat::test::assign(m.p, g.to_f32("custom.p.init"));
    vlat::test::assign(m.b, g.to_f32("custom.b.init"));
    vlat::train::adamw opt(m, adamw_from_json(g.metadata().at("custom")));
    const auto gp = g.to_f32("custom.p.grads"), gb = g.to_f32("custom.b.grads");
    for (std::size_t s = 0; s < 5; ++s) {
        vlat::test::assign_grad(m.p, gp, s * 12);
        vlat::test::assign_grad(m.b, gb, s * 5);
        opt.step(m);
    }
    const auto ea = g.to_f32("custom.p.exp_avg"), eas = g.to_f32("custom.p.exp_avg_sq");
    for (std::size_t i = 0; i < 12; ++i) {
        CHECK(opt.slots()[0].buffers[0][i] == Approx(ea[i]).epsilon(1e-5));
        CHECK(opt.slots()[0].buffers[1][i] == Approx(eas[i]).epsilon(1e-5));
    }
}

TEST_CASE("sgd: plain, momentum with dampening, and nesterov match torch.optim.SGD", "[train]") {
    const auto g = vlat::test::fixture("optim_sgd.safetensors");
    for (const char* tag : {"plain", "momentum", "nesterov"}) {
        const auto j = vlat::io::json::parse(g.metadata().at(tag));
        vlat::train::sgd_config c;
        c.lr = j.at("lr").as_double();
        if (const auto* v = j.find("momentum")) c.momentum = v->as_double();
        if (const auto* v = j.find("dampening")) c.dampening = v->as_double();
        if (const auto* v = j.find("weight_decay")) c.weight_decay = v->as_double();
        if (const auto* v = j.find("nesterov")) c.nesterov = v->as_bool();
        check_golden<vlat::train::sgd>(g, tag, c, 5e-7);  // float32 rounding order, as for AdamW
    }
}

TEST_CASE("sgd: momentum step by hand", "[train]") {
    two_param_model m;
    m.p.value.fill(1.f);
    m.p.grad.fill(0.5f);
    vlat::train::sgd opt(m, {.lr = 0.1, .momentum = 0.9, .dampening = 0, .weight_decay = 0, .nesterov = false});
    opt.step(m);  // b = g = 0.5; p = 1 - 0.05
    CHECK(m.p.value[0] == Approx(0.95f));
    opt.step(m);  // b = 0.9 * 0.5 + 0.5 = 0.95; p = 0.95 - 0.095
    CHECK(m.p.value[0] == Approx(0.855f));
    CHECK_THROWS_WITH(vlat::train::sgd(m, {.lr = 0.1, .momentum = 0, .dampening = 0, .weight_decay = 0, .nesterov = true}),
                      Contains("nesterov needs momentum > 0"));
}

TEST_CASE("clip_grad_norm: matches torch.nn.utils.clip_grad_norm_ and skips frozen params", "[train]") {
    const auto g = vlat::test::fixture("optim_sgd.safetensors");
    two_param_model m;
    vlat::test::assign_grad(m.p, g.to_f32("clip.p.grad"));
    vlat::test::assign_grad(m.b, g.to_f32("clip.b.grad"));
    const double norm = vlat::train::clip_grad_norm(m, 1.5);
    CHECK(norm == Approx(g.to_f32("clip.norm")[0]).epsilon(1e-6));
    const auto cp = g.to_f32("clip.p.clipped"), cb = g.to_f32("clip.b.clipped");
    for (std::size_t i = 0; i < 12; ++i) CHECK(m.p.grad[i] == Approx(cp[i]).epsilon(1e-6));
    for (std::size_t i = 0; i < 5; ++i) CHECK(m.b.grad[i] == Approx(cb[i]).epsilon(1e-6));
    CHECK(vlat::train::grad_norm(m) == Approx(1.5).epsilon(1e-5));
    // Below the limit nothing changes; frozen params do not count.
    m.b.frozen = true;
    const float before = m.p.grad[3];
    const double n2 = vlat::train::clip_grad_norm(m, 100.0);
    CHECK(m.p.grad[3] == before);
    double s = 0;
    for (std::size_t i = 0; i < 12; ++i) s += double(m.p.grad[i]) * m.p.grad[i];
    CHECK(n2 == Approx(std::sqrt(s)));
}

TEST_CASE("zero_grad, freeze by prefix and count_params", "[train]") {
    two_param_model m;
    m.p.grad.fill(2.f);
    m.b.grad.fill(3.f);
    vlat::train::zero_grad(m);
    for (float x : m.p.grad) CHECK(x == 0.f);
    for (float x : m.b.grad) CHECK(x == 0.f);
    CHECK(vlat::train::freeze(m, "p") == 1);
    CHECK(m.p.frozen);
    CHECK_FALSE(m.b.frozen);
    CHECK(vlat::train::count_params(m) == 17);
    CHECK(vlat::train::count_params(m, true) == 5);
    CHECK(vlat::train::unfreeze(m, "") == 2);
    CHECK_FALSE(m.p.frozen);
}

TEST_CASE("optimizers reject a model that no longer matches their state", "[train]") {
    two_param_model m;
    vlat::train::adamw opt(m);
    other_model o;
    CHECK_THROWS_WITH(opt.step(o), Contains("parameter 1 is 'c' of 6 elements, state was built for 'b' of 5"));
}

TEST_CASE("schedules: constant and optax-style warmup + cosine to a floor", "[train]") {
    CHECK(vlat::train::constant_schedule{0.3}(12345) == 0.3);
    const vlat::train::warmup_cosine_schedule s(1e-3, 10, 110, 1e-5);
    CHECK(s(0) == Approx(1e-3 / 11));                       // init = peak / (warmup + 1)
    CHECK(s(5) == Approx(1e-3 / 11 + (1e-3 - 1e-3 / 11) * 0.5));
    CHECK(s(10) == Approx(1e-3));                           // peak at the end of warmup
    CHECK(s(60) == Approx(1e-5 + (1e-3 - 1e-5) * 0.5));    // halfway: cos(pi/2) = 0
    CHECK(s(110) == Approx(1e-5));
    CHECK(s(1000) == Approx(1e-5));                         // stays at the floor
    for (std::uint64_t t = 10; t < 110; ++t) CHECK(s(t + 1) <= s(t));
    CHECK_THROWS_WITH(vlat::train::warmup_cosine_schedule(1e-3, 10, 10), Contains("must exceed warmup_steps"));
}

TEST_CASE("ema: shadow follows decay, swap exchanges and restores", "[train]") {
    two_param_model m;
    m.p.value.fill(1.f);
    m.b.value.fill(-2.f);
    vlat::train::ema e(m, 0.9);
    m.p.value.fill(2.f);
    e.update(m);  // 0.9 * 1 + 0.1 * 2
    CHECK(e.shadow(0)[0] == Approx(1.1f));
    m.p.value.fill(3.f);
    e.update(m);  // 0.9 * 1.1 + 0.1 * 3
    CHECK(e.shadow(0)[7] == Approx(1.29f));
    CHECK(e.shadow(1)[0] == Approx(-2.f));
    e.swap(m);
    CHECK(m.p.value[0] == Approx(1.29f));
    e.swap(m);
    CHECK(m.p.value[0] == 3.f);
    e.copy_to(m);
    CHECK(m.p.value[11] == Approx(1.29f));
}
