// vlat/kernels/reduce.hpp -- row-bias add, column sums (bias gradients), elementwise scale/add/mul,
// row argmax/argmin and top-k, over simd::vec.
//   add_row_bias:  y (N, C) += b (C) on every row
//   sum_rows_acc:  db (C) += sum over rows of dy (N, C)
//   (both split over a thread pool, the default one unless given, when N * C >= 2 elementwise_min_task;
//   the results do not depend on the thread count)
//   scale / add / mul over n floats: y = a x;  y = a + b;  y = a * b  (outputs may alias inputs)
//   argmax_rows / argmin_rows: idx (N) = first index of the row max / min of x (N, C), val (N) may be null
//   topk_row: the k largest of n values, sorted descending, ties to the lower index
// NaN inputs give unspecified indices. Oracles: ref/elementwise_ref.hpp.
#pragma once

#include <cstddef>
#include <cstdint>
#include <utility>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/ref/elementwise_ref.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/softmax.hpp"  // detail:: vector loop helpers
#include "vlat/kernels/thread_pool.hpp"

namespace vlat::kernels {

// Rows are split over the pool for large y (each row is added on its own: any split, one result).
template <class Abi = simd::abi::native>
void add_row_bias(dmatrix_view<float> y, const float* b, thread_pool& pool = default_thread_pool()) {
    using V = simd::vec<float, Abi>;
    VLAT_CHECK(b != nullptr || y.rows() == 0 || y.cols() == 0, "add_row_bias: bias (" << y.cols() << ") is null");
    parallel_ranges(pool, y.rows(), elementwise_grain(y.cols()), [&](std::size_t r0, std::size_t r1) {
        for (std::size_t r = r0; r < r1; ++r) {
            float* yr = y.row(r);
            detail::for_vectors<V>(y.cols(), [&](std::size_t i, std::size_t m) {
                detail::store_n(detail::load_n<V>(yr + i, m) + detail::load_n<V>(b + i, m), yr + i, m);
            });
        }
    });
}

namespace detail {
// db[c0, c1) += column sums of dy. Column blocks of 4 vectors stay in registers while the rows
// stream past (one pass over dy); every column is summed over the rows in order, whatever the
// blocking, so a split by columns leaves each sum as it is.
template <class V>
void sum_rows_acc_cols(dmatrix_view<const float> dy, float* db, std::size_t c0, std::size_t c1) {
    constexpr std::size_t L = V::lanes, W = 4 * L;
    for (; c1 - c0 >= W; c0 += W) {
        V a0 = V::loadu(db + c0), a1 = V::loadu(db + c0 + L), a2 = V::loadu(db + c0 + 2 * L), a3 = V::loadu(db + c0 + 3 * L);
        for (std::size_t r = 0; r < dy.rows(); ++r) {
            const float* p = dy.row(r) + c0;
            a0 = a0 + V::loadu(p);
            a1 = a1 + V::loadu(p + L);
            a2 = a2 + V::loadu(p + 2 * L);
            a3 = a3 + V::loadu(p + 3 * L);
        }
        a0.storeu(db + c0), a1.storeu(db + c0 + L), a2.storeu(db + c0 + 2 * L), a3.storeu(db + c0 + 3 * L);
    }
    for_vectors<V>(c1 - c0, [&](std::size_t i, std::size_t m) {
        V a = load_n<V>(db + c0 + i, m);
        for (std::size_t r = 0; r < dy.rows(); ++r) a = a + load_n<V>(dy.row(r) + c0 + i, m);
        store_n(a, db + c0 + i, m);
    });
}
}  // namespace detail

// Columns are split over the pool for large dy, in whole cache lines of db.
template <class Abi = simd::abi::native>
void sum_rows_acc(dmatrix_view<const float> dy, float* db, thread_pool& pool = default_thread_pool()) {
    using V = simd::vec<float, Abi>;
    VLAT_CHECK(db != nullptr || dy.cols() == 0, "sum_rows_acc: db (" << dy.cols() << ") is null");
    parallel_ranges(
        pool, dy.cols(), elementwise_grain(dy.rows()),
        [&](std::size_t c0, std::size_t c1) { detail::sum_rows_acc_cols<V>(dy, db, c0, c1); }, 16);
}

template <class Abi = simd::abi::native>
void scale(float a, const float* x, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    const V av = V::broadcast(a);
    detail::for_vectors<V>(n, [&](std::size_t i, std::size_t m) { detail::store_n(av * detail::load_n<V>(x + i, m), y + i, m); });
}
template <class Abi = simd::abi::native>
void add(const float* a, const float* b, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::for_vectors<V>(n, [&](std::size_t i, std::size_t m) {
        detail::store_n(detail::load_n<V>(a + i, m) + detail::load_n<V>(b + i, m), y + i, m);
    });
}
template <class Abi = simd::abi::native>
void mul(const float* a, const float* b, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::for_vectors<V>(n, [&](std::size_t i, std::size_t m) {
        detail::store_n(detail::load_n<V>(a + i, m) * detail::load_n<V>(b + i, m), y + i, m);
    });
}

namespace detail {
// First index of the max (Sign = 1) or min (Sign = -1) of x[0, n): a vector pass finds the extreme
// value, a scalar scan finds its first occurrence (usually within the first few vectors).
template <class V, int Sign>
inline std::size_t first_extreme(const float* x, std::size_t n, float& best) noexcept {
    constexpr std::size_t L = V::lanes;
    const V s = V::broadcast(float(Sign));
    V m = V::broadcast(-HUGE_VALF);
    std::size_t i = 0;
    for (; n - i >= L; i += L) m = max(m, s * V::loadu(x + i));
    float b = reduce_max(m);
    for (; i < n; ++i) b = float(Sign) * x[i] > b ? float(Sign) * x[i] : b;
    best = float(Sign) * b;
    for (std::size_t j = 0; j < n; ++j)
        if (x[j] == best) return j;
    return 0;  // only reachable with NaN
}
}  // namespace detail

template <class Abi = simd::abi::native>
void argmax_rows(dmatrix_view<const float> x, std::int32_t* idx, float* val = nullptr) {
    VLAT_CHECK(x.cols() > 0 || x.rows() == 0, "argmax_rows: x has " << x.rows() << " rows and 0 columns");
    for (std::size_t r = 0; r < x.rows(); ++r) {
        float b;
        idx[r] = static_cast<std::int32_t>(detail::first_extreme<simd::vec<float, Abi>, 1>(x.row(r), x.cols(), b));
        if (val) val[r] = b;
    }
}
template <class Abi = simd::abi::native>
void argmin_rows(dmatrix_view<const float> x, std::int32_t* idx, float* val = nullptr) {
    VLAT_CHECK(x.cols() > 0 || x.rows() == 0, "argmin_rows: x has " << x.rows() << " rows and 0 columns");
    for (std::size_t r = 0; r < x.rows(); ++r) {
        float b;
        idx[r] = static_cast<std::int32_t>(detail::first_extreme<simd::vec<float, Abi>, -1>(x.row(r), x.cols(), b));
        if (val) val[r] = b;
    }
}

// idx_out (k), val_out (k, may be null) <- the k largest of values (n), descending, ties to the
// lower index. A size-k min-heap kept in idx_out: O(n log k), no allocation.
inline void topk_row(const float* values, std::size_t n, std::size_t k, std::int32_t* idx_out, float* val_out) {
    VLAT_CHECK(k <= n, "topk_row: k = " << k << " > n = " << n);
    // "a ranks above b": larger value, or equal value and lower index.
    const auto above = [values](std::int32_t a, std::int32_t b) {
        return values[a] > values[b] || (values[a] == values[b] && a < b);
    };
    std::int32_t* h = idx_out;  // h[0] is the lowest-ranked of the current top k
    const auto sift_down = [&](std::size_t i, std::size_t size) {
        for (;;) {
            std::size_t w = i;
            const std::size_t l = 2 * i + 1, r = l + 1;
            if (l < size && above(h[w], h[l])) w = l;
            if (r < size && above(h[w], h[r])) w = r;
            if (w == i) return;
            std::swap(h[i], h[w]);
            i = w;
        }
    };
    if (k == 0) return;
    for (std::size_t i = 0; i < k; ++i) h[i] = static_cast<std::int32_t>(i);
    for (std::size_t i = k / 2; i-- > 0;) sift_down(i, k);
    for (std::size_t i = k; i < n; ++i)
        if (above(static_cast<std::int32_t>(i), h[0])) {
            h[0] = static_cast<std::int32_t>(i);
            sift_down(0, k);
        }
    // Heap sort: pop the lowest-ranked to the back, leaving h descending.
    for (std::size_t size = k; size > 1; --size) {
        std::swap(h[0], h[size - 1]);
        sift_down(0, size - 1);
    }
    if (val_out)
        for (std::size_t i = 0; i < k; ++i) val_out[i] = values[h[i]];
}

}  // namespace vlat::kernels
