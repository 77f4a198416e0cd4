// Losses: closed forms, central finite differences of the returned mean, and PyTorch goldens.
#include <catch2/catch.hpp>

#include <cmath>
#include <functional>
#include <vector>

#include "support/test_util.hpp"
#include "train_fixture.hpp"
#include "vlat/train/losses.hpp"

using Catch::Matchers::Contains;
using vlat::dmatrix_view;
namespace tr = vlat::train;

namespace {

dmatrix_view<const float> cview(const std::vector<float>& v, std::size_t r, std::size_t c) { return {v.data(), r, c}; }
dmatrix_view<float> mview(std::vector<float>& v, std::size_t r, std::size_t c) { return {v.data(), r, c}; }

// Central differences of a loss of `x` (perturbed in place); returns the worst |fd - analytic|.
// h = 1e-2 on O(1) inputs: truncation error O(h^2 f''') ~ 1e-4, float rounding of the loss ~1e-7 / h.
double fd_error(std::vector<float>& x, const std::vector<float>& analytic, const std::function<float()>& loss) {
    const float h = 1e-2f;
    double worst = 0;
    for (std::size_t i = 0; i < x.size(); ++i) {
        const float x0 = x[i];
        x[i] = x0 + h;
        const double lp = loss();
        x[i] = x0 - h;
        const double lm = loss();
        x[i] = x0;
        const double fd = (lp - lm) / (2.0 * double(h));
        worst = std::fmax(worst, std::fabs(fd - analytic[i]));
    }
    return worst;
}

}  // namespace

TEST_CASE("regression losses: closed forms", "[train]") {
    const std::vector<float> p{1.f, -2.f, 0.5f, 3.f}, t{0.f, 0.f, 0.5f, 1.f};
    std::vector<float> g(4);
    CHECK(tr::mse_loss(cview(p, 2, 2), cview(t, 2, 2), mview(g, 2, 2)) == Approx((1 + 4 + 0 + 4) / 4.0));
    CHECK(g == std::vector<float>{0.5f, -1.f, 0.f, 1.f});
    CHECK(tr::rmse_loss(cview(p, 2, 2), cview(t, 2, 2)) == Approx(1.5));
    CHECK(tr::l1_loss(cview(p, 2, 2), cview(t, 2, 2), mview(g, 2, 2)) == Approx((1 + 2 + 0 + 2) / 4.0));
    CHECK(g == std::vector<float>{0.25f, -0.25f, 0.f, 0.25f});
    // delta = 1: 0.5 * 1 ... |d| = 1 is on the linear branch (torch: quadratic only for |d| < delta)
    CHECK(tr::huber_loss(cview(p, 2, 2), cview(t, 2, 2), mview(g, 2, 2), 1.f) == Approx((0.5 + 1.5 + 0 + 1.5) / 4.0));
    CHECK(g == std::vector<float>{0.25f, -0.25f, 0.f, 0.25f});
    std::vector<float> z(4);
    CHECK(tr::rmse_loss(cview(t, 2, 2), cview(t, 2, 2), mview(z, 2, 2)) == 0.f);
    for (float x : z) CHECK(x == 0.f);  // the gradient at zero error is 0, not NaN
    CHECK_THROWS_WITH(tr::mse_loss(cview(p, 2, 2), cview(t, 4, 1)), Contains("mse_loss: target is 4x1, prediction is 2x2"));
}

TEST_CASE("classification losses: closed forms", "[train]") {
    const std::vector<float> uniform(2 * 5, 0.25f);
    const std::vector<int> y{3, 0};
    CHECK(tr::cross_entropy(cview(uniform, 2, 5), y) == Approx(std::log(5.0)));
    CHECK(tr::softmax_entropy(cview(uniform, 2, 5)) == Approx(std::log(5.0)));
    CHECK(tr::kl_divergence(cview(uniform, 2, 5), cview(uniform, 2, 5)) == Approx(0.0).margin(1e-7));
    // Two classes, logits (0, log 3): p = (1/4, 3/4).
    const std::vector<float> l{0.f, float(std::log(3.0))};
    std::vector<float> g(2);
    CHECK(tr::cross_entropy(cview(l, 1, 2), std::vector<int>{0}, mview(g, 1, 2)) == Approx(std::log(4.0)));
    CHECK(g[0] == Approx(0.25 - 1));
    CHECK(g[1] == Approx(0.75));
    // All rows ignored: 0 loss and 0 gradient.
    CHECK(tr::cross_entropy(cview(l, 1, 2), std::vector<int>{-100}, mview(g, 1, 2)) == 0.f);
    CHECK(g == std::vector<float>{0.f, 0.f});
    CHECK_THROWS_WITH(tr::cross_entropy(cview(l, 1, 2), std::vector<int>{2}), Contains("target[0] = 2 outside [0, 2)"));
    CHECK_THROWS_WITH(tr::cross_entropy(cview(l, 1, 2), std::vector<int>{0, 1}), Contains("2 targets for 1 rows"));
}

TEST_CASE("losses: gradients match central finite differences", "[train]") {
    const std::size_t n = 5, v = 7;
    auto x = vlat::test::random_vector(n * v, vlat::test::test_seed(1), -2.f, 2.f);
    auto y = vlat::test::random_vector(n * v, vlat::test::test_seed(2), -2.f, 2.f);
    std::vector<float> g(n * v), g2(n * v);
    const std::vector<int> targets{0, 6, -100, 3, 2};
    const std::vector<float> w{1.f, 0.5f, 9.f, 2.f, 0.f};
    const double tol = 5e-4;  // see fd_error: O(h^2) truncation plus float rounding of the loss

    auto check = [&](const char* name, const std::function<float(dmatrix_view<float>)>& loss) {
        INFO(name);
        loss(mview(g, n, v));
        CHECK(fd_error(x, g, [&] { return loss({}); }) < tol);
    };
    check("mse", [&](dmatrix_view<float> gr) { return tr::mse_loss(cview(x, n, v), cview(y, n, v), gr); });
    check("rmse", [&](dmatrix_view<float> gr) { return tr::rmse_loss(cview(x, n, v), cview(y, n, v), gr); });
    check("huber", [&](dmatrix_view<float> gr) { return tr::huber_loss(cview(x, n, v), cview(y, n, v), gr, 0.7f); });
    check("cross_entropy", [&](dmatrix_view<float> gr) { return tr::cross_entropy(cview(x, n, v), targets, gr); });
    check("cross_entropy smoothed weighted", [&](dmatrix_view<float> gr) {
        tr::cross_entropy_options o;
        o.label_smoothing = 0.2f;
        o.weights = w;
        return tr::cross_entropy(cview(x, n, v), targets, gr, o);
    });
    check("entropy", [&](dmatrix_view<float> gr) { return tr::softmax_entropy(cview(x, n, v), gr); });
    check("kl wrt p", [&](dmatrix_view<float> gr) { return tr::kl_divergence(cview(x, n, v), cview(y, n, v), gr); });
    {
        INFO("kl wrt q");
        tr::kl_divergence(cview(y, n, v), cview(x, n, v), {}, mview(g2, n, v));
        CHECK(fd_error(x, g2, [&] { return tr::kl_divergence(cview(y, n, v), cview(x, n, v)); }) < tol);
    }
    // L1 away from its kink (|x - y| > h everywhere for this seed is not guaranteed: shift y).
    for (std::size_t i = 0; i < y.size(); ++i) y[i] = x[i] + (i % 2 ? 0.5f : -0.5f);
    check("l1", [&](dmatrix_view<float> gr) { return tr::l1_loss(cview(x, n, v), cview(y, n, v), gr); });
}

TEST_CASE("losses: values and gradients match torch.nn.functional", "[train]") {
    const auto g = vlat::test::fixture("optim_losses.safetensors");
    // Both sides compute in float32 inputs with double (ours) or float32 (torch) accumulation:
    // relative differences stay at the float32 level.
    const double rel = 1e-5, abs_g = 1e-6;
    auto close = [&](const std::vector<float>& a, const std::vector<float>& b) {
        REQUIRE(a.size() == b.size());
        for (std::size_t i = 0; i < a.size(); ++i) CHECK(a[i] == Approx(b[i]).epsilon(rel).margin(abs_g));
    };
    const auto logits = g.to_f32("ce.logits");
    const auto tf = g.to_f32("ce.targets");
    std::vector<int> t(tf.begin(), tf.end());
    const auto cw = g.to_f32("ce.class_weights");
    const std::size_t n = 7, v = 5;
    std::vector<float> grad(n * v);
    CHECK(tr::cross_entropy(cview(logits, n, v), t, mview(grad, n, v)) == Approx(g.to_f32("ce.plain.loss")[0]).epsilon(rel));
    close(grad, g.to_f32("ce.plain.grad"));
    tr::cross_entropy_options smooth;
    smooth.label_smoothing = 0.1f;
    CHECK(tr::cross_entropy(cview(logits, n, v), t, mview(grad, n, v), smooth) ==
          Approx(g.to_f32("ce.smooth.loss")[0]).epsilon(rel));
    close(grad, g.to_f32("ce.smooth.grad"));
    std::vector<float> row_w(n, 0.f);  // torch's class weights as per-row weights w_i = cw[y_i]
    for (std::size_t i = 0; i < n; ++i)
        if (t[i] >= 0) row_w[i] = cw[std::size_t(t[i])];
    tr::cross_entropy_options weighted;
    weighted.weights = row_w;
    CHECK(tr::cross_entropy(cview(logits, n, v), t, mview(grad, n, v), weighted) ==
          Approx(g.to_f32("ce.weighted.loss")[0]).epsilon(rel));
    close(grad, g.to_f32("ce.weighted.grad"));

    const auto a = g.to_f32("kl.p_logits"), q = g.to_f32("kl.q_logits");
    std::vector<float> gp(24), gq(24);
    CHECK(tr::kl_divergence(cview(a, 4, 6), cview(q, 4, 6), mview(gp, 4, 6), mview(gq, 4, 6)) ==
          Approx(g.to_f32("kl.loss")[0]).epsilon(rel));
    close(gp, g.to_f32("kl.grad_p"));
    close(gq, g.to_f32("kl.grad_q"));
    CHECK(tr::softmax_entropy(cview(a, 4, 6), mview(gp, 4, 6)) == Approx(g.to_f32("entropy.loss")[0]).epsilon(rel));
    close(gp, g.to_f32("entropy.grad"));

    const auto pred = g.to_f32("reg.pred"), target = g.to_f32("reg.target");
    std::vector<float> gr(12);
    CHECK(tr::mse_loss(cview(pred, 4, 3), cview(target, 4, 3), mview(gr, 4, 3)) == Approx(g.to_f32("reg.mse.loss")[0]).epsilon(rel));
    close(gr, g.to_f32("reg.mse.grad"));
    CHECK(tr::rmse_loss(cview(pred, 4, 3), cview(target, 4, 3), mview(gr, 4, 3)) == Approx(g.to_f32("reg.rmse.loss")[0]).epsilon(rel));
    close(gr, g.to_f32("reg.rmse.grad"));
    CHECK(tr::l1_loss(cview(pred, 4, 3), cview(target, 4, 3), mview(gr, 4, 3)) == Approx(g.to_f32("reg.l1.loss")[0]).epsilon(rel));
    close(gr, g.to_f32("reg.l1.grad"));
    const float delta = std::stof(g.metadata().at("huber_delta"));
    CHECK(tr::huber_loss(cview(pred, 4, 3), cview(target, 4, 3), mview(gr, 4, 3), delta) ==
          Approx(g.to_f32("reg.huber.loss")[0]).epsilon(rel));
    close(gr, g.to_f32("reg.huber.grad"));
}
