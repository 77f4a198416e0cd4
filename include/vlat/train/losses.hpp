// vlat/train/losses.hpp -- scalar losses with their gradients.
//
// Every loss returns the mean over its elements (or rows) and, when `grad` is non-empty,
// OVERWRITES grad with d(mean loss)/d(prediction), same shape as the prediction. Pass an empty
// view ({}) to skip the gradient. Sums run in double, so the value does not depend on the
// summation order of a SIMD build.
//   mse    = 1/n sum (p - t)^2                    d/dp = 2 (p - t) / n
//   rmse   = sqrt(mse)                            d/dp = (p - t) / (n rmse)   (0 when rmse = 0)
//   l1     = 1/n sum |p - t|                      d/dp = sign(p - t) / n      (0 at p = t, as torch)
//   huber  = 1/n sum { d^2/2 if |d| < delta; delta (|d| - delta/2) }, d = p - t  (torch.nn.HuberLoss)
//   cross_entropy(z, y): rows with y = ignore_index are skipped; with smoothing eps over V classes
//            l_i = (1 - eps) (-log p_{i,y_i}) + eps/V sum_c (-log p_{i,c}),  p_i = softmax(z_i)
//            loss = sum_i w_i l_i / sum_i w_i,  d/dz_ic = w_i (p_ic - q_ic) / sum w,
//            q_i = (1 - eps) onehot(y_i) + eps/V. Equals torch.nn.functional.cross_entropy(
//            ignore_index, label_smoothing) when w = 1, and cross_entropy(weight=cw) when
//            w_i = cw[y_i] and eps = 0. A batch with no counted row gives 0 (torch gives NaN).
//   softmax_entropy(z) = 1/N sum_i H(p_i), H = -sum p log p;  d/dz_ij = -p_ij (log p_ij + H_i) / N
//   kl(a, b) = 1/N sum_i sum_c p_ic (log p_ic - log q_ic), p = softmax(a), q = softmax(b)
//            d/da_ij = p_ij (log p_ij - log q_ij - KL_i) / N,   d/db_ij = (q_ij - p_ij) / N
//            (torch: kl_div(log_softmax(b), log_softmax(a), log_target=True, reduction="batchmean"))
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"

namespace vlat::train {

namespace detail {

template <class P, class G>
void check_same_shape(const P& a, const G& b, const char* loss, const char* what) {
    VLAT_CHECK(a.rows() == b.rows() && a.cols() == b.cols(),
               loss << ": " << what << " is " << b.rows() << "x" << b.cols() << ", prediction is " << a.rows() << "x" << a.cols());
}
inline bool has(const dmatrix_view<float>& g) noexcept { return g.data() != nullptr; }

// Elementwise loss template: f(d) gives (loss term, d term / d d); the mean is over n = rows*cols.
template <class F>
double elementwise(dmatrix_view<const float> pred, dmatrix_view<const float> target, dmatrix_view<float> grad,
                   const char* name, F&& f) {
    check_same_shape(pred, target, name, "target");
    if (has(grad)) check_same_shape(pred, grad, name, "grad");
    const std::size_t n = pred.rows() * pred.cols();
    VLAT_CHECK(n > 0, name << ": empty prediction (" << pred.rows() << "x" << pred.cols() << ")");
    const double inv_n = 1.0 / double(n);
    double sum = 0;
    for (std::size_t r = 0; r < pred.rows(); ++r)
        for (std::size_t c = 0; c < pred.cols(); ++c) {
            const double d = double(pred(r, c)) - double(target(r, c));
            const auto [l, dl] = f(d);
            sum += l;
            if (has(grad)) grad(r, c) = float(dl * inv_n);
        }
    return sum * inv_n;
}

// log-softmax of one row into out (double), returns nothing; max-shifted for stability.
inline void log_softmax_row(const float* z, std::size_t v, double* out) {
    double m = -HUGE_VAL;
    // A compare, not std::fmax (same result: NaN entries are skipped): aarch64 g++ 12 -O2 has an
    // internal compiler error vectorising an fmax reduction whose trip count is a constant.
    for (std::size_t c = 0; c < v; ++c)
        if (double(z[c]) > m) m = double(z[c]);
    double s = 0;
    for (std::size_t c = 0; c < v; ++c) s += std::exp(double(z[c]) - m);
    const double lse = m + std::log(s);
    for (std::size_t c = 0; c < v; ++c) out[c] = double(z[c]) - lse;
}

}  // namespace detail

// pred, target: (N, A); grad: (N, A) or empty
inline float mse_loss(dmatrix_view<const float> pred, dmatrix_view<const float> target, dmatrix_view<float> grad = {}) {
    return float(detail::elementwise(pred, target, grad, "mse_loss", [](double d) { return std::pair{d * d, 2 * d}; }));
}

inline float l1_loss(dmatrix_view<const float> pred, dmatrix_view<const float> target, dmatrix_view<float> grad = {}) {
    return float(detail::elementwise(pred, target, grad, "l1_loss", [](double d) {
        return std::pair{std::fabs(d), d > 0 ? 1.0 : d < 0 ? -1.0 : 0.0};
    }));
}

inline float huber_loss(dmatrix_view<const float> pred, dmatrix_view<const float> target, dmatrix_view<float> grad = {},
                        float delta = 1.f) {
    VLAT_CHECK(delta > 0, "huber_loss: delta must be > 0, got " << delta);
    const double dl = delta;
    return float(detail::elementwise(pred, target, grad, "huber_loss", [dl](double d) {
        const double a = std::fabs(d);
        if (a < dl) return std::pair{0.5 * d * d, d};
        return std::pair{dl * (a - 0.5 * dl), d > 0 ? dl : -dl};
    }));
}

inline float rmse_loss(dmatrix_view<const float> pred, dmatrix_view<const float> target, dmatrix_view<float> grad = {}) {
    const double mse = detail::elementwise(pred, target, grad, "rmse_loss", [](double d) { return std::pair{d * d, 2 * d}; });
    const double rmse = std::sqrt(mse);
    if (detail::has(grad)) {
        // d sqrt(m)/dp = (dm/dp) / (2 sqrt(m)); grad currently holds dm/dp.
        const double scale = rmse > 0 ? 0.5 / rmse : 0.0;
        for (std::size_t r = 0; r < grad.rows(); ++r)
            for (std::size_t c = 0; c < grad.cols(); ++c) grad(r, c) = float(double(grad(r, c)) * scale);
    }
    return float(rmse);
}

struct cross_entropy_options {
    int ignore_index = -100;
    float label_smoothing = 0.f;   // eps in [0, 1]
    std::span<const float> weights;  // per row (N), empty = all 1
};

// logits: (N, V); targets: N class ids in [0, V) or ignore_index; grad: (N, V) or empty
inline float cross_entropy(dmatrix_view<const float> logits, std::span<const int> targets, dmatrix_view<float> grad = {},
                           const cross_entropy_options& opt = {}) {
    const std::size_t n = logits.rows(), v = logits.cols();
    VLAT_CHECK(targets.size() == n, "cross_entropy: " << targets.size() << " targets for " << n << " rows of logits");
    VLAT_CHECK(v > 0, "cross_entropy: logits have 0 classes");
    VLAT_CHECK(opt.label_smoothing >= 0.f && opt.label_smoothing <= 1.f,
               "cross_entropy: label_smoothing " << opt.label_smoothing << " outside [0, 1]");
    VLAT_CHECK(opt.weights.empty() || opt.weights.size() == n, "cross_entropy: " << opt.weights.size() << " weights for " << n << " rows");
    if (detail::has(grad)) detail::check_same_shape(logits, grad, "cross_entropy", "grad");
    const double eps = opt.label_smoothing;
    std::vector<double> lsm(v);
    double total = 0, wsum = 0;
    for (std::size_t i = 0; i < n; ++i) {
        const int y = targets[i];
        if (y == opt.ignore_index) continue;
        VLAT_CHECK(y >= 0 && std::size_t(y) < v, "cross_entropy: target[" << i << "] = " << y << " outside [0, " << v << ")");
        const double w = opt.weights.empty() ? 1.0 : double(opt.weights[i]);
        VLAT_CHECK(w >= 0, "cross_entropy: weight[" << i << "] = " << w << " is negative");
        detail::log_softmax_row(logits.row(i), v, lsm.data());
        double smooth = 0;
        for (std::size_t c = 0; c < v; ++c) smooth -= lsm[c];
        total += w * ((1 - eps) * -lsm[std::size_t(y)] + eps / double(v) * smooth);
        wsum += w;
    }
    const double inv = wsum > 0 ? 1.0 / wsum : 0.0;
    if (detail::has(grad)) {
        for (std::size_t i = 0; i < n; ++i) {
            float* g = grad.row(i);
            const int y = targets[i];
            if (y == opt.ignore_index || inv == 0) {
                for (std::size_t c = 0; c < v; ++c) g[c] = 0.f;
                continue;
            }
            const double w = (opt.weights.empty() ? 1.0 : double(opt.weights[i])) * inv;
            detail::log_softmax_row(logits.row(i), v, lsm.data());
            for (std::size_t c = 0; c < v; ++c) {
                const double q = (std::size_t(y) == c ? 1 - eps : 0.0) + eps / double(v);
                g[c] = float(w * (std::exp(lsm[c]) - q));
            }
        }
    }
    return float(total * inv);
}

// logits: (N, V); grad: (N, V) or empty. Mean over rows of the softmax entropy (nats).
inline float softmax_entropy(dmatrix_view<const float> logits, dmatrix_view<float> grad = {}) {
    const std::size_t n = logits.rows(), v = logits.cols();
    VLAT_CHECK(n > 0 && v > 0, "softmax_entropy: empty logits (" << n << "x" << v << ")");
    if (detail::has(grad)) detail::check_same_shape(logits, grad, "softmax_entropy", "grad");
    std::vector<double> lsm(v);
    double total = 0;
    for (std::size_t i = 0; i < n; ++i) {
        detail::log_softmax_row(logits.row(i), v, lsm.data());
        double h = 0;
        for (std::size_t c = 0; c < v; ++c) h -= std::exp(lsm[c]) * lsm[c];
        total += h;
        if (detail::has(grad))
            for (std::size_t c = 0; c < v; ++c) grad(i, c) = float(-std::exp(lsm[c]) * (lsm[c] + h) / double(n));
    }
    return float(total / double(n));
}

// p_logits, q_logits: (N, V); grad_p, grad_q: (N, V) or empty. KL(softmax(p) || softmax(q)), mean over rows.
inline float kl_divergence(dmatrix_view<const float> p_logits, dmatrix_view<const float> q_logits, dmatrix_view<float> grad_p = {},
                           dmatrix_view<float> grad_q = {}) {
    const std::size_t n = p_logits.rows(), v = p_logits.cols();
    VLAT_CHECK(n > 0 && v > 0, "kl_divergence: empty logits (" << n << "x" << v << ")");
    detail::check_same_shape(p_logits, q_logits, "kl_divergence", "q_logits");
    if (detail::has(grad_p)) detail::check_same_shape(p_logits, grad_p, "kl_divergence", "grad_p");
    if (detail::has(grad_q)) detail::check_same_shape(p_logits, grad_q, "kl_divergence", "grad_q");
    std::vector<double> lp(v), lq(v);
    double total = 0;
    for (std::size_t i = 0; i < n; ++i) {
        detail::log_softmax_row(p_logits.row(i), v, lp.data());
        detail::log_softmax_row(q_logits.row(i), v, lq.data());
        double kl = 0;
        for (std::size_t c = 0; c < v; ++c) kl += std::exp(lp[c]) * (lp[c] - lq[c]);
        total += kl;
        for (std::size_t c = 0; c < v; ++c) {
            const double p = std::exp(lp[c]);
            if (detail::has(grad_p)) grad_p(i, c) = float(p * (lp[c] - lq[c] - kl) / double(n));
            if (detail::has(grad_q)) grad_q(i, c) = float((std::exp(lq[c]) - p) / double(n));
        }
    }
    return float(total / double(n));
}

}  // namespace vlat::train
