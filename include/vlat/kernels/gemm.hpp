// vlat/kernels/gemm.hpp -- GEMM entry points: C = alpha * op(A) * op(B) + beta * C (row-major).
//
// The three shapes forward and backward need are first-class:
//   gemm_nn: C (M, N) = A (M, K)   * B (K, N)     e.g. dx = dy W
//   gemm_nt: C (M, N) = A (M, K)   * B (N, K)^T   e.g. y  = x W^T  (torch.nn.Linear layout)
//   gemm_tn: C (M, N) = A (K, M)^T * B (K, N)     e.g. dW += dy^T x  (beta = 1: accumulate)
// beta == 0 overwrites C without reading it. Any M, N, K >= 0 is valid.
#pragma once

#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/ref/gemm_ref.hpp"

namespace vlat::kernels {

inline void gemm(transpose ta, transpose tb, std::size_t M, std::size_t N, std::size_t K, float alpha, const float* A,
                 std::size_t lda, const float* B, std::size_t ldb, float beta, float* C, std::size_t ldc) {
    ref::gemm(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc);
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
inline void gemm_nt(dmatrix_view<const float> a, dmatrix_view<const float> b, dmatrix_view<float> c, float beta = 0.f,
                    float alpha = 1.f) {
    VLAT_CHECK(a.cols() == b.cols() && c.rows() == a.rows() && c.cols() == b.rows(),
               "gemm_nt: A (" << a.rows() << ", " << a.cols() << ") * B^T with B (" << b.rows() << ", " << b.cols()
                              << ") -> C (" << c.rows() << ", " << c.cols() << ")");
    gemm(transpose::no, transpose::yes, a.rows(), b.rows(), a.cols(), alpha, a.data(), a.ld(), b.data(), b.ld(), beta,
         c.data(), c.ld());
}
inline void gemm_tn(dmatrix_view<const float> a, dmatrix_view<const float> b, dmatrix_view<float> c, float beta = 0.f,
                    float alpha = 1.f) {
    VLAT_CHECK(a.rows() == b.rows() && c.rows() == a.cols() && c.cols() == b.cols(),
               "gemm_tn: A^T with A (" << a.rows() << ", " << a.cols() << ") * B (" << b.rows() << ", " << b.cols()
                                       << ") -> C (" << c.rows() << ", " << c.cols() << ")");
    gemm(transpose::yes, transpose::no, a.cols(), b.cols(), a.rows(), alpha, a.data(), a.ld(), b.data(), b.ld(), beta,
         c.data(), c.ld());
}

}  // namespace vlat::kernels
