// Tests for kernels/gemm.hpp against the double-accumulating ref::gemm twin (and Eigen).
//
// Tolerance: the blocked float GEMM satisfies the classic forward-error bound of a float sum of
// K products, |c - c_exact| <= (K + 2) u (|alpha| sum_k |a_ik| |b_kj| + |beta| |c_ij|) with
// u = 2^-24, and ref::gemm (double accumulation) is exact to well below that; the tests check
// every element against this bound, computed from |A|, |B| and |C| by the same ref twin.
#include <catch2/catch.hpp>

// GCC 12 warns falsely inside its own AVX-512 headers as Eigen's kernels inline them (GCC bug
// 105593); the headers must be first included under the pragma for it to apply.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <Eigen/Core>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif

#include <array>
#include <atomic>
#include <cmath>
#include <cstring>
#include <span>
#include <cstdint>
#include <limits>
#include <string>
#include <thread>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/reduce.hpp"
#include "vlat/kernels/thread_pool.hpp"

namespace {

using vlat::kernels::transpose;
constexpr float sentinel = -12345.f;  // fills the C padding between N and ldc; must survive

struct problem {
    transpose ta, tb;
    std::size_t M, N, K, lda, ldb, ldc;
    float alpha, beta;
    std::vector<float> A, B, C;

    problem(transpose ta_, transpose tb_, std::size_t m, std::size_t n, std::size_t k, std::size_t pad,
            float alpha_, float beta_, std::uint64_t seed)
        : ta(ta_), tb(tb_), M(m), N(n), K(k), alpha(alpha_), beta(beta_) {
        const bool at = ta == transpose::yes, bt = tb == transpose::yes;
        lda = (at ? M : K) + pad;
        ldb = (bt ? K : N) + pad;
        ldc = N + pad;
        A = vlat::test::random_vector((at ? K : M) * lda, seed);
        B = vlat::test::random_vector((bt ? N : K) * ldb, seed + 1);
        C = vlat::test::random_vector(M * ldc, seed + 2);
        for (std::size_t i = 0; i < M; ++i)
            for (std::size_t j = N; j < ldc; ++j) C[i * ldc + j] = sentinel;
    }
};

// Runs `gemm_fn(p, C)` and checks it element by element against ref::gemm with the error bound.
template <class GemmFn>
void check_against_ref(const problem& p, GemmFn&& gemm_fn) {
    std::vector<float> got = p.C, want = p.C;
    gemm_fn(p, got);
    vlat::kernels::ref::gemm(p.ta, p.tb, p.M, p.N, p.K, p.alpha, p.A.data(), p.lda, p.B.data(), p.ldb, p.beta,
                             want.data(), p.ldc);
    // Bound: (K + 2) u (|alpha| |A||B| + |beta| |C|), from the ref twin on absolute values.
    std::vector<float> absA(p.A.size()), absB(p.B.size()), bound(p.C.size());
    for (std::size_t i = 0; i < p.A.size(); ++i) absA[i] = std::fabs(p.A[i]);
    for (std::size_t i = 0; i < p.B.size(); ++i) absB[i] = std::fabs(p.B[i]);
    for (std::size_t i = 0; i < p.C.size(); ++i) bound[i] = std::isnan(p.C[i]) ? 0.f : std::fabs(p.C[i]);
    vlat::kernels::ref::gemm(p.ta, p.tb, p.M, p.N, p.K, std::fabs(p.alpha), absA.data(), p.lda, absB.data(), p.ldb,
                             std::fabs(p.beta), bound.data(), p.ldc);
    const double u = std::ldexp(1.0, -24);
    std::size_t bad = 0;
    double worst = 0;
    for (std::size_t i = 0; i < p.M; ++i) {
        for (std::size_t j = 0; j < p.ldc; ++j) {
            const std::size_t e = i * p.ldc + j;
            if (j >= p.N) {
                bad += got[e] != sentinel;  // padding never written
                continue;
            }
            const double err = std::fabs(double(got[e]) - double(want[e]));
            const double tol = double(p.K + 2) * u * double(bound[e]) + 1e-30;
            if (!(err <= tol)) ++bad;  // also catches NaN
            worst = std::max(worst, err / tol);
        }
    }
    INFO("M " << p.M << " N " << p.N << " K " << p.K << " ta " << int(p.ta) << " tb " << int(p.tb) << " lda " << p.lda
              << " ldb " << p.ldb << " ldc " << p.ldc << " alpha " << p.alpha << " beta " << p.beta
              << " worst err/bound " << worst << " nmse " << vlat::test::nmse(got, want));
    REQUIRE(bad == 0);
}

void run_gemm(const problem& p, std::vector<float>& c) {
    vlat::kernels::gemm(p.ta, p.tb, p.M, p.N, p.K, p.alpha, p.A.data(), p.lda, p.B.data(), p.ldb, p.beta, c.data(),
                        p.ldc);
}

const transpose both[] = {transpose::no, transpose::yes};

}  // namespace

TEST_CASE("gemm: NN, NT, TN, TT match ref on tail sizes with padded leading dims", "[kernels][gemm]") {
    const auto& sizes = vlat::test::tail_sizes();
    std::uint64_t salt = 0;
    for (transpose ta : both)
        for (transpose tb : both)
            for (std::size_t M : sizes)
                for (std::size_t N : sizes)
                    for (std::size_t K : sizes) {
                        const problem p(ta, tb, M, N, K, 3, 0.75f, -0.5f, vlat::test::test_seed(salt++));
                        check_against_ref(p, run_gemm);
                    }
}

TEST_CASE("gemm: random shapes, transposes, leading dims, alpha and beta", "[kernels][gemm]") {
    const std::uint64_t seed = vlat::test::test_seed(1000);
    INFO("seed " << seed);
    vlat::rng r(seed);
    const float alphas[] = {1.f, -0.5f, 2.f, 0.3f};
    const float betas[] = {0.f, 1.f, -0.5f, 2.f};
    for (int t = 0; t < 40; ++t) {
        const std::size_t M = 1 + r.below(180), N = 1 + r.below(180), K = 1 + r.below(600);  // K > kc
        const problem p(both[r.below(2)], both[r.below(2)], M, N, K, r.below(20), alphas[r.below(4)],
                        betas[r.below(4)], seed + 10 * std::uint64_t(t));
        check_against_ref(p, run_gemm);
    }
}

TEST_CASE("gemm: small-M N tails of whole and partial vectors, every row count", "[kernels][gemm]") {
    // The small-M path runs the last columns of N on a narrower tile: in place when they are whole
    // vectors, from a zero-padded copy otherwise. N covers both for every row chunk width.
    std::uint64_t salt = 5000;
    for (transpose ta : both)
        for (std::size_t M = 1; M <= 16; ++M)
            for (std::size_t N : {16u, 32u, 64u, 80u, 100u, 112u, 256u, 272u, 300u})
                for (std::size_t K : {1u, 37u, 300u}) {
                    const float beta = salt % 2 ? 1.f : 0.f;
                    const problem p(ta, transpose::no, M, N, K, 2, 0.75f, beta, vlat::test::test_seed(salt++));
                    check_against_ref(p, run_gemm);
                }
}

TEST_CASE("gemm: small cache blocks exercise every block loop", "[kernels][gemm]") {
    using traits = vlat::kernels::gemm_traits<vlat::simd::abi::native>;
    vlat::kernels::thread_pool pool(1);
    const vlat::kernels::gemm_blocking small{2 * traits::mr + 1, 2 * traits::nr + 3};  // also not multiples
    for (transpose ta : both)
        for (transpose tb : both) {
            const problem p(ta, tb, 5 * traits::mr + 3, 7 * traits::nr + 5, 2 * traits::kc + 17, 1, 1.f, 1.f,
                            vlat::test::test_seed(2000));
            check_against_ref(p, [&](const problem& q, std::vector<float>& c) {
                vlat::kernels::gemm_tiled<traits>(q.ta, q.tb, q.M, q.N, q.K, q.alpha, q.A.data(), q.lda, q.B.data(),
                                                  q.ldb, q.beta, c.data(), q.ldc, pool, small);
            });
        }
}

namespace {
template <class Abi>
void check_abi() {
    vlat::kernels::thread_pool pool(1);
    std::uint64_t salt = 3000;
    for (transpose ta : both)
        for (transpose tb : both)
            for (std::size_t M : {1u, 7u, 17u, 65u})
                for (std::size_t N : {1u, 15u, 17u, 65u})
                    for (std::size_t K : {1u, 16u, 63u, 300u}) {
                        const problem p(ta, tb, M, N, K, 2, 1.5f, 0.5f, vlat::test::test_seed(salt++));
                        check_against_ref(p, [&](const problem& q, std::vector<float>& c) {
                            vlat::kernels::gemm_tiled<vlat::kernels::gemm_traits<Abi>>(
                                q.ta, q.tb, q.M, q.N, q.K, q.alpha, q.A.data(), q.lda, q.B.data(), q.ldb, q.beta,
                                c.data(), q.ldc, pool);
                        });
                    }
}
template <class... A>
void check_abis(vlat::simd::abi_list<A...>) {
    (check_abi<A>(), ...);
}
// Packed path (M > small_m): mr consecutive row counts give every height 1..mr of the last row panel.
template <class Abi>
void check_abi_last_panel() {
    using traits = vlat::kernels::gemm_traits<Abi>;
    vlat::kernels::thread_pool pool(1);
    std::uint64_t salt = 6000;
    for (transpose ta : both)
        for (transpose tb : both)
            for (std::size_t M = traits::small_m + 1; M <= traits::small_m + traits::mr; ++M)
                for (std::size_t N : {17u, 65u})
                    for (std::size_t K : {16u, 300u}) {
                        INFO("ABI with " << traits::lanes << " lanes, mr " << traits::mr << ", M " << M);
                        const problem p(ta, tb, M, N, K, 2, 1.5f, 0.5f, vlat::test::test_seed(salt++));
                        check_against_ref(p, [&](const problem& q, std::vector<float>& c) {
                            vlat::kernels::gemm_tiled<traits>(q.ta, q.tb, q.M, q.N, q.K, q.alpha, q.A.data(), q.lda,
                                                              q.B.data(), q.ldb, q.beta, c.data(), q.ldc, pool);
                        });
                    }
}
template <class... A>
void check_abis_last_panel(vlat::simd::abi_list<A...>) {
    (check_abi_last_panel<A>(), ...);
}
// Small-M path, op(B) = B, over a wide B: one row with N >= 768 streams whole rows of B
// (gemv_rows: K tails of the 8-row pass, N tails of partial vectors, alpha x copied when
// alpha != 1 or A is a strided column); rows of B 4 KiB or more apart use 512-row k blocks
// (K = 600: one full block and a short one).
template <class Abi>
void check_abi_wide_b() {
    using traits = vlat::kernels::gemm_traits<Abi>;
    vlat::kernels::thread_pool pool(1);
    std::uint64_t salt = 7000;
    const auto run = [&](const problem& p) {
        INFO("ABI with " << traits::lanes << " lanes");
        check_against_ref(p, [&](const problem& q, std::vector<float>& c) {
            vlat::kernels::gemm_tiled<traits>(q.ta, q.tb, q.M, q.N, q.K, q.alpha, q.A.data(), q.lda, q.B.data(), q.ldb,
                                              q.beta, c.data(), q.ldc, pool);
        });
    };
    for (transpose ta : both)
        for (std::size_t N : {767u, 768u, 1029u})
            for (std::size_t K : {1u, 7u, 8u, 9u, 23u, 600u})
                for (float alpha : {1.f, 0.75f})
                    for (float beta : {0.f, 1.f, -0.5f})
                        run(problem(ta, transpose::no, 1, N, K, 1, alpha, beta, vlat::test::test_seed(salt++)));
    for (transpose ta : both)  // N = 1: the transposed problem, one row of M >= 768 columns
        run(problem(ta, transpose::no, 1000, 1, 301, 2, 0.75f, 0.5f, vlat::test::test_seed(salt++)));
    for (std::size_t M : {2u, 7u, 8u, 9u, 16u})
        for (std::size_t K : {37u, 600u})
            run(problem(transpose::no, transpose::no, M, 1030, K, 0, 1.5f, 0.5f, vlat::test::test_seed(salt++)));
}
template <class... A>
void check_abis_wide_b(vlat::simd::abi_list<A...>) {
    (check_abi_wide_b<A>(), ...);
}
}  // namespace

TEST_CASE("gemm: every ABI this build can run matches ref", "[kernels][gemm]") {
    check_abis(vlat::simd::available_abis{});
}

TEST_CASE("gemm: small-M over a wide B, one row streamed and far rows, every ABI", "[kernels][gemm]") {
    check_abis_wide_b(vlat::simd::available_abis{});
}

TEST_CASE("gemm: packed path, every height of the last row panel, every ABI", "[kernels][gemm]") {
    check_abis_last_panel(vlat::simd::available_abis{});
}

TEST_CASE("gemm: beta = 0 never reads C, alpha = 0 and K = 0 never read A or B", "[kernels][gemm]") {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (transpose ta : both)
        for (transpose tb : both)
            for (std::size_t M : {1u, 8u, 16u, 17u, 100u})
                for (std::size_t N : {1u, 33u, 100u}) {
                    problem p(ta, tb, M, N, 70, 2, 1.f, 0.f, vlat::test::test_seed(4000 + M * N));
                    for (std::size_t i = 0; i < M; ++i)
                        for (std::size_t j = 0; j < N; ++j) p.C[i * p.ldc + j] = nan;
                    check_against_ref(p, run_gemm);  // the bound check rejects any NaN

                    std::vector<float> c = p.C, nanA(p.A.size(), nan), nanB(p.B.size(), nan);
                    // K = 0: C = beta * C, here 0 (NaN in C must not survive).
                    vlat::kernels::gemm(ta, tb, M, N, 0, 1.f, nanA.data(), p.lda, nanB.data(), p.ldb, 0.f, c.data(),
                                        p.ldc);
                    for (std::size_t i = 0; i < M; ++i)
                        for (std::size_t j = 0; j < N; ++j) REQUIRE(c[i * p.ldc + j] == 0.f);
                    // alpha = 0: C = beta * C without touching the NaN-filled A and B.
                    std::vector<float> c2 = vlat::test::random_vector(M * p.ldc, 7), c2_0 = c2;
                    vlat::kernels::gemm(ta, tb, M, N, 50, 0.f, nanA.data(), p.lda, nanB.data(), p.ldb, -2.f,
                                        c2.data(), p.ldc);
                    for (std::size_t i = 0; i < M; ++i)
                        for (std::size_t j = 0; j < p.ldc; ++j) {
                            const std::size_t e = i * p.ldc + j;
                            REQUIRE(c2[e] == (j < N ? -2.f * c2_0[e] : c2_0[e]));  // padding untouched
                        }
                }
    // One row over a wide B (rows of B streamed whole), directly and as the N = 1 transpose.
    for (transpose ta : both) {
        problem p(ta, transpose::no, 1, 800, 70, 2, 1.f, 0.f, vlat::test::test_seed(4100));
        problem q(ta, transpose::no, 800, 1, 70, 0, 0.5f, 0.f, vlat::test::test_seed(4101));
        for (problem* r : {&p, &q})
            for (std::size_t i = 0; i < r->M; ++i)
                for (std::size_t j = 0; j < r->N; ++j) r->C[i * r->ldc + j] = nan;
        check_against_ref(p, run_gemm);
        check_against_ref(q, run_gemm);
    }
    // M = 0 or N = 0: nothing is written.
    std::vector<float> c(10, 3.f), a(10, 1.f);
    vlat::kernels::gemm(transpose::no, transpose::no, 0, 5, 2, 1.f, a.data(), 2, a.data(), 5, 0.f, c.data(), 5);
    vlat::kernels::gemm(transpose::no, transpose::no, 2, 0, 2, 1.f, a.data(), 2, a.data(), 1, 0.f, c.data(), 1);
    for (float x : c) REQUIRE(x == 3.f);
}

TEST_CASE("gemm: 1 and 2 threads give bitwise identical results on every path", "[kernels][gemm][threads]") {
    vlat::kernels::thread_pool one(1), two(2);
    struct shape {
        transpose ta, tb;
        std::size_t M, N, K;
        const char* path;
    };
    const shape shapes[] = {
        {transpose::no, transpose::no, 200, 300, 300, "packed NN, split N"},
        {transpose::no, transpose::yes, 600, 40, 300, "packed NT, split M"},
        {transpose::yes, transpose::no, 150, 260, 270, "packed TN"},
        {transpose::yes, transpose::yes, 90, 200, 100, "packed TT"},
        {transpose::no, transpose::no, 8, 1000, 256, "small-M NN"},
        {transpose::no, transpose::no, 16, 1100, 600, "small-M NN, B rows 4 KiB apart"},
        {transpose::yes, transpose::no, 13, 700, 300, "small-M TN"},
        {transpose::no, transpose::yes, 16, 1000, 100, "dot NT"},
        {transpose::no, transpose::yes, 8, 256, 256, "dot NT, a 256-wide layer at batch 1"},
        {transpose::no, transpose::yes, 3, 250, 90, "dot NT, just above the threading threshold"},
        {transpose::no, transpose::yes, 1, 4000, 600, "GEMV NT"},
        {transpose::no, transpose::no, 1, 4000, 600, "GEMV NN"},
        {transpose::no, transpose::no, 4000, 1, 600, "N = 1, A not transposed"},
        {transpose::yes, transpose::no, 4000, 1, 600, "N = 1, A transposed"},
    };
    for (const shape& s : shapes) {
        INFO(s.path);
        const problem p(s.ta, s.tb, s.M, s.N, s.K, 1, 0.9f, 0.5f, vlat::test::test_seed(5000 + s.M));
        std::vector<float> c1 = p.C, c2 = p.C;
        vlat::kernels::gemm(p.ta, p.tb, p.M, p.N, p.K, p.alpha, p.A.data(), p.lda, p.B.data(), p.ldb, p.beta,
                            c1.data(), p.ldc, one);
        vlat::kernels::gemm(p.ta, p.tb, p.M, p.N, p.K, p.alpha, p.A.data(), p.lda, p.B.data(), p.ldb, p.beta,
                            c2.data(), p.ldc, two);
        REQUIRE(std::memcmp(c1.data(), c2.data(), c1.size() * sizeof(float)) == 0);
        check_against_ref(p, [&](const problem& q, std::vector<float>& c) {
            vlat::kernels::gemm(q.ta, q.tb, q.M, q.N, q.K, q.alpha, q.A.data(), q.lda, q.B.data(), q.ldb, q.beta,
                                c.data(), q.ldc, two);
        });
    }
}

TEST_CASE("gemm: the bias epilogue is bitwise the GEMM then add_row_bias, on every path and thread count",
          "[kernels][gemm][threads]") {
    vlat::kernels::thread_pool one(1), two(2);
    using traits = vlat::kernels::gemm_traits<vlat::simd::abi::native>;
    struct shape {
        transpose ta, tb;
        std::size_t M, N, K;
        float alpha, beta;
        const char* path;
    };
    const shape shapes[] = {
        {transpose::no, transpose::yes, 600, 40, 300, 1.f, 0.f, "packed NT, split M"},
        {transpose::no, transpose::yes, 80, 768, 256, 1.f, 0.f, "packed NT, split N (batch-1 backbone)"},
        {transpose::yes, transpose::no, 150, 260, 270, 0.9f, 0.5f, "packed TN"},
        {transpose::no, transpose::no, 8, 1000, 256, 1.f, 1.f, "small-M NN"},
        {transpose::no, transpose::yes, 8, 256, 256, 1.f, 0.f, "dot NT"},
        {transpose::no, transpose::yes, 1, 4000, 600, 1.f, 0.f, "GEMV NT"},
        {transpose::no, transpose::no, 1, 4000, 600, 0.5f, 0.f, "GEMV NN"},
        {transpose::no, transpose::no, 4000, 1, 600, 1.f, 0.f, "N = 1, A not transposed"},
        {transpose::yes, transpose::no, 4000, 1, 600, 1.f, 0.5f, "N = 1, A transposed"},
        {transpose::no, transpose::yes, 30, 20, 0, 1.f, 0.5f, "K = 0"},
        {transpose::no, transpose::yes, 2, 3, 4, 1.f, 0.f, "below the threading threshold"},
    };
    for (const shape& s : shapes) {
        INFO(s.path);
        const problem p(s.ta, s.tb, s.M, s.N, s.K, 1, s.alpha, s.beta, vlat::test::test_seed(7000 + s.M));
        std::vector<float> bias(s.N);
        vlat::rng r(s.N);
        r.fill_normal(bias);
        std::vector<float> want = p.C;
        vlat::kernels::gemm(p.ta, p.tb, p.M, p.N, p.K, p.alpha, p.A.data(), p.lda, p.B.data(), p.ldb, p.beta,
                            want.data(), p.ldc, one);
        vlat::kernels::add_row_bias(vlat::dmatrix_view<float>(want.data(), p.M, p.N, p.ldc), bias.data(), one);
        for (vlat::kernels::thread_pool* pool : {&one, &two}) {
            INFO("threads " << pool->size());
            std::vector<float> got = p.C;
            vlat::kernels::gemm_tiled<traits>(p.ta, p.tb, p.M, p.N, p.K, p.alpha, p.A.data(), p.lda, p.B.data(), p.ldb,
                                              p.beta, got.data(), p.ldc, *pool, {traits::mc, traits::nc}, bias.data());
            CHECK(std::memcmp(got.data(), want.data(), got.size() * sizeof(float)) == 0);
        }
    }
    // The view form adds it too.
    const problem p(transpose::no, transpose::yes, 80, 1024, 256, 1, 1.f, 0.f, 9);
    std::vector<float> bias(1024, 0.25f), want = p.C, got = p.C;
    const vlat::dmatrix_view<const float> a(p.A.data(), 80, 256, p.lda), b(p.B.data(), 1024, 256, p.ldb);
    vlat::kernels::gemm_nt(a, b, {want.data(), 80, 1024, p.ldc});
    vlat::kernels::add_row_bias(vlat::dmatrix_view<float>(want.data(), 80, 1024, p.ldc), bias.data());
    vlat::kernels::gemm_nt(a, b, {got.data(), 80, 1024, p.ldc}, 0.f, 1.f, bias.data());
    CHECK(want == got);
}

TEST_CASE("thread_pool: every task runs once; nested runs execute serially", "[kernels][threads]") {
    vlat::kernels::thread_pool pool(2);
    REQUIRE(pool.size() == 2);
    for (int rep = 0; rep < 50; ++rep) {
        std::vector<std::atomic<int>> hits(37);
        pool.run(hits.size(), [&](std::size_t t) {
            hits[t].fetch_add(1);
            pool.run(3, [&](std::size_t) {});  // busy pool: runs inline instead of deadlocking
        });
        for (auto& h : hits) REQUIRE(h.load() == 1);
    }
    REQUIRE_THROWS_AS(vlat::kernels::thread_pool(0), vlat::error);
    vlat::kernels::set_default_threads(2);
    REQUIRE(vlat::kernels::default_thread_pool().size() == 2);
    vlat::kernels::set_default_threads(1);
    REQUIRE(vlat::kernels::default_thread_pool().size() == 1);
}

TEST_CASE("thread_pool: short runs back to back, pauses past the polling window, two callers", "[kernels][threads]") {
    vlat::kernels::thread_pool pool(2);
    std::atomic<long> sum{0};
    long want = 0;
    for (int rep = 0; rep < 3000; ++rep) {
        const std::size_t tasks = 2 + std::size_t(rep % 4);
        pool.run(tasks, [&](std::size_t t) { sum.fetch_add(long(t) + 1); });
        want += long(tasks * (tasks + 1) / 2);
        // Every 500 runs the worker outlives its polling window and goes to sleep.
        if (rep % 500 == 499) std::this_thread::sleep_for(vlat::kernels::thread_pool::spin_window * 3);
        REQUIRE(sum.load() == want);  // run() returns only after every task has finished
    }
    // Two user threads share the pool: one of them runs serially whenever the pool is busy.
    std::atomic<long> hits{0};
    auto user = [&] {
        for (int rep = 0; rep < 2000; ++rep) pool.run(3, [&](std::size_t) { hits.fetch_add(1); });
    };
    std::thread other(user);
    user();
    other.join();
    REQUIRE(hits.load() == 2 * 2000 * 3);
}

TEST_CASE("gemm: agrees with Eigen on A B, A B^T and A^T B", "[kernels][gemm][eigen]") {
    using rmat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    for (auto [M, N, K] : {std::array<std::size_t, 3>{64, 64, 64}, {37, 129, 300}, {256, 96, 512}, {8, 1024, 256}}) {
        const Eigen::Index m = Eigen::Index(M), n = Eigen::Index(N), k = Eigen::Index(K);
        const auto a = vlat::test::random_vector(M * K, 6000), b = vlat::test::random_vector(K * N, 6001);
        const Eigen::Map<const rmat> A(a.data(), m, k), B(b.data(), k, n);
        const Eigen::Map<const rmat> At(a.data(), k, m), Bt(b.data(), n, k);  // same storage, other shape
        const rmat nn = A * B, nt = A * Bt.transpose(), tn = At.transpose() * B;
        std::vector<float> c(M * N);
        const std::span<const float> ref_nn(nn.data(), M * N), ref_nt(nt.data(), M * N), ref_tn(tn.data(), M * N);
        // Eigen accumulates in float too (another order): both are within ~sqrt(K) u of exact, so
        // NMSE ~ K u^2 ~ 1e-12; 1e-10 leaves room and still catches any wrong element.
        vlat::kernels::gemm(transpose::no, transpose::no, M, N, K, 1.f, a.data(), K, b.data(), N, 0.f, c.data(), N);
        CHECK(vlat::test::nmse(c, ref_nn) < 1e-10);
        vlat::kernels::gemm(transpose::no, transpose::yes, M, N, K, 1.f, a.data(), K, b.data(), K, 0.f, c.data(), N);
        CHECK(vlat::test::nmse(c, ref_nt) < 1e-10);
        vlat::kernels::gemm(transpose::yes, transpose::no, M, N, K, 1.f, a.data(), M, b.data(), N, 0.f, c.data(), N);
        CHECK(vlat::test::nmse(c, ref_tn) < 1e-10);
    }
}

TEST_CASE("gemm views: shapes are checked and errors name the dims", "[kernels][gemm]") {
    std::vector<float> a(6 * 4), b(4 * 5), c(6 * 5);
    using vlat::dmatrix_view;
    const dmatrix_view<const float> A(a.data(), 6, 4), B(b.data(), 4, 5), Bbad(b.data(), 5, 4);
    const dmatrix_view<float> C(c.data(), 6, 5);
    REQUIRE_NOTHROW(vlat::kernels::gemm_nn(A, B, C));
    try {
        vlat::kernels::gemm_nn(A, Bbad, C);
        FAIL("gemm_nn accepted mismatched shapes");
    } catch (const vlat::error& e) {
        const std::string msg = e.what();
        CHECK(msg.find("gemm_nn: A (6, 4) * B (5, 4) -> C (6, 5)") != std::string::npos);
    }
    REQUIRE_THROWS_AS(vlat::kernels::gemm_nt(A, B, C), vlat::error);
    REQUIRE_THROWS_AS(vlat::kernels::gemm_tn(A, B, C), vlat::error);
    try {
        vlat::kernels::gemm(transpose::no, transpose::no, 6, 5, 4, 1.f, a.data(), 3, b.data(), 5, 0.f, c.data(), 5);
        FAIL("gemm accepted lda < K");
    } catch (const vlat::error& e) {
        CHECK(std::string(e.what()).find("lda 3 < K 4") != std::string::npos);
    }
}

namespace {
template <class Abi>
void check_block_ops() {
    using V = vlat::simd::vec<float, Abi>;
    constexpr std::size_t L = V::lanes;
    float in[L * L], out[L * L];
    for (std::size_t i = 0; i < L * L; ++i) in[i] = float(i) + 0.25f * float(i % 3);
    V r[L];
    for (std::size_t i = 0; i < L; ++i) r[i] = V::loadu(in + i * L);
    const V sums = vlat::simd::reduce_add_lanes(r);
    float s[L];
    sums.storeu(s);
    vlat::simd::transpose_lanes(r);
    for (std::size_t i = 0; i < L; ++i) r[i].storeu(out + i * L);
    for (std::size_t i = 0; i < L; ++i) {
        double want = 0;  // integers and quarters: every partial sum is exact in float
        for (std::size_t j = 0; j < L; ++j) {
            REQUIRE(out[i * L + j] == in[j * L + i]);
            want += in[i * L + j];
        }
        REQUIRE(double(s[i]) == want);
    }
}
template <class... A>
void check_block_ops_all(vlat::simd::abi_list<A...>) {
    (check_block_ops<A>(), ...);
}
}  // namespace

TEST_CASE("simd: transpose_lanes and reduce_add_lanes on every ABI", "[kernels][simd]") {
    check_block_ops_all(vlat::simd::available_abis{});
}

// The example of docs/kernels.md, verbatim between the markers.
TEST_CASE("docs/kernels.md GEMM example", "[kernels][gemm][docs]") {
    // --- docs example begin
    // A linear layer's forward and weight gradient, W in torch.nn.Linear layout (Out, In).
    constexpr std::size_t n = 4, in = 8, out = 3;  // N rows, In -> Out features
    std::vector<float> x(n * in, 1.f), w(out * in, 0.5f), y(n * out);
    std::vector<float> dy(n * out, 1.f), dw(out * in, 0.f);
    // y (N, Out) = x (N, In) W^T
    vlat::kernels::gemm_nt({x.data(), n, in}, {w.data(), out, in}, {y.data(), n, out});
    // dW (Out, In) += dy^T (Out, N) x (N, In): beta = 1 accumulates
    vlat::kernels::gemm_tn({dy.data(), n, out}, {x.data(), n, in}, {dw.data(), out, in}, /*beta=*/1.f);
    // Raw form, same product as the first call: C = alpha op(A) op(B) + beta C.
    vlat::kernels::gemm(vlat::kernels::transpose::no, vlat::kernels::transpose::yes, n, out, in, 1.f, x.data(), in,
                        w.data(), in, 0.f, y.data(), out);
    // --- docs example end
    for (float v : y) REQUIRE(v == 4.f);   // 8 * (1 * 0.5)
    for (float v : dw) REQUIRE(v == 4.f);  // 4 rows * (1 * 1)
}
