// Tests for lora_linear (peft semantics) and for the gradient checker itself.
#include <catch2/catch.hpp>

#include <cmath>

#include "layer_test_util.hpp"
#include "vlat/layers/lora.hpp"

using namespace vlat;
using vlat::test::param_names;

namespace {
constexpr lora_config cfg{.rank = 2, .alpha = 6};
using lora = lora_linear<5, 4, cfg>;

std::vector<float> run(const lora& l, const std::vector<float>& x, std::size_t n) {
    std::vector<float> y(n * 4);
    workspace ws;
    lora::cache c;
    l.forward(matrix_view<const float, 5>(x.data(), n), matrix_view<float, 4>(y.data(), n), c, ws);
    return y;
}
}  // namespace

TEST_CASE("lora_linear: peft init is a no-op, value matches W x + b + s B A x", "[layers][lora]") {
    lora l;
    rng r(200);
    l.init(r);
    CHECK(lora::scaling() == 3.f);  // alpha / rank
    for (float b : l.lora_B.value) CHECK(b == 0.f);
    for (float a : l.lora_A.value) CHECK(std::fabs(a) <= 1.f / std::sqrt(5.f));  // kaiming_uniform(a=sqrt 5)
    auto x = test::random_vector(3 * 5, 201);
    std::vector<float> yb(12);
    {
        workspace ws;
        linear<5, 4>::cache c;
        l.base_layer.forward(matrix_view<const float, 5>(x.data(), 3), matrix_view<float, 4>(yb.data(), 3), c, ws);
    }
    CHECK(run(l, x, 3) == yb);

    test::randomize_params(l, 202);
    auto y = run(l, x, 3);
    for (std::size_t n = 0; n < 3; ++n)
        for (std::size_t o = 0; o < 4; ++o) {
            double want = l.base_layer.bias.value[o];
            for (std::size_t i = 0; i < 5; ++i) want += double(l.base_layer.weight.value[o * 5 + i]) * x[n * 5 + i];
            for (std::size_t k = 0; k < 2; ++k) {
                double ax = 0;
                for (std::size_t i = 0; i < 5; ++i) ax += double(l.lora_A.value[k * 5 + i]) * x[n * 5 + i];
                want += 3.0 * l.lora_B.value[o * 2 + k] * ax;
            }
            CHECK(y[n * 4 + o] == Approx(want).margin(1e-5));  // float32 accumulation over 5 + 2 terms
        }
}

TEST_CASE("lora_linear: rsLoRA scaling and gaussian init", "[layers][lora]") {
    using rs = lora_linear<64, 64, lora_config{.rank = 16, .alpha = 8, .rslora = true}>;
    CHECK(rs::scaling() == Approx(8.0 / 4.0));
    rs l;
    rng r(210);
    l.init(r, lora_init::gaussian);
    double s2 = 0;
    for (float a : l.lora_A.value) s2 += double(a) * a;
    // std 1/r = 1/16 over 1024 draws: the sample std is within ~5% (2.2 standard errors)
    CHECK(std::sqrt(s2 / l.lora_A.size()) == Approx(1.0 / 16).epsilon(0.05));
}

TEST_CASE("lora_linear: gradient check of the adapters and the input, with and without dropout", "[layers][lora][grad]") {
    lora l;
    test::randomize_params(l, 220);
    auto rep = check_layer_gradients(l, 4, 221);
    test::require_passed(rep);
    CHECK(rep.find("base_layer.weight") == nullptr);  // frozen: not trained, not checked
    CHECK(rep.find("lora_A.weight") != nullptr);
    l.training = true;
    l.dropout = 0.3f;
    l.dropout_seed = 5;
    test::require_passed(check_layer_gradients(l, 4, 222));
}

TEST_CASE("lora_linear: dropout is seeded, inverted, and only active while training", "[layers][lora]") {
    lora l;
    test::randomize_params(l, 230);
    auto x = test::random_vector(8 * 5, 231);
    const auto y_eval = run(l, x, 8);
    l.dropout = 0.5f;
    CHECK(run(l, x, 8) == y_eval);  // not training
    l.training = true;
    const auto y1 = run(l, x, 8), y2 = run(l, x, 8);
    CHECK(y1 == y2);  // same (seed, step)
    CHECK(y1 != y_eval);
    l.dropout_step = 1;
    CHECK(run(l, x, 8) != y1);
}

TEST_CASE("lora_linear: merge / unmerge and the disabled adapter", "[layers][lora]") {
    lora l;
    test::randomize_params(l, 240);
    const auto w0 = test::state_dict(l)["base_layer.weight"];
    auto x = test::random_vector(3 * 5, 241);
    const auto y = run(l, x, 3);
    l.merge();
    CHECK(l.merged());
    // merged: one GEMM with W + s B A instead of two; float32 reassociation of ~7 terms
    CHECK(test::max_abs_diff(run(l, x, 3), y) < 1e-5);
    lora::cache c;
    workspace ws;
    std::vector<float> yy(12), dx(15);
    l.forward(matrix_view<const float, 5>(x.data(), 3), matrix_view<float, 4>(yy.data(), 3), c, ws);
    REQUIRE_THROWS_WITH(l.backward(c, matrix_view<const float, 4>(yy.data(), 3), matrix_view<float, 5>(dx.data(), 3), ws),
                        Catch::Contains("unmerge() first"));
    l.unmerge();
    CHECK(test::max_abs_diff(test::state_dict(l)["base_layer.weight"], w0) < 1e-6);
    REQUIRE_THROWS_WITH(l.unmerge(), Catch::Contains("not merged"));

    l.adapter_enabled = false;
    std::vector<float> yb(12);
    {
        linear<5, 4>::cache cb;
        l.base_layer.forward(matrix_view<const float, 5>(x.data(), 3), matrix_view<float, 4>(yb.data(), 3), cb, ws);
    }
    CHECK(run(l, x, 3) == yb);
}

TEST_CASE("lora_linear: peft names, trainable subset, round trip", "[layers][lora][io]") {
    lora l, m;
    test::randomize_params(l, 250);
    CHECK(param_names(l) == std::vector<std::string>{"base_layer.weight", "base_layer.bias", "lora_A.weight", "lora_B.weight"});
    std::vector<std::string> trainable_names;
    l.visit_trainable([&](std::string_view n, auto&) { trainable_names.emplace_back(n); });
    CHECK(trainable_names == std::vector<std::string>{"lora_A.weight", "lora_B.weight"});
    CHECK(l.base_layer.weight.frozen);
    CHECK(test::param_shapes(l)["lora_A.weight"] == std::vector<std::size_t>{2, 5});
    CHECK(test::param_shapes(l)["lora_B.weight"] == std::vector<std::size_t>{4, 2});
    test::check_round_trip(l, m);
}

namespace {
// y = w * x with a deliberately wrong backward (dw = 2 x dy): the checker must flag it.
struct broken_scale {
    using scalar = float;
    static constexpr std::size_t in_dim = 1, out_dim = 1;
    param<float, 1> w;
    struct cache {
        matrix_view<const float, 1> x;
    };
    void forward(matrix_view<const float, 1> x, matrix_view<float, 1> y, cache& c, workspace&) const {
        for (std::size_t r = 0; r < x.rows(); ++r) y(r, 0) = w.value[0] * x(r, 0);
        c.x = x;
    }
    void backward(const cache& c, matrix_view<const float, 1> dy, matrix_view<float, 1> dx, workspace&) {
        for (std::size_t r = 0; r < dy.rows(); ++r) {
            w.grad[0] += 2.f * c.x(r, 0) * dy(r, 0);
            if (wanted(dx)) dx(r, 0) = w.value[0] * dy(r, 0);
        }
    }
    template <class F>
    void visit_params(F&& f) {
        f("w", w);
    }
};
}  // namespace

TEST_CASE("check_gradients: a wrong parameter gradient is reported by name", "[train][grad]") {
    broken_scale b;
    b.w.value[0] = 0.7f;
    auto rep = check_layer_gradients(b, 5, 260);
    CHECK_FALSE(rep.passed());
    REQUIRE(rep.find("w") != nullptr);
    CHECK(rep.find("w")->max_rel_error == Approx(0.5).epsilon(1e-3));  // |2g - g| / |2g|
    CHECK(rep.find("input")->max_rel_error < 1e-3);
    CHECK(rep.str().find("FAIL w") != std::string::npos);
}
