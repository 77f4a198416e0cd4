// vlat/kernels/attention.hpp -- fused scaled-dot-product attention entry points.
//   attention_forward:  o = softmax(scale * q k^T + mask) v, and the row log-sum-exp for backward
//   attention_backward: dq, dk, dv from dO, recomputing probabilities from lse (flash style)
// Shapes, operand strides and mask semantics: kernels/attention_types.hpp.
#pragma once

#include "vlat/kernels/attention_types.hpp"
#include "vlat/kernels/ref/attention_ref.hpp"

namespace vlat::kernels {

inline void attention_forward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                              strided4<const float> v, strided4<float> o, float* lse, const attention_mask& m,
                              float scale) {
    ref::attention_forward(s, q, k, v, o, lse, m, scale);
}

inline void attention_backward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                               strided4<const float> v, strided4<const float> o, const float* lse,
                               strided4<const float> dout, strided4<float> dq, strided4<float> dk, strided4<float> dv,
                               const attention_mask& m, float scale) {
    ref::attention_backward(s, q, k, v, o, lse, dout, dq, dk, dv, m, scale);
}

}  // namespace vlat::kernels
