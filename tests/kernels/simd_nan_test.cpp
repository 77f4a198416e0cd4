#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

#include "vlat/kernels/simd/vec.hpp"

namespace {
// max(a, b) = a > b ? a : b and min(a, b) = a < b ? a : b on every ABI, NaNs included (the
// x86 maxps/minps rule: a NaN in either operand yields b). Kernels that clamp or take running
// maxima then treat NaN the same way on every ISA.
template <class Abi>
void check_nan_rules() {
    using V = vlat::simd::vec<float, Abi>;
    INFO("abi " << vlat::simd::abi::name(Abi{}));
    const float nan = std::numeric_limits<float>::quiet_NaN();
    alignas(64) float a[16], b[16], mx[16], mn[16];
    for (std::size_t i = 0; i < V::lanes; ++i) {
        a[i] = (i % 3 == 0) ? nan : float(i) - 2.f;
        b[i] = (i % 3 == 1) ? nan : 1.5f;
    }
    max(V::loadu(a), V::loadu(b)).storeu(mx);
    min(V::loadu(a), V::loadu(b)).storeu(mn);
    for (std::size_t i = 0; i < V::lanes; ++i) {
        const float want_max = a[i] > b[i] ? a[i] : b[i];
        const float want_min = a[i] < b[i] ? a[i] : b[i];
        INFO("lane " << i << " a " << a[i] << " b " << b[i]);
        CHECK(std::isnan(mx[i]) == std::isnan(want_max));
        if (!std::isnan(want_max)) CHECK(mx[i] == want_max);
        CHECK(std::isnan(mn[i]) == std::isnan(want_min));
        if (!std::isnan(want_min)) CHECK(mn[i] == want_min);
    }
    // exp clamps its input with max/min first, so a NaN input gives the lower clamp's value.
    vlat::simd::exp(V::broadcast(nan)).storeu(mx);
    for (std::size_t i = 0; i < V::lanes; ++i) CHECK(std::isfinite(mx[i]));
}
template <class... A>
void check_all(vlat::simd::abi_list<A...>) {
    (check_nan_rules<A>(), ...);
}
}  // namespace

TEST_CASE("vec: max, min and exp treat NaN identically on every ABI", "[kernels][simd]") {
    check_all(vlat::simd::available_abis{});
}
