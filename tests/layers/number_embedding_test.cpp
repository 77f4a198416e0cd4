// Tests for xval_number_embedding: the closed form, finite-difference gradients of the values and
// both tables, names and shapes, round trip, and the shape errors.
// The "xVal numbers" example of docs/layers.md is the code between the DOC EXAMPLE markers; the
// last test checks the page carries it verbatim.
#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "layer_test_util.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/layers/number_embedding.hpp"

// BEGIN DOC EXAMPLE
#include <vlat/layers.hpp>

using namespace vlat;

// xVal's input side: 2 proprio states of 8 normalized numbers -> 16 [NUM] tokens of width 64,
// token (b, i) = v[b, i] * num_embed + slot_embed[i]; then the gradient of L = sum of the tokens.
float proprio_as_numbers() {
    rng r(0);
    xval_number_embedding<8, 64> numbers;  // "num_embed" (64), "slot_embed" (8, 64)
    numbers.init(r);
    tensor<float, 8> state(2);  // (B, 8)
    r.fill_uniform(state.span(), -1.f, 1.f);

    workspace ws;
    decltype(numbers)::cache c;
    tensor<float, 64> tokens(2 * 8);  // (B*8, 64), token b * 8 + i is number i of sample b
    numbers.forward(state.cview(), tokens.view(), c, ws);

    tensor<float, 64> dy(2 * 8);
    tensor<float, 8> dstate(2);
    dy.fill(1.f);
    numbers.backward(c, dy.cview(), dstate.view(), ws);  // dstate(b, i) = sum_j num_embed[j]
    return dstate(1, 7);
}
// END DOC EXAMPLE

using vlat::test::param_names;

namespace {
constexpr std::size_t N = 3, D = 5, B = 2;
using xnum = xval_number_embedding<N, D>;
}  // namespace

TEST_CASE("xval_number_embedding: token = v * num_embed + slot_embed[i]", "[layers][xval]") {
    xnum x;
    rng r(390);
    x.init(r);
    const std::vector<float> v{0.5f, -1.25f, 3.f, 0.f, 2.f, -4.5f};  // (B, N)
    std::vector<float> y(B * N * D);
    workspace ws;
    xnum::cache c;
    x.forward(matrix_view<const float, N>(v.data(), B), matrix_view<float, D>(y.data(), B * N), c, ws);
    for (std::size_t b = 0; b < B; ++b)
        for (std::size_t i = 0; i < N; ++i)
            for (std::size_t j = 0; j < D; ++j) {
                INFO("b " << b << " i " << i << " j " << j);
                const float want = v[b * N + i] * x.num_embed.value[j] + x.slot_embed.value[i * D + j];
                CHECK(y[(b * N + i) * D + j] == want);  // one multiply-add per element: exact
            }
    // A zero value leaves only the slot's embedding.
    for (std::size_t j = 0; j < D; ++j) CHECK(y[(1 * N + 0) * D + j] == x.slot_embed.value[0 * D + j]);
}

TEST_CASE("xval_number_embedding: gradients of the values and both tables", "[layers][xval][grad]") {
    xnum x;
    test::randomize_params(x, 391);
    auto v = test::random_vector(B * N, 392, -2.f, 2.f);
    std::vector<float> y(B * N * D), dv(B * N);
    const auto dy = test::random_vector(B * N * D, 393);
    const auto rep = test::check_with<xnum::cache>(
        x, y, dy,
        [&](auto& c, workspace& ws) {
            x.forward(matrix_view<const float, N>(v.data(), B), matrix_view<float, D>(y.data(), B * N), c, ws);
        },
        [&](const auto& c, workspace& ws) {
            x.backward(c, matrix_view<const float, D>(dy.data(), B * N), matrix_view<float, N>(dv.data(), B), ws);
        },
        {{"values", v, dv}});
    test::require_passed(rep);
    REQUIRE(rep.find("num_embed"));
    REQUIRE(rep.find("slot_embed"));

    // Frozen tables receive nothing; the value gradient is still computed.
    xnum f = x;
    f.num_embed.frozen = f.slot_embed.frozen = true;
    zero_grad(f);
    workspace ws;
    xnum::cache c;
    std::vector<float> dv2(B * N, -7.f);
    f.forward(matrix_view<const float, N>(v.data(), B), matrix_view<float, D>(y.data(), B * N), c, ws);
    f.backward(c, matrix_view<const float, D>(dy.data(), B * N), matrix_view<float, N>(dv2.data(), B), ws);
    for (float g : f.num_embed.grad) CHECK(g == 0.f);
    for (float g : f.slot_embed.grad) CHECK(g == 0.f);
    for (std::size_t k = 0; k < dv.size(); ++k) CHECK(dv2[k] == Approx(dv[k]));
}

TEST_CASE("xval_number_embedding: names, shapes, round trip, init scale", "[layers][xval]") {
    STATIC_REQUIRE(trainable<xnum>);
    xnum a, b;
    CHECK(param_names(a) == std::vector<std::string>{"num_embed", "slot_embed"});
    const auto shapes = test::param_shapes(a);
    CHECK(shapes.at("num_embed") == std::vector<std::size_t>{D});
    CHECK(shapes.at("slot_embed") == std::vector<std::size_t>{N, D});
    test::randomize_params(a, 394);
    test::check_round_trip(a, b);

    xval_number_embedding<4, 256> big;
    rng r(395);
    big.init(r);
    double s = 0;
    for (float w : big.slot_embed.value) s += double(w) * w;
    CHECK(std::sqrt(s / double(big.slot_embed.size())) == Approx(0.02).epsilon(0.1));  // N(0, 0.02^2)
}

TEST_CASE("xval_number_embedding: shape mistakes are named", "[layers][xval]") {
    xnum x;
    const std::vector<float> v(B * N, 1.f);
    std::vector<float> y(B * N * D), dv(B * N);
    workspace ws;
    xnum::cache c;
    // y sized for one token per sample instead of N.
    CHECK_THROWS_WITH(x.forward(matrix_view<const float, N>(v.data(), B), matrix_view<float, D>(y.data(), B), c, ws),
                      Catch::Contains("xval_number_embedding::forward: values (2, 3) give 6 tokens but y has 2 rows"));
    x.forward(matrix_view<const float, N>(v.data(), B), matrix_view<float, D>(y.data(), B * N), c, ws);
    CHECK_THROWS_WITH(x.backward(c, matrix_view<const float, D>(y.data(), B * N - 1), matrix_view<float, N>(dv.data(), B), ws),
                      Catch::Contains("dy has 5 rows, the cached values (2, 3) gave 6 tokens"));
    CHECK_THROWS_WITH(x.backward(c, matrix_view<const float, D>(y.data(), B * N), matrix_view<float, N>(dv.data(), 1), ws),
                      Catch::Contains("dv has 1 rows, the cached values 2"));
}

namespace {
std::string read_text(const std::string& path) {
    std::ifstream f(path);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
}
std::string between(const std::string& s, const std::string& a, const std::string& b) {
    const auto i = s.find(a);
    if (i == std::string::npos) return {};
    const auto j = s.find(b, i + a.size());
    if (j == std::string::npos) return {};
    return s.substr(i + a.size(), j - i - a.size());
}
}  // namespace

TEST_CASE("docs/layers.md xVal example runs and is carried verbatim", "[layers][xval][docs]") {
    xval_number_embedding<8, 64> numbers;
    rng r(0);
    numbers.init(r);
    double sum = 0;
    for (float e : numbers.num_embed.value) sum += e;
    CHECK(proprio_as_numbers() == Approx(sum).epsilon(1e-5));

    const std::string src = read_text(__FILE__);
    const std::string doc = read_text(std::string(VLAT_TEST_DATA_DIR) + "/../../docs/layers.md");
    REQUIRE(!doc.empty());
    const std::string code = between(src, "// BEGIN DOC EXAMPLE\n", "// END DOC EXAMPLE");
    const std::string block = between(doc, "<!-- example: tests/layers/number_embedding_test.cpp -->\n```cpp\n", "```\n<!-- end example -->");
    REQUIRE(!code.empty());
    CHECK(block == code);
}
