// tests/support/test_util.hpp -- shared helpers: random tensors with printed seeds, NMSE and
// max-abs comparison.
#pragma once

#include <catch2/catch.hpp>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "vlat/core/rng.hpp"

namespace vlat::test {

// A seed for a test: fixed by default (reproducible runs), printed on failure through INFO.
inline std::uint64_t test_seed(std::uint64_t salt = 0) { return 0x5eed0000ull + salt; }

inline std::vector<float> random_vector(std::size_t n, std::uint64_t seed, float lo = -1.f, float hi = 1.f) {
    vlat::rng r(seed);
    std::vector<float> v(n);
    for (float& x : v) x = r.uniform(lo, hi);
    return v;
}

inline std::vector<float> random_normal(std::size_t n, std::uint64_t seed, float stddev = 1.f) {
    vlat::rng r(seed);
    std::vector<float> v(n);
    for (float& x : v) x = r.normal(0.f, stddev);
    return v;
}

// Normalised mean squared error sum (a-b)^2 / sum b^2 (b is the reference); 0 for two zero vectors.
inline double nmse(std::span<const float> a, std::span<const float> b) {
    double num = 0, den = 0;
    for (std::size_t i = 0; i < a.size() && i < b.size(); ++i) {
        num += (double(a[i]) - b[i]) * (double(a[i]) - b[i]);
        den += double(b[i]) * b[i];
    }
    return den == 0 ? num : num / den;
}

inline double max_abs_diff(std::span<const float> a, std::span<const float> b) {
    double m = 0;
    // A compare, not std::fmax (same result: NaN differences are skipped): aarch64 g++ 12 -O2 has
    // an internal compiler error vectorising an fmax reduction whose trip count is a constant.
    for (std::size_t i = 0; i < a.size() && i < b.size(); ++i) {
        const double d = std::fabs(double(a[i]) - b[i]);
        if (d > m) m = d;
    }
    return m;
}

// Tail sizes every SIMD kernel is tested on (vector-width boundaries for 4, 8 and 16 lanes).
inline const std::vector<std::size_t>& tail_sizes() {
    static const std::vector<std::size_t> s{1, 7, 15, 16, 17, 63, 65};
    return s;
}

}  // namespace vlat::test
