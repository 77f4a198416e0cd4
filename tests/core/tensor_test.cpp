#include <catch2/catch.hpp>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "vlat/core.hpp"

using Catch::Matchers::Contains;

TEST_CASE("aligned_buffer: 64-byte alignment, zero init, deep copy", "[core]") {
    vlat::aligned_buffer<float> a(37);
    REQUIRE(reinterpret_cast<std::uintptr_t>(a.data()) % 64 == 0);
    for (float x : a) CHECK(x == 0.f);
    a[3] = 2.f;
    auto b = a;
    b[3] = 5.f;
    CHECK(a[3] == 2.f);
    CHECK(b.data() != a.data());
}

TEST_CASE("matrix_view: static cols, runtime rows, strides and slices", "[core]") {
    std::vector<float> s(4 * 6);
    for (std::size_t i = 0; i < s.size(); ++i) s[i] = float(i);
    vlat::matrix_view<float, 6> m(std::span<float>(s), 4);
    CHECK(m(2, 3) == 15.f);
    auto sl = m.cols_slice<2, 3>();
    CHECK(sl(1, 0) == 8.f);
    CHECK(sl.ld() == 6);
    vlat::matrix_view<const float, 6> c = m;
    vlat::dmatrix_view<const float> d = m;
    CHECK(d.cols() == 6);
    CHECK(c.middle_rows(1, 2)(0, 0) == 6.f);
}

TEST_CASE("views over too-small storage raise vlat::error naming the sizes", "[core][errors]") {
    std::vector<float> s(10);
    REQUIRE_THROWS_AS((vlat::matrix_view<float, 4>(std::span<float>(s), 3)), vlat::error);
    REQUIRE_THROWS_WITH((vlat::matrix_view<float, 4>(std::span<float>(s), 3)), Contains("10 elements") && Contains("3x4 = 12"));
    REQUIRE_THROWS_WITH((vlat::dmatrix_view<float>(std::span<float>(s), 2, 6)), Contains("2x6 = 12"));
}

TEST_CASE("mismatched runtime dims raise vlat::error naming both", "[core][errors]") {
    std::vector<float> s(12);
    vlat::dmatrix_view<float> d(s.data(), 3, 4);
    REQUIRE_THROWS_WITH((vlat::matrix_view<float, 6>(d)), Contains("4 cols") && Contains("expected 6"));
    vlat::matrix_view<float, 4> a(s.data(), 3), b(s.data(), 2);
    REQUIRE_THROWS_WITH(vlat::check_same_rows(a, b, "test_op"), Contains("test_op") && Contains("3 vs 2"));
    REQUIRE_THROWS_WITH(d.middle_rows(2, 2), Contains("[2, 4) out of 3"));
}

TEST_CASE("views reject strides below the width and out-of-range slices, naming the numbers", "[core][errors]") {
    std::vector<float> s(64);
    REQUIRE_THROWS_WITH((vlat::matrix_view<float, 8>(s.data(), 2, 5)), Contains("row stride 5 < cols 8"));
    REQUIRE_THROWS_WITH((vlat::dmatrix_view<float>(s.data(), 2, 8, 7)), Contains("row stride 7 < cols 8"));
    REQUIRE_THROWS_WITH((vlat::dmatrix_view<float>(nullptr, 2, 3)), Contains("null data for a 2x3 view"));
    vlat::dmatrix_view<float> d(s.data(), 4, 16);
    REQUIRE_THROWS_WITH(d.middle_cols(10, 7), Contains("cols [10, 17) out of 16"));
    vlat::matrix_view<float, 16> m(s.data(), 4);
    REQUIRE_THROWS_WITH(m.middle_rows(3, 2), Contains("rows [3, 5) out of 4"));
    // A strided column slice addresses the parent's elements.
    auto c = d.middle_cols(4, 3);
    CHECK(&c(2, 1) == &s[2 * 16 + 5]);
}

TEST_CASE("VLAT_CHECK: message, failed condition and location", "[core][errors]") {
    auto fail = [](int rows) { VLAT_CHECK(rows == 3, "op: rows " << rows << " != 3"); };
    REQUIRE_NOTHROW(fail(3));
    REQUIRE_THROWS_AS(fail(4), vlat::error);
    REQUIRE_THROWS_WITH(fail(4), Contains("op: rows 4 != 3") && Contains("`rows == 3`") && Contains("tensor_test.cpp:"));
    // vlat::error is a std::runtime_error, so generic handlers catch it.
    REQUIRE_THROWS_AS(fail(5), std::runtime_error);
}

TEST_CASE("tensor and dtensor: zero-filled on construction and resize, deep copies", "[core]") {
    vlat::tensor<float, 5> t(3);
    CHECK(t.size() == 15);
    CHECK(reinterpret_cast<std::uintptr_t>(t.data()) % vlat::alignment == 0);
    t(2, 4) = 7.f;
    auto u = t;
    u(2, 4) = 1.f;
    CHECK(t(2, 4) == 7.f);
    t.resize(3);
    CHECK(t(2, 4) == 0.f);
    vlat::matrix_view<const float, 5> v = t.cview();
    CHECK(v.rows() == 3);
    vlat::dtensor<float> d(2, 3);
    d(1, 2) = 4.f;
    CHECK(d.view()(1, 2) == 4.f);
    d.resize(4, 6);
    CHECK(d.view().rows() == 4);
    for (float x : d.span()) CHECK(x == 0.f);
    vlat::dtensor<float> empty(0, 0);
    CHECK(empty.view().size() == 0);
}

TEST_CASE("param: static shape, value and grad, views", "[core]") {
    vlat::param<float, 3, 5> p;
    STATIC_REQUIRE(p.numel == 15);
    CHECK(p.shape().size() == 2);
    CHECK(p.shape()[0] == 3);
    p.value[7] = 1.f;
    CHECK(p.view()(1, 2) == 1.f);
    CHECK(p.grad[7] == 0.f);
    STATIC_REQUIRE(vlat::param_like<vlat::param<float, 3, 5>>);
    STATIC_REQUIRE(vlat::param_like<vlat::dparam<float>>);
    vlat::dparam<float> q({4, 2});
    CHECK(q.size() == 8);
    CHECK(q.view().cols() == 2);
    vlat::dparam<float> r3({2, 3, 4});
    CHECK(r3.size() == 24);
    REQUIRE_THROWS_WITH(r3.view(), Contains("rank 3 != 2"));
    REQUIRE_THROWS_WITH(vlat::dparam<float>({std::size_t(1) << 40, std::size_t(1) << 40}), Contains("overflows"));
}

TEST_CASE("workspace: aligned allocation, mark/reset, fixed overflow error", "[core][errors]") {
    vlat::workspace ws(1024, vlat::workspace::growth::fixed);
    float* a = ws.alloc<float>(10);
    REQUIRE(reinterpret_cast<std::uintptr_t>(a) % 64 == 0);
    const auto m = ws.mark();
    float* b = ws.alloc<float>(16);
    CHECK(b >= a + 10);
    ws.reset(m);
    CHECK(ws.alloc<float>(16) == b);
    REQUIRE_THROWS_AS(ws.alloc<float>(1000), vlat::error);
    REQUIRE_THROWS_WITH(ws.alloc<float>(1000), Contains("requested 4000 bytes") && Contains("of 1024 bytes"));
}

TEST_CASE("workspace: growable arena coalesces so the second pass allocates nothing", "[core]") {
    vlat::workspace ws;
    auto pass = [&] {
        ws.reset();
        for (int i = 0; i < 10; ++i) (void)ws.alloc<float>(1000 + 100 * i);
    };
    pass();
    pass();
    const auto n = ws.block_allocations();
    pass();
    pass();
    CHECK(ws.block_allocations() == n);
    CHECK(ws.high_water() >= 14500 * sizeof(float));
}
