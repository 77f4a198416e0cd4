// vlat/analysis/probe.hpp -- ridge-regression linear probes and their held-out R^2.
//
// Fit on (X, Y) train rows, X: (n, d) features, Y: (n, k) targets, with an intercept (features
// and targets centred by their train means, the intercept not penalised):
//   W = (Xc^T Xc + lambda I)^-1 Xc^T Yc,   b = mean(Y) - mean(X) W
// solved by a Cholesky factorisation of the (d, d) SPD matrix, written out on std::vector (no
// dynamic-size Eigen decompositions: they raise -Wmaybe-uninitialized under g++ 12 -march=native).
// R^2 on held-out rows, per output 1 - SS_res / SS_tot (SS_tot about the held-out mean), averaged
// uniformly over the outputs whose held-out variance is not zero (scikit-learn's
// r2_score(multioutput="uniform_average")). R^2 can be negative for a probe worse than the mean.
#pragma once

#include <cmath>
#include <cstddef>
#include <span>
#include <vector>

#include "vlat/core/assert.hpp"

namespace vlat::analysis {

struct ridge_model {
    std::size_t d = 0, k = 0;
    std::vector<double> w;  // (d, k)
    std::vector<double> b;  // (k)
    // x: (n, d) -> y: (n, k), row-major.
    std::vector<double> predict(std::span<const double> x) const {
        VLAT_CHECK(d > 0 && x.size() % d == 0, "ridge_model::predict: " << x.size() << " values for width " << d);
        const std::size_t n = x.size() / d;
        std::vector<double> y(n * k);
        for (std::size_t i = 0; i < n; ++i)
            for (std::size_t q = 0; q < k; ++q) {
                double s = b[q];
                for (std::size_t p = 0; p < d; ++p) s += x[i * d + p] * w[p * k + q];
                y[i * k + q] = s;
            }
        return y;
    }
};

// In-place Cholesky A = L L^T of a row-major (n, n) SPD matrix (lower triangle holds L), then
// solves A X = B for the (n, m) right-hand sides in b. Throws if A is not positive definite.
inline void cholesky_solve(std::vector<double>& a, std::size_t n, std::vector<double>& b, std::size_t m) {
    VLAT_CHECK(a.size() == n * n && b.size() == n * m, "cholesky_solve: (" << n << ", " << n << ") system with " << b.size()
                                                           << " right-hand values for " << m << " columns");
    for (std::size_t j = 0; j < n; ++j) {
        double s = a[j * n + j];
        for (std::size_t p = 0; p < j; ++p) s -= a[j * n + p] * a[j * n + p];
        VLAT_CHECK(s > 0, "cholesky_solve: the matrix is not positive definite (pivot " << j << " = " << s << ")");
        const double ljj = std::sqrt(s);
        a[j * n + j] = ljj;
        for (std::size_t i = j + 1; i < n; ++i) {
            double t = a[i * n + j];
            for (std::size_t p = 0; p < j; ++p) t -= a[i * n + p] * a[j * n + p];
            a[i * n + j] = t / ljj;
        }
    }
    for (std::size_t c = 0; c < m; ++c) {
        for (std::size_t i = 0; i < n; ++i) {  // L z = b
            double t = b[i * m + c];
            for (std::size_t p = 0; p < i; ++p) t -= a[i * n + p] * b[p * m + c];
            b[i * m + c] = t / a[i * n + i];
        }
        for (std::size_t i = n; i-- > 0;) {  // L^T x = z
            double t = b[i * m + c];
            for (std::size_t p = i + 1; p < n; ++p) t -= a[p * n + i] * b[p * m + c];
            b[i * m + c] = t / a[i * n + i];
        }
    }
}

// x: (n, d), y: (n, k) row-major; lambda > 0 (or = 0 with full-rank features).
inline ridge_model fit_ridge(std::span<const double> x, std::size_t d, std::span<const double> y, std::size_t k, double lambda) {
    VLAT_CHECK(d > 0 && k > 0 && x.size() % d == 0 && y.size() % k == 0 && x.size() / d == y.size() / k,
               "fit_ridge: X has " << x.size() << " values for width " << d << ", Y " << y.size() << " for width " << k);
    VLAT_CHECK(lambda >= 0, "fit_ridge: lambda " << lambda << " must be >= 0");
    const std::size_t n = x.size() / d;
    VLAT_CHECK(n >= 2, "fit_ridge: needs at least 2 samples, got " << n);
    std::vector<double> mx(d, 0.0), my(k, 0.0);
    for (std::size_t i = 0; i < n; ++i) {
        for (std::size_t p = 0; p < d; ++p) mx[p] += x[i * d + p] / double(n);
        for (std::size_t q = 0; q < k; ++q) my[q] += y[i * k + q] / double(n);
    }
    std::vector<double> g(d * d, 0.0), r(d * k, 0.0), xc(d);
    for (std::size_t i = 0; i < n; ++i) {
        for (std::size_t p = 0; p < d; ++p) xc[p] = x[i * d + p] - mx[p];
        for (std::size_t p = 0; p < d; ++p) {
            for (std::size_t s = 0; s <= p; ++s) g[p * d + s] += xc[p] * xc[s];
            for (std::size_t q = 0; q < k; ++q) r[p * k + q] += xc[p] * (y[i * k + q] - my[q]);
        }
    }
    for (std::size_t p = 0; p < d; ++p) {
        g[p * d + p] += lambda;
        for (std::size_t s = 0; s < p; ++s) g[s * d + p] = g[p * d + s];
    }
    cholesky_solve(g, d, r, k);
    ridge_model m;
    m.d = d;
    m.k = k;
    m.w = std::move(r);
    m.b = my;
    for (std::size_t q = 0; q < k; ++q)
        for (std::size_t p = 0; p < d; ++p) m.b[q] -= mx[p] * m.w[p * k + q];
    return m;
}

// Uniform average over outputs of 1 - SS_res / SS_tot; y_true, y_pred: (n, k).
inline double r2_score(std::span<const double> y_true, std::span<const double> y_pred, std::size_t k) {
    VLAT_CHECK(k > 0 && y_true.size() == y_pred.size() && y_true.size() % k == 0,
               "r2_score: " << y_true.size() << " targets, " << y_pred.size() << " predictions, width " << k);
    const std::size_t n = y_true.size() / k;
    double sum = 0;
    std::size_t used = 0;
    for (std::size_t q = 0; q < k; ++q) {
        double mean = 0;
        for (std::size_t i = 0; i < n; ++i) mean += y_true[i * k + q] / double(n);
        double res = 0, tot = 0;
        for (std::size_t i = 0; i < n; ++i) {
            res += (y_true[i * k + q] - y_pred[i * k + q]) * (y_true[i * k + q] - y_pred[i * k + q]);
            tot += (y_true[i * k + q] - mean) * (y_true[i * k + q] - mean);
        }
        if (tot <= 0) continue;
        sum += 1.0 - res / tot;
        ++used;
    }
    return used ? sum / double(used) : 0.0;
}

// Fit on the train rows, R^2 on the test rows.
inline double ridge_probe_r2(std::span<const double> x_train, std::span<const double> y_train, std::span<const double> x_test,
                             std::span<const double> y_test, std::size_t d, std::size_t k, double lambda) {
    const ridge_model m = fit_ridge(x_train, d, y_train, k, lambda);
    const std::vector<double> pred = m.predict(x_test);
    return r2_score(y_test, pred, k);
}

}  // namespace vlat::analysis
