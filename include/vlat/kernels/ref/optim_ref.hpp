// vlat/kernels/ref/optim_ref.hpp -- reference optimizer updates: one plain float loop per update,
// the operations and order of torch.optim's single-tensor implementation. The oracle for
// kernels/optim.hpp.
#pragma once

#include <cmath>
#include <cstddef>

#include "vlat/kernels/optim_types.hpp"

namespace vlat::kernels::ref {

// One AdamW step over n values (see adamw_coeffs): p *= decay; m = b1 m + (1 - b1) g;
// v = b2 v + (1 - b2) g^2; p -= step_size * m / (sqrt(v) / bc2_sqrt + eps).
inline void adamw_update(float* p, const float* g, float* m, float* v, std::size_t n, const adamw_coeffs& c) {
    for (std::size_t i = 0; i < n; ++i) {
        const float gi = g[i];
        p[i] *= c.decay;
        m[i] = c.beta1 * m[i] + c.one_minus_beta1 * gi;
        v[i] = c.beta2 * v[i] + c.one_minus_beta2 * gi * gi;
        const float denom = std::sqrt(v[i]) / c.bc2_sqrt + c.eps;
        p[i] -= c.step_size * (m[i] / denom);
    }
}

}  // namespace vlat::kernels::ref
