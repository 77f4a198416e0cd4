// Tests for layer_norm, rms_norm, mlp, gated_mlp and embedding: gradients, known values, names.
#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "layer_test_util.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/layers/norm.hpp"

using namespace vlat;
using vlat::test::param_names;

TEST_CASE("layer_norm: known value and gradient check", "[layers][norm][grad]") {
    layer_norm<4> n;
    // x = [1, 2, 3, 4]: mean 2.5, biased var 1.25 -> xhat = (x - 2.5) / sqrt(1.25 + 1e-5)
    const float x[] = {1, 2, 3, 4};
    float y[4];
    workspace ws;
    layer_norm<4>::cache c;
    n.forward(matrix_view<const float, 4>(x, 1), matrix_view<float, 4>(y, 1), c, ws);
    for (int i = 0; i < 4; ++i) CHECK(y[i] == Approx((x[i] - 2.5) / std::sqrt(1.25 + 1e-5)).epsilon(1e-6));
    CHECK(param_names(n) == std::vector<std::string>{"weight", "bias"});
    vlat::test::randomize_params(n, 3, 0.5f, 1.5f);
    vlat::test::require_passed(check_layer_gradients(n, 3, 4));
    layer_norm<4> m;
    vlat::test::check_round_trip(n, m);
}

TEST_CASE("rms_norm: known value and gradient check", "[layers][norm][grad]") {
    rms_norm<4> n;
    const float x[] = {1, -1, 2, -2};  // mean square 2.5
    float y[4];
    workspace ws;
    rms_norm<4>::cache c;
    n.forward(matrix_view<const float, 4>(x, 1), matrix_view<float, 4>(y, 1), c, ws);
    for (int i = 0; i < 4; ++i) CHECK(y[i] == Approx(x[i] / std::sqrt(2.5 + 1e-6)).epsilon(1e-6));
    CHECK(param_names(n) == std::vector<std::string>{"weight"});
    vlat::test::randomize_params(n, 3, 0.5f, 1.5f);
    vlat::test::require_passed(check_layer_gradients(n, 3, 5));
    rms_norm<4> m;
    vlat::test::check_round_trip(n, m);
}

TEMPLATE_TEST_CASE("mlp: gradient check for each activation", "[layers][mlp][grad]", gelu_tanh, gelu_erf, silu, relu) {
    mlp<5, 7, 3, TestType> m;
    rng r(8);
    m.init(r);
    grad_check_options o;
    // relu: a kink inside the +-eps window would make the central difference meaningless, so a
    // smaller step; its derivative is piecewise linear, so truncation error is zero away from kinks.
    if (std::is_same_v<TestType, relu>) o.eps = 1e-3;
    vlat::test::require_passed(check_layer_gradients(m, 4, 6, o));
    CHECK(param_names(m) == std::vector<std::string>{"fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias"});
}

TEST_CASE("mlp: known value with constant weights", "[layers][mlp]") {
    mlp<2, 3, 1, relu> m;
    fill_value(m.fc1.weight, 1.f);   // h = x0 + x1 + b1
    m.fc1.bias.value[0] = -1.f;      // hidden units: s - 1, s, s + 1
    m.fc1.bias.value[1] = 0.f;
    m.fc1.bias.value[2] = 1.f;
    fill_value(m.fc2.weight, 2.f);
    m.fc2.bias.value[0] = 0.25f;
    const float x[] = {0.25f, 0.25f};  // s = 0.5 -> relu: 0, 0.5, 1.5 -> 2 * 2 + 0.25
    float y[1];
    workspace ws;
    decltype(m)::cache c;
    m.forward(matrix_view<const float, 2>(x, 1), matrix_view<float, 1>(y, 1), c, ws);
    CHECK(y[0] == 4.25f);
}

TEST_CASE("gated_mlp: SwiGLU value, gradient check, LLaMA names", "[layers][mlp][grad]") {
    gated_mlp<4, 6, 3> m;
    rng r(9);
    m.init(r);
    vlat::test::require_passed(check_layer_gradients(m, 3, 7));
    CHECK(param_names(m) == std::vector<std::string>{"gate_proj.weight", "up_proj.weight", "down_proj.weight"});
    // One row against the formula in double.
    auto x = vlat::test::random_vector(4, 31);
    float y[3];
    workspace ws;
    decltype(m)::cache c;
    m.forward(matrix_view<const float, 4>(x.data(), 1), matrix_view<float, 3>(y, 1), c, ws);
    for (int o = 0; o < 3; ++o) {
        double acc = 0;
        for (int j = 0; j < 6; ++j) {
            double g = 0, u = 0;
            for (int i = 0; i < 4; ++i) {
                g += double(m.gate_proj.weight.value[j * 4 + i]) * x[i];
                u += double(m.up_proj.weight.value[j * 4 + i]) * x[i];
            }
            acc += double(m.down_proj.weight.value[o * 6 + j]) * g / (1 + std::exp(-g)) * u;
        }
        CHECK(y[o] == Approx(acc).epsilon(1e-5));  // float32 products of 4 + 6 terms
    }
}

TEST_CASE("embedding: lookup, scatter-add gradient, id checks", "[layers][embedding]") {
    embedding<5, 3> e;
    for (std::size_t i = 0; i < e.weight.size(); ++i) e.weight.value[i] = float(i);
    const std::int32_t ids[] = {4, 0, 4};
    float y[9];
    workspace ws;
    embedding<5, 3>::cache c;
    e.forward(ids, matrix_view<float, 3>(y, 3), c, ws);
    CHECK(y[0] == 12.f);
    CHECK(y[3] == 0.f);
    CHECK(y[8] == 14.f);
    const float dy[9] = {1, 1, 1, 2, 2, 2, 3, 3, 3};
    e.backward(c, matrix_view<const float, 3>(dy, 3), ws);
    CHECK(e.weight.grad[12] == 4.f);  // row 4 looked up twice: 1 + 3
    CHECK(e.weight.grad[0] == 2.f);
    CHECK(e.weight.grad[3] == 0.f);
    const std::int32_t bad[] = {5};
    REQUIRE_THROWS_WITH(e.forward(bad, matrix_view<float, 3>(y, 1), c, ws), Catch::Contains("id 5 at position 0"));
    CHECK(param_names(e) == std::vector<std::string>{"weight"});
    embedding<5, 3> f;
    vlat::test::check_round_trip(e, f);
}

TEST_CASE("dembedding: runtime vocabulary", "[layers][embedding]") {
    dembedding<2> e(7);
    CHECK(e.vocab_size() == 7);
    CHECK(vlat::test::param_shapes(e)["weight"] == std::vector<std::size_t>{7, 2});
    rng r(1);
    e.init(r);
    const std::int32_t ids[] = {6, 1};
    float y[4];
    workspace ws;
    dembedding<2>::cache c;
    e.forward(ids, matrix_view<float, 2>(y, 2), c, ws);
    CHECK(y[0] == e.weight.value[12]);
    CHECK(y[3] == e.weight.value[3]);
    const std::int32_t bad[] = {-1};
    REQUIRE_THROWS_WITH(e.forward(bad, matrix_view<float, 2>(y, 1), c, ws), Catch::Contains("outside vocabulary [0, 7)"));
    dembedding<2> unset;
    REQUIRE_THROWS_WITH(unset.forward(ids, matrix_view<float, 2>(y, 2), c, ws), Catch::Contains("vocabulary not set"));
}

TEST_CASE("embedding, dembedding: gradient check of the table", "[layers][embedding][grad]") {
    const std::int32_t ids[] = {3, 1, 3, 0};
    auto dy = test::random_vector(4 * 3, 390);
    std::vector<float> y(12);
    embedding<5, 3> e;
    rng r(391);
    e.init(r);
    test::require_passed(test::check_with<embedding<5, 3>::cache>(
        e, y, dy, [&](auto& c, workspace& ws) { e.forward(ids, matrix_view<float, 3>(y.data(), 4), c, ws); },
        [&](const auto& c, workspace& ws) { e.backward(c, matrix_view<const float, 3>(dy.data(), 4), ws); }, {}));
    dembedding<3> d(6);
    d.init(r);
    test::require_passed(test::check_with<dembedding<3>::cache>(
        d, y, dy, [&](auto& c, workspace& ws) { d.forward(ids, matrix_view<float, 3>(y.data(), 4), c, ws); },
        [&](const auto& c, workspace& ws) { d.backward(c, matrix_view<const float, 3>(dy.data(), 4), ws); }, {}));
}

TEST_CASE("activation_rows: split over the default pool, bitwise the one-thread result", "[layers]") {
    // (rows, cols, ld): a batch-32 MLP hidden layer, a batch-1 one, and a strided view.
    const std::size_t shapes[][3] = {{2560, 1024, 1024}, {80, 1024, 1024}, {700, 100, 128}};
    for (const auto& sh : shapes) {
        const std::size_t N = sh[0], C = sh[1], ld = sh[2];
        INFO("(" << N << ", " << C << ") ld " << ld);
        vlat::rng r(N);
        std::vector<float> x(N * ld), dy(N * ld);
        r.fill_normal(x);
        r.fill_normal(dy);
        std::vector<float> y1(N * ld, 0.f), y3 = y1, dx1 = y1, dx3 = y1;
        const vlat::dmatrix_view<const float> xv(x.data(), N, C, ld), dyv(dy.data(), N, C, ld);
        vlat::kernels::set_default_threads(1);
        vlat::activation_rows<vlat::gelu_erf, float>(xv, {y1.data(), N, C, ld});
        vlat::activation_rows_backward<vlat::gelu_erf, float>(xv, dyv, {dx1.data(), N, C, ld});
        vlat::kernels::set_default_threads(3);
        vlat::activation_rows<vlat::gelu_erf, float>(xv, {y3.data(), N, C, ld});
        vlat::activation_rows_backward<vlat::gelu_erf, float>(xv, dyv, {dx3.data(), N, C, ld});
        vlat::kernels::set_default_threads(1);
        CHECK(y1 == y3);
        CHECK(dx1 == dx3);
        // Padding columns of the strided outputs are left alone.
        if (ld > C) CHECK(y3[C] == 0.f);
    }
}
