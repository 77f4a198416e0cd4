// vlat/kernels/simd/vec.hpp -- vec<float, Abi>: a fixed-width SIMD register, written once,
// specialised per ISA under kernels/arch/. This is the only file that includes arch/.
//
// Every ABI provides (V = vec<float, Abi>, L = V::lanes):
//   V::load(p)  aligned to 4*L bytes      V::loadu(p)        V::broadcast(x)     V::zero()
//   V::loadu_reg(p)  loadu whose value stays in one register: on x86, g++ 12 otherwise folds a
//       load shared by several FMAs into each of them as a memory operand, one load per use
//   v.store(p)  aligned                   v.storeu(p)        V::load_partial(p, n) / v.store_partial(p, n), n < L
//   a + b, a - b, a * b, a / b, fma(a, b, c) = a*b + c, fnma(a, b, c) = c - a*b, max, min, abs, neg
//   sqrt(a), correctly rounded as std::sqrt (IEEE square root on every ISA)
//   reduce_add(v), reduce_max(v), round_nearest(v), pow2i(v) = 2^v for integral v in [-126, 127]
//   select_gt(a, b, x, y) = a > b ? x : y lane-wise
//   frexp(x, e) = m with x = m * 2^e, m in [0.5, 1), for finite x > 0
//   ldexp(x, n) = x * 2^n for integral n in [-252, 254] (generic below; AVX-512 uses scalef)
//   transpose_lanes(V* r): in-place L x L transpose of r[0..L) (lane j of r[i] <-> lane i of r[j])
//   reduce_add_lanes(const V* v): lane j = reduce_add(v[j]) for j < L (summation order may
//       differ from reduce_add's but is fixed)
// prefetch(p): a read-prefetch hint for the cache line holding p (no-op where unsupported).
// Generic functions built on those (below): exp, exp2, log, tanh, erf, sigmoid; and the kernels in kernels/.
// Accuracy, measured against double-precision libm by tests/kernels/vecmath_test.cpp, is listed
// beside each function and in docs/kernels_attention.md.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstring>
#include <type_traits>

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
    static vec loadu_reg(const float* p) noexcept { return {*p}; }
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
inline vf1 sqrt(vf1 a) noexcept { return {std::sqrt(a.v)}; }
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
inline vf1 frexp(vf1 x, vf1& e) noexcept {
    int ei = 0;
    const float m = std::frexp(x.v, &ei);
    e.v = static_cast<float>(ei);
    return {m};
}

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

// x * 2^n for integral n in [-252, 254]: 2^n = 2^(n/2) 2^(n - n/2) keeps both factors normal.
// Chosen by overload resolution when the ABI has no single-instruction version.
template <class V>
inline V ldexp(V x, V n) noexcept {
    const V half = round_nearest(n * V::broadcast(0.5f));
    return x * pow2i(half) * pow2i(n - half);
}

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
// Taylor polynomial for e^r (Horner, FMA), scaled by 2^n built from the exponent bits. Inputs
// above 88.72 are clamped (result ~FLT_MAX); inputs below -87.34 (where e^x leaves the normal
// range) return exactly 0, so exp(-inf) = 0 and masked scores vanish. NaN is not propagated.
// Max error vs std::exp in double over [-87, 88]: 0.89 ulp measured, 2 ulp tested (vecmath_test.cpp).
template <class V>
inline V exp(V x) noexcept {
    const V hi = V::broadcast(88.72283f), lo = V::broadcast(-87.33654f);
    const V xin = x;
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
    return select_gt(lo, xin, V::zero(), ldexp(p, n));  // n in [-126, 128]
}

// 2^x, lane-wise: n = round(x), r = x - n in [-1/2, 1/2] (exact), 2^r by the degree-7 Taylor
// polynomial of e^(r ln2) (truncation < 5.1e-9 relative), scaled by 2^n. x > 127.99 is clamped;
// x < -126 (where 2^x leaves the normal range) returns exactly 0, so exp2(-inf) = 0. Cheaper than
// exp by the Cody-Waite step (used by attention, whose scores are pre-scaled by log2 e).
// Max error vs std::exp2 in double over [-126, 127]: 0.83 ulp measured, 2 ulp tested (vecmath_test.cpp).
template <class V>
inline V exp2(V x) noexcept {
    const V lo = V::broadcast(-126.f);
    const V xc = min(max(x, lo), V::broadcast(127.99f));
    const V n = round_nearest(xc);
    const V r = xc - n;
    V p = V::broadcast(1.525273380405984e-05f);
    p = fma(p, r, V::broadcast(1.5403530393381606e-04f));
    p = fma(p, r, V::broadcast(1.3333558146428443e-03f));
    p = fma(p, r, V::broadcast(9.618129107628477e-03f));
    p = fma(p, r, V::broadcast(5.550410866482158e-02f));
    p = fma(p, r, V::broadcast(2.402265069591007e-01f));
    p = fma(p, r, V::broadcast(6.931471805599453e-01f));
    p = fma(p, r, V::broadcast(1.0f));
    return select_gt(lo, x, V::zero(), ldexp(p, n));
}

// log(x), lane-wise, natural log (Cephes logf): x = m 2^e with m in [sqrt(1/2), sqrt 2), then
// log(m) = f - f^2/2 + f^3 P(f), f = m - 1, degree-8 P, and e ln2 added in two parts.
// Domain: finite x >= FLT_MIN (AVX-512 also handles denormals); x <= 0 returns -inf.
// Max error vs std::log in double over [1e-37, 1e38]: 0.75 ulp measured, 2 ulp tested; over
// [0.5, 2] 3.9e-8 absolute (vecmath_test.cpp).
template <class V>
inline V log(V x) noexcept {
    V e;
    V m = frexp(x, e);
    // m < sqrt(1/2): use 2m and e - 1 so that f = m - 1 is in [-0.293, 0.414].
    const V small = select_gt(V::broadcast(0.707106781186547524f), m, V::broadcast(1.f), V::zero());
    e = e - small;
    m = fma(m, small, m);
    const V f = m - V::broadcast(1.f);
    const V z = f * f;
    V y = V::broadcast(7.0376836292e-2f);
    y = fma(y, f, V::broadcast(-1.1514610310e-1f));
    y = fma(y, f, V::broadcast(1.1676998740e-1f));
    y = fma(y, f, V::broadcast(-1.2420140846e-1f));
    y = fma(y, f, V::broadcast(1.4249322787e-1f));
    y = fma(y, f, V::broadcast(-1.6668057665e-1f));
    y = fma(y, f, V::broadcast(2.0000714765e-1f));
    y = fma(y, f, V::broadcast(-2.4999993993e-1f));
    y = fma(y, f, V::broadcast(3.3333331174e-1f));
    y = y * f * z;
    y = fma(e, V::broadcast(-2.12194440e-4f), y);  // ln2 low part
    y = fnma(V::broadcast(0.5f), z, y);
    V r = f + y;
    r = fma(e, V::broadcast(0.693359375f), r);     // ln2 high part (exact in float)
    return select_gt(x, V::zero(), r, V::broadcast(-HUGE_VALF));
}

// tanh(x), lane-wise: the 13/6-degree odd/even rational interpolant of Eigen 3.4
// (generic_fast_tanh_float) on x clamped to +-7.99881 with FMA, +-7.90531 without (the scalar ABI's
// fma is a*b + c, unfused): beyond that fl(tanh) = +-1; x itself for |x| < 4e-4; +-1 for |x| >= 9.
// Max error vs std::tanh in double over [-10, 10]: 4.02 ulp (2.4e-7) measured, 5 ulp tested.
template <class V>
inline V tanh(V x_in) noexcept {
    constexpr bool fused = !std::is_same_v<typename V::abi_type, abi::scalar>;
    const V c = V::broadcast(fused ? 7.99881172180175781f : 7.90531110763549805f);
    const V x = min(max(x_in, neg(c)), c);
    const V x2 = x * x;
    V p = fma(x2, V::broadcast(-2.76076847742355e-16f), V::broadcast(2.00018790482477e-13f));
    p = fma(x2, p, V::broadcast(-8.60467152213735e-11f));
    p = fma(x2, p, V::broadcast(5.12229709037114e-08f));
    p = fma(x2, p, V::broadcast(1.48572235717979e-05f));
    p = fma(x2, p, V::broadcast(6.37261928875436e-04f));
    p = fma(x2, p, V::broadcast(4.89352455891786e-03f));
    p = x * p;
    V q = fma(x2, V::broadcast(1.19825839466702e-06f), V::broadcast(1.18534705686654e-04f));
    q = fma(x2, q, V::broadcast(2.26843463243900e-03f));
    q = fma(x2, q, V::broadcast(4.89352518554385e-03f));
    // |x| >= 9: fl(tanh x) = +-1 exactly; forced, since an unfused or compiler-contracted scalar
    // evaluation of the rational at the clamp can land one ulp below 1.
    const V ax = abs(x_in);
    const V sat = select_gt(x_in, V::zero(), V::broadcast(1.f), V::broadcast(-1.f));
    return select_gt(V::broadcast(4e-4f), ax, x_in, select_gt(ax, V::broadcast(9.f), sat, p / q));
}

// erf(x), lane-wise: the 13/8-degree odd/even rational interpolant of Eigen 3.4
// (generic_fast_erf_float) on x clamped to [-4, 4] (beyond which fl(erf) = +-1). Max error vs
// std::erf in double over [-6, 6]: 5.5 ulp (3.3e-7 absolute) measured, 6 ulp / 4e-7 tested.
template <class V>
inline V erf(V x_in) noexcept {
    const V c = V::broadcast(4.f);
    const V x = min(max(x_in, neg(c)), c);
    const V x2 = x * x;
    V p = fma(x2, V::broadcast(-2.72614225801306e-10f), V::broadcast(2.77068142495902e-08f));
    p = fma(x2, p, V::broadcast(-2.10102402082508e-06f));
    p = fma(x2, p, V::broadcast(-5.69250639462346e-05f));
    p = fma(x2, p, V::broadcast(-7.34990630326855e-04f));
    p = fma(x2, p, V::broadcast(-2.95459980854025e-03f));
    p = fma(x2, p, V::broadcast(-1.60960333262415e-02f));
    p = x * p;
    V q = fma(x2, V::broadcast(-1.45660718464996e-05f), V::broadcast(-2.13374055278905e-04f));
    q = fma(x2, q, V::broadcast(-1.68282697438203e-03f));
    q = fma(x2, q, V::broadcast(-7.37332916720468e-03f));
    q = fma(x2, q, V::broadcast(-1.42647390514189e-02f));
    return p / q;
}

// sigmoid(x) = 1 / (1 + e^-x), lane-wise: 2.13 ulp measured over [-80, 80], 4 ulp tested.
// For x < -88.7 e^-x is clamped, giving ~1e-38 instead of a denormal.
template <class V>
inline V sigmoid(V x) noexcept {
    const V one = V::broadcast(1.f);
    return one / (one + exp(neg(x)));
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
