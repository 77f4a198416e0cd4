// vlat/kernels/softmax.hpp -- row softmax / log-softmax, forward and backward. Shapes (N, C).
#pragma once
#include "vlat/kernels/ref/elementwise_ref.hpp"

namespace vlat::kernels {
inline void softmax_rows(dmatrix_view<const float> x, dmatrix_view<float> y) { ref::softmax_rows(x, y); }
inline void softmax_rows_backward(dmatrix_view<const float> y, dmatrix_view<const float> dy, dmatrix_view<float> dx) {
    ref::softmax_rows_backward(y, dy, dx);
}
inline void log_softmax_rows(dmatrix_view<const float> x, dmatrix_view<float> y) { ref::log_softmax_rows(x, y); }
inline void log_softmax_rows_backward(dmatrix_view<const float> y, dmatrix_view<const float> dy, dmatrix_view<float> dx) {
    ref::log_softmax_rows_backward(y, dy, dx);
}
}  // namespace vlat::kernels
