// vlat/kernels/simd/vec.hpp -- vec<float, Abi>: a fixed-width SIMD register, written once,
// specialised per ISA under kernels/arch/. This is the only file that includes arch/.
//
// Every ABI provides (V = vec<float, Abi>, L = V::lanes):
//   V::load(p)  aligned to 4*L bytes      V::loadu(p)        V::broadcast(x)     V::zero()
//   v.store(p)  aligned                   v.storeu(p)        V::load_partial(p, n) / v.store_partial(p, n), n < L
//   a + b, a - b, a * b, a / b, fma(a, b, c) = a*b + c, fnma(a, b, c) = c - a*b, max, min, abs, neg
//   reduce_add(v), reduce_max(v), round_nearest(v), pow2i(v) = 2^v for integral v in [-126, 127]
//   select_gt(a, b, x, y) = a > b ? x : y lane-wise
//   transpose_lanes(V* r): in-place L x L transpose of r[0..L) (lane j of r[i] <-> lane i of r[j])
//   reduce_add_lanes(const V* v): lane j = reduce_add(v[j]) for j < L (summation order may
//       differ from reduce_add's but is fixed)
// prefetch(p): a read-prefetch hint for the cache line holding p (no-op where unsupported).
// Generic functions built on those: exp (below), and the kernels in kernels/.
#pragma once

#include <cstddef>
#include <cstring>

#include "vlat/kernels/simd/abi.hpp"

namespace vlat::simd {

template <class T, class Abi = abi::native>
struct vec;

// ------------------------------------------------------------------------------------------------
// Scalar ABI: the portable reference every other ABI is tested against.
template <>
struct vec<float, abi::scalar> {
    using abi_type = abi::scalar;
    static constexpr std::size_t lanes = 1;
    float v;
    static vec load(const float* p) noexcept { return {*p}; }
    static vec loadu(const float* p) noexcept { return {*p}; }
    static vec broadcast(float x) noexcept { return {x}; }
    static vec zero() noexcept { return {0.f}; }
    static vec load_partial(const float* p, std::size_t n) noexcept { return {n ? *p : 0.f}; }
    void store(float* p) const noexcept { *p = v; }
    void storeu(float* p) const noexcept { *p = v; }
    void store_partial(float* p, std::size_t n) const noexcept {
        if (n) *p = v;
    }
};
using vf1 = vec<float, abi::scalar>;
inline vf1 operator+(vf1 a, vf1 b) noexcept { return {a.v + b.v}; }
inline vf1 operator-(vf1 a, vf1 b) noexcept { return {a.v - b.v}; }
inline vf1 operator*(vf1 a, vf1 b) noexcept { return {a.v * b.v}; }
inline vf1 operator/(vf1 a, vf1 b) noexcept { return {a.v / b.v}; }
inline vf1 fma(vf1 a, vf1 b, vf1 c) noexcept { return {a.v * b.v + c.v}; }
inline vf1 fnma(vf1 a, vf1 b, vf1 c) noexcept { return {c.v - a.v * b.v}; }
inline vf1 max(vf1 a, vf1 b) noexcept { return {a.v > b.v ? a.v : b.v}; }
inline vf1 min(vf1 a, vf1 b) noexcept { return {a.v < b.v ? a.v : b.v}; }
inline vf1 abs(vf1 a) noexcept { return {a.v < 0.f ? -a.v : a.v}; }
inline vf1 neg(vf1 a) noexcept { return {-a.v}; }
inline float reduce_add(vf1 a) noexcept { return a.v; }
inline float reduce_max(vf1 a) noexcept { return a.v; }
inline vf1 round_nearest(vf1 a) noexcept {
    // Round half to even without libm, valid for |a| < 2^22 (all uses are range-reduced).
    const float big = 12582912.f;  // 1.5 * 2^23
    volatile float t = a.v + big;
    return {t - big};
}
inline vf1 pow2i(vf1 n) noexcept {
    const int e = static_cast<int>(n.v) + 127;
    unsigned bits = static_cast<unsigned>(e) << 23;
    float r;
    std::memcpy(&r, &bits, sizeof r);
    return {r};
}
inline vf1 select_gt(vf1 a, vf1 b, vf1 x, vf1 y) noexcept { return {a.v > b.v ? x.v : y.v}; }

}  // namespace vlat::simd

#if defined(VLAT_SIMD_AVX2)
#include "vlat/kernels/arch/x86_avx2/vec.hpp"
#endif
#if defined(VLAT_SIMD_AVX512)
#include "vlat/kernels/arch/x86_avx512/vec.hpp"
#endif
#if defined(VLAT_SIMD_NEON)
#include "vlat/kernels/arch/neon/vec.hpp"
#endif

namespace vlat::simd {

using native_vec = vec<float, abi::native>;

// The ABIs this build can execute, scalar first (tests iterate over them).
template <class... A>
struct abi_list {};
#if defined(VLAT_SIMD_AVX512)
using available_abis = abi_list<abi::scalar, abi::avx2, abi::avx512>;
#elif defined(VLAT_SIMD_AVX2)
using available_abis = abi_list<abi::scalar, abi::avx2>;
#elif defined(VLAT_SIMD_NEON)
using available_abis = abi_list<abi::scalar, abi::neon>;
#else
using available_abis = abi_list<abi::scalar>;
#endif

// exp(x), lane-wise. Cody-Waite range reduction x = n ln2 + r, |r| <= ln2/2, then the degree-7
// Taylor polynomial for e^r (Horner, FMA), scaled by 2^n built from the exponent
// bits. Inputs are clamped to [-87.33, 88.72] (the float range): exp(-inf) -> ~1e-38 rather than
// 0 exactly, exp(+large) -> FLT_MAX-ish; NaN is not propagated. Max relative error measured
// against std::exp in double over [-87, 88]: under 2 ulp (tests/kernels/simd_test.cpp).
template <class V>
inline V exp(V x) noexcept {
    const V hi = V::broadcast(88.72283f), lo = V::broadcast(-87.33654f);
    x = min(max(x, lo), hi);
    const V n = round_nearest(x * V::broadcast(1.44269504088896341f));
    V r = fnma(n, V::broadcast(0.693359375f), x);    // ln2 high part (exact in float)
    r = fnma(n, V::broadcast(-2.12194440e-4f), r);   // ln2 low part
    V p = V::broadcast(1.0f / 5040.0f);
    p = fma(p, r, V::broadcast(1.0f / 720.0f));
    p = fma(p, r, V::broadcast(1.0f / 120.0f));
    p = fma(p, r, V::broadcast(1.0f / 24.0f));
    p = fma(p, r, V::broadcast(1.0f / 6.0f));
    p = fma(p, r, V::broadcast(0.5f));
    p = fma(p, r, V::broadcast(1.0f));
    p = fma(p, r, V::broadcast(1.0f));
    // n in [-126, 128]; split 2^n = 2^(n/2) * 2^(n - n/2) keeps both factors normal.
    const V half = round_nearest(n * V::broadcast(0.5f));
    return p * pow2i(half) * pow2i(n - half);
}

}  // namespace vlat::simd

// ------------------------------------------------------------------------------------------------
// Block ops, scalar ABI (one lane: both are identities), and the prefetch hint.
namespace vlat::simd {

inline void transpose_lanes(vf1*) noexcept {}
inline vf1 reduce_add_lanes(const vf1* v) noexcept { return v[0]; }

inline void prefetch(const void* p) noexcept {
#if defined(__GNUC__) || defined(__clang__)
    __builtin_prefetch(p, 0, 3);
#else
    (void)p;
#endif
}

}  // namespace vlat::simd
