// vlat/kernels/codebook.hpp -- squared distances from rows to a codebook and nearest-code search
// (VQ tokenizers, latent-action codebooks).
//   dist (N, K) = ||x_n||^2 - 2 x_n . c_k + ||c_k||^2, via one GEMM (x codes^T) and two rank-1 adds;
//   clamped at 0, since rounding can make a tiny true distance negative.
//   nearest_code: idx (N) = argmin_k dist(n, k) (first on ties), best (N) the distance (may be null).
// Shapes: x (N, D), codes (K, D), code_sq_norms (K) = ||c_k||^2 (row_sq_norms(codes, ...) fills it;
// keeping it with the codebook saves K D flops per call). The expansion loses accuracy when
// ||x - c||^2 << ||x||^2: absolute error ~ 2^-22 (||x||^2 + ||c||^2). Oracle: ref::codebook_sq_dist
// (direct sum of (x - c)^2 in double).
#pragma once

#include <cstddef>
#include <cstdint>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/dot.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/reduce.hpp"
#include "vlat/kernels/simd/vec.hpp"

namespace vlat::kernels {

// out (N) = ||x_n||^2.
template <class Abi = simd::abi::native>
void row_sq_norms(dmatrix_view<const float> x, float* out) {
    for (std::size_t r = 0; r < x.rows(); ++r) out[r] = dot<Abi>(x.row(r), x.row(r), x.cols());
}

template <class Abi = simd::abi::native>
void codebook_sq_dist(dmatrix_view<const float> x, dmatrix_view<const float> codes, const float* code_sq_norms,
                      dmatrix_view<float> dist) {
    using V = simd::vec<float, Abi>;
    VLAT_CHECK(x.cols() == codes.cols(), "codebook_sq_dist: x (" << x.rows() << ", " << x.cols() << ") and codes ("
                                                                 << codes.rows() << ", " << codes.cols()
                                                                 << ") have different D");
    VLAT_CHECK(dist.rows() == x.rows() && dist.cols() == codes.rows(),
               "codebook_sq_dist: dist (" << dist.rows() << ", " << dist.cols() << ") must be (N, K) = (" << x.rows()
                                          << ", " << codes.rows() << ")");
    gemm_nt(x, codes, dist, 0.f, -2.f);
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const V xn = V::broadcast(dot<Abi>(x.row(r), x.row(r), x.cols()));
        float* dr = dist.row(r);
        detail::for_vectors<V>(dist.cols(), [&](std::size_t i, std::size_t m) {
            const V d = detail::load_n<V>(dr + i, m) + xn + detail::load_n<V>(code_sq_norms + i, m);
            detail::store_n(max(d, V::zero()), dr + i, m);
        });
    }
}

// dist (N, K) is caller-provided scratch (and holds every distance afterwards).
template <class Abi = simd::abi::native>
void nearest_code(dmatrix_view<const float> x, dmatrix_view<const float> codes, const float* code_sq_norms,
                  dmatrix_view<float> dist, std::int32_t* idx, float* best = nullptr) {
    VLAT_CHECK(codes.rows() > 0, "nearest_code: the codebook has no codes");
    codebook_sq_dist<Abi>(x, codes, code_sq_norms, dist);
    argmin_rows<Abi>(dist, idx, best);
}

}  // namespace vlat::kernels
