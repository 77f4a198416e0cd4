// vlat/kernels/ref/elementwise_ref.hpp -- reference row softmax, norms, activations and reductions:
// plain loops with double accumulation. The oracles for kernels/{softmax,norm,activation,reduce,dot,codebook}.hpp.
// Shapes: x, y, dy, dx are (N, C) row-major views; gamma, beta are (C).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <numeric>
#include <vector>

#include "vlat/core/tensor.hpp"

namespace vlat::kernels::ref {

// ---- softmax ------------------------------------------------------------------------------------
// y = softmax(x) per row. y may alias x.
inline void softmax_rows(dmatrix_view<const float> x, dmatrix_view<float> y) {
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const float* xr = x.row(r);
        float* yr = y.row(r);
        double mx = -INFINITY;
        for (std::size_t c = 0; c < x.cols(); ++c) mx = xr[c] > mx ? xr[c] : mx;
        double z = 0;
        for (std::size_t c = 0; c < x.cols(); ++c) z += std::exp(double(xr[c]) - mx);
        for (std::size_t c = 0; c < x.cols(); ++c) yr[c] = static_cast<float>(std::exp(double(xr[c]) - mx) / z);
    }
}
// dx = y * (dy - sum(dy * y)) per row. Overwrites dx.
inline void softmax_rows_backward(dmatrix_view<const float> y, dmatrix_view<const float> dy, dmatrix_view<float> dx) {
    for (std::size_t r = 0; r < y.rows(); ++r) {
        double s = 0;
        for (std::size_t c = 0; c < y.cols(); ++c) s += double(dy(r, c)) * double(y(r, c));
        for (std::size_t c = 0; c < y.cols(); ++c) dx(r, c) = static_cast<float>(double(y(r, c)) * (double(dy(r, c)) - s));
    }
}
// y = x - logsumexp(x) per row.
inline void log_softmax_rows(dmatrix_view<const float> x, dmatrix_view<float> y) {
    for (std::size_t r = 0; r < x.rows(); ++r) {
        double mx = -INFINITY;
        for (std::size_t c = 0; c < x.cols(); ++c) mx = x(r, c) > mx ? x(r, c) : mx;
        double z = 0;
        for (std::size_t c = 0; c < x.cols(); ++c) z += std::exp(double(x(r, c)) - mx);
        const double lz = mx + std::log(z);
        for (std::size_t c = 0; c < x.cols(); ++c) y(r, c) = static_cast<float>(double(x(r, c)) - lz);
    }
}
// dx = dy - softmax(x) * sum(dy), with y = log_softmax(x). Overwrites dx.
inline void log_softmax_rows_backward(dmatrix_view<const float> y, dmatrix_view<const float> dy, dmatrix_view<float> dx) {
    for (std::size_t r = 0; r < y.rows(); ++r) {
        double s = 0;
        for (std::size_t c = 0; c < y.cols(); ++c) s += dy(r, c);
        for (std::size_t c = 0; c < y.cols(); ++c) dx(r, c) = static_cast<float>(double(dy(r, c)) - std::exp(double(y(r, c))) * s);
    }
}

// ---- norms --------------------------------------------------------------------------------------
// LayerNorm over each row (torch.nn.LayerNorm, biased variance): y = (x - mu) * rstd * gamma + beta.
// Writes mean (N) and rstd (N) for backward (either may be null). gamma/beta may be null (no affine).
inline void layer_norm_forward(dmatrix_view<const float> x, const float* gamma, const float* beta, float eps,
                               dmatrix_view<float> y, float* mean, float* rstd) {
    const std::size_t C = x.cols();
    for (std::size_t r = 0; r < x.rows(); ++r) {
        double mu = 0;
        for (std::size_t c = 0; c < C; ++c) mu += x(r, c);
        mu /= double(C);
        double var = 0;
        for (std::size_t c = 0; c < C; ++c) var += (x(r, c) - mu) * (x(r, c) - mu);
        var /= double(C);
        const double rs = 1.0 / std::sqrt(var + eps);
        for (std::size_t c = 0; c < C; ++c) {
            double v = (x(r, c) - mu) * rs;
            if (gamma) v *= gamma[c];
            if (beta) v += beta[c];
            y(r, c) = static_cast<float>(v);
        }
        if (mean) mean[r] = static_cast<float>(mu);
        if (rstd) rstd[r] = static_cast<float>(rs);
    }
}
// Overwrites dx; ACCUMULATES into dgamma, dbeta (either may be null).
inline void layer_norm_backward(dmatrix_view<const float> x, const float* gamma, const float* mean, const float* rstd,
                                dmatrix_view<const float> dy, dmatrix_view<float> dx, float* dgamma, float* dbeta) {
    const std::size_t C = x.cols();
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const double mu = mean[r], rs = rstd[r];
        double s1 = 0, s2 = 0;  // mean(dxhat), mean(dxhat * xhat)
        for (std::size_t c = 0; c < C; ++c) {
            const double xh = (x(r, c) - mu) * rs;
            const double dxh = double(dy(r, c)) * (gamma ? gamma[c] : 1.0);
            s1 += dxh;
            s2 += dxh * xh;
            if (dgamma) dgamma[c] += static_cast<float>(double(dy(r, c)) * xh);
            if (dbeta) dbeta[c] += dy(r, c);
        }
        s1 /= double(C);
        s2 /= double(C);
        for (std::size_t c = 0; c < C; ++c) {
            const double xh = (x(r, c) - mu) * rs;
            const double dxh = double(dy(r, c)) * (gamma ? gamma[c] : 1.0);
            dx(r, c) = static_cast<float>(rs * (dxh - s1 - xh * s2));
        }
    }
}
// RMSNorm (torch.nn.RMSNorm): y = x * rstd * gamma, rstd = 1/sqrt(mean(x^2) + eps). gamma may be null.
inline void rms_norm_forward(dmatrix_view<const float> x, const float* gamma, float eps, dmatrix_view<float> y, float* rstd) {
    const std::size_t C = x.cols();
    for (std::size_t r = 0; r < x.rows(); ++r) {
        double ms = 0;
        for (std::size_t c = 0; c < C; ++c) ms += double(x(r, c)) * x(r, c);
        const double rs = 1.0 / std::sqrt(ms / double(C) + eps);
        for (std::size_t c = 0; c < C; ++c) y(r, c) = static_cast<float>(x(r, c) * rs * (gamma ? gamma[c] : 1.0));
        if (rstd) rstd[r] = static_cast<float>(rs);
    }
}
// Overwrites dx; ACCUMULATES into dgamma (may be null).
inline void rms_norm_backward(dmatrix_view<const float> x, const float* gamma, const float* rstd,
                              dmatrix_view<const float> dy, dmatrix_view<float> dx, float* dgamma) {
    const std::size_t C = x.cols();
    for (std::size_t r = 0; r < x.rows(); ++r) {
        const double rs = rstd[r];
        double s = 0;  // mean(dy * gamma * x)
        for (std::size_t c = 0; c < C; ++c) {
            s += double(dy(r, c)) * (gamma ? gamma[c] : 1.0) * x(r, c);
            if (dgamma) dgamma[c] += static_cast<float>(double(dy(r, c)) * x(r, c) * rs);
        }
        s /= double(C);
        for (std::size_t c = 0; c < C; ++c)
            dx(r, c) = static_cast<float>(rs * (double(dy(r, c)) * (gamma ? gamma[c] : 1.0) - x(r, c) * rs * rs * s));
    }
}

// ---- activations (elementwise over n values; y/dx may alias x/dy) --------------------------------
// GELU, tanh approximation (torch approximate='tanh'): 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3))).
inline double gelu_tanh_d(double x) {
    const double k = 0.7978845608028654;
    return 0.5 * x * (1.0 + std::tanh(k * (x + 0.044715 * x * x * x)));
}
inline double gelu_tanh_grad_d(double x) {
    const double k = 0.7978845608028654;
    const double u = k * (x + 0.044715 * x * x * x);
    const double t = std::tanh(u);
    return 0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * k * (1.0 + 3.0 * 0.044715 * x * x);
}
// GELU, exact (torch default): 0.5 x (1 + erf(x / sqrt 2)).
inline double gelu_erf_d(double x) { return 0.5 * x * (1.0 + std::erf(x * 0.7071067811865476)); }
inline double gelu_erf_grad_d(double x) {
    return 0.5 * (1.0 + std::erf(x * 0.7071067811865476)) + x * 0.3989422804014327 * std::exp(-0.5 * x * x);
}
inline double silu_d(double x) { return x / (1.0 + std::exp(-x)); }
inline double silu_grad_d(double x) {
    const double s = 1.0 / (1.0 + std::exp(-x));
    return s * (1.0 + x * (1.0 - s));
}

#define VLAT_REF_ACT(name, f, g)                                                                       \
    inline void name##_forward(const float* x, float* y, std::size_t n) {                              \
        for (std::size_t i = 0; i < n; ++i) y[i] = static_cast<float>(f(double(x[i])));                \
    }                                                                                                  \
    inline void name##_backward(const float* x, const float* dy, float* dx, std::size_t n) {           \
        for (std::size_t i = 0; i < n; ++i) dx[i] = static_cast<float>(double(dy[i]) * g(double(x[i]))); \
    }
inline double relu_d(double x) { return x > 0 ? x : 0.0; }
inline double relu_grad_d(double x) { return x > 0 ? 1.0 : 0.0; }
VLAT_REF_ACT(gelu_tanh, gelu_tanh_d, gelu_tanh_grad_d)
VLAT_REF_ACT(gelu_erf, gelu_erf_d, gelu_erf_grad_d)
VLAT_REF_ACT(silu, silu_d, silu_grad_d)
VLAT_REF_ACT(relu, relu_d, relu_grad_d)
#undef VLAT_REF_ACT

// ---- reductions and row ops ---------------------------------------------------------------------
// y (N, C) += b (C) on every row.
inline void add_row_bias(dmatrix_view<float> y, const float* b) {
    for (std::size_t r = 0; r < y.rows(); ++r)
        for (std::size_t c = 0; c < y.cols(); ++c) y(r, c) += b[c];
}
// db (C) += sum over rows of dy (N, C)  (bias gradient).
inline void sum_rows_acc(dmatrix_view<const float> dy, float* db) {
    for (std::size_t c = 0; c < dy.cols(); ++c) {
        double s = 0;
        for (std::size_t r = 0; r < dy.rows(); ++r) s += dy(r, c);
        db[c] += static_cast<float>(s);
    }
}
// y += a * x over n values.
inline void axpy(float a, const float* x, float* y, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) y[i] += a * x[i];
}
inline float dot(const float* a, const float* b, std::size_t n) {
    double s = 0;
    for (std::size_t i = 0; i < n; ++i) s += double(a[i]) * double(b[i]);
    return static_cast<float>(s);
}

inline void scale(float a, const float* x, float* y, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) y[i] = a * x[i];
}
inline void add(const float* a, const float* b, float* y, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) y[i] = a[i] + b[i];
}
inline void mul(const float* a, const float* b, float* y, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) y[i] = a[i] * b[i];
}

// ---- selection ----------------------------------------------------------------------------------
// idx (N) = first index of the row max of x (N, C); val (N) the max (may be null).
inline void argmax_rows(dmatrix_view<const float> x, std::int32_t* idx, float* val = nullptr) {
    for (std::size_t r = 0; r < x.rows(); ++r) {
        std::size_t b = 0;
        for (std::size_t c = 1; c < x.cols(); ++c)
            if (x(r, c) > x(r, b)) b = c;
        idx[r] = static_cast<std::int32_t>(b);
        if (val) val[r] = x(r, b);
    }
}
inline void argmin_rows(dmatrix_view<const float> x, std::int32_t* idx, float* val = nullptr) {
    for (std::size_t r = 0; r < x.rows(); ++r) {
        std::size_t b = 0;
        for (std::size_t c = 1; c < x.cols(); ++c)
            if (x(r, c) < x(r, b)) b = c;
        idx[r] = static_cast<std::int32_t>(b);
        if (val) val[r] = x(r, b);
    }
}
// The k largest of values (n), descending, ties to the lower index: a stable sort of all indices.
inline void topk_row(const float* values, std::size_t n, std::size_t k, std::int32_t* idx_out, float* val_out) {
    std::vector<std::int32_t> order(n);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [values](std::int32_t a, std::int32_t b) { return values[a] > values[b]; });
    for (std::size_t i = 0; i < k; ++i) {
        idx_out[i] = order[i];
        if (val_out) val_out[i] = values[order[i]];
    }
}

// ---- codebook -----------------------------------------------------------------------------------
// dist (N, K) = sum_d (x(n, d) - codes(k, d))^2 in double, directly (no norm expansion).
inline void codebook_sq_dist(dmatrix_view<const float> x, dmatrix_view<const float> codes, dmatrix_view<float> dist) {
    for (std::size_t n = 0; n < x.rows(); ++n)
        for (std::size_t k = 0; k < codes.rows(); ++k) {
            double s = 0;
            for (std::size_t d = 0; d < x.cols(); ++d) {
                const double e = double(x(n, d)) - double(codes(k, d));
                s += e * e;
            }
            dist(n, k) = static_cast<float>(s);
        }
}

}  // namespace vlat::kernels::ref
