#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "vlat/core/rng.hpp"

TEST_CASE("splitmix64 matches the published sequence for seed 0", "[core][rng]") {
    // First outputs of SplitMix64 seeded with 0 (Steele, Lea & Flood 2014; the values every
    // reference implementation prints).
    std::uint64_t s = 0;
    CHECK(vlat::splitmix64_next(s) == 0xe220a8397b1dcdafull);
    CHECK(vlat::splitmix64_next(s) == 0x6e789e6aa1b965f4ull);
    CHECK(vlat::splitmix64_next(s) == 0x06c45d188009454full);
}

TEST_CASE("rng: documented first outputs for seed 42", "[core][rng]") {
    vlat::rng r(42);
    // These are the library's contract: the same on every compiler, OS and standard library.
    const std::uint64_t a = r.next(), b = r.next(), c = r.next();
    INFO(std::hex << a << " " << b << " " << c);
    CHECK(a == 0x15780b2e0c2ec716ull);
    CHECK(b == 0x6104d9866d113a7eull);
    CHECK(c == 0xae17533239e499a1ull);
}

TEST_CASE("rng: documented transform outputs for seed 42 (docs/core.md)", "[core][rng]") {
    // Each block starts from a fresh generator, as in the table in docs/core.md. Exact equality
    // is the contract: the transforms are built to round identically on every platform.
    {
        vlat::rng r(42);
        CHECK(r.uniform() == 0.0838629603f);
        CHECK(r.uniform() == 0.378980219f);
        CHECK(r.uniform() == 0.680043399f);
    }
    {
        vlat::rng r(42);
        CHECK(r.normal_d() == -0.72621913824478568);
        CHECK(r.normal_d() == -0.21119691823195985);
        CHECK(r.normal_d() == 0.22162270150359337);
        CHECK(r.normal_d() == 0.52277168775601457);
    }
    {
        vlat::rng r(42);
        CHECK(r.gamma_d(2.0) == 0.89393196367082195);
        CHECK(r.gamma_d(2.0) == 1.4086104081981474);
    }
    {
        vlat::rng r(42);
        CHECK(r.beta_d(2.0, 5.0) == 0.17462788529861617);
        CHECK(r.beta_d(2.0, 5.0) == 0.26603961020520622);
    }
    {
        vlat::rng r(42);
        CHECK(r.gumbel_d() == -0.90768222842746749);
        CHECK(r.gumbel_d() == 0.030179675086487317);
    }
    {
        vlat::rng r(42);
        const std::uint64_t want[] = {2, 2, 9, 3, 6};
        for (std::uint64_t w : want) CHECK(r.below(10) == w);
    }
    {
        vlat::rng r(42);
        int a[8] = {0, 1, 2, 3, 4, 5, 6, 7};
        r.shuffle(a, a + 8);
        const int want[8] = {7, 2, 4, 0, 3, 5, 1, 6};
        for (int i = 0; i < 8; ++i) CHECK(a[i] == want[i]);
    }
}

TEST_CASE("rng: documented transform outputs for seed 7", "[core][rng]") {
    vlat::rng r(7);
    const float u = r.uniform();
    const double n = r.normal_d();
    const double g = r.gumbel_d();
    const double b = r.beta_d(1.5, 1.0);
    CHECK(u == 0.700576425f);
    CHECK(n == -0.50013916856663487);
    CHECK(g == 3.9589465649201059);
    CHECK(b == 0.92653826173399045);
}

namespace {
template <class F>
void moments(F&& draw, std::size_t n, double& mean, double& var) {
    double s = 0, s2 = 0;
    for (std::size_t i = 0; i < n; ++i) {
        const double x = draw();
        s += x;
        s2 += x * x;
    }
    mean = s / double(n);
    var = s2 / double(n) - mean * mean;
}
}  // namespace

TEST_CASE("rng: normal, Beta, Gumbel and uniform moments on 1e6 draws", "[core][rng]") {
    constexpr std::size_t n = 1000000;
    vlat::rng r(12345);
    double m = 0, v = 0;
    // Standard errors at 1e6 draws are ~1e-3 for the mean; tolerances are ~5 standard errors.
    moments([&] { return r.normal_d(); }, n, m, v);
    CHECK(std::abs(m) < 5e-3);
    CHECK(std::abs(v - 1.0) < 1e-2);
    moments([&] { return double(r.uniform()); }, n, m, v);
    CHECK(std::abs(m - 0.5) < 2e-3);
    CHECK(std::abs(v - 1.0 / 12.0) < 1e-3);
    // Beta(1.5, 1): mean a/(a+b) = 0.6, var ab/((a+b)^2 (a+b+1)) = 1.5/(6.25*3.5) = 0.0685714.
    moments([&] { return r.beta_d(1.5, 1.0); }, n, m, v);
    CHECK(std::abs(m - 0.6) < 2e-3);
    CHECK(std::abs(v - 0.0685714) < 1e-3);
    // Beta(0.5, 2) exercises the k < 1 gamma path: mean 0.2, var 1/(6.25*3.5) = 0.0457143.
    moments([&] { return r.beta_d(0.5, 2.0); }, n, m, v);
    CHECK(std::abs(m - 0.2) < 2e-3);
    CHECK(std::abs(v - 0.0457143) < 1e-3);
    // Gumbel(0, 1): mean = Euler-Mascheroni 0.5772157, var = pi^2/6 = 1.6449341.
    moments([&] { return r.gumbel_d(); }, n, m, v);
    CHECK(std::abs(m - 0.5772157) < 1e-2);
    CHECK(std::abs(v - 1.6449341) < 2e-2);
}

TEST_CASE("rng: Gamma moments on 1e6 draws for k above and below 1", "[core][rng]") {
    // Gamma(k, 1): mean k, var k. Standard error of the mean sqrt(k/1e6) <= 1.7e-3 for k = 3;
    // the variance estimate has standard error ~ k*sqrt((2 + 6/k)/1e6) <= 6e-3 (k = 3), so the
    // tolerances are ~5 standard errors.
    constexpr std::size_t n = 1000000;
    vlat::rng r(2024);
    for (double k : {0.3, 3.0}) {
        INFO("k " << k);
        double m = 0, v = 0;
        moments([&] { return r.gamma_d(k); }, n, m, v);
        CHECK(std::abs(m - k) < 1e-2);
        CHECK(std::abs(v - k) < 3e-2);
    }
}

TEST_CASE("rng: shuffle permutes, below(0) and below(1) are 0, reseed restarts", "[core][rng]") {
    vlat::rng r(5);
    std::vector<int> a(100);
    for (int i = 0; i < 100; ++i) a[std::size_t(i)] = i;
    r.shuffle(a.begin(), a.end());
    auto sorted = a;
    std::sort(sorted.begin(), sorted.end());
    for (int i = 0; i < 100; ++i) CHECK(sorted[std::size_t(i)] == i);
    int moved = 0;
    for (int i = 0; i < 100; ++i) moved += a[std::size_t(i)] != i;
    CHECK(moved > 80);  // a uniform permutation of 100 has ~99 non-fixed points; P(<= 80) is below 1e-18
    CHECK(r.below(0) == 0);
    CHECK(r.below(1) == 0);
    (void)r.normal_d();  // leaves a cached spare that reseed must drop
    r.reseed(42);
    CHECK(r.next() == 0x15780b2e0c2ec716ull);
    r.reseed(42);
    CHECK(r.normal_d() == -0.72621913824478568);
}

TEST_CASE("rng: below() is in range and split() gives independent streams", "[core][rng]") {
    vlat::rng r(3);
    std::size_t counts[7] = {};
    for (int i = 0; i < 70000; ++i) {
        const auto k = r.below(7);
        REQUIRE(k < 7);
        ++counts[k];
    }
    for (auto c : counts) CHECK(std::abs(double(c) - 10000.0) < 500.0);
    vlat::rng a(9), b(9);
    auto a2 = a.split();
    CHECK(a2.next() != b.next());
}

TEST_CASE("rng: deterministic log and exp agree with libm", "[core][rng]") {
    for (double x : {1e-300, 1e-10, 0.1, 0.5, 0.7071, 1.0, 1.5, 2.0, 10.0, 1e10, 1e300})
        CHECK(vlat::detail::det_log(x) == Approx(std::log(x)).epsilon(1e-14).margin(1e-15));
    for (double x : {-700.0, -20.0, -1.0, -1e-8, 0.0, 0.3, 1.0, 5.0, 50.0, 700.0})
        CHECK(vlat::detail::det_exp(x) == Approx(std::exp(x)).epsilon(1e-14));
}
