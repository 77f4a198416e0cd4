// vlat/analysis/cka.hpp -- linear centered kernel alignment between two representations.
//
//   CKA(X, Y) = ||X~^T Y~||_F^2 / (||X~^T X~||_F ||Y~^T Y~||_F)     (Kornblith et al. 2019)
// X: (n, dx), Y: (n, dy), the same n samples (rows) in both; X~, Y~ column-centred. CKA is 1 for
// identical representations and invariant to orthogonal transforms and isotropic scaling of
// either side (not to general invertible linear maps). Accumulated in double; the d x d cross
// products cost n (dx + dy)^2 multiply-adds, independent of n^2.
#pragma once

#include <cmath>
#include <cstddef>
#include <span>
#include <vector>

#include "vlat/core/assert.hpp"

namespace vlat::analysis {

// Column-centred copy of a row-major (n, d) matrix, in double.
template <class T>
std::vector<double> centred_columns(std::span<const T> x, std::size_t n, std::size_t d) {
    VLAT_CHECK(x.size() == n * d, "centred_columns: " << x.size() << " values for a (" << n << ", " << d << ") matrix");
    std::vector<double> mean(d, 0.0), out(n * d);
    for (std::size_t i = 0; i < n; ++i)
        for (std::size_t j = 0; j < d; ++j) mean[j] += double(x[i * d + j]);
    for (double& m : mean) m /= double(n);
    for (std::size_t i = 0; i < n; ++i)
        for (std::size_t j = 0; j < d; ++j) out[i * d + j] = double(x[i * d + j]) - mean[j];
    return out;
}

namespace detail {
// ||A^T B||_F^2 for row-major A (n, da), B (n, db).
inline double cross_frobenius2(const std::vector<double>& a, std::size_t da, const std::vector<double>& b, std::size_t db,
                               std::size_t n) {
    std::vector<double> m(da * db, 0.0);  // (da, db) = A^T B
    for (std::size_t i = 0; i < n; ++i) {
        const double* ar = a.data() + i * da;
        const double* br = b.data() + i * db;
        for (std::size_t p = 0; p < da; ++p) {
            const double av = ar[p];
            double* mr = m.data() + p * db;
            for (std::size_t q = 0; q < db; ++q) mr[q] += av * br[q];
        }
    }
    double s = 0;
    for (double v : m) s += v * v;
    return s;
}
}  // namespace detail

// x: (n, dx), y: (n, dy), row-major. Returns 0 when either side has no variance.
template <class T>
double linear_cka(std::span<const T> x, std::size_t dx, std::span<const T> y, std::size_t dy) {
    VLAT_CHECK(dx > 0 && dy > 0 && x.size() % dx == 0 && y.size() % dy == 0,
               "linear_cka: " << x.size() << " values for width " << dx << ", " << y.size() << " for width " << dy);
    const std::size_t n = x.size() / dx;
    VLAT_CHECK(y.size() / dy == n, "linear_cka: X has " << n << " rows, Y has " << y.size() / dy << " (need the same samples)");
    VLAT_CHECK(n >= 2, "linear_cka: needs at least 2 samples, got " << n);
    const auto xc = centred_columns(x, n, dx), yc = centred_columns(y, n, dy);
    const double xy = detail::cross_frobenius2(xc, dx, yc, dy, n);
    const double xx = std::sqrt(detail::cross_frobenius2(xc, dx, xc, dx, n));
    const double yy = std::sqrt(detail::cross_frobenius2(yc, dy, yc, dy, n));
    return xx > 0 && yy > 0 ? xy / (xx * yy) : 0.0;
}

}  // namespace vlat::analysis
