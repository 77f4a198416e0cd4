// vlat/kernels/gemm/micro_kernel.hpp -- register-tiled GEMM kernels, written once over simd::vec.
//
// tile_kernel<V, MR, NV>:  C (m, n) = alpha * a (MR, k) * b (k, NV*L) + beta * C     (m <= MR, n <= NV*L)
//   a(i, p) = a[i * a_rs + p * a_cs]   any strides: packed panels (1, MR) or A read in place
//   b(p, j) = b[p * b_rs + j]          NV*L contiguous floats per k (packed panel or a row of B)
//   The MR x NV accumulators stay in registers for the whole k loop (outer-product form:
//   one vector load of b per NV, one broadcast of a per row, MR*NV independent FMAs).
// dot_tile<V, MR, NR>:     C (m, n) = alpha * a (MR, k) * b (NR, k)^T + beta * C, C(i, j) at c[i*ldc + j*csc]
//   Rows of a and of b are both contiguous along k (y = x W^T with W in (out, in) layout);
//   each output is an L-lane partial sum reduced once at the end (inner-product form).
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

template <class V, std::size_t MR, std::size_t NV>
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
        for (std::size_t v = 0; v < NV; ++v) bv[v] = V::loadu(b + v * L);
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
        for (std::size_t j = 0; j < NR; ++j) bv[j] = V::loadu(br[j] + p);
#pragma GCC unroll 16
        for (std::size_t i = 0; i < MR; ++i) {
            const V av = V::loadu(ar[i] + p);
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

#pragma GCC unroll 16
    for (std::size_t i = 0; i < MR; ++i) {
        if (i >= m) break;
        float* cr = c + i * ldc;
#pragma GCC unroll 16
        for (std::size_t j = 0; j < NR; ++j) {
            if (j >= n) break;
            const float s = alpha * reduce_add(acc[i][j]);
            float& o = cr[j * csc];
            o = beta != 0.f ? std::fma(beta, o, s) : s;
        }
    }
}

}  // namespace vlat::kernels::gemm_detail
