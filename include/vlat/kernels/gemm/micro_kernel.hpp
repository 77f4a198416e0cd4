// vlat/kernels/gemm/micro_kernel.hpp -- register-tiled GEMM kernels, written once over simd::vec.
//
// tile_kernel<V, MR, NV, PF>:  C (m, n) = alpha * a (MR, k) * b (k, NV*L) + beta * C     (m <= MR, n <= NV*L)
//   a(i, p) = a[i * a_rs + p * a_cs]   any strides: packed panels, row-major (KC, 1) or k-major
//                                      (1, MR), or A read in place (lda, 1) / (1, lda)
//   b(p, j) = b[p * b_rs + j]          NV*L contiguous floats per k (packed panel or a row of B)
//   The MR x NV accumulators stay in registers for the whole k loop (outer-product form:
//   one vector load of b per NV, one broadcast of a per row, MR*NV independent FMAs). PF > 0
//   prefetches the b row PF steps ahead (for b read in place from a large strided matrix).
// gemv_rows<V, R>:         c (n) = x (k) * b (k, n) + beta * c, R rows of b streamed per pass (M = 1)
// dot_tile<V, MR, NR>:     C (m, n) = alpha * a (MR, k) * b (NR, k)^T + beta * C, C(i, j) at c[i*ldc + j*csc]
//   Rows of a and of b are both contiguous along k (y = x W^T with W in (out, in) layout);
//   each output is an L-lane partial sum, and L of them are reduced at once at the end by
//   reduce_add_lanes (inner-product form).
// Both store only the m x n valid corner; beta == 0 never reads C. Rows and lanes beyond the
// valid corner are computed on clamped pointers and discarded, so every element of C sees the
// same sequence of operations whatever tile or thread it lands in.
#pragma once

#include <cmath>
#include <cstddef>

#include "vlat/kernels/simd/vec.hpp"

#if defined(__GNUC__) || defined(__clang__)
#define VLAT_GEMM_INLINE inline __attribute__((always_inline))
#else
#define VLAT_GEMM_INLINE inline
#endif

namespace vlat::kernels::gemm_detail {

template <class V, std::size_t MR, std::size_t NV, std::size_t PF = 0>
VLAT_GEMM_INLINE void tile_kernel(std::size_t k, const float* a, std::size_t a_rs, std::size_t a_cs, const float* b,
                                  std::size_t b_rs, float* c, std::size_t ldc, std::size_t m, std::size_t n,
                                  float alpha, float beta) noexcept {
    constexpr std::size_t L = V::lanes;
    V acc[MR][NV];
#pragma GCC unroll 16
    for (std::size_t i = 0; i < MR; ++i)
#pragma GCC unroll 8
        for (std::size_t v = 0; v < NV; ++v) acc[i][v] = V::zero();

#pragma GCC unroll 4
    for (std::size_t p = 0; p < k; ++p) {
        V bv[NV];
#pragma GCC unroll 8
        // Each B vector feeds MR FMAs: kept in a register when MR > 1; a one-row tile uses it once,
        // where folding the load into the FMA is the better code.
        for (std::size_t v = 0; v < NV; ++v) bv[v] = MR > 1 ? V::loadu_reg(b + v * L) : V::loadu(b + v * L);
        if constexpr (PF > 0) {  // b rows in place, one page apart: the hardware streamer stops at pages
#pragma GCC unroll 8
            for (std::size_t v = 0; v < NV; v += (64 / sizeof(float) + L - 1) / L) simd::prefetch(b + PF * b_rs + v * L);
        }
#pragma GCC unroll 16
        for (std::size_t i = 0; i < MR; ++i) {
            const V ai = V::broadcast(a[i * a_rs]);
#pragma GCC unroll 8
            for (std::size_t v = 0; v < NV; ++v) acc[i][v] = fma(ai, bv[v], acc[i][v]);
        }
        a += a_cs;
        b += b_rs;
    }

    // Constant indices only (a runtime index into acc would force it out of registers).
    const V va = V::broadcast(alpha), vb = V::broadcast(beta);
#pragma GCC unroll 16
    for (std::size_t i = 0; i < MR; ++i) {
        if (i >= m) break;
        float* cr = c + i * ldc;
#pragma GCC unroll 8
        for (std::size_t v = 0; v < NV; ++v) {
            const std::size_t j = v * L;
            if (j >= n) break;
            V r = acc[i][v] * va;
            if (n - j >= L) {
                if (beta != 0.f) r = fma(vb, V::loadu(cr + j), r);
                r.storeu(cr + j);
            } else {
                if (beta != 0.f) r = fma(vb, V::load_partial(cr + j, n - j), r);
                r.store_partial(cr + j, n - j);
            }
        }
    }
}

// One row, op(B) = B: c (n) = sum_p x[p] * b(p, :) + beta * c, b(p, j) = b[p * ldb + j], x already
// scaled by alpha. R rows of b per pass, each streamed whole (contiguous along n) into c, which
// stays in L1; element j sees beta * c (or 0), then one FMA per p in order, whatever range of
// columns the call covers.
template <class V, std::size_t R>
VLAT_GEMM_INLINE void gemv_rows(std::size_t k, std::size_t n, const float* x, const float* b, std::size_t ldb,
                                float beta, float* c) noexcept {
    constexpr std::size_t L = V::lanes;
    const std::size_t nf = n / L * L, t = n - nf;
    const V vb = V::broadcast(beta);
    std::size_t p = 0;
    const auto pass = [&](auto r_c) {
        constexpr std::size_t r = decltype(r_c)::value;
        V xv[r];
        const float* br[r];
#pragma GCC unroll 16
        for (std::size_t q = 0; q < r; ++q) {
            xv[q] = V::broadcast(x[p + q]);
            br[q] = b + (p + q) * ldb;
        }
        const bool first = p == 0;
        std::size_t j = 0;
        for (; j < nf; j += L) {
            V y = !first ? V::loadu(c + j) : beta == 0.f ? V::zero() : V::loadu(c + j) * vb;
#pragma GCC unroll 16
            for (std::size_t q = 0; q < r; ++q) y = fma(xv[q], V::loadu(br[q] + j), y);
            y.storeu(c + j);
        }
        if (t) {
            V y = !first ? V::load_partial(c + j, t) : beta == 0.f ? V::zero() : V::load_partial(c + j, t) * vb;
#pragma GCC unroll 16
            for (std::size_t q = 0; q < r; ++q) y = fma(xv[q], V::load_partial(br[q] + j, t), y);
            y.store_partial(c + j, t);
        }
        p += r;
    };
    while (p + R <= k) pass(std::integral_constant<std::size_t, R>{});
    while (p < k) pass(std::integral_constant<std::size_t, 1>{});
}

template <class V, std::size_t MR, std::size_t NR>
VLAT_GEMM_INLINE void dot_tile(std::size_t k, const float* a, std::size_t lda, const float* b, std::size_t ldb,
                               float* c, std::size_t ldc, std::size_t csc, std::size_t m, std::size_t n, float alpha,
                               float beta) noexcept {
    constexpr std::size_t L = V::lanes;
    const float* ar[MR];
    const float* br[NR];
#pragma GCC unroll 16
    for (std::size_t i = 0; i < MR; ++i) ar[i] = a + (i < m ? i : 0) * lda;
#pragma GCC unroll 16
    for (std::size_t j = 0; j < NR; ++j) br[j] = b + (j < n ? j : 0) * ldb;

    V acc[MR][NR];
#pragma GCC unroll 16
    for (std::size_t i = 0; i < MR; ++i)
#pragma GCC unroll 16
        for (std::size_t j = 0; j < NR; ++j) acc[i][j] = V::zero();

    std::size_t p = 0;
    for (; p + L <= k; p += L) {
        V bv[NR];
#pragma GCC unroll 16
        for (std::size_t j = 0; j < NR; ++j) bv[j] = V::loadu_reg(br[j] + p);
#pragma GCC unroll 16
        for (std::size_t i = 0; i < MR; ++i) {
            // Loaded once for its NR FMAs; plain loadu was folded into each of them (GCC 12),
            // 18 loads per 16 FMAs in the 8 x 2 tile, 10-20% slower (bench_gemm, M = 8, 16).
            const V av = V::loadu_reg(ar[i] + p);
#pragma GCC unroll 16
            for (std::size_t j = 0; j < NR; ++j) acc[i][j] = fma(av, bv[j], acc[i][j]);
        }
    }
    if (p < k) {
        const std::size_t t = k - p;
        V bv[NR];
#pragma GCC unroll 16
        for (std::size_t j = 0; j < NR; ++j) bv[j] = V::load_partial(br[j] + p, t);
#pragma GCC unroll 16
        for (std::size_t i = 0; i < MR; ++i) {
            const V av = V::load_partial(ar[i] + p, t);
#pragma GCC unroll 16
            for (std::size_t j = 0; j < NR; ++j) acc[i][j] = fma(av, bv[j], acc[i][j]);
        }
    }

    // Sums L accumulators at a time into one vector (lane q = sum of accumulator b0 + q).
    constexpr std::size_t T = MR * NR, TP = (T + L - 1) / L * L;
    float sums[TP];
#pragma GCC unroll 4
    for (std::size_t b0 = 0; b0 < T; b0 += L) {
        V blk[L];
#pragma GCC unroll 16
        for (std::size_t q = 0; q < L; ++q) blk[q] = b0 + q < T ? acc[(b0 + q) / NR][(b0 + q) % NR] : V::zero();
        reduce_add_lanes(blk).storeu(sums + b0);
    }
    for (std::size_t i = 0; i < m; ++i) {
        float* cr = c + i * ldc;
        for (std::size_t j = 0; j < n; ++j) {
            const float s = alpha * sums[i * NR + j];
            float& o = cr[j * csc];
            o = beta != 0.f ? std::fma(beta, o, s) : s;
        }
    }
}

}  // namespace vlat::kernels::gemm_detail
