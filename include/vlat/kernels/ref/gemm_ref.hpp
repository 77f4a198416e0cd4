// vlat/kernels/ref/gemm_ref.hpp -- reference GEMM: plain loops, double accumulation. The oracle for
// kernels/gemm.hpp; never deleted.
//   C (M, N) = alpha * op(A) (M, K) * op(B) (K, N) + beta * C, row-major with leading dimensions.
//   op(A) = A (M, K; lda >= K) or A^T (A stored (K, M); lda >= M); likewise B.
//   beta == 0 overwrites C without reading it (BLAS convention: NaNs in C do not propagate).
#pragma once

#include <cstddef>

namespace vlat::kernels {

enum class transpose : bool { no = false, yes = true };

namespace ref {

inline void gemm(transpose ta, transpose tb, std::size_t M, std::size_t N, std::size_t K, float alpha, const float* A,
                 std::size_t lda, const float* B, std::size_t ldb, float beta, float* C, std::size_t ldc) {
    for (std::size_t i = 0; i < M; ++i) {
        for (std::size_t j = 0; j < N; ++j) {
            double s = 0.0;
            for (std::size_t k = 0; k < K; ++k) {
                const float a = ta == transpose::no ? A[i * lda + k] : A[k * lda + i];
                const float b = tb == transpose::no ? B[k * ldb + j] : B[j * ldb + k];
                s += static_cast<double>(a) * static_cast<double>(b);
            }
            float& c = C[i * ldc + j];
            c = static_cast<float>(alpha * s + (beta == 0.f ? 0.0 : static_cast<double>(beta) * c));
        }
    }
}

}  // namespace ref
}  // namespace vlat::kernels
