// vlat/kernels/activation.hpp -- GELU (tanh, erf), SiLU, ReLU over n contiguous values.
//   <name>_forward(x, y, n): y = f(x)          <name>_backward(x, dy, dx, n): dx = dy * f'(x) (overwrites)
#pragma once
#include "vlat/kernels/ref/elementwise_ref.hpp"

namespace vlat::kernels {
#define VLAT_ACT_ENTRY(name)                                                                                     \
    inline void name##_forward(const float* x, float* y, std::size_t n) { ref::name##_forward(x, y, n); }        \
    inline void name##_backward(const float* x, const float* dy, float* dx, std::size_t n) {                     \
        ref::name##_backward(x, dy, dx, n);                                                                      \
    }
VLAT_ACT_ENTRY(gelu_tanh)
VLAT_ACT_ENTRY(gelu_erf)
VLAT_ACT_ENTRY(silu)
VLAT_ACT_ENTRY(relu)
#undef VLAT_ACT_ENTRY
}  // namespace vlat::kernels
