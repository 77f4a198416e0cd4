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
    static vec loadu_reg(const float* p) noexcept {
        __m512 x = _mm512_loadu_ps(p);
        __asm__("" : "+v"(x));  // opaque to the optimiser: the value stays in a register
        return {x};
    }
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
inline vf16 sqrt(vf16 a) noexcept { return {_mm512_sqrt_ps(a.v)}; }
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

// ------------------------------------------------------------------------------------------------
// Block ops for GEMM packing and dot-product epilogues (see simd/vec.hpp for the contracts).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
namespace vlat::simd {

// In-place 16 x 16 transpose: unpack pairs, 4 x 4 within 128-bit lanes, then two 128-bit lane
// shuffles (64 shuffles).
inline void transpose_lanes(vf16* r) noexcept {
    __m512 t[16], u[16], v[16];
    for (int i = 0; i < 16; i += 2) {
        t[i] = _mm512_unpacklo_ps(r[i].v, r[i + 1].v);
        t[i + 1] = _mm512_unpackhi_ps(r[i].v, r[i + 1].v);
    }
    for (int i = 0; i < 16; i += 4) {
        u[i] = _mm512_shuffle_ps(t[i], t[i + 2], 0x44);
        u[i + 1] = _mm512_shuffle_ps(t[i], t[i + 2], 0xEE);
        u[i + 2] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0x44);
        u[i + 3] = _mm512_shuffle_ps(t[i + 1], t[i + 3], 0xEE);
    }
    for (int h = 0; h < 16; h += 8)
        for (int i = 0; i < 4; ++i) {
            v[h + i] = _mm512_shuffle_f32x4(u[h + i], u[h + i + 4], 0x88);
            v[h + i + 4] = _mm512_shuffle_f32x4(u[h + i], u[h + i + 4], 0xDD);
        }
    for (int i = 0; i < 8; ++i) {
        r[i].v = _mm512_shuffle_f32x4(v[i], v[i + 8], 0x88);
        r[i + 8].v = _mm512_shuffle_f32x4(v[i], v[i + 8], 0xDD);
    }
}

// Lane j of the result = reduce_add(v[j]), j < 16: a halving tree, 16 -> 8 -> 4 -> 2 -> 1
// partial sums per input, in a fixed order (30 shuffles, 15 adds for 16 sums).
inline vf16 reduce_add_lanes(const vf16* v) noexcept {
    // Input i of the tree is v[order[i]]: the tree leaves sum(input 4m + c) in lane 4c + m, so
    // order[i] = 4 (i % 4) + i / 4 puts sum(v[j]) in lane j.
    __m512 w[8], x[4], y[2];
    // Level 1: w[p] = [a.l0 + a.l2, a.l1 + a.l3, b.l0 + b.l2, b.l1 + b.l3] (128-bit lanes l).
    static constexpr int order[16] = {0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15};
    for (int p = 0; p < 8; ++p) {
        const __m512 a = v[order[2 * p]].v, b = v[order[2 * p + 1]].v;
        w[p] = _mm512_add_ps(_mm512_shuffle_f32x4(a, b, 0x44), _mm512_shuffle_f32x4(a, b, 0xEE));
    }
    // Level 2: x[q] 128-bit lane c = 4 partials of input 4q + c.
    for (int q = 0; q < 4; ++q)
        x[q] = _mm512_add_ps(_mm512_shuffle_f32x4(w[2 * q], w[2 * q + 1], 0x88),
                             _mm512_shuffle_f32x4(w[2 * q], w[2 * q + 1], 0xDD));
    // Levels 3 and 4: the same halving within each 128-bit lane.
    for (int r = 0; r < 2; ++r)
        y[r] = _mm512_add_ps(_mm512_shuffle_ps(x[2 * r], x[2 * r + 1], 0x44),
                             _mm512_shuffle_ps(x[2 * r], x[2 * r + 1], 0xEE));
    return {_mm512_add_ps(_mm512_shuffle_ps(y[0], y[1], 0x88), _mm512_shuffle_ps(y[0], y[1], 0xDD))};
}

}  // namespace vlat::simd
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
