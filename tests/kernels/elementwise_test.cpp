// Softmax, norms, activations, reductions, selection and codebook kernels against their ref/
// twins, on every ABI this build runs, for tail sizes and random shapes (seeds printed by INFO).
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/kernels/activation.hpp"
#include "vlat/kernels/codebook.hpp"
#include "vlat/kernels/norm.hpp"
#include "vlat/kernels/optim.hpp"
#include "vlat/kernels/ref/optim_ref.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/kernels/reduce.hpp"
#include "vlat/kernels/softmax.hpp"

namespace {

namespace k = vlat::kernels;
using vlat::dmatrix_view;
using vlat::test::max_abs_diff;
using vlat::test::nmse;

// (rows, cols) shapes: every tail size as the row length, plus random shapes.
std::vector<std::pair<std::size_t, std::size_t>> shapes(std::uint64_t seed) {
    std::vector<std::pair<std::size_t, std::size_t>> s;
    for (std::size_t c : vlat::test::tail_sizes()) s.push_back({3, c});
    vlat::rng r(seed);
    for (int i = 0; i < 6; ++i) s.push_back({1 + r.below(9), 1 + r.below(1100)});
    return s;
}

// Row stride ld = cols + 3 so kernels must honour it; the padding is checked to stay untouched.
struct mat {
    std::size_t rows, cols, ld;
    std::vector<float> data;
    mat(std::size_t r, std::size_t c, std::uint64_t seed, float scale = 1.f)
        : rows(r), cols(c), ld(c + 3), data(vlat::test::random_normal(r * (c + 3), seed, scale)) {}
    dmatrix_view<float> v() { return {data.data(), rows, cols, ld}; }
    dmatrix_view<const float> cv() const { return {data.data(), rows, cols, ld}; }
    std::vector<float> dense() const {
        std::vector<float> d;
        for (std::size_t r = 0; r < rows; ++r)
            for (std::size_t c = 0; c < cols; ++c) d.push_back(data[r * ld + c]);
        return d;
    }
    bool padding_equal(const mat& o) const {
        for (std::size_t r = 0; r < rows; ++r)
            for (std::size_t c = cols; c < ld; ++c)
                if (data[r * ld + c] != o.data[r * ld + c]) return false;
        return true;
    }
};

template <class Abi>
void softmax_case() {
    const std::uint64_t seed = vlat::test::test_seed(400);
    for (auto [R, C] : shapes(seed)) {
        INFO("abi " << vlat::simd::abi::name(Abi{}) << " shape " << R << "x" << C << " seed " << seed);
        const mat x(R, C, seed + C, 3.f), dy(R, C, seed + C + 1);
        mat y = x, yr = x, dx = dy, dxr = dy;
        // exp and 1/sum are within a few ulp; the sum adds C terms in float: relative error
        // ~C 2^-24 on each output, NMSE ~(C 2^-24)^2 << 1e-10 for C <= 1100.
        k::softmax_rows<Abi>(x.cv(), y.v());
        k::ref::softmax_rows(x.cv(), yr.v());
        CHECK(nmse(y.dense(), yr.dense()) < 1e-10);
        CHECK(max_abs_diff(y.dense(), yr.dense()) < 1e-6);
        CHECK(y.padding_equal(x));
        k::softmax_rows_backward<Abi>(yr.cv(), dy.cv(), dx.v());
        k::ref::softmax_rows_backward(yr.cv(), dy.cv(), dxr.v());
        CHECK(nmse(dx.dense(), dxr.dense()) < 1e-10);
        k::log_softmax_rows<Abi>(x.cv(), y.v());
        k::ref::log_softmax_rows(x.cv(), yr.v());
        // |log_softmax| <= ~30 here; the log-sum-exp carries ~2^-22 relative error.
        CHECK(max_abs_diff(y.dense(), yr.dense()) < 1e-5);
        k::log_softmax_rows_backward<Abi>(yr.cv(), dy.cv(), dx.v());
        k::ref::log_softmax_rows_backward(yr.cv(), dy.cv(), dxr.v());
        CHECK(nmse(dx.dense(), dxr.dense()) < 1e-10);
        // In place: y aliases x.
        mat z = x;
        k::softmax_rows<Abi>(z.cv(), z.v());
        k::ref::softmax_rows(x.cv(), yr.v());
        CHECK(max_abs_diff(z.dense(), yr.dense()) < 1e-6);
    }
}

double bwd_scale(const std::vector<float>& rstd, const mat& dy, const std::vector<float>& gamma) {
    double r = 0, g = 0, m = 1.5;  // gamma in [0.5, 1.5]
    for (float e : rstd) r = std::fmax(r, e);
    for (float e : dy.data) g = std::fmax(g, std::fabs(e));
    (void)gamma;
    return r * g * m;
}

template <class Abi>
void norm_case() {
    const std::uint64_t seed = vlat::test::test_seed(401);
    for (auto [R, C] : shapes(seed)) {
        INFO("abi " << vlat::simd::abi::name(Abi{}) << " shape " << R << "x" << C << " seed " << seed);
        mat x(R, C, seed + C, 2.f);
        for (auto& e : x.data) e += 1.5f;  // a non-zero mean exercises the two-pass variance
        const mat dy(R, C, seed + C + 1);
        const auto gamma = vlat::test::random_vector(C, seed + 2, 0.5f, 1.5f);
        const auto beta = vlat::test::random_vector(C, seed + 3);
        for (bool affine : {true, false}) {
            INFO("affine " << affine);
            const float* g = affine ? gamma.data() : nullptr;
            const float* b = affine ? beta.data() : nullptr;
            mat y = x, yr = x, dx = x, dxr = x;
            std::vector<float> mu(R), rs(R), mur(R), rsr(R);
            std::vector<float> dg(C, 0.25f), db(C, -0.5f), dgr = dg, dbr = db;
            // Float sums over C terms of O(1) values: relative error ~C 2^-24 per reduction.
            k::layer_norm_forward<Abi>(x.cv(), g, b, 1e-5f, y.v(), mu.data(), rs.data());
            k::ref::layer_norm_forward(x.cv(), g, b, 1e-5f, yr.v(), mur.data(), rsr.data());
            CHECK(nmse(y.dense(), yr.dense()) < 1e-10);
            CHECK(nmse(rs, rsr) < 1e-10);
            CHECK(y.padding_equal(x));
            k::layer_norm_backward<Abi>(x.cv(), g, mur.data(), rsr.data(), dy.cv(), dx.v(), affine ? dg.data() : nullptr,
                                        affine ? db.data() : nullptr);
            k::ref::layer_norm_backward(x.cv(), g, mur.data(), rsr.data(), dy.cv(), dxr.v(),
                                        affine ? dgr.data() : nullptr, affine ? dbr.data() : nullptr);
            // dx = rstd (g - mean(g) - xh mean(g xh)) cancels terms of size ~rstd |g|; for C = 1 it is
            // 0 up to that cancellation. So: absolute error against rstd max|dy| max|gamma|, C
            // float roundings of it at worst; NMSE where C is large enough to be well conditioned.
            const double dscale = bwd_scale(rsr, dy, gamma);
            CHECK(max_abs_diff(dx.dense(), dxr.dense()) < 2e-5 * dscale);
            if (C >= 8) CHECK(nmse(dx.dense(), dxr.dense()) < 1e-9);
            CHECK(nmse(dg, dgr) < 1e-10);
            CHECK(nmse(db, dbr) < 1e-10);
            k::rms_norm_forward<Abi>(x.cv(), g, 1e-6f, y.v(), rs.data());
            k::ref::rms_norm_forward(x.cv(), g, 1e-6f, yr.v(), rsr.data());
            CHECK(nmse(y.dense(), yr.dense()) < 1e-10);
            dg = dgr;
            k::rms_norm_backward<Abi>(x.cv(), g, rsr.data(), dy.cv(), dx.v(), affine ? dg.data() : nullptr);
            k::ref::rms_norm_backward(x.cv(), g, rsr.data(), dy.cv(), dxr.v(), affine ? dgr.data() : nullptr);
            // RMSNorm: for C = 1 dx = rstd g eps / (x^2 + eps), all cancellation (see above).
            CHECK(max_abs_diff(dx.dense(), dxr.dense()) < 2e-5 * bwd_scale(rsr, dy, gamma));
            if (C >= 8) CHECK(nmse(dx.dense(), dxr.dense()) < 1e-9);
            CHECK(nmse(dg, dgr) < 1e-10);
        }
    }
}

template <class Abi>
void activation_case() {
    const std::uint64_t seed = vlat::test::test_seed(402);
    auto sizes = vlat::test::tail_sizes();
    vlat::rng r(seed);
    for (int i = 0; i < 4; ++i) sizes.push_back(1 + r.below(5000));
    using fwd_fn = void (*)(const float*, float*, std::size_t);
    using bwd_fn = void (*)(const float*, const float*, float*, std::size_t);
    struct entry {
        const char* name;
        fwd_fn f, fr;
        bwd_fn b, br;
    };
    const entry entries[] = {
        {"gelu_tanh", k::gelu_tanh_forward<Abi>, k::ref::gelu_tanh_forward, k::gelu_tanh_backward<Abi>, k::ref::gelu_tanh_backward},
        {"gelu_erf", k::gelu_erf_forward<Abi>, k::ref::gelu_erf_forward, k::gelu_erf_backward<Abi>, k::ref::gelu_erf_backward},
        {"silu", k::silu_forward<Abi>, k::ref::silu_forward, k::silu_backward<Abi>, k::ref::silu_backward},
        {"relu", k::relu_forward<Abi>, k::ref::relu_forward, k::relu_backward<Abi>, k::ref::relu_backward},
    };
    for (const entry& e : entries)
        for (std::size_t n : sizes) {
            INFO("abi " << vlat::simd::abi::name(Abi{}) << " " << e.name << " n " << n << " seed " << seed);
            // Inputs over [-8, 8] cover the saturated tails of tanh/erf/sigmoid.
            const auto x = vlat::test::random_vector(n + 1, seed + n, -8.f, 8.f);
            const auto dy = vlat::test::random_normal(n + 1, seed + n + 1);
            std::vector<float> y(n + 1, 42.f), yr = y, dx = y, dxr = y;
            e.f(x.data(), y.data(), n);
            e.fr(x.data(), yr.data(), n);
            // tanh/erf/exp are accurate to ~3e-7 absolute in the vector versions (vecmath_test),
            // times |x| <= 8 in gelu: 3e-6 absolute.
            CHECK(max_abs_diff(y, yr) < 3e-6);
            CHECK(y[n] == 42.f);  // nothing written past n
            e.b(x.data(), dy.data(), dx.data(), n);
            e.br(x.data(), dy.data(), dxr.data(), n);
            // gelu_tanh' has x/2 (1 - t^2) k (1 + 0.134 x^2): an error of 2.5e-7 in t moves it by
            // up to 2.5e-7 * |x| k (1 + 0.134 x^2) ~ 2e-5 at |x| = 8, times |dy| <= ~4.
            CHECK(max_abs_diff(dx, dxr) < 1e-4);
            CHECK(dx[n] == 42.f);
        }
}

template <class Abi>
void reduce_case() {
    const std::uint64_t seed = vlat::test::test_seed(403);
    for (auto [R, C] : shapes(seed)) {
        INFO("abi " << vlat::simd::abi::name(Abi{}) << " shape " << R << "x" << C << " seed " << seed);
        const mat x(R, C, seed + C);
        const auto b = vlat::test::random_vector(C, seed + 1);
        mat y = x, yr = x;
        k::add_row_bias<Abi>(y.v(), b.data());
        k::ref::add_row_bias(yr.v(), b.data());
        CHECK(y.dense() == yr.dense());  // one float add per element, same order: bitwise equal
        CHECK(y.padding_equal(x));
        std::vector<float> db(C, 1.f), dbr(C, 1.f);
        k::sum_rows_acc<Abi>(x.cv(), db.data());
        k::ref::sum_rows_acc(x.cv(), dbr.data());
        CHECK(max_abs_diff(db, dbr) < 1e-5);  // <= 10 float adds of O(1) values
        const std::size_t n = R * x.ld;
        std::vector<float> s(n), sr(n);
        k::scale<Abi>(-1.5f, x.data.data(), s.data(), n);
        k::ref::scale(-1.5f, x.data.data(), sr.data(), n);
        CHECK(s == sr);
        k::add<Abi>(x.data.data(), y.data.data(), s.data(), n);
        k::ref::add(x.data.data(), y.data.data(), sr.data(), n);
        CHECK(s == sr);
        k::mul<Abi>(x.data.data(), y.data.data(), s.data(), n);
        k::ref::mul(x.data.data(), y.data.data(), sr.data(), n);
        CHECK(s == sr);
        std::vector<std::int32_t> idx(R), idxr(R);
        std::vector<float> val(R), valr(R);
        k::argmax_rows<Abi>(x.cv(), idx.data(), val.data());
        k::ref::argmax_rows(x.cv(), idxr.data(), valr.data());
        CHECK(idx == idxr);
        CHECK(val == valr);
        k::argmin_rows<Abi>(x.cv(), idx.data(), val.data());
        k::ref::argmin_rows(x.cv(), idxr.data(), valr.data());
        CHECK(idx == idxr);
        CHECK(val == valr);
    }
}

// AdamW: p, m, v after three steps against the scalar twin, from random state; gradients span
// six decades so that sqrt(v) and eps both matter.
template <class Abi>
void adamw_case() {
    INFO("abi " << vlat::simd::abi::name(Abi{}));
    std::vector<std::size_t> sizes = vlat::test::tail_sizes();
    sizes.push_back(1000);
    for (std::size_t n : sizes) {
        INFO("n " << n);
        vlat::rng r(40 + n);
        std::vector<float> p(n), g(n), m(n), v(n);
        r.fill_normal(p);
        r.fill_normal(m, 0.f, 1e-2f);
        for (auto& x : v) x = 1e-4f * r.uniform();
        auto p2 = p, m2 = m, v2 = v;
        k::adamw_coeffs c{.decay = 1.f - 1e-5f, .bc2_sqrt = 0.0447f, .eps = 1e-8f, .step_size = 1e-3f / 0.271f};
        for (int step = 0; step < 3; ++step) {
            for (auto& x : g) x = r.normal() * std::pow(10.f, -float(r.below(6)));
            k::adamw_update_serial<Abi>(p.data(), g.data(), m.data(), v.data(), n, c);
            k::ref::adamw_update(p2.data(), g.data(), m2.data(), v2.data(), n, c);
        }
        // Fused multiply-adds differ from the twin's rounding where b1 m and (1 - b1) g nearly
        // cancel, so the margins are a few ulp of the terms (m ~ 1e-2, v ~ 1e-4), not of the result.
        for (std::size_t i = 0; i < n; ++i) {
            CHECK(p[i] == Approx(p2[i]).epsilon(1e-6).margin(1e-6));
            CHECK(m[i] == Approx(m2[i]).epsilon(1e-6).margin(1e-8));
            CHECK(v[i] == Approx(v2[i]).epsilon(1e-6).margin(1e-11));
        }
    }
}

template <class... A>
void for_all(vlat::simd::abi_list<A...>) {
    (adamw_case<A>(), ...);
    (softmax_case<A>(), ...);
    (norm_case<A>(), ...);
    (activation_case<A>(), ...);
    (reduce_case<A>(), ...);
}

}  // namespace

TEST_CASE("elementwise: every kernel against its ref twin on every ABI", "[kernels][elementwise]") {
    for_all(vlat::simd::available_abis{});
}

TEST_CASE("argmax and top-k: ties go to the lower index", "[kernels][elementwise]") {
    const std::vector<float> v{1.f, 5.f, 3.f, 5.f, -2.f, 3.f, 5.f};
    std::int32_t i;
    float m;
    k::argmax_rows({v.data(), 1, v.size()}, &i, &m);
    CHECK(i == 1);
    CHECK(m == 5.f);
    k::argmin_rows({v.data(), 1, v.size()}, &i, &m);
    CHECK(i == 4);
    std::int32_t idx[5];
    float val[5];
    k::topk_row(v.data(), v.size(), 5, idx, val);
    const std::int32_t want[5] = {1, 3, 6, 2, 5};
    for (int j = 0; j < 5; ++j) CHECK(idx[j] == want[j]);
    CHECK(val[4] == 3.f);
    CHECK_THROWS_WITH(k::topk_row(v.data(), v.size(), 8, idx, val), Catch::Contains("k = 8 > n = 7"));
}

TEST_CASE("top-k: random rows against a stable sort", "[kernels][elementwise]") {
    const std::uint64_t seed = vlat::test::test_seed(404);
    vlat::rng r(seed);
    for (std::size_t n : {1u, 7u, 16u, 17u, 65u, 256u, 1000u}) {
        // Values from a small set force many ties.
        std::vector<float> v(n);
        for (auto& e : v) e = float(r.below(20)) - 10.f;
        for (std::size_t kk : {std::size_t(1), n / 3, n}) {
            INFO("n " << n << " k " << kk << " seed " << seed);
            std::vector<std::int32_t> idx(kk + 1, -7), idxr(kk + 1, -7);
            std::vector<float> val(kk + 1), valr(kk + 1);
            k::topk_row(v.data(), n, kk, idx.data(), val.data());
            k::ref::topk_row(v.data(), n, kk, idxr.data(), valr.data());
            CHECK(idx == idxr);
            CHECK(val == valr);
        }
    }
}

TEST_CASE("codebook: squared distances and nearest code against direct sums", "[kernels][elementwise]") {
    const std::uint64_t seed = vlat::test::test_seed(405);
    for (auto [N, K, D] : {std::tuple{1u, 1u, 1u}, std::tuple{7u, 16u, 15u}, std::tuple{17u, 63u, 65u},
                           std::tuple{65u, 256u, 64u}}) {
        INFO("N " << N << " K " << K << " D " << D << " seed " << seed);
        const auto xs = vlat::test::random_normal(N * D, seed + N);
        const auto cs = vlat::test::random_normal(K * D, seed + K);
        dmatrix_view<const float> x{xs.data(), N, D}, c{cs.data(), K, D};
        std::vector<float> cn(K), dist(N * K), distr(N * K);
        k::row_sq_norms(c, cn.data());
        k::codebook_sq_dist(x, c, cn.data(), {dist.data(), N, K});
        k::ref::codebook_sq_dist(x, c, {distr.data(), N, K});
        // Norm expansion: absolute error ~2^-22 (||x||^2 + ||c||^2) ~ 2^-22 * 2D.
        CHECK(max_abs_diff(dist, distr) < 1e-6 * (2.0 * D + 1));
        std::vector<std::int32_t> idx(N), idxr(N);
        std::vector<float> best(N);
        k::nearest_code(x, c, cn.data(), {dist.data(), N, K}, idx.data(), best.data());
        k::ref::argmin_rows({distr.data(), N, K}, idxr.data());
        for (std::size_t n = 0; n < N; ++n) {
            INFO("row " << n);
            // Either the same code, or a near tie within the expansion's error.
            CHECK((idx[n] == idxr[n] || std::fabs(distr[n * K + idx[n]] - distr[n * K + idxr[n]]) < 1e-5 * (2.0 * D + 1)));
            CHECK(best[n] == dist[n * K + idx[n]]);
        }
    }
    // An exact match has distance 0 (clamped, never negative) and is found.
    const std::vector<float> cs{1.f, 2.f, 3.f, -1.f, 0.5f, 4.f};
    std::vector<float> cn(2), dist(2);
    k::row_sq_norms({cs.data(), 2, 3}, cn.data());
    std::int32_t i;
    float b;
    k::nearest_code({cs.data() + 3, 1, 3}, {cs.data(), 2, 3}, cn.data(), {dist.data(), 1, 2}, &i, &b);
    CHECK(i == 1);
    CHECK(b >= 0.f);
    CHECK(b < 1e-5f);
    CHECK_THROWS_WITH(k::codebook_sq_dist({cs.data(), 1, 3}, {cs.data(), 3, 2}, cn.data(), {dist.data(), 1, 3}),
                      Catch::Contains("have different D"));
}

TEST_CASE("adamw_update: split over a pool, bitwise the one-thread result", "[kernels][elementwise]") {
    // Sizes below, at and across the task size, with tails that are not whole vectors.
    for (std::size_t n : {k::elementwise_min_task - 1, 2 * k::elementwise_min_task + 5, 5 * k::elementwise_min_task + 17}) {
        INFO("n " << n);
        vlat::rng r(n);
        std::vector<float> p(n), g(n), m(n), v(n);
        r.fill_normal(p);
        r.fill_normal(g);
        auto p2 = p, m2 = m, v2 = v;
        const k::adamw_coeffs c{.decay = 0.99f, .bc2_sqrt = 0.03f, .eps = 1e-8f, .step_size = 0.01f};
        vlat::kernels::thread_pool pool(3);
        k::adamw_update(p.data(), g.data(), m.data(), v.data(), n, c, pool);
        k::adamw_update_serial(p2.data(), g.data(), m2.data(), v2.data(), n, c);
        CHECK(p == p2);
        CHECK(m == m2);
        CHECK(v == v2);
    }
}

TEST_CASE("add_row_bias and sum_rows_acc: split over a pool, bitwise the one-thread result", "[kernels][elementwise]") {
    // Tall, wide (columns alone past the task size) and strided shapes.
    const std::size_t shapes[][3] = {{2560, 256, 256}, {80, 1024, 1030}, {3, 70000, 70000}, {1200, 61, 64}};
    vlat::kernels::thread_pool one(1), three(3);
    for (const auto& sh : shapes) {
        const std::size_t N = sh[0], C = sh[1], ld = sh[2];
        INFO("(" << N << ", " << C << ") ld " << ld);
        vlat::rng r(N + C);
        std::vector<float> y(N * ld), b(C), db(C);
        r.fill_normal(y);
        r.fill_normal(b);
        r.fill_normal(db);
        auto y2 = y, db2 = db;
        k::add_row_bias(dmatrix_view<float>(y.data(), N, C, ld), b.data(), three);
        k::add_row_bias(dmatrix_view<float>(y2.data(), N, C, ld), b.data(), one);
        CHECK(y == y2);
        k::sum_rows_acc(dmatrix_view<const float>(y.data(), N, C, ld), db.data(), three);
        k::sum_rows_acc(dmatrix_view<const float>(y2.data(), N, C, ld), db2.data(), one);
        CHECK(db == db2);
        // And against the twin's double sums: float sums of N terms in row order, within N ulp.
        std::vector<float> db3(C, 0.f), db4(C, 0.f);
        k::sum_rows_acc(dmatrix_view<const float>(y.data(), N, C, ld), db3.data(), three);
        k::ref::sum_rows_acc(dmatrix_view<const float>(y.data(), N, C, ld), db4.data());
        for (std::size_t c = 0; c < C; ++c) CHECK(std::fabs(db3[c] - db4[c]) <= 1.2e-7 * double(N) * (1 + std::fabs(db4[c])));
    }
}
