// vlat/core/rng.hpp -- a random number generator that is bitwise reproducible everywhere.
//
// Engine: xoshiro256** (Blackman & Vigna, 2018), state seeded by SplitMix64 (Steele et al.).
// Transforms are our own, built only from integer arithmetic, IEEE +,-,*,/ and sqrt (correctly
// rounded), and the deterministic log/exp below, so results do not depend on the compiler, the
// standard library or libm. (std::normal_distribution differs between libstdc++ and libc++.)
//   uniform()      float in [0, 1) with 24 random bits
//   uniform_d()    double in [0, 1) with 53 random bits
//   normal()       standard normal, Marsaglia polar method (pairs cached)
//   gamma(k)       Marsaglia & Tsang (2000); k < 1 through Gamma(k+1)*U^(1/k)
//   beta(a, b)     X/(X+Y), X ~ Gamma(a), Y ~ Gamma(b)
//   gumbel()       -log(-log(U)), U in (0, 1)
// Floating-point contraction into FMA is disabled in this file so that every platform rounds
// the same way.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>

// GCC: a file-scoped optimize pragma; clang: a per-function `fp contract(off)` (VLAT_RNG_NOFMA).
#if defined(__clang__)
#define VLAT_RNG_NOFMA _Pragma("clang fp contract(off)")
#elif defined(__GNUC__)
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
#define VLAT_RNG_NOFMA
#else
#define VLAT_RNG_NOFMA
#endif

namespace vlat {

// SplitMix64: one step. Used to expand a 64-bit seed into the engine state.
constexpr std::uint64_t splitmix64_next(std::uint64_t& s) noexcept {
    std::uint64_t z = (s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

namespace detail {
// Natural log for x > 0, finite: x = m * 2^e with m in [sqrt(1/2), sqrt(2)), then
// log m = 2 atanh(s), s = (m - 1)/(m + 1), |s| <= 0.1716, series to s^21 (error < 1e-17 relative).
inline double det_log(double x) noexcept { VLAT_RNG_NOFMA
    int e = 0;
    double m = std::frexp(x, &e);  // exact: m in [0.5, 1)
    if (m < 0.70710678118654752440) {
        m *= 2.0;
        e -= 1;
    }
    const double s = (m - 1.0) / (m + 1.0);
    const double s2 = s * s;
    double p = 1.0 / 21.0;
    for (int k = 19; k >= 1; k -= 2) {
        p = p * s2;
        p = p + 1.0 / k;
    }
    const double lnm = 2.0 * s * p;
    const double ln2 = 0.69314718055994530942;
    return lnm + e * ln2;
}
// exp for |x| < 700: x = k ln2 + r, |r| <= ln2/2, Taylor series to r^17 (error < 1e-16 relative).
inline double det_exp(double x) noexcept { VLAT_RNG_NOFMA
    if (x < -745.0) return 0.0;
    const double ln2 = 0.69314718055994530942;
    const double kf = std::nearbyint(x / ln2);
    // Cody-Waite: ln2 = hi + lo with hi exact in 32 bits, so kf * hi is exact for |kf| < 2^20.
    const double ln2_hi = 6.93147180369123816490e-01, ln2_lo = 1.90821492927058770002e-10;
    double r = x - kf * ln2_hi;
    r = r - kf * ln2_lo;
    double p = 1.0;
    for (int k = 17; k >= 1; --k) {
        p = p * r;
        p = p / k;
        p = p + 1.0;
    }
    return std::ldexp(p, static_cast<int>(kf));
}
}  // namespace detail

class rng {
public:
    using result_type = std::uint64_t;
    explicit rng(std::uint64_t seed = 0) noexcept { reseed(seed); }

    void reseed(std::uint64_t seed) noexcept {
        std::uint64_t sm = seed;
        for (auto& w : s_) w = splitmix64_next(sm);
        has_spare_ = false;
    }

    // xoshiro256** step.
    std::uint64_t next() noexcept {
        const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
        const std::uint64_t t = s_[1] << 17;
        s_[2] ^= s_[0];
        s_[3] ^= s_[1];
        s_[1] ^= s_[2];
        s_[0] ^= s_[3];
        s_[2] ^= t;
        s_[3] = rotl(s_[3], 45);
        return result;
    }
    std::uint64_t operator()() noexcept { return next(); }
    static constexpr std::uint64_t min() noexcept { return 0; }
    static constexpr std::uint64_t max() noexcept { return ~std::uint64_t{0}; }

    // An independent stream: a new generator seeded from this one (for per-thread/per-episode use).
    rng split() noexcept { return rng(next()); }

    float uniform() noexcept { return static_cast<float>(next() >> 40) * 0x1.0p-24f; }
    float uniform(float lo, float hi) noexcept { VLAT_RNG_NOFMA return lo + (hi - lo) * uniform(); }
    double uniform_d() noexcept { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
    // Integer in [0, n), exactly uniform (rejection of the 2^64 mod n lowest values).
    std::uint64_t below(std::uint64_t n) noexcept {
        if (n == 0) return 0;
        const std::uint64_t threshold = (0 - n) % n;  // 2^64 mod n: reject the biased low range
        for (;;) {
            const std::uint64_t r = next();
            if (r >= threshold) return r % n;
        }
    }
    bool bernoulli(double p) noexcept { return uniform_d() < p; }

    double normal_d() noexcept { VLAT_RNG_NOFMA
        if (has_spare_) {
            has_spare_ = false;
            return spare_;
        }
        double u, v, s;
        do {
            u = 2.0 * uniform_d() - 1.0;
            v = 2.0 * uniform_d() - 1.0;
            s = u * u + v * v;
        } while (s >= 1.0 || s == 0.0);
        const double f = std::sqrt(-2.0 * detail::det_log(s) / s);
        spare_ = v * f;
        has_spare_ = true;
        return u * f;
    }
    float normal() noexcept { return static_cast<float>(normal_d()); }
    float normal(float mean, float stddev) noexcept { VLAT_RNG_NOFMA return mean + stddev * normal(); }

    double gamma_d(double k) noexcept { VLAT_RNG_NOFMA
        if (k < 1.0) {
            const double g = gamma_d(k + 1.0);
            double u;
            do u = uniform_d(); while (u == 0.0);
            return g * detail::det_exp(detail::det_log(u) / k);
        }
        const double d = k - 1.0 / 3.0;
        const double c = 1.0 / std::sqrt(9.0 * d);
        for (;;) {
            double x, v;
            do {
                x = normal_d();
                v = 1.0 + c * x;
            } while (v <= 0.0);
            v = v * v * v;
            double u;
            do u = uniform_d(); while (u == 0.0);
            const double x2 = x * x;
            if (u < 1.0 - 0.0331 * x2 * x2) return d * v;
            if (detail::det_log(u) < 0.5 * x2 + d * (1.0 - v + detail::det_log(v))) return d * v;
        }
    }
    double beta_d(double a, double b) noexcept { VLAT_RNG_NOFMA
        const double x = gamma_d(a);
        const double y = gamma_d(b);
        return x / (x + y);
    }
    float beta(float a, float b) noexcept { return static_cast<float>(beta_d(a, b)); }
    double gumbel_d() noexcept { VLAT_RNG_NOFMA
        double u;
        do u = uniform_d(); while (u == 0.0);
        return -detail::det_log(-detail::det_log(u));
    }
    float gumbel() noexcept { return static_cast<float>(gumbel_d()); }

    // Fill helpers.
    void fill_normal(std::span<float> out, float mean = 0.f, float stddev = 1.f) noexcept {
        for (float& x : out) x = normal(mean, stddev);
    }
    void fill_uniform(std::span<float> out, float lo = 0.f, float hi = 1.f) noexcept {
        for (float& x : out) x = uniform(lo, hi);
    }
    // Fisher-Yates shuffle with below().
    template <class It>
    void shuffle(It first, It last) noexcept {
        const auto n = static_cast<std::uint64_t>(last - first);
        for (std::uint64_t i = n; i > 1; --i) {
            const std::uint64_t j = below(i);
            using std::swap;
            swap(first[static_cast<std::ptrdiff_t>(i - 1)], first[static_cast<std::ptrdiff_t>(j)]);
        }
    }

    const std::array<std::uint64_t, 4>& state() const noexcept { return s_; }

private:
    static constexpr std::uint64_t rotl(std::uint64_t x, int k) noexcept { return (x << k) | (x >> (64 - k)); }
    std::array<std::uint64_t, 4> s_{};
    double spare_ = 0.0;
    bool has_spare_ = false;
};

}  // namespace vlat

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC pop_options
#endif
#undef VLAT_RNG_NOFMA
