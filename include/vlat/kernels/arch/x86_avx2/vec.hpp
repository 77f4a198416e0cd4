// vlat/kernels/arch/x86_avx2/vec.hpp -- vec<float, abi::avx2>: 8 lanes of __m256 (AVX2 + FMA).
// Included only by kernels/simd/vec.hpp.
#pragma once

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <immintrin.h>

#include <cstddef>

namespace vlat::simd {

template <>
struct vec<float, abi::avx2> {
    using abi_type = abi::avx2;
    static constexpr std::size_t lanes = 8;
    __m256 v;
    static vec load(const float* p) noexcept { return {_mm256_load_ps(p)}; }
    static vec loadu(const float* p) noexcept { return {_mm256_loadu_ps(p)}; }
    static vec loadu_reg(const float* p) noexcept {
        __m256 x = _mm256_loadu_ps(p);
        __asm__("" : "+x"(x));  // opaque to the optimiser: the value stays in a register
        return {x};
    }
    static vec broadcast(float x) noexcept { return {_mm256_set1_ps(x)}; }
    static vec zero() noexcept { return {_mm256_setzero_ps()}; }
    static __m256i tail_mask(std::size_t n) noexcept {
        const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        return _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(n)), idx);
    }
    static vec load_partial(const float* p, std::size_t n) noexcept { return {_mm256_maskload_ps(p, tail_mask(n))}; }
    void store(float* p) const noexcept { _mm256_store_ps(p, v); }
    void storeu(float* p) const noexcept { _mm256_storeu_ps(p, v); }
    void store_partial(float* p, std::size_t n) const noexcept { _mm256_maskstore_ps(p, tail_mask(n), v); }
};
using vf8 = vec<float, abi::avx2>;
inline vf8 operator+(vf8 a, vf8 b) noexcept { return {_mm256_add_ps(a.v, b.v)}; }
inline vf8 operator-(vf8 a, vf8 b) noexcept { return {_mm256_sub_ps(a.v, b.v)}; }
inline vf8 operator*(vf8 a, vf8 b) noexcept { return {_mm256_mul_ps(a.v, b.v)}; }
inline vf8 operator/(vf8 a, vf8 b) noexcept { return {_mm256_div_ps(a.v, b.v)}; }
inline vf8 sqrt(vf8 a) noexcept { return {_mm256_sqrt_ps(a.v)}; }
inline vf8 fma(vf8 a, vf8 b, vf8 c) noexcept { return {_mm256_fmadd_ps(a.v, b.v, c.v)}; }
inline vf8 fnma(vf8 a, vf8 b, vf8 c) noexcept { return {_mm256_fnmadd_ps(a.v, b.v, c.v)}; }
inline vf8 max(vf8 a, vf8 b) noexcept { return {_mm256_max_ps(a.v, b.v)}; }
inline vf8 min(vf8 a, vf8 b) noexcept { return {_mm256_min_ps(a.v, b.v)}; }
inline vf8 abs(vf8 a) noexcept { return {_mm256_and_ps(a.v, _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff)))}; }
inline vf8 neg(vf8 a) noexcept { return {_mm256_xor_ps(a.v, _mm256_castsi256_ps(_mm256_set1_epi32(int(0x80000000u))))}; }
inline float reduce_add(vf8 a) noexcept {
    __m128 s4 = _mm_add_ps(_mm256_castps256_ps128(a.v), _mm256_extractf128_ps(a.v, 1));
    s4 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
    s4 = _mm_add_ss(s4, _mm_movehdup_ps(s4));
    return _mm_cvtss_f32(s4);
}
inline float reduce_max(vf8 a) noexcept {
    __m128 s4 = _mm_max_ps(_mm256_castps256_ps128(a.v), _mm256_extractf128_ps(a.v, 1));
    s4 = _mm_max_ps(s4, _mm_movehl_ps(s4, s4));
    s4 = _mm_max_ss(s4, _mm_movehdup_ps(s4));
    return _mm_cvtss_f32(s4);
}
inline vf8 round_nearest(vf8 a) noexcept { return {_mm256_round_ps(a.v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC)}; }
inline vf8 pow2i(vf8 n) noexcept {
    const __m256i e = _mm256_add_epi32(_mm256_cvtps_epi32(n.v), _mm256_set1_epi32(127));
    return {_mm256_castsi256_ps(_mm256_slli_epi32(e, 23))};
}
inline vf8 select_gt(vf8 a, vf8 b, vf8 x, vf8 y) noexcept {
    return {_mm256_blendv_ps(y.v, x.v, _mm256_cmp_ps(a.v, b.v, _CMP_GT_OQ))};
}
// x = m * 2^e with m in [0.5, 1) for finite normal x > 0 (bit fields of the IEEE encoding).
inline vf8 frexp(vf8 x, vf8& e) noexcept {
    const __m256i bits = _mm256_castps_si256(x.v);
    const __m256i be = _mm256_and_si256(_mm256_srli_epi32(bits, 23), _mm256_set1_epi32(0xff));
    e.v = _mm256_cvtepi32_ps(_mm256_sub_epi32(be, _mm256_set1_epi32(126)));
    const __m256i m = _mm256_or_si256(_mm256_and_si256(bits, _mm256_set1_epi32(int(0x807fffffu))),
                                      _mm256_set1_epi32(0x3f000000));
    return {_mm256_castsi256_ps(m)};
}

}  // namespace vlat::simd

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif

// ------------------------------------------------------------------------------------------------
// Block ops for GEMM packing and dot-product epilogues (see simd/vec.hpp for the contracts).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
namespace vlat::simd {

// In-place 8 x 8 transpose: unpack pairs, 4 x 4 within 128-bit lanes, swap 128-bit halves.
inline void transpose_lanes(vf8* r) noexcept {
    __m256 t[8], u[8];
    for (int i = 0; i < 8; i += 2) {
        t[i] = _mm256_unpacklo_ps(r[i].v, r[i + 1].v);
        t[i + 1] = _mm256_unpackhi_ps(r[i].v, r[i + 1].v);
    }
    for (int i = 0; i < 8; i += 4) {
        u[i] = _mm256_shuffle_ps(t[i], t[i + 2], 0x44);
        u[i + 1] = _mm256_shuffle_ps(t[i], t[i + 2], 0xEE);
        u[i + 2] = _mm256_shuffle_ps(t[i + 1], t[i + 3], 0x44);
        u[i + 3] = _mm256_shuffle_ps(t[i + 1], t[i + 3], 0xEE);
    }
    for (int i = 0; i < 4; ++i) {
        r[i].v = _mm256_permute2f128_ps(u[i], u[i + 4], 0x20);
        r[i + 4].v = _mm256_permute2f128_ps(u[i], u[i + 4], 0x31);
    }
}

// Lane j of the result = reduce_add(v[j]), j < 8: two levels of horizontal adds, then the
// two 128-bit halves.
inline vf8 reduce_add_lanes(const vf8* v) noexcept {
    const __m256 h0 = _mm256_hadd_ps(v[0].v, v[1].v), h1 = _mm256_hadd_ps(v[2].v, v[3].v);
    const __m256 h2 = _mm256_hadd_ps(v[4].v, v[5].v), h3 = _mm256_hadd_ps(v[6].v, v[7].v);
    const __m256 g0 = _mm256_hadd_ps(h0, h1), g1 = _mm256_hadd_ps(h2, h3);
    return {_mm256_add_ps(_mm256_permute2f128_ps(g0, g1, 0x20), _mm256_permute2f128_ps(g0, g1, 0x31))};
}

}  // namespace vlat::simd
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
