// vlat/kernels/optim.hpp -- fused optimizer updates over flat float arrays, over simd::vec.
//
// adamw_update(p, g, m, v, n, c[, pool]): one AdamW step of n parameters p with gradients g and
// moments m, v (all four contiguous, none overlapping another), in one pass over memory:
//   p *= decay;  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2;
//   p -= step_size * m / (sqrt(v) / bc2_sqrt + eps)
// (torch.optim.AdamW's order; coefficients in adamw_coeffs). Each element is updated on its own,
// so the split over the pool (whole cache lines, at least elementwise_min_task floats a task)
// never changes a result.
// Oracle: ref/optim_ref.hpp (the same float operations in a scalar loop; the two differ only by
// fused multiply-adds, a few ulp).
#pragma once

#include <cstddef>

#include "vlat/kernels/optim_types.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/softmax.hpp"  // detail:: vector loop helpers
#include "vlat/kernels/thread_pool.hpp"

namespace vlat::kernels {

template <class Abi = simd::abi::native>
void adamw_update_serial(float* p, const float* g, float* m, float* v, std::size_t n, const adamw_coeffs& c) {
    using V = simd::vec<float, Abi>;
    const V decay = V::broadcast(c.decay), b1 = V::broadcast(c.beta1), omb1 = V::broadcast(c.one_minus_beta1);
    const V b2 = V::broadcast(c.beta2), omb2 = V::broadcast(c.one_minus_beta2);
    const V bc2 = V::broadcast(c.bc2_sqrt), eps = V::broadcast(c.eps), step = V::broadcast(c.step_size);
    detail::for_vectors<V>(n, [&](std::size_t i, std::size_t k) {
        const V gi = detail::load_n<V>(g + i, k);
        const V mi = b1 * detail::load_n<V>(m + i, k) + omb1 * gi;
        const V vi = b2 * detail::load_n<V>(v + i, k) + omb2 * gi * gi;
        const V denom = sqrt(vi) / bc2 + eps;
        const V pi = detail::load_n<V>(p + i, k) * decay;
        detail::store_n(mi, m + i, k);
        detail::store_n(vi, v + i, k);
        detail::store_n(fnma(step, mi / denom, pi), p + i, k);
    });
}

template <class Abi = simd::abi::native>
void adamw_update(float* p, const float* g, float* m, float* v, std::size_t n, const adamw_coeffs& c,
                  thread_pool& pool = default_thread_pool()) {
    parallel_ranges(
        pool, n, elementwise_min_task,
        [&](std::size_t lo, std::size_t hi) { adamw_update_serial<Abi>(p + lo, g + lo, m + lo, v + lo, hi - lo, c); }, 16);
}

}  // namespace vlat::kernels
