// Tests for linear, sequential and activation_layer: gradients, known values, names, round trip.
#include <catch2/catch.hpp>

#include "layer_test_util.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/sequential.hpp"

using namespace vlat;
using vlat::test::param_names;

TEST_CASE("linear: known value, y = x W^T + b", "[layers][linear]") {
    linear<3, 2> l;
    // W = [[1, 2, 3], [-1, 0, 1]], b = [0.5, -2]
    const float w[] = {1, 2, 3, -1, 0, 1};
    std::copy(std::begin(w), std::end(w), l.weight.value.begin());
    l.bias.value[0] = 0.5f;
    l.bias.value[1] = -2.f;
    const float x[] = {1, 1, 1, 2, -1, 0.5f};
    float y[4];
    workspace ws;
    linear<3, 2>::cache c;
    l.forward(matrix_view<const float, 3>(x, 2), matrix_view<float, 2>(y, 2), c, ws);
    CHECK(y[0] == 6.5f);                 // 1+2+3+0.5
    CHECK(y[1] == -2.f);                 // -1+0+1-2
    CHECK(y[2] == Approx(2 - 2 + 1.5 + 0.5));
    CHECK(y[3] == Approx(-2 + 0 + 0.5 - 2));
}

TEST_CASE("linear: gradient check, with and without bias", "[layers][linear][grad]") {
    linear<5, 3> a;
    rng r(vlat::test::test_seed(1));
    a.init(r);
    vlat::test::require_passed(check_layer_gradients(a, 4, vlat::test::test_seed(2)));
    linear<5, 3, false> b;
    b.init(r);
    vlat::test::require_passed(check_layer_gradients(b, 4, vlat::test::test_seed(3)));
    CHECK(param_names(b) == std::vector<std::string>{"weight"});
}

TEST_CASE("linear: parameter gradients accumulate, dx is overwritten, null dx is skipped", "[layers][linear]") {
    linear<4, 3> l;
    rng r(7);
    l.init(r);
    auto x = vlat::test::random_vector(2 * 4, 11), dy = vlat::test::random_vector(2 * 3, 12);
    std::vector<float> y(6), dx(8, 123.f);
    workspace ws;
    linear<4, 3>::cache c;
    l.forward(matrix_view<const float, 4>(x.data(), 2), matrix_view<float, 3>(y.data(), 2), c, ws);
    l.backward(c, matrix_view<const float, 3>(dy.data(), 2), matrix_view<float, 4>(dx.data(), 2), ws);
    const std::vector<float> g1(l.weight.grad.begin(), l.weight.grad.end()), dx1 = dx;
    l.backward(c, matrix_view<const float, 3>(dy.data(), 2), {}, ws);
    for (std::size_t i = 0; i < g1.size(); ++i) CHECK(l.weight.grad[i] == Approx(2 * g1[i]));
    CHECK(dx == dx1);
    CHECK(dx[0] != 123.f);
}

TEST_CASE("linear: names, shapes and round trip", "[layers][linear][io]") {
    linear<6, 4> a, b;
    vlat::test::randomize_params(a, 5);
    CHECK(param_names(a) == std::vector<std::string>{"weight", "bias"});
    CHECK(vlat::test::param_shapes(a)["weight"] == std::vector<std::size_t>{4, 6});
    vlat::test::check_round_trip(a, b);
}

TEST_CASE("linear: row mismatch throws naming both counts", "[layers][linear]") {
    linear<2, 2> l;
    float x[4] = {}, y[6] = {};
    workspace ws;
    linear<2, 2>::cache c;
    REQUIRE_THROWS_WITH(l.forward(matrix_view<const float, 2>(x, 2), matrix_view<float, 2>(y, 3), c, ws),
                        Catch::Contains("row counts differ: 2 vs 3"));
}

using mlp_seq = sequential<linear<8, 16>, activation_layer<16, gelu_tanh>, linear<16, 2>>;

TEST_CASE("sequential: torch.nn.Sequential names and gradient check", "[layers][sequential][grad]") {
    mlp_seq m;
    rng r(3);
    m.init(r);
    CHECK(param_names(m) == std::vector<std::string>{"0.weight", "0.bias", "2.weight", "2.bias"});
    STATIC_REQUIRE(trainable<mlp_seq>);
    STATIC_REQUIRE(mlp_seq::in_dim == 8);
    STATIC_REQUIRE(mlp_seq::out_dim == 2);
    vlat::test::require_passed(check_layer_gradients(m, 3, 9));
    mlp_seq copy;
    vlat::test::check_round_trip(m, copy);
}

TEST_CASE("sequential: norms and activations compose; init reaches every layer", "[layers][sequential][grad]") {
    sequential<linear<4, 6>, layer_norm<6>, activation_layer<6, silu>, linear<6, 3, false>, rms_norm<3>> m;
    rng r(5);
    m.init(r);
    CHECK(param_names(m) == std::vector<std::string>{"0.weight", "0.bias", "1.weight", "1.bias", "3.weight", "4.weight"});
    CHECK(m.get<1>().weight.value[0] == 1.f);
    // Unit-scale pre-activations: with torch's U(-1/2, 1/2) init the norms would divide by a
    // spread of ~0.3 over 3-6 features, and that curvature is not what this test is about.
    fill_uniform(m.get<0>().weight, r, 1.5f);
    fill_uniform(m.get<3>().weight, r, 1.5f);
    vlat::test::require_passed(check_layer_gradients(m, 3, 10));
}

TEST_CASE("sequential: equals the layers applied by hand", "[layers][sequential]") {
    mlp_seq m;
    rng r(4);
    m.init(r);
    auto x = vlat::test::random_vector(3 * 8, 21);
    std::vector<float> h(3 * 16), a(3 * 16), y1(3 * 2), y2(3 * 2);
    workspace ws;
    {
        typename linear<8, 16>::cache c0;
        typename linear<16, 2>::cache c2;
        m.get<0>().forward(matrix_view<const float, 8>(x.data(), 3), matrix_view<float, 16>(h.data(), 3), c0, ws);
        for (std::size_t i = 0; i < h.size(); ++i) a[i] = float(kernels::ref::gelu_tanh_d(h[i]));
        m.get<2>().forward(matrix_view<const float, 16>(a.data(), 3), matrix_view<float, 2>(y1.data(), 3), c2, ws);
    }
    mlp_seq::cache c;
    m.forward(matrix_view<const float, 8>(x.data(), 3), matrix_view<float, 2>(y2.data(), 3), c, ws);
    CHECK(y1 == y2);
}
