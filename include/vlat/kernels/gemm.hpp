// vlat/kernels/gemm.hpp -- GEMM entry points: C = alpha * op(A) * op(B) + beta * C (row-major).
//
// The three shapes forward and backward need are first-class (TT is supported as well):
//   gemm_nn: C (M, N) = A (M, K)   * B (K, N)     e.g. dx = dy W
//   gemm_nt: C (M, N) = A (M, K)   * B (N, K)^T   e.g. y  = x W^T  (torch.nn.Linear layout)
//   gemm_tn: C (M, N) = A (K, M)^T * B (K, N)     e.g. dW += dy^T x  (beta = 1: accumulate)
// beta == 0 overwrites C without reading it (NaNs in C do not propagate); alpha == 0 or K == 0
// reads neither A nor B. Any M, N, K >= 0 is valid. Packed, cache-blocked and register-tiled
// for the compile-time SIMD ABI (kernels/gemm/driver.hpp); ref::gemm is the oracle.
// Threads: the default pool (default_thread_pool(), 1 thread unless set_default_threads(n)) or
// an explicit thread_pool&. Results are bitwise identical for every thread count.
#pragma once

#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/gemm/driver.hpp"
#include "vlat/kernels/gemm/traits.hpp"
#include "vlat/kernels/ref/gemm_ref.hpp"
#include "vlat/kernels/thread_pool.hpp"

namespace vlat::kernels {

// GEMM with an explicit register tile / ABI (Traits = gemm_traits<Abi> or a derived struct);
// the entry points below use gemm_traits<simd::abi::native>.
template <class Traits>
inline void gemm_tiled(transpose ta, transpose tb, std::size_t M, std::size_t N, std::size_t K, float alpha,
                       const float* A, std::size_t lda, const float* B, std::size_t ldb, float beta, float* C,
                       std::size_t ldc, thread_pool& pool,
                       const gemm_blocking& blocks = {Traits::mc, Traits::nc}, const float* bias = nullptr) {
    const bool a_t = ta == transpose::yes, b_t = tb == transpose::yes;
    // Row lengths of A and B as stored: A is (M, K) or (K, M), B is (K, N) or (N, K).
    VLAT_CHECK(M == 0 || K == 0 || lda >= (a_t ? M : K),
               "gemm: lda " << lda << " < " << (a_t ? "M " : "K ") << (a_t ? M : K) << " (A stored "
                            << (a_t ? "(K, M)" : "(M, K)") << " with M " << M << ", K " << K << ")");
    VLAT_CHECK(N == 0 || K == 0 || ldb >= (b_t ? K : N),
               "gemm: ldb " << ldb << " < " << (b_t ? "K " : "N ") << (b_t ? K : N) << " (B stored "
                            << (b_t ? "(N, K)" : "(K, N)") << " with K " << K << ", N " << N << ")");
    VLAT_CHECK(M <= 1 || ldc >= N, "gemm: ldc " << ldc << " < N " << N << " (C is (" << M << ", " << N << "))");
    VLAT_CHECK(M == 0 || N == 0 || C != nullptr, "gemm: C is null for a (" << M << ", " << N << ") result");
    VLAT_CHECK(M == 0 || N == 0 || K == 0 || alpha == 0.f || (A != nullptr && B != nullptr),
               "gemm: A or B is null with M " << M << ", N " << N << ", K " << K);
    VLAT_CHECK(blocks.mc >= 1 && blocks.nc >= 1, "gemm: cache blocks mc " << blocks.mc << ", nc " << blocks.nc << " must be >= 1");
    gemm_detail::engine<Traits>::run(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, pool, blocks, bias);
}

inline void gemm(transpose ta, transpose tb, std::size_t M, std::size_t N, std::size_t K, float alpha, const float* A,
                 std::size_t lda, const float* B, std::size_t ldb, float beta, float* C, std::size_t ldc,
                 thread_pool& pool) {
    gemm_tiled<gemm_traits<simd::abi::native>>(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, pool);
}

inline void gemm(transpose ta, transpose tb, std::size_t M, std::size_t N, std::size_t K, float alpha, const float* A,
                 std::size_t lda, const float* B, std::size_t ldb, float beta, float* C, std::size_t ldc) {
    gemm(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, default_thread_pool());
}

// View forms with shape checks that name the dims. beta = 0 overwrites, 1 accumulates.
inline void gemm_nn(dmatrix_view<const float> a, dmatrix_view<const float> b, dmatrix_view<float> c, float beta = 0.f,
                    float alpha = 1.f) {
    VLAT_CHECK(a.cols() == b.rows() && c.rows() == a.rows() && c.cols() == b.cols(),
               "gemm_nn: A (" << a.rows() << ", " << a.cols() << ") * B (" << b.rows() << ", " << b.cols() << ") -> C ("
                              << c.rows() << ", " << c.cols() << ")");
    gemm(transpose::no, transpose::no, a.rows(), b.cols(), a.cols(), alpha, a.data(), a.ld(), b.data(), b.ld(), beta,
         c.data(), c.ld());
}
// bias (c.cols() floats, or null) is added to every row of C by the task that computed it, as the
// last step: C = alpha A B^T + beta C + bias, bitwise the GEMM followed by add_row_bias.
inline void gemm_nt(dmatrix_view<const float> a, dmatrix_view<const float> b, dmatrix_view<float> c, float beta = 0.f,
                    float alpha = 1.f, const float* bias = nullptr) {
    VLAT_CHECK(a.cols() == b.cols() && c.rows() == a.rows() && c.cols() == b.rows(),
               "gemm_nt: A (" << a.rows() << ", " << a.cols() << ") * B^T with B (" << b.rows() << ", " << b.cols()
                              << ") -> C (" << c.rows() << ", " << c.cols() << ")");
    using traits = gemm_traits<simd::abi::native>;
    gemm_tiled<traits>(transpose::no, transpose::yes, a.rows(), b.rows(), a.cols(), alpha, a.data(), a.ld(), b.data(),
                       b.ld(), beta, c.data(), c.ld(), default_thread_pool(), {traits::mc, traits::nc}, bias);
}
inline void gemm_tn(dmatrix_view<const float> a, dmatrix_view<const float> b, dmatrix_view<float> c, float beta = 0.f,
                    float alpha = 1.f) {
    VLAT_CHECK(a.rows() == b.rows() && c.rows() == a.cols() && c.cols() == b.cols(),
               "gemm_tn: A^T with A (" << a.rows() << ", " << a.cols() << ") * B (" << b.rows() << ", " << b.cols()
                                       << ") -> C (" << c.rows() << ", " << c.cols() << ")");
    gemm(transpose::yes, transpose::no, a.cols(), b.cols(), a.rows(), alpha, a.data(), a.ld(), b.data(), b.ld(), beta,
         c.data(), c.ld());
}

// VLAT_EXTERN_KERNELS (opt-in, defined for every TU of a program): the engine of the native ABI is
// declared here and compiled once, in the one TU that includes vlat/kernels/instantiate.hpp,
// instead of in every TU that calls a GEMM (about 6 s of -O2 each). See docs/building.md.
#if defined(VLAT_EXTERN_KERNELS)
extern template struct gemm_detail::engine<gemm_traits<simd::abi::native>>;
#endif

}  // namespace vlat::kernels
