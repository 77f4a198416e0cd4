// Regression, bin-token, expectation, xVal and FoNE heads: head concept, gradient check, known
// values, save/load round trip, learning the synthetic conditional task.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <type_traits>
#include <vector>

#include "head_test_util.hpp"
#include "vlat/heads/bin_token.hpp"
#include "vlat/heads/expectation.hpp"
#include "vlat/heads/number.hpp"
#include "vlat/heads/regression.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t D = 8, C = 4, A = 3, W = 16;
using reg_mlp = regression_head<D, C, A, W>;
using reg_oft = regression_head<D, C, A, W, mlp_resnet<W, 24, A, 2>>;
using bin_h = bin_token_head<D, C, A, W>;
using exp_h = expectation_head<D, C, A, 16, W>;
using xval_h = xval_head<D, C, A, W>;
using fone_h = fone_head<D, C, A, fone_digits<1, 2, 10>, W>;
static_assert(action_head<reg_mlp> && action_head<reg_oft> && action_head<bin_h> && action_head<exp_h> &&
              action_head<xval_h> && action_head<fone_h>);

const test::conditional_task<D, C, A> task{4, 2};

template <class H>
void random_batch(tensor<float, D>& cond, tensor<float, A>& target, std::size_t B, std::size_t n_cond, std::uint64_t seed) {
    rng r(seed);
    cond.resize(B * n_cond);
    target.resize(B * C);
    r.fill_uniform(cond.span(), -1.f, 1.f);
    r.fill_uniform(target.span(), -0.9f, 0.9f);
}
}  // namespace

TEMPLATE_TEST_CASE("dense heads: gradients of the loss match finite differences", "[heads]", reg_mlp, bin_h, exp_h,
                   xval_h, fone_h) {
    TestType h;
    rng r(21);
    h.init(r);
    tensor<float, D> cond;
    tensor<float, A> target;
    random_batch<TestType>(cond, target, 2, 3, 22);
    if constexpr (std::is_same_v<TestType, reg_mlp>) h.loss_kind = regression_loss_kind::mse;  // L1 kinks: own test
    // The heads return a float loss of magnitude up to log(256) ~ 5.5, so a central difference
    // with eps 1e-2 carries ~2e-5 of rounding noise; a 1e-2 floor keeps that below 1e-2 relative
    // while a missing or wrong term (rel ~ 1) still fails.
    grad_check_options o;
    o.abs_floor = 1e-2;
    test::require_passed(test::check_head_gradients(h, cond, target, 1, o));
}

TEST_CASE("regression_head: every loss kind and the OFT MLP-ResNet decoder pass the gradient check", "[heads]") {
    tensor<float, D> cond;
    tensor<float, A> target;
    random_batch<reg_mlp>(cond, target, 2, 3, 23);
    for (auto kind : {regression_loss_kind::mse, regression_loss_kind::rmse, regression_loss_kind::l1, regression_loss_kind::huber}) {
        reg_mlp h;
        rng r(24);
        h.init(r);
        h.loss_kind = kind;
        h.huber_delta = 0.3f;  // both Huber branches occur for |errors| ~ U(0, 1)
        INFO("loss kind " << int(kind));
        // L1 / Huber are non-smooth: a 1e-3 step crosses a kink only for errors within 1e-3.
        grad_check_options o;
        o.eps = 1e-3;
        o.abs_floor = 1e-2;
        test::require_passed(test::check_head_gradients(h, cond, target, 1, o));
    }
    // The MLP-ResNet structure with a smooth activation (ReLU kinks inside a 1e-2 step would
    // dominate the finite differences; ReLU itself is checked with the layers).
    regression_head<D, C, A, W, mlp_resnet<W, 24, A, 2, gelu_tanh>> smooth;
    rng r(25);
    smooth.init(r);
    smooth.loss_kind = regression_loss_kind::mse;
    grad_check_options o;
    o.abs_floor = 1e-2;
    test::require_passed(test::check_head_gradients(smooth, cond, target, 1, o));
    reg_oft h;
    const auto names = test::param_names(h);
    CHECK(names.front() == "cond_proj.weight");
    CHECK(std::find(names.begin(), names.end(), "decoder.mlp_resnet_blocks.1.ffn.1.weight") != names.end());
    CHECK(std::find(names.begin(), names.end(), "decoder.layer_norm2.bias") != names.end());
}

TEST_CASE("regression_head: known values against a double-precision reference of the formula", "[heads]") {
    reg_mlp h;
    test::randomize_params(h, 31);
    tensor<float, D> cond;
    tensor<float, A> target, chunk(2 * C);
    random_batch<reg_mlp>(cond, target, 2, 3, 32);
    workspace ws;
    rng r(0);
    h.predict(cond.cview(), chunk.view(), ws, r);
    // a[b, c] = fc2(gelu(fc1(q_c + Wp mean_n cond[b, n] + bp)))  with erf-GELU.
    const auto& t = h.net.trunk;
    const auto& m = h.net.decoder;
    double worst = 0;
    for (std::size_t b = 0; b < 2; ++b) {
        double pool[D];
        for (std::size_t j = 0; j < D; ++j)
            pool[j] = (double(cond(b * 3, j)) + cond(b * 3 + 1, j) + cond(b * 3 + 2, j)) / 3.0;
        for (std::size_t c = 0; c < C; ++c) {
            double hq[W], hid[2 * W];
            for (std::size_t o = 0; o < W; ++o) {
                double s = t.cond_proj.bias.value[o] + t.queries.value[c * W + o];
                for (std::size_t j = 0; j < D; ++j) s += double(t.cond_proj.weight.value[o * D + j]) * pool[j];
                hq[o] = s;
            }
            for (std::size_t o = 0; o < 2 * W; ++o) {
                double s = m.fc1.bias.value[o];
                for (std::size_t j = 0; j < W; ++j) s += double(m.fc1.weight.value[o * W + j]) * hq[j];
                hid[o] = 0.5 * s * (1 + std::erf(s / std::sqrt(2.0)));
            }
            for (std::size_t a = 0; a < A; ++a) {
                double s = m.fc2.bias.value[a];
                for (std::size_t j = 0; j < 2 * W; ++j) s += double(m.fc2.weight.value[a * 2 * W + j]) * hid[j];
                worst = std::max(worst, std::fabs(s - chunk(b * C + c, a)));
            }
        }
    }
    CHECK(worst < 1e-5);  // float GEMMs over <= 32 terms of O(1) values
    // The loss values of the four kinds on a known residual: pred - target = e.
    std::vector<float> p{0.5f, -2.f, 0.f, 1.f}, q{0.f, 0.f, 0.f, 0.f}, d(4);
    CHECK(regression_loss(regression_loss_kind::mse, p, q, d) == Approx((0.25 + 4 + 0 + 1) / 4.0));
    CHECK(regression_loss(regression_loss_kind::rmse, p, q, d) == Approx(std::sqrt(5.25 / 4.0)));
    CHECK(regression_loss(regression_loss_kind::l1, p, q, d) == Approx(3.5 / 4.0));
    CHECK(regression_loss(regression_loss_kind::huber, p, q, d) == Approx((0.125 + 1.5 + 0 + 0.5) / 4.0));  // delta 1
}

TEST_CASE("bin/expectation/xVal/FoNE heads: known values from constructed parameters", "[heads]") {
    tensor<float, D> cond;
    tensor<float, A> target, chunk(C);
    random_batch<bin_h>(cond, target, 1, 2, 41);
    workspace ws;
    rng r(0);
    SECTION("bin_token_head decodes the bin its output bias favours") {
        bin_h h;
        h.net.decoder.fc2.bias.value[200] = 1e3f;  // all weights 0: logits = bias
        h.predict(cond.cview(), chunk.view(), ws, r);
        for (float v : chunk.span()) CHECK(v == uniform_bins::decode(200));
        // A target exactly at bin 200's center has CE = log(256) - 0 with uniform logits.
        bin_h u;
        tensor<float, A> t(C);
        t.fill(uniform_bins::decode(200));
        exp_h::cache dummy;
        (void)dummy;
        bin_h::cache c;
        CHECK(u.loss(cond.cview(), t.cview(), c, ws, r) == Approx(std::log(256.0)).epsilon(1e-6));
    }
    SECTION("expectation_head with uniform logits predicts the anchor mean 0 and entropy log K") {
        exp_h h;
        h.entropy_weight = 0.5f;
        h.predict(cond.cview(), chunk.view(), ws, r);
        for (float v : chunk.span()) CHECK(std::fabs(v) < 1e-6);
        tensor<float, A> t(C);
        t.fill(0.5f);
        exp_h::cache c;
        const auto terms = h.loss_terms(cond.cview(), t.cview(), c, ws);
        CHECK(terms.mse == Approx(0.25));
        CHECK(terms.entropy == Approx(std::log(16.0)));
        CHECK(terms.total == Approx(0.25 + 0.5 * std::log(16.0)));
        // One-hot logits on anchor k: prediction = anchor k = -1 + 2k/15.
        for (std::size_t a = 0; a < A; ++a) h.net.decoder.fc2.bias.value[a * 16 + 12] = 1e3f;
        h.predict(cond.cview(), chunk.view(), ws, r);
        for (float v : chunk.span()) CHECK(v == Approx(-1.0 + 24.0 / 15).epsilon(1e-6));
    }
    SECTION("xval_head reads the number head's output directly") {
        xval_h h;
        h.net.decoder.fc2.bias.value[0] = 0.37f;
        h.predict(cond.cview(), chunk.view(), ws, r);
        for (float v : chunk.span()) CHECK(v == 0.37f);
    }
    SECTION("FoNE digits: encode/decode and circle logits") {
        using dg = fone_digits<1, 2, 10>;
        const auto d = dg::encode(0.37f);  // u = 1.37 -> digits 7, 3, 1 (least significant first)
        CHECK(d == std::array<std::int32_t, 3>{7, 3, 1});
        CHECK(dg::decode(d) == Approx(0.37f));
        CHECK(dg::decode(dg::encode(-1.f)) == Approx(-1.f));
        CHECK(dg::decode(dg::encode(1.f)) == Approx(1.f));
        using dg25 = fone_digits<1, 3, 2, 5>;
        for (float v : {-0.999f, -0.123f, 0.f, 0.5f, 0.987f}) CHECK(dg25::decode(dg25::encode(v)) == Approx(v).margin(5e-4));
        // Features pointing at angle 2 pi d / 10 make digit d the argmax.
        fone_h h;
        const std::int32_t want[3] = {4, 6, 0};  // u = 0.64 -> a = -0.36
        for (std::size_t j = 0; j < 3; ++j) {
            h.net.decoder.fc2.bias.value[j * 2] = float(std::cos(2 * std::numbers::pi * want[j] / 10));
            h.net.decoder.fc2.bias.value[j * 2 + 1] = float(std::sin(2 * std::numbers::pi * want[j] / 10));
        }
        h.predict(cond.cview(), chunk.view(), ws, r);
        for (float v : chunk.span()) CHECK(v == Approx(-0.36f).epsilon(1e-6));
    }
}

TEMPLATE_TEST_CASE("dense heads: save/load round trip through visit_params reproduces predictions", "[heads]", reg_mlp,
                   reg_oft, bin_h, exp_h, xval_h, fone_h) {
    TestType a, b;
    test::randomize_params(a, 51);
    test::check_round_trip(a, b);
    tensor<float, D> cond;
    tensor<float, A> target, ya(3 * C), yb(3 * C);
    random_batch<TestType>(cond, target, 3, 2, 52);
    workspace ws;
    rng r(0);
    a.predict(cond.cview(), ya.view(), ws, r);
    b.predict(cond.cview(), yb.view(), ws, r);
    CHECK(test::max_abs_diff(ya.span(), yb.span()) == 0.0);
    // predict allocates nothing once the workspace has grown.
    const auto n = ws.block_allocations();
    a.predict(cond.cview(), ya.view(), ws, r);
    CHECK(ws.block_allocations() == n);
    CHECK_THROWS_AS(a.predict(cond.cview(), ya.view().middle_rows(0, 5), ws, r), vlat::error);
}

TEST_CASE("regression_head learns the one-hot conditional task (L1 and OFT MLP-ResNet)", "[heads]") {
    reg_mlp h;
    rng r(61);
    h.init(r);
    float first = 0;
    const float last = test::train_head(h, task, 8, 300, 1e-2f, 62, &first);
    INFO("L1 first " << first << " last " << last);
    CHECK(last < 0.03f);
    CHECK(test::max_prediction_error(h, task, 0) < 0.1);

    reg_oft o;
    o.init(r);
    o.loss_kind = regression_loss_kind::mse;
    const float lo = test::train_head(o, task, 8, 300, 3e-3f, 63, &first);
    INFO("MLP-ResNet MSE first " << first << " last " << lo);
    CHECK(lo < 2e-3f);
    CHECK(test::max_prediction_error(o, task, 0) < 0.1);
}

TEST_CASE("bin_token_head learns the task to within the bin width", "[heads]") {
    bin_h h;
    rng r(71);
    h.init(r);
    float first = 0;
    const float last = test::train_head(h, task, 8, 300, 1e-2f, 72, &first);
    INFO("CE first " << first << " last " << last);
    CHECK(last < 0.1f);
    // Argmax on the right bin: error <= half a bin (1/255) plus float rounding.
    CHECK(test::max_prediction_error(h, task, 0) < 1.0 / 255 + 1e-5);
}

TEST_CASE("expectation_head learns the task; the entropy weight sharpens the distributions", "[heads]") {
    exp_h h;
    rng r(81);
    h.init(r);
    // Sharpened distributions have vanishing soft-argmax gradients (p_k (v_k - a_hat) -> 0), so
    // this head wants a smaller step than the others: at lr 1e-2 one slot stalls on a wrong anchor.
    float first = 0;
    const float last = test::train_head(h, task, 8, 300, 3e-3f, 82, &first);
    INFO("loss first " << first << " last " << last);
    CHECK(test::max_prediction_error(h, task, 0) < 0.1);
    tensor<float, D> cond;
    tensor<float, A> target;
    task.fill(4, 0, cond, target);
    workspace ws;
    exp_h::cache c;
    const auto t = h.loss_terms(cond.cview(), target.cview(), c, ws);
    INFO("mse " << t.mse << " entropy " << t.entropy);
    CHECK(t.mse < 2e-3f);
    CHECK(t.entropy < std::log(16.f) * 0.5f);  // well below the uniform log K
}

TEST_CASE("xval_head and fone_head learn the task", "[heads]") {
    xval_h x;
    rng r(91);
    x.init(r);
    float first = 0;
    const float lx = test::train_head(x, task, 8, 300, 1e-2f, 92, &first);
    INFO("xVal MSE first " << first << " last " << lx);
    CHECK(lx < 2e-3f);
    CHECK(test::max_prediction_error(x, task, 0) < 0.1);

    fone_h f;
    f.init(r);
    const float lf = test::train_head(f, task, 8, 400, 1e-2f, 93, &first);
    INFO("FoNE CE first " << first << " last " << lf);
    CHECK(lf < 0.2f);
    // Every digit right: the value is within the 2-digit rounding, 0.005.
    CHECK(test::max_prediction_error(f, task, 0) < 0.0051);
}
