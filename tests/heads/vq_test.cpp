// vq_codebook / residual_vq: distances, straight-through gradients, clustered usage, EMA,
// k-means++ init, dead-code restart, save/load.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/heads/vq_codebook.hpp"

using namespace vlat;

namespace {
// n points around each of the 4 corners (+-2, +-2) with noise 0.1, Dim 2, in cluster order.
tensor<float, 2> four_clusters(std::size_t per, std::uint64_t seed) {
    rng r(seed);
    tensor<float, 2> z(4 * per);
    const float cx[4] = {-2, 2, -2, 2}, cy[4] = {-2, -2, 2, 2};
    for (std::size_t c = 0; c < 4; ++c)
        for (std::size_t i = 0; i < per; ++i) {
            z(c * per + i, 0) = cx[c] + 0.1f * r.normal();
            z(c * per + i, 1) = cy[c] + 0.1f * r.normal();
        }
    return z;
}
}  // namespace

TEST_CASE("nearest-code distances (kernels::codebook_sq_dist) equal the direct double-precision distance", "[heads][vq]") {
    const std::size_t N = 17, K = 7, D = 5;
    auto zv = test::random_vector(N * D, test::test_seed(2));
    auto ev = test::random_vector(K * D, test::test_seed(3));
    std::vector<float> d(N * K), norms(K);
    kernels::row_sq_norms({ev.data(), K, D}, norms.data());
    kernels::codebook_sq_dist({zv.data(), N, D}, {ev.data(), K, D}, norms.data(), {d.data(), N, K});
    for (std::size_t n = 0; n < N; ++n)
        for (std::size_t k = 0; k < K; ++k) {
            double s = 0;
            for (std::size_t j = 0; j < D; ++j) s += (double(zv[n * D + j]) - ev[k * D + j]) * (double(zv[n * D + j]) - ev[k * D + j]);
            // The expanded form loses ~1e-6 absolute to cancellation at |z|, |e| <= sqrt(5).
            CHECK(d[n * K + k] == Approx(s).margin(1e-5));
        }
}

TEST_CASE("vq_codebook: straight-through and loss gradients match finite differences", "[heads][vq]") {
    constexpr std::size_t K = 6, D = 3, N = 5;
    heads::vq_codebook<K, D> vq;
    rng r(5);
    for (auto& v : vq.embed.value) v = r.uniform(-1.f, 1.f);
    auto zv = test::random_vector(N * D, test::test_seed(4));
    const auto w = test::random_vector(N * D, test::test_seed(5));  // L = sum w * zq + total
    workspace ws;
    auto loss = [&](const std::vector<float>& zz) {
        tensor<float, D> zq(N);
        std::vector<std::int32_t> ids(N);
        heads::vq_codebook<K, D>::cache c;
        const auto l = vq.forward(matrix_view<const float, D>(zz.data(), N), zq.view(), ids, c, ws);
        // Only the codebook term depends on e through a path without stop-gradient; w . zq reaches
        // e only through the straight-through estimator, which routes it to z instead.
        return double(l.codebook);
    };
    tensor<float, D> zq(N), dz(N);
    std::vector<std::int32_t> ids(N);
    heads::vq_codebook<K, D>::cache c;
    vq.forward(matrix_view<const float, D>(zv.data(), N), zq.view(), ids, c, ws);
    vq.backward(c, matrix_view<const float, D>(w.data(), N), dz.view());
    // d/dz of (w . zq) under straight-through is w; of the commitment beta*mse(z, sg(e)) is analytic.
    for (std::size_t i = 0; i < N * D; ++i) {
        const double expect = w[i] + vq.cfg.beta * 2.0 * (zv[i] - zq.data()[i]) / double(N * D);
        CHECK(dz.data()[i] == Approx(expect).margin(1e-6));
    }
    // Codebook gradient by central differences (ids stay fixed for a 1e-3 step).
    const float h = 1e-3f;
    for (std::size_t i = 0; i < K * D; ++i) {
        const float keep = vq.embed.value[i];
        vq.embed.value[i] = keep + h;
        const double lp = loss(zv);
        vq.embed.value[i] = keep - h;
        const double lm = loss(zv);
        vq.embed.value[i] = keep;
        // float forward, step 1e-3: truncation and rounding both below 1e-3 of the O(1) slopes.
        CHECK(vq.embed.grad[i] == Approx((lp - lm) / (2 * h)).margin(2e-3));
    }
}

TEST_CASE("vq_codebook on clustered data: k-means++ finds the clusters, usage and perplexity match", "[heads][vq]") {
    const auto z = four_clusters(50, 7);
    heads::vq_codebook<4, 2> vq;
    rng r(9);
    vq.kmeans_init(z.view(), r);
    std::vector<std::int32_t> ids(z.rows());
    tensor<float, 2> zq(z.rows());
    workspace ws;
    vq.nearest(z.view(), ids, zq.view(), ws);
    // Every cluster maps to one code and the four codes are distinct.
    for (std::size_t c = 0; c < 4; ++c)
        for (std::size_t i = 1; i < 50; ++i) CHECK(ids[c * 50 + i] == ids[c * 50]);
    const auto s = heads::code_stats(ids, 4, ws);
    CHECK(s.used_fraction == 1.0);
    CHECK(s.perplexity == Approx(4.0).epsilon(1e-12));  // 4 equal clusters: exp(log 4)
    for (std::size_t k = 0; k < 4; ++k) CHECK(vq.cluster_size[k] == 50.f);

    SECTION("a batch drawn from 2 of the clusters has perplexity 2 and uses half the codes") {
        const auto two = z.view().middle_rows(0, 100);  // clusters 0 and 1 only
        std::vector<std::int32_t> id2(100);
        tensor<float, 2> q2(100);
        vq.nearest(two, id2, q2.view(), ws);
        const auto s2 = heads::code_stats(id2, 4, ws);
        CHECK(s2.perplexity == Approx(2.0).epsilon(1e-12));
        CHECK(s2.used_fraction == 0.5);
    }
}

TEST_CASE("vq_codebook: dead-code restart revives codes no latent uses", "[heads][vq]") {
    const auto z = four_clusters(40, 11);
    heads::vq_codebook<4, 2> vq;
    vq.cfg.dead_threshold = 2.f;
    // Codes 1..3 start far away from all data: only code 0 is ever chosen.
    for (std::size_t k = 0; k < 4; ++k) {
        vq.embed.value[k * 2] = k == 0 ? 0.f : 50.f + float(k);
        vq.embed.value[k * 2 + 1] = k == 0 ? 0.f : 50.f;
        vq.cluster_size[k] = 0.f;
    }
    workspace ws;
    rng r(3);
    std::vector<std::int32_t> ids(z.rows());
    tensor<float, 2> zq(z.rows());
    heads::vq_codebook<4, 2>::cache c;
    vq.forward(z.view(), zq.view(), ids, c, ws);
    CHECK(heads::code_stats(ids, 4, ws).used_fraction == 0.25);
    const auto restarted = vq.update(c, r);
    CHECK(restarted == 3);
    for (std::size_t k = 1; k < 4; ++k) CHECK(std::fabs(vq.embed.value[k * 2]) < 3.f);  // now on data points
    vq.forward(z.view(), zq.view(), ids, c, ws);
    CHECK(heads::code_stats(ids, 4, ws).used_fraction > 0.25);
}

TEST_CASE("vq_codebook: EMA updates move codes to the cluster means", "[heads][vq]") {
    const auto z = four_clusters(30, 13);
    heads::vq_codebook<4, 2> vq;
    vq.cfg.ema = true;
    vq.cfg.decay = 0.8f;
    rng r(1);
    vq.kmeans_init(z.view(), r, 0);  // seeding only: codes are single data points
    workspace ws;
    std::vector<std::int32_t> ids(z.rows());
    tensor<float, 2> zq(z.rows());
    heads::vq_codebook<4, 2>::cache c;
    for (int it = 0; it < 60; ++it) {
        const auto l = vq.forward(z.view(), zq.view(), ids, c, ws);
        CHECK(l.codebook == 0.f);
        vq.update(c, r);
    }
    // Cluster means from the data; EMA after 60 steps at decay 0.8 has converged to 0.8^60 ~ 1e-6.
    for (std::size_t k = 0; k < 4; ++k) {
        double m0 = 0, m1 = 0;
        std::size_t n = 0;
        for (std::size_t i = 0; i < z.rows(); ++i)
            if (ids[i] == std::int32_t(k)) {
                m0 += z(i, 0);
                m1 += z(i, 1);
                ++n;
            }
        REQUIRE(n == 30);
        // Laplace smoothing shifts the divisor by K eps / sum n relative: ~1e-6.
        CHECK(vq.embed.value[k * 2] == Approx(m0 / n).margin(1e-4));
        CHECK(vq.embed.value[k * 2 + 1] == Approx(m1 / n).margin(1e-4));
    }
}

TEST_CASE("vq_codebook: gradient descent on the codebook loss learns the clusters", "[heads][vq]") {
    const auto z = four_clusters(25, 17);
    heads::vq_codebook<4, 2> vq;
    rng r(2);
    vq.kmeans_init(z.view(), r, 0);
    workspace ws;
    std::vector<std::int32_t> ids(z.rows());
    tensor<float, 2> zq(z.rows()), dz(z.rows()), zero(z.rows());
    heads::vq_codebook<4, 2>::cache c;
    float first = 0, last = 0;
    for (int it = 0; it < 200; ++it) {
        vq.embed.grad.fill(0.f);
        const auto l = vq.forward(z.view(), zq.view(), ids, c, ws);
        if (it == 0) first = l.total;
        last = l.total;
        vq.backward(c, zero.view(), dz.view());
        for (std::size_t i = 0; i < vq.embed.size(); ++i) vq.embed.value[i] -= 2.f * vq.embed.grad[i];
    }
    // Loss floor = (1 + beta) * within-cluster variance per coordinate = 1.25 * 0.01.
    INFO("first " << first << " last " << last);
    CHECK(last < 0.0135f);
    CHECK(last < first);
}

TEST_CASE("residual_vq: levels refine the residual, decode(ids) reproduces the forward", "[heads][vq]") {
    constexpr std::size_t D = 4, N = 64;
    const auto zv = test::random_normal(N * D, test::test_seed(8));
    matrix_view<const float, D> z(zv.data(), N);
    heads::residual_vq<3, 16, D> rvq;
    rng r(4);
    workspace ws;
    // Initialise level i by k-means on the residual left by levels < i.
    tensor<float, D> resid(N);
    for (std::size_t i = 0; i < N * D; ++i) resid.data()[i] = zv[i];
    double err[4];
    err[0] = 0;
    for (float v : zv) err[0] += double(v) * v;
    for (std::size_t q = 0; q < 3; ++q) {
        rvq.layers[q].kmeans_init(resid.view(), r);
        std::vector<std::int32_t> id(N);
        tensor<float, D> part(N);
        rvq.layers[q].nearest(resid.view(), id, part.view(), ws);
        err[q + 1] = 0;
        for (std::size_t i = 0; i < N * D; ++i) {
            resid.data()[i] -= part.data()[i];
            err[q + 1] += double(resid.data()[i]) * resid.data()[i];
        }
    }
    CHECK(err[1] < err[0]);
    CHECK(err[2] < err[1]);
    CHECK(err[3] < err[2]);
    tensor<float, D> zq(N), zq2(N), dz(N);
    std::vector<std::int32_t> ids(N * 3);
    heads::residual_vq<3, 16, D>::cache c;
    const auto mark = ws.mark();
    rvq.forward(z, zq.view(), ids, c, ws);
    double e = 0;
    for (std::size_t i = 0; i < N * D; ++i) e += (double(zv[i]) - zq.data()[i]) * (double(zv[i]) - zq.data()[i]);
    CHECK(e == Approx(err[3]).epsilon(1e-4));
    rvq.decode(ids, zq2.view(), ws);
    CHECK(test::max_abs_diff(zq.span(), zq2.span()) == 0.0);
    // Straight-through plus per-level commitment: dz = dzq + beta * 2 * sum_i (r_i - zq_i) / (N D).
    const auto w = test::random_vector(N * D, test::test_seed(9));
    rvq.backward(c, matrix_view<const float, D>(w.data(), N), dz.view(), ws);
    for (std::size_t i = 0; i < N * D; ++i) {
        double s = w[i];
        for (std::size_t q = 0; q < 3; ++q)
            s += 0.25 * 2.0 * (c.residual[q].data()[i] - c.zq_level[q].data()[i]) / double(N * D);
        CHECK(dz.data()[i] == Approx(s).margin(1e-6));
    }
    ws.reset(mark);
    std::vector<std::string> names;
    rvq.visit_params([&](std::string_view n, auto&) { names.emplace_back(n); });
    CHECK(names == std::vector<std::string>{"layers.0._codebook.embed", "layers.1._codebook.embed", "layers.2._codebook.embed"});
}

TEST_CASE("vq_codebook: save/load through visit_params round-trips the codes", "[heads][vq]") {
    heads::vq_codebook<8, 3> a, b;
    rng r(6);
    a.init_uniform(r);
    std::vector<float> blob;
    a.visit_params([&](std::string_view, auto& p) { blob.insert(blob.end(), p.value.begin(), p.value.end()); });
    std::size_t off = 0;
    b.visit_params([&](std::string_view, auto& p) {
        for (auto& v : p.value) v = blob[off++];
    });
    const auto zv = test::random_vector(30 * 3, test::test_seed(10), -0.2f, 0.2f);
    std::vector<std::int32_t> ia(30), ib(30);
    tensor<float, 3> qa(30), qb(30);
    workspace ws;
    a.nearest(matrix_view<const float, 3>(zv.data(), 30), ia, qa.view(), ws);
    b.nearest(matrix_view<const float, 3>(zv.data(), 30), ib, qb.view(), ws);
    CHECK(ia == ib);
    CHECK(test::max_abs_diff(qa.span(), qb.span()) == 0.0);
    CHECK_THROWS_AS(a.lookup(std::vector<std::int32_t>{8}, qa.view().middle_rows(0, 1)), vlat::error);
}
