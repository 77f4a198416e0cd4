// vlat/analysis/smoothness.hpp -- smoothness of a trajectory: delta variance and RMS jerk.
//
// x_t, t = 0 .. n-1, rows of the first `dims` columns of a trajectory:
//   delta variance   Delta_t = x_{t+1} - x_t (t = 0 .. n-2);
//                    delta_var = (1 / dims) sum_k Var_t(Delta_{t,k}), population variance over t
//                    (0 when n < 3)
//   RMS jerk         J_t = x_{t+3} - 3 x_{t+2} + 3 x_{t+1} - x_t (t = 0 .. n-4), the third
//                    difference per step (no division by dt^3);
//                    rms_jerk = sqrt(sum_{t,k} J_{t,k}^2 / ((n - 3) dims)) (0 when n < 4)
#pragma once

#include <cmath>
#include <cstddef>
#include <span>

#include "vlat/core/assert.hpp"

namespace vlat::analysis {

struct smoothness {
    double delta_var = 0;  // mean over dims of the variance of consecutive deltas
    double rms_jerk = 0;   // RMS of the third difference
};

// x: n rows of `stride` floats; the first `dims` columns are measured (see the file comment).
inline smoothness trajectory_smoothness(std::span<const float> x, std::size_t stride, std::size_t dims) {
    VLAT_CHECK(stride > 0 && dims >= 1 && dims <= stride && x.size() % stride == 0,
               "trajectory_smoothness: " << x.size() << " values, stride " << stride << ", dims " << dims
                                         << " (need 1 <= dims <= stride and whole rows)");
    const std::size_t n = x.size() / stride;
    smoothness s;
    if (n >= 3) {
        double acc = 0;
        for (std::size_t k = 0; k < dims; ++k) {
            double mean = 0;
            for (std::size_t t = 0; t + 1 < n; ++t) mean += double(x[(t + 1) * stride + k]) - double(x[t * stride + k]);
            mean /= double(n - 1);
            double var = 0;
            for (std::size_t t = 0; t + 1 < n; ++t) {
                const double d = double(x[(t + 1) * stride + k]) - double(x[t * stride + k]) - mean;
                var += d * d;
            }
            acc += var / double(n - 1);
        }
        s.delta_var = acc / double(dims);
    }
    if (n >= 4) {
        double acc = 0;
        for (std::size_t t = 0; t + 3 < n; ++t)
            for (std::size_t k = 0; k < dims; ++k) {
                const double j = double(x[(t + 3) * stride + k]) - 3.0 * double(x[(t + 2) * stride + k]) +
                                 3.0 * double(x[(t + 1) * stride + k]) - double(x[t * stride + k]);
                acc += j * j;
            }
        s.rms_jerk = std::sqrt(acc / double((n - 3) * dims));
    }
    return s;
}

}  // namespace vlat::analysis
