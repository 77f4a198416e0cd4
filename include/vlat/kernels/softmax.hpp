// vlat/kernels/softmax.hpp -- row softmax / log-softmax, forward and backward, over simd::vec.
//   softmax:      y = exp(x - max x) / sum exp(x - max x)           (per row)
//   backward:     dx = y * (dy - sum(dy * y))
//   log_softmax:  y = x - (max x + log sum exp(x - max x))
//   backward:     dx = dy - exp(y) * sum(dy)
// Shapes: x, y, dy, dx are (N, C) row-major views with row strides. y may alias x, dx may alias dy.
// Oracle: ref/elementwise_ref.hpp (double accumulation). The vector exp/log are accurate to 2 ulp
// (simd/vec.hpp); sums run in float with 4 vector accumulators.
#pragma once

#include <cmath>
#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/ref/elementwise_ref.hpp"
#include "vlat/kernels/simd/vec.hpp"

namespace vlat::kernels {

namespace detail {
inline void check_same_shape(const char* what, const char* an, std::size_t ar, std::size_t ac, const char* bn,
                             std::size_t br, std::size_t bc) {
    VLAT_CHECK(ar == br && ac == bc,
               what << ": " << an << " (" << ar << ", " << ac << ") and " << bn << " (" << br << ", " << bc << ") differ");
}

// Lane-wise loop helpers over n floats: full vectors, then one partial vector.
template <class V, class F>
inline void for_vectors(std::size_t n, F&& f) {
    constexpr std::size_t L = V::lanes;
    std::size_t i = 0;
    for (; n - i >= L; i += L) f(i, L);
    if (i < n) f(i, n - i);
}
template <class V>
inline V load_n(const float* p, std::size_t m) noexcept {
    return m == V::lanes ? V::loadu(p) : V::load_partial(p, m);
}
template <class V>
inline void store_n(V v, float* p, std::size_t m) noexcept {
    if (m == V::lanes)
        v.storeu(p);
    else
        v.store_partial(p, m);
}
// v with lanes >= m set to 0 (for sums over a partial vector whose padding lanes are not 0).
template <class V>
inline V first_lanes(V v, std::size_t m) noexcept {
    if (m == V::lanes) return v;
    alignas(64) float t[V::lanes];
    v.storeu(t);
    return V::load_partial(t, m);
}
template <class V>
inline float row_max(const float* x, std::size_t n) noexcept {
    constexpr std::size_t L = V::lanes;
    const V ninf = V::broadcast(-HUGE_VALF);
    V m0 = ninf, m1 = ninf;
    std::size_t i = 0;
    for (; n - i >= 2 * L; i += 2 * L) {
        m0 = max(m0, V::loadu(x + i));
        m1 = max(m1, V::loadu(x + i + L));
    }
    for (; n - i >= L; i += L) m0 = max(m0, V::loadu(x + i));
    float m = reduce_max(max(m0, m1));
    for (; i < n; ++i) m = x[i] > m ? x[i] : m;
    return m;
}
}  // namespace detail

template <class Abi = simd::abi::native>
void softmax_rows(dmatrix_view<const float> x, dmatrix_view<float> y) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("softmax_rows", "x", x.rows(), x.cols(), "y", y.rows(), y.cols());
    const std::size_t C = x.cols();
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float* xr = x.row(r);
        float* yr = y.row(r);
        const V mx = V::broadcast(detail::row_max<V>(xr, C));
        V s = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V e = simd::exp(detail::load_n<V>(xr + i, m) - mx);
            detail::store_n(e, yr + i, m);
            s = s + detail::first_lanes(e, m);  // padding lanes hold exp(0 - max)
        });
        const V inv = V::broadcast(1.f / reduce_add(s));
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            detail::store_n(detail::load_n<V>(yr + i, m) * inv, yr + i, m);
        });
    }
}

template <class Abi = simd::abi::native>
void softmax_rows_backward(dmatrix_view<const float> y, dmatrix_view<const float> dy, dmatrix_view<float> dx) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("softmax_rows_backward", "y", y.rows(), y.cols(), "dy", dy.rows(), dy.cols());
    detail::check_same_shape("softmax_rows_backward", "y", y.rows(), y.cols(), "dx", dx.rows(), dx.cols());
    const std::size_t C = y.cols();
    for (std::size_t r = 0; r < y.rows(); ++r) {
        const float *yr = y.row(r), *gr = dy.row(r);
        float* dr = dx.row(r);
        V s = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            s = fma(detail::load_n<V>(yr + i, m), detail::load_n<V>(gr + i, m), s);
        });
        const V sv = V::broadcast(reduce_add(s));
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V yv = detail::load_n<V>(yr + i, m);
            detail::store_n(yv * (detail::load_n<V>(gr + i, m) - sv), dr + i, m);
        });
    }
}

template <class Abi = simd::abi::native>
void log_softmax_rows(dmatrix_view<const float> x, dmatrix_view<float> y) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("log_softmax_rows", "x", x.rows(), x.cols(), "y", y.rows(), y.cols());
    const std::size_t C = x.cols();
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float* xr = x.row(r);
        float* yr = y.row(r);
        const float mxs = detail::row_max<V>(xr, C);
        const V mx = V::broadcast(mxs);
        V s = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            s = s + detail::first_lanes(simd::exp(detail::load_n<V>(xr + i, m) - mx), m);
        });
        const V lz = V::broadcast(mxs + std::log(reduce_add(s)));
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            detail::store_n(detail::load_n<V>(xr + i, m) - lz, yr + i, m);
        });
    }
}

template <class Abi = simd::abi::native>
void log_softmax_rows_backward(dmatrix_view<const float> y, dmatrix_view<const float> dy, dmatrix_view<float> dx) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("log_softmax_rows_backward", "y", y.rows(), y.cols(), "dy", dy.rows(), dy.cols());
    detail::check_same_shape("log_softmax_rows_backward", "y", y.rows(), y.cols(), "dx", dx.rows(), dx.cols());
    const std::size_t C = y.cols();
    for (std::size_t r = 0; r < y.rows(); ++r) {
        const float *yr = y.row(r), *gr = dy.row(r);
        float* dr = dx.row(r);
        V s = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) { s = s + detail::load_n<V>(gr + i, m); });
        const V sv = V::broadcast(reduce_add(s));
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V g = detail::load_n<V>(gr + i, m);
            detail::store_n(fnma(simd::exp(detail::load_n<V>(yr + i, m)), sv, g), dr + i, m);
        });
    }
}

}  // namespace vlat::kernels
