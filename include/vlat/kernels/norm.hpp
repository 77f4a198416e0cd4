// vlat/kernels/norm.hpp -- fused LayerNorm and RMSNorm, forward and backward, over simd::vec.
//   LayerNorm (torch.nn.LayerNorm, biased variance): xh = (x - mu) rstd, rstd = 1/sqrt(var + eps),
//     y = xh gamma + beta;  dx = rstd (g - mean(g) - xh mean(g xh)) with g = dy gamma;
//     dgamma += sum_rows dy xh, dbeta += sum_rows dy.
//   RMSNorm (torch.nn.RMSNorm): rstd = 1/sqrt(mean(x^2) + eps), y = x rstd gamma;
//     dx = rstd (g - x rstd^2 mean(g x)) with g = dy gamma;  dgamma += sum_rows dy x rstd.
// Shapes: x, y, dy, dx (N, C); gamma, beta, dgamma, dbeta (C), each may be null (no affine / not
// wanted); mean, rstd (N), may be null in forward. Backward OVERWRITES dx and ACCUMULATES dgamma,
// dbeta. Mean and variance are two-pass (no E[x^2] - E[x]^2 cancellation). Oracle: ref/elementwise_ref.hpp.
#pragma once

#include <cmath>
#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/ref/elementwise_ref.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/softmax.hpp"  // detail:: vector loop helpers and shape checks

namespace vlat::kernels {

namespace detail {
template <class V>
inline V load_or(const float* p, std::size_t i, std::size_t m, float dflt) noexcept {
    return p ? load_n<V>(p + i, m) : V::broadcast(dflt);
}
}  // namespace detail

template <class Abi = simd::abi::native>
void layer_norm_forward(dmatrix_view<const float> x, const float* gamma, const float* beta, float eps,
                        dmatrix_view<float> y, float* mean, float* rstd) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("layer_norm_forward", "x", x.rows(), x.cols(), "y", y.rows(), y.cols());
    const std::size_t C = x.cols();
    VLAT_CHECK(C > 0, "layer_norm_forward: x has 0 columns");
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float* xr = x.row(r);
        float* yr = y.row(r);
        V s = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) { s = s + detail::load_n<V>(xr + i, m); });
        const float mu = reduce_add(s) / float(C);
        const V muv = V::broadcast(mu);
        V q = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V d = detail::first_lanes(detail::load_n<V>(xr + i, m) - muv, m);
            q = fma(d, d, q);
        });
        const float rs = 1.f / std::sqrt(reduce_add(q) / float(C) + eps);
        const V rsv = V::broadcast(rs);
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V xh = (detail::load_n<V>(xr + i, m) - muv) * rsv;
            detail::store_n(fma(xh, detail::load_or<V>(gamma, i, m, 1.f), detail::load_or<V>(beta, i, m, 0.f)), yr + i, m);
        });
        if (mean) mean[r] = mu;
        if (rstd) rstd[r] = rs;
    }
}

template <class Abi = simd::abi::native>
void layer_norm_backward(dmatrix_view<const float> x, const float* gamma, const float* mean, const float* rstd,
                         dmatrix_view<const float> dy, dmatrix_view<float> dx, float* dgamma, float* dbeta) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("layer_norm_backward", "x", x.rows(), x.cols(), "dy", dy.rows(), dy.cols());
    detail::check_same_shape("layer_norm_backward", "x", x.rows(), x.cols(), "dx", dx.rows(), dx.cols());
    VLAT_CHECK(mean && rstd, "layer_norm_backward: mean and rstd (N) from the forward are required");
    const std::size_t C = x.cols();
    const float invC = 1.f / float(C);
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float *xr = x.row(r), *gr = dy.row(r);
        float* dr = dx.row(r);
        const V muv = V::broadcast(mean[r]), rsv = V::broadcast(rstd[r]);
        V s1 = V::zero(), s2 = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V xh = (detail::load_n<V>(xr + i, m) - muv) * rsv;
            const V g = detail::load_n<V>(gr + i, m);
            const V gg = g * detail::load_or<V>(gamma, i, m, 1.f);  // 0 in padding lanes (g = 0)
            s1 = s1 + gg;
            s2 = fma(gg, xh, s2);
            if (dgamma) detail::store_n(fma(g, xh, detail::load_n<V>(dgamma + i, m)), dgamma + i, m);
            if (dbeta) detail::store_n(detail::load_n<V>(dbeta + i, m) + g, dbeta + i, m);
        });
        const V m1 = V::broadcast(reduce_add(s1) * invC), m2 = V::broadcast(reduce_add(s2) * invC);
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V xh = (detail::load_n<V>(xr + i, m) - muv) * rsv;
            const V gg = detail::load_n<V>(gr + i, m) * detail::load_or<V>(gamma, i, m, 1.f);
            detail::store_n(rsv * fnma(xh, m2, gg - m1), dr + i, m);
        });
    }
}

template <class Abi = simd::abi::native>
void rms_norm_forward(dmatrix_view<const float> x, const float* gamma, float eps, dmatrix_view<float> y, float* rstd) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("rms_norm_forward", "x", x.rows(), x.cols(), "y", y.rows(), y.cols());
    const std::size_t C = x.cols();
    VLAT_CHECK(C > 0, "rms_norm_forward: x has 0 columns");
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float* xr = x.row(r);
        float* yr = y.row(r);
        V q = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V v = detail::load_n<V>(xr + i, m);
            q = fma(v, v, q);
        });
        const float rs = 1.f / std::sqrt(reduce_add(q) / float(C) + eps);
        const V rsv = V::broadcast(rs);
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            detail::store_n(detail::load_n<V>(xr + i, m) * rsv * detail::load_or<V>(gamma, i, m, 1.f), yr + i, m);
        });
        if (rstd) rstd[r] = rs;
    }
}

template <class Abi = simd::abi::native>
void rms_norm_backward(dmatrix_view<const float> x, const float* gamma, const float* rstd, dmatrix_view<const float> dy,
                       dmatrix_view<float> dx, float* dgamma) {
    using V = simd::vec<float, Abi>;
    detail::check_same_shape("rms_norm_backward", "x", x.rows(), x.cols(), "dy", dy.rows(), dy.cols());
    detail::check_same_shape("rms_norm_backward", "x", x.rows(), x.cols(), "dx", dx.rows(), dx.cols());
    VLAT_CHECK(rstd, "rms_norm_backward: rstd (N) from the forward is required");
    const std::size_t C = x.cols();
    const float invC = 1.f / float(C);
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float *xr = x.row(r), *gr = dy.row(r);
        float* dr = dx.row(r);
        const V rsv = V::broadcast(rstd[r]);
        V s = V::zero();
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V xv = detail::load_n<V>(xr + i, m), g = detail::load_n<V>(gr + i, m);
            s = fma(g * detail::load_or<V>(gamma, i, m, 1.f), xv, s);
            if (dgamma) detail::store_n(fma(g * xv, rsv, detail::load_n<V>(dgamma + i, m)), dgamma + i, m);
        });
        const V k = V::broadcast(rstd[r] * rstd[r] * reduce_add(s) * invC);
        detail::for_vectors<V>(C, [&](std::size_t i, std::size_t m) {
            const V xv = detail::load_n<V>(xr + i, m);
            const V gg = detail::load_n<V>(gr + i, m) * detail::load_or<V>(gamma, i, m, 1.f);
            detail::store_n(rsv * fnma(xv, k, gg), dr + i, m);
        });
    }
}

}  // namespace vlat::kernels
