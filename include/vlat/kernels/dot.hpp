// vlat/kernels/dot.hpp -- dot and axpy, written once over simd::vec, compiled per ISA by the flags.
// dot<abi::scalar> is the portable path; ref::dot (double accumulation) is the oracle.
#pragma once

#include <cstddef>

#include "vlat/kernels/simd/vec.hpp"

namespace vlat::kernels {

// sum_i a[i] * b[i]. Four accumulators hide FMA latency (4-cycle latency, 2 ports).
template <class Abi = simd::abi::native>
inline float dot(const float* a, const float* b, std::size_t n) noexcept {
    using V = simd::vec<float, Abi>;
    constexpr std::size_t L = V::lanes;
    V s0 = V::zero(), s1 = s0, s2 = s0, s3 = s0;
    std::size_t i = 0;
    for (; i + 4 * L <= n; i += 4 * L) {
        s0 = fma(V::loadu(a + i), V::loadu(b + i), s0);
        s1 = fma(V::loadu(a + i + L), V::loadu(b + i + L), s1);
        s2 = fma(V::loadu(a + i + 2 * L), V::loadu(b + i + 2 * L), s2);
        s3 = fma(V::loadu(a + i + 3 * L), V::loadu(b + i + 3 * L), s3);
    }
    for (; i + L <= n; i += L) s0 = fma(V::loadu(a + i), V::loadu(b + i), s0);
    if (i < n) s1 = fma(V::load_partial(a + i, n - i), V::load_partial(b + i, n - i), s1);
    return reduce_add((s0 + s1) + (s2 + s3));
}

// y[i] += alpha * x[i].
template <class Abi = simd::abi::native>
inline void axpy(float alpha, const float* x, float* y, std::size_t n) noexcept {
    using V = simd::vec<float, Abi>;
    constexpr std::size_t L = V::lanes;
    const V a = V::broadcast(alpha);
    std::size_t i = 0;
    for (; i + 2 * L <= n; i += 2 * L) {
        fma(a, V::loadu(x + i), V::loadu(y + i)).storeu(y + i);
        fma(a, V::loadu(x + i + L), V::loadu(y + i + L)).storeu(y + i + L);
    }
    for (; i + L <= n; i += L) fma(a, V::loadu(x + i), V::loadu(y + i)).storeu(y + i);
    if (i < n) fma(a, V::load_partial(x + i, n - i), V::load_partial(y + i, n - i)).store_partial(y + i, n - i);
}

}  // namespace vlat::kernels
