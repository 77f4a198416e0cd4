// vlat/kernels/reduce.hpp -- row-bias add, column sums (bias gradients), axpy.
#pragma once
#include "vlat/kernels/ref/elementwise_ref.hpp"

namespace vlat::kernels {
// y (N, C) += b (C) per row.
inline void add_row_bias(dmatrix_view<float> y, const float* b) { ref::add_row_bias(y, b); }
// db (C) += column sums of dy (N, C).
inline void sum_rows_acc(dmatrix_view<const float> dy, float* db) { ref::sum_rows_acc(dy, db); }
}  // namespace vlat::kernels
