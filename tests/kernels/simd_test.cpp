#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/kernels/dot.hpp"
#include "vlat/kernels/ref/elementwise_ref.hpp"
#include "vlat/kernels/simd/vec.hpp"

namespace {
template <class Abi>
void check_abi() {
    using V = vlat::simd::vec<float, Abi>;
    INFO("abi " << vlat::simd::abi::name(Abi{}) << " lanes " << V::lanes);
    alignas(64) float a[16], b[17], out[16];
    for (int i = 0; i < 16; ++i) {
        a[i] = float(i) - 5.5f;
        b[i] = 0.25f * float(i * i) - 3.f;
    }
    b[16] = 61.f;
    const V va = V::load(a), vb = V::loadu(b);
    float ref_add = 0, ref_max = -1e30f;
    for (std::size_t i = 0; i < V::lanes; ++i) {
        ref_add += a[i] * b[i] + 1.f;
        ref_max = std::fmax(ref_max, a[i] - b[i]);
    }
    CHECK(reduce_add(fma(va, vb, V::broadcast(1.f))) == Approx(ref_add));
    CHECK(reduce_max(va - vb) == ref_max);
    (max(va, vb) + min(va, vb)).storeu(out);
    for (std::size_t i = 0; i < V::lanes; ++i) CHECK(out[i] == a[i] + b[i]);
    abs(neg(va)).store(out);
    for (std::size_t i = 0; i < V::lanes; ++i) CHECK(out[i] == std::fabs(a[i]));
    select_gt(va, vb, V::broadcast(1.f), V::broadcast(-1.f)).storeu(out);
    for (std::size_t i = 0; i < V::lanes; ++i) CHECK(out[i] == (a[i] > b[i] ? 1.f : -1.f));
    // sqrt: correctly rounded, so bitwise std::sqrt, from 0 and subnormals to the largest floats.
    {
        alignas(64) float xs[16], ys[16];
        const float starts[] = {0.f, 1e-40f, 1e-20f, 0.3f, 7.f, 1e30f, 3.4e38f};
        for (float x0 : starts) {
            for (std::size_t i = 0; i < V::lanes; ++i) xs[i] = x0 * (1.f - 0.0625f * float(i)) + (x0 == 0.f ? float(i) : 0.f);
            sqrt(V::loadu(xs)).storeu(ys);
            for (std::size_t i = 0; i < V::lanes; ++i) CHECK(ys[i] == std::sqrt(xs[i]));
        }
    }
    // loadu_reg: the same lanes as loadu, from an address off the vector alignment.
    V::loadu_reg(b + 1).storeu(out);
    for (std::size_t i = 0; i < V::lanes; ++i) CHECK(out[i] == b[i + 1]);
    for (std::size_t n = 0; n < V::lanes; ++n) {
        for (float& x : out) x = 9.f;
        V::load_partial(a, n).store_partial(out, n);
        for (std::size_t i = 0; i < 16; ++i) CHECK(out[i] == (i < n ? a[i] : 9.f));
    }
    // exp against double-precision libm: relative error under 4 ulp (2^-21) across the float range.
    double worst = 0;
    for (float x = -87.f; x < 88.f; x += 0.0137f) {
        alignas(64) float xs[16], ys[16];
        for (std::size_t i = 0; i < V::lanes; ++i) xs[i] = x + 0.001f * float(i);
        vlat::simd::exp(V::loadu(xs)).storeu(ys);
        for (std::size_t i = 0; i < V::lanes; ++i) {
            const double e = std::exp(double(xs[i]));
            worst = std::fmax(worst, std::fabs(ys[i] - e) / e);
        }
    }
    INFO("worst exp relative error " << worst);
    CHECK(worst < 4.0 * 0x1.0p-23);
}

template <class... A>
void check_all(vlat::simd::abi_list<A...>) {
    (check_abi<A>(), ...);
}

template <class Abi>
void check_dot_axpy() {
    INFO("abi " << vlat::simd::abi::name(Abi{}));
    auto sizes = vlat::test::tail_sizes();
    const std::uint64_t seed = vlat::test::test_seed(11);
    vlat::rng r(seed);
    for (int i = 0; i < 8; ++i) sizes.push_back(1 + r.below(3000));
    for (std::size_t n : sizes) {
        INFO("n " << n << " seed " << seed);
        const auto a = vlat::test::random_vector(n, seed + n), b = vlat::test::random_vector(n, seed + 2 * n);
        const float ref = vlat::kernels::ref::dot(a.data(), b.data(), n);
        // float accumulation over n terms of magnitude <= 1: error bound ~ n * 2^-24 * sum|a b|.
        CHECK(vlat::kernels::dot<Abi>(a.data(), b.data(), n) == Approx(ref).margin(1e-6 * double(n)));
        auto y = b, y_ref = b;
        vlat::kernels::axpy<Abi>(0.75f, a.data(), y.data(), n);
        vlat::kernels::ref::axpy(0.75f, a.data(), y_ref.data(), n);
        CHECK(vlat::test::max_abs_diff(y, y_ref) <= 1e-6);  // one fma vs mul+add: 1 ulp of |y| <= 2
    }
}
template <class... A>
void check_all_dot(vlat::simd::abi_list<A...>) {
    (check_dot_axpy<A>(), ...);
}
}  // namespace

TEST_CASE("vec: every available ABI agrees with the scalar ABI", "[kernels][simd]") {
    check_all(vlat::simd::available_abis{});
}

TEST_CASE("dot and axpy: every ABI against the reference on tail and random sizes", "[kernels][simd]") {
    check_all_dot(vlat::simd::available_abis{});
}
