// vlat/kernels/arch/x86_avx512/vec.hpp -- vec<float, abi::avx512>: 16 lanes of __m512.
// Included only by kernels/simd/vec.hpp.
#pragma once

// GCC 12 warns falsely inside its own AVX-512 headers (GCC bug 105593).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <immintrin.h>

#include <cstddef>

namespace vlat::simd {

template <>
struct vec<float, abi::avx512> {
    using abi_type = abi::avx512;
    static constexpr std::size_t lanes = 16;
    __m512 v;
    static vec load(const float* p) noexcept { return {_mm512_load_ps(p)}; }
    static vec loadu(const float* p) noexcept { return {_mm512_loadu_ps(p)}; }
    static vec broadcast(float x) noexcept { return {_mm512_set1_ps(x)}; }
    static vec zero() noexcept { return {_mm512_setzero_ps()}; }
    static __mmask16 tail_mask(std::size_t n) noexcept { return static_cast<__mmask16>((1u << n) - 1u); }
    static vec load_partial(const float* p, std::size_t n) noexcept { return {_mm512_maskz_loadu_ps(tail_mask(n), p)}; }
    void store(float* p) const noexcept { _mm512_store_ps(p, v); }
    void storeu(float* p) const noexcept { _mm512_storeu_ps(p, v); }
    void store_partial(float* p, std::size_t n) const noexcept { _mm512_mask_storeu_ps(p, tail_mask(n), v); }
};
using vf16 = vec<float, abi::avx512>;
inline vf16 operator+(vf16 a, vf16 b) noexcept { return {_mm512_add_ps(a.v, b.v)}; }
inline vf16 operator-(vf16 a, vf16 b) noexcept { return {_mm512_sub_ps(a.v, b.v)}; }
inline vf16 operator*(vf16 a, vf16 b) noexcept { return {_mm512_mul_ps(a.v, b.v)}; }
inline vf16 operator/(vf16 a, vf16 b) noexcept { return {_mm512_div_ps(a.v, b.v)}; }
inline vf16 fma(vf16 a, vf16 b, vf16 c) noexcept { return {_mm512_fmadd_ps(a.v, b.v, c.v)}; }
inline vf16 fnma(vf16 a, vf16 b, vf16 c) noexcept { return {_mm512_fnmadd_ps(a.v, b.v, c.v)}; }
inline vf16 max(vf16 a, vf16 b) noexcept { return {_mm512_max_ps(a.v, b.v)}; }
inline vf16 min(vf16 a, vf16 b) noexcept { return {_mm512_min_ps(a.v, b.v)}; }
inline vf16 abs(vf16 a) noexcept {
    return {_mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(a.v), _mm512_set1_epi32(0x7fffffff)))};
}
inline vf16 neg(vf16 a) noexcept {
    return {_mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(a.v), _mm512_set1_epi32(int(0x80000000u))))};
}
inline float reduce_add(vf16 a) noexcept {
    // Pairwise tree: 16 -> 8 -> 4 -> 1 (fixed order, so results are reproducible).
    const __m256 s8 = _mm256_add_ps(_mm512_castps512_ps256(a.v),
                                    _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(a.v), 1)));
    __m128 s4 = _mm_add_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps(s8, 1));
    s4 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
    s4 = _mm_add_ss(s4, _mm_movehdup_ps(s4));
    return _mm_cvtss_f32(s4);
}
inline float reduce_max(vf16 a) noexcept {
    const __m256 s8 = _mm256_max_ps(_mm512_castps512_ps256(a.v),
                                    _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(a.v), 1)));
    __m128 s4 = _mm_max_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps(s8, 1));
    s4 = _mm_max_ps(s4, _mm_movehl_ps(s4, s4));
    s4 = _mm_max_ss(s4, _mm_movehdup_ps(s4));
    return _mm_cvtss_f32(s4);
}
inline vf16 round_nearest(vf16 a) noexcept {
    return {_mm512_roundscale_ps(a.v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC)};
}
inline vf16 pow2i(vf16 n) noexcept {
    const __m512i e = _mm512_add_epi32(_mm512_cvtps_epi32(n.v), _mm512_set1_epi32(127));
    return {_mm512_castsi512_ps(_mm512_slli_epi32(e, 23))};
}
inline vf16 select_gt(vf16 a, vf16 b, vf16 x, vf16 y) noexcept {
    const __mmask16 m = _mm512_cmp_ps_mask(a.v, b.v, _CMP_GT_OQ);
    return {_mm512_mask_blend_ps(m, y.v, x.v)};
}
// x * 2^n for integral n (scalef: exact, with correct overflow to inf and underflow to 0).
inline vf16 ldexp(vf16 x, vf16 n) noexcept { return {_mm512_scalef_ps(x.v, n.v)}; }
// x = m * 2^e with m in [0.5, 1) for finite x > 0 (denormals included; getexp/getmant normalise).
inline vf16 frexp(vf16 x, vf16& e) noexcept {
    e.v = _mm512_add_ps(_mm512_getexp_ps(x.v), _mm512_set1_ps(1.f));
    return {_mm512_getmant_ps(x.v, _MM_MANT_NORM_p5_1, _MM_MANT_SIGN_src)};
}

}  // namespace vlat::simd

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
