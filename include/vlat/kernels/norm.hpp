// vlat/kernels/norm.hpp -- fused LayerNorm and RMSNorm, forward and backward. Shapes (N, C).
#pragma once
#include "vlat/kernels/ref/elementwise_ref.hpp"

namespace vlat::kernels {
inline void layer_norm_forward(dmatrix_view<const float> x, const float* gamma, const float* beta, float eps,
                               dmatrix_view<float> y, float* mean, float* rstd) {
    ref::layer_norm_forward(x, gamma, beta, eps, y, mean, rstd);
}
inline void layer_norm_backward(dmatrix_view<const float> x, const float* gamma, const float* mean, const float* rstd,
                                dmatrix_view<const float> dy, dmatrix_view<float> dx, float* dgamma, float* dbeta) {
    ref::layer_norm_backward(x, gamma, mean, rstd, dy, dx, dgamma, dbeta);
}
inline void rms_norm_forward(dmatrix_view<const float> x, const float* gamma, float eps, dmatrix_view<float> y, float* rstd) {
    ref::rms_norm_forward(x, gamma, eps, y, rstd);
}
inline void rms_norm_backward(dmatrix_view<const float> x, const float* gamma, const float* rstd,
                              dmatrix_view<const float> dy, dmatrix_view<float> dx, float* dgamma) {
    ref::rms_norm_backward(x, gamma, rstd, dy, dx, dgamma);
}
}  // namespace vlat::kernels
