// Fused attention (kernels/attention.hpp) against the double-accumulating reference
// (kernels/ref/attention_ref.hpp) for every mask, Dh tail and layout, on every ABI this build runs;
// the backward also against central finite differences of a double-precision forward.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/kernels/attention.hpp"

namespace {

using namespace vlat::kernels;

// One attention problem, heads interleaved ((B*T, H*Dh) rows, with a row stride padded by `pad`)
// or contiguous ((B, H, T, Dh)).
struct problem {
    attention_shape s;
    bool interleaved = true;
    std::size_t pad = 0;
    std::vector<float> q, k, v, dout;
    std::vector<std::uint8_t> ar, valid;
    attention_mask mask;

    std::size_t size(std::size_t T) const { return s.B * s.H * T * (s.Dh + pad) + 1; }
    template <class P>
    strided4<P> view(P* data, std::size_t T) const {
        const std::size_t ld = s.H * (s.Dh + pad);
        if (interleaved) return {data, T * ld, s.Dh + pad, ld};
        return {data, s.H * T * (s.Dh + pad), T * (s.Dh + pad), s.Dh + pad};
    }
    // Offsets of the (b, h, t, d) elements of a T-token operand, skipping the padding.
    template <class F>
    void for_each(std::size_t T, F f) const {
        const std::size_t ld = s.H * (s.Dh + pad);
        const std::size_t sb = interleaved ? T * ld : s.H * T * (s.Dh + pad);
        const std::size_t sh = interleaved ? s.Dh + pad : T * (s.Dh + pad);
        const std::size_t st = interleaved ? ld : s.Dh + pad;
        for (std::size_t b = 0; b < s.B; ++b)
            for (std::size_t h = 0; h < s.H; ++h)
                for (std::size_t t = 0; t < T; ++t)
                    for (std::size_t d = 0; d < s.Dh; ++d) f(b * sb + h * sh + t * st + d);
    }
};

problem make_problem(attention_shape s, mask_kind kind, bool padding, std::uint64_t seed, bool interleaved = true,
                     std::size_t pad = 0) {
    problem p;
    p.s = s;
    p.interleaved = interleaved;
    p.pad = pad;
    p.q = vlat::test::random_normal(p.size(s.Tq), seed + 1);
    p.k = vlat::test::random_normal(p.size(s.Tk), seed + 2);
    p.v = vlat::test::random_normal(p.size(s.Tk), seed + 3);
    p.dout = vlat::test::random_normal(p.size(s.Tq), seed + 4);
    vlat::rng r(seed + 5);
    p.mask.kind = kind;
    if (kind == mask_kind::prefix_lm) {
        // openpi-style: a bidirectional prefix (flag 0) then causal blocks that start at flags of 1.
        p.ar.resize(s.B * s.Tk);
        for (std::size_t b = 0; b < s.B; ++b)
            for (std::size_t t = 0; t < s.Tk; ++t) p.ar[b * s.Tk + t] = t > s.Tk / 3 && r.below(3) == 0 ? 1 : 0;
        p.mask.ar_flags = p.ar.data();
    }
    if (padding) {
        p.valid.resize(s.B * s.Tk);
        for (auto& x : p.valid) x = r.below(4) != 0;
        p.mask.key_valid = p.valid.data();
    }
    return p;
}

struct outputs {
    std::vector<float> o, lse, dq, dk, dv;
};

template <class Abi>
outputs run_fused(const problem& p, float scale) {
    outputs r{std::vector<float>(p.size(p.s.Tq), 0.f), std::vector<float>(p.s.B * p.s.H * p.s.Tq + 1, 7.f),
              std::vector<float>(p.size(p.s.Tq), 0.f), std::vector<float>(p.size(p.s.Tk), 0.f),
              std::vector<float>(p.size(p.s.Tk), 0.f)};
    attention_forward_fused<Abi>(p.s, p.view(p.q.data(), p.s.Tq), p.view(p.k.data(), p.s.Tk),
                                 p.view(p.v.data(), p.s.Tk), p.view(r.o.data(), p.s.Tq), r.lse.data(), p.mask, scale);
    attention_backward_fused<Abi>(p.s, p.view(p.q.data(), p.s.Tq), p.view(p.k.data(), p.s.Tk),
                                  p.view(p.v.data(), p.s.Tk), p.view((const float*)r.o.data(), p.s.Tq), r.lse.data(),
                                  p.view(p.dout.data(), p.s.Tq), p.view(r.dq.data(), p.s.Tq),
                                  p.view(r.dk.data(), p.s.Tk), p.view(r.dv.data(), p.s.Tk), p.mask, scale);
    return r;
}

outputs run_ref(const problem& p, float scale) {
    outputs r{std::vector<float>(p.size(p.s.Tq), 0.f), std::vector<float>(p.s.B * p.s.H * p.s.Tq + 1, 7.f),
              std::vector<float>(p.size(p.s.Tq), 0.f), std::vector<float>(p.size(p.s.Tk), 0.f),
              std::vector<float>(p.size(p.s.Tk), 0.f)};
    ref::attention_forward(p.s, p.view(p.q.data(), p.s.Tq), p.view(p.k.data(), p.s.Tk), p.view(p.v.data(), p.s.Tk),
                           p.view(r.o.data(), p.s.Tq), r.lse.data(), p.mask, scale);
    ref::attention_backward(p.s, p.view(p.q.data(), p.s.Tq), p.view(p.k.data(), p.s.Tk), p.view(p.v.data(), p.s.Tk),
                            p.view((const float*)r.o.data(), p.s.Tq), r.lse.data(), p.view(p.dout.data(), p.s.Tq),
                            p.view(r.dq.data(), p.s.Tq), p.view(r.dk.data(), p.s.Tk), p.view(r.dv.data(), p.s.Tk),
                            p.mask, scale);
    return r;
}

std::vector<float> gather(const problem& p, const std::vector<float>& x, std::size_t T) {
    std::vector<float> g;
    p.for_each(T, [&](std::size_t i) { g.push_back(x[i]); });
    return g;
}

// Float kernels vs double reference. Scores are O(sqrt(Dh)) sums of unit normals, so the float
// dot products carry ~Dh * 2^-24 relative error; softmax and the weighted sums keep it there.
// NMSE 1e-10 is ~4 bits above float round-off; max-abs 2e-5 bounds single elements (|o| <= ~3).
// Gradients: dS = P (dP - delta) cancels, and the float dot products over Dh (<= 130) terms carry
// ~Dh 2^-24 ~ 8e-6 relative error; so NMSE 1e-9 and max-abs 2e-5 (1 + max |reference gradient|).
template <class Abi>
void compare(const problem& p, float scale, const std::string& what) {
    INFO(what << " abi " << vlat::simd::abi::name(Abi{}) << " B " << p.s.B << " H " << p.s.H << " Tq " << p.s.Tq
              << " Tk " << p.s.Tk << " Dh " << p.s.Dh << (p.interleaved ? " interleaved" : " contiguous") << " pad "
              << p.pad);
    const outputs f = run_fused<Abi>(p, scale), r = run_ref(p, scale);
    const auto fo = gather(p, f.o, p.s.Tq), ro = gather(p, r.o, p.s.Tq);
    CHECK(vlat::test::nmse(fo, ro) < 1e-10);
    CHECK(vlat::test::max_abs_diff(fo, ro) < 2e-5);
    for (std::size_t i = 0; i < p.s.B * p.s.H * p.s.Tq; ++i) {
        INFO("lse row " << i << " fused " << f.lse[i] << " ref " << r.lse[i]);
        if (std::isinf(r.lse[i])) {
            CHECK(f.lse[i] == r.lse[i]);
        } else {
            CHECK(std::fabs(f.lse[i] - r.lse[i]) < 1e-5 * (1 + std::fabs(r.lse[i])));
        }
    }
    const char* names[3] = {"dq", "dk", "dv"};
    const std::vector<float>* fg[3] = {&f.dq, &f.dk, &f.dv};
    const std::vector<float>* rg[3] = {&r.dq, &r.dk, &r.dv};
    for (int g = 0; g < 3; ++g) {
        INFO(names[g]);
        const std::size_t T = g == 0 ? p.s.Tq : p.s.Tk;
        const auto a = gather(p, *fg[g], T), b = gather(p, *rg[g], T);
        double gmax = 0;
        for (float x : b) gmax = std::fmax(gmax, std::fabs(x));
        CHECK(vlat::test::nmse(a, b) < 1e-9);
        CHECK(vlat::test::max_abs_diff(a, b) < 2e-5 * (1 + gmax));
    }
}

template <class... A>
void compare_all(vlat::simd::abi_list<A...>, const problem& p, float scale, const std::string& what) {
    (compare<A>(p, scale, what), ...);
}

const char* kind_name(mask_kind k) {
    return k == mask_kind::none ? "none" : k == mask_kind::causal ? "causal" : "prefix_lm";
}

}  // namespace

TEST_CASE("attention: fused matches the reference for every mask, tail Dh and T", "[kernels][attention]") {
    const std::uint64_t seed = vlat::test::test_seed(300);
    INFO("seed " << seed);
    for (mask_kind kind : {mask_kind::none, mask_kind::causal, mask_kind::prefix_lm})
        for (bool padding : {false, true})
            for (std::size_t T : {1u, 7u, 16u, 17u, 65u})
                for (std::size_t Dh : {1u, 7u, 16u, 32u, 33u, 64u, 128u}) {
                    if (T * Dh > 65 * 64 && Dh != 64) continue;  // keeps the case fast; 65x64 still runs
                    const attention_shape s{2, 2, T, T, Dh};
                    const auto p = make_problem(s, kind, padding, seed + T * 131 + Dh);
                    compare_all(vlat::simd::available_abis{}, p, 1.f / std::sqrt(float(Dh)),
                                std::string(kind_name(kind)) + (padding ? "+padding" : ""));
                }
}

TEST_CASE("attention: cross-attention, strided and contiguous layouts", "[kernels][attention]") {
    const std::uint64_t seed = vlat::test::test_seed(301);
    INFO("seed " << seed);
    struct tq_tk {
        std::size_t tq, tk;
    };
    for (auto [tq, tk] : {tq_tk{8, 80}, tq_tk{1, 63}, tq_tk{15, 7}, tq_tk{70, 17}})
        for (mask_kind kind : {mask_kind::none, mask_kind::causal})
            for (bool interleaved : {true, false}) {
                // Causal with Tq > Tk aligns bottom-right: the first Tq - Tk rows see no key at all.
                const attention_shape s{2, 3, tq, tk, 64};
                const auto p = make_problem(s, kind, tq == 15, seed + tq * 7 + tk, interleaved, interleaved ? 5 : 3);
                compare_all(vlat::simd::available_abis{}, p, 0.125f, std::string("cross ") + kind_name(kind));
            }
}

TEST_CASE("attention: random shapes against the reference", "[kernels][attention]") {
    const std::uint64_t seed = vlat::test::test_seed(302);
    vlat::rng r(seed);
    for (int it = 0; it < 12; ++it) {
        const std::size_t Tq = 1 + r.below(90), Dh = 1 + r.below(130);
        const auto kind = static_cast<mask_kind>(r.below(3));
        const std::size_t Tk = kind == mask_kind::prefix_lm ? Tq : 1 + r.below(90);
        const attention_shape s{1 + r.below(2), 1 + r.below(3), Tq, Tk, Dh};
        INFO("seed " << seed << " iteration " << it);
        const auto p = make_problem(s, kind, r.below(2) == 1, seed + std::uint64_t(it) * 1000, r.below(2) == 1, r.below(4));
        compare<vlat::simd::abi::native>(p, 0.3f + r.uniform(0.f, 0.5f), std::string("random ") + kind_name(kind));
    }
}

TEST_CASE("attention: fully masked rows give o = 0, lse = -inf and zero gradients", "[kernels][attention]") {
    const attention_shape s{2, 1, 9, 9, 16};
    auto p = make_problem(s, mask_kind::none, true, vlat::test::test_seed(303));
    for (std::size_t t = 0; t < 9; ++t) p.valid[t] = 0;  // batch 0: every key is padding
    const outputs f = run_fused<vlat::simd::abi::native>(p, 0.25f);
    for (std::size_t i = 0; i < 9; ++i) {
        CHECK(f.lse[i] == -std::numeric_limits<float>::infinity());
        for (std::size_t d = 0; d < 16; ++d) {
            CHECK(f.o[p.view(f.o.data(), 9).at(0, 0, i) - f.o.data() + d] == 0.f);
            CHECK(f.dq[p.view(f.dq.data(), 9).at(0, 0, i) - f.dq.data() + d] == 0.f);
            CHECK(f.dk[p.view(f.dk.data(), 9).at(0, 0, i) - f.dk.data() + d] == 0.f);
        }
    }
    compare_all(vlat::simd::available_abis{}, p, 0.25f, "batch 0 fully padded");
}

TEST_CASE("attention: prefix-LM follows openpi's cumulative-flag rule", "[kernels][attention]") {
    // ar = [0 0 0 1 0 1 1]: cum = [0 0 0 1 1 2 3]. Prefix tokens 0-2 see only each other; token 3
    // and 4 form a block that sees the prefix and itself; 5 and 6 are causal.
    const std::vector<std::uint8_t> ar{0, 0, 0, 1, 0, 1, 1};
    const std::vector<std::vector<int>> visible{{1, 1, 1, 0, 0, 0, 0}, {1, 1, 1, 0, 0, 0, 0}, {1, 1, 1, 0, 0, 0, 0},
                                                {1, 1, 1, 1, 1, 0, 0}, {1, 1, 1, 1, 1, 0, 0}, {1, 1, 1, 1, 1, 1, 0},
                                                {1, 1, 1, 1, 1, 1, 1}};
    const attention_shape s{1, 1, 7, 7, 1};
    // q = 0 gives uniform attention over the visible keys; v_j = 2^j identifies the set.
    std::vector<float> q(7, 0.f), k(7, 1.f), v(7), o(7), lse(7);
    for (int j = 0; j < 7; ++j) v[j] = float(1 << j);
    attention_mask m;
    m.kind = mask_kind::prefix_lm;
    m.ar_flags = ar.data();
    const auto view = [](auto* p) { return heads_view(p, 7, 1, 1); };
    attention_forward(s, view(q.data()), view(k.data()), view(v.data()), view(o.data()), lse.data(), m, 1.f);
    for (int i = 0; i < 7; ++i) {
        double sum = 0;
        int n = 0;
        for (int j = 0; j < 7; ++j)
            if (visible[i][j]) sum += double(1 << j), ++n;
        INFO("query " << i);
        CHECK(o[i] == Approx(sum / n).epsilon(1e-6));
        CHECK(lse[i] == Approx(std::log(double(n))).epsilon(1e-6));
    }
    // The same mask from precomputed cumulative flags.
    std::vector<std::int32_t> cum(7);
    prefix_lm_cumsum(ar.data(), 1, 7, cum.data());
    attention_mask mc = m;
    mc.ar_flags = nullptr;
    mc.cum = cum.data();
    std::vector<float> o2(7);
    attention_forward(s, view(q.data()), view(k.data()), view(v.data()), view(o2.data()), nullptr, mc, 1.f);
    CHECK(o2 == o);
}

TEST_CASE("attention: bad input raises vlat::error naming the problem", "[kernels][attention]") {
    std::vector<float> x(64, 0.f), lse(8);
    const auto view = [](float* p) { return heads_view(p, 4, 4, 4); };
    attention_mask m;
    m.kind = mask_kind::prefix_lm;
    CHECK_THROWS_WITH(attention_forward({1, 1, 4, 3, 4}, view(x.data()), view(x.data()), view(x.data()),
                                        view(x.data()), lse.data(), m, 1.f),
                      Catch::Contains("prefix_lm mask needs Tq == Tk, got Tq 4, Tk 3"));
    const std::vector<std::int32_t> cum{0, 2, 1, 3};
    m.cum = cum.data();
    CHECK_THROWS_WITH(attention_forward({1, 1, 4, 4, 4}, view(x.data()), view(x.data()), view(x.data()),
                                        view(x.data()), lse.data(), m, 1.f),
                      Catch::Contains("prefix_lm cum decreases at batch 0, token 2"));
    CHECK_THROWS_WITH(attention_backward({1, 1, 4, 4, 4}, view(x.data()), view(x.data()), view(x.data()),
                                         view(x.data()), nullptr, view(x.data()), view(x.data()), view(x.data()),
                                         view(x.data()), {}, 1.f),
                      Catch::Contains("lse (B, H, Tq) is null"));
}

namespace {
// <dO, o(q, k, v)> in double throughout, for the finite-difference check.
double loss_double(const problem& p, const std::vector<double>& q, const std::vector<double>& k,
                   const std::vector<double>& v, float scale) {
    const auto& s = p.s;
    const auto qv = p.view(q.data(), s.Tq), kv = p.view(k.data(), s.Tk), vv = p.view(v.data(), s.Tk);
    const auto dv = p.view(p.dout.data(), s.Tq);
    double L = 0;
    std::vector<double> sc(s.Tk);
    for (std::size_t b = 0; b < s.B; ++b)
        for (std::size_t h = 0; h < s.H; ++h)
            for (std::size_t i = 0; i < s.Tq; ++i) {
                double mx = -INFINITY;
                for (std::size_t j = 0; j < s.Tk; ++j) {
                    sc[j] = -INFINITY;
                    if (!p.mask.allowed(s, b, i, j)) continue;
                    double d = 0;
                    for (std::size_t c = 0; c < s.Dh; ++c) d += qv.at(b, h, i)[c] * kv.at(b, h, j)[c];
                    sc[j] = d * scale;
                    mx = std::fmax(mx, sc[j]);
                }
                if (mx == -INFINITY) continue;
                double z = 0;
                for (std::size_t j = 0; j < s.Tk; ++j) z += std::exp(sc[j] - mx);
                for (std::size_t j = 0; j < s.Tk; ++j) {
                    const double pij = std::exp(sc[j] - mx) / z;
                    for (std::size_t c = 0; c < s.Dh; ++c) L += pij * vv.at(b, h, j)[c] * dv.at(b, h, i)[c];
                }
            }
    return L;
}
}  // namespace

TEST_CASE("attention: 1 and 2 threads give bitwise identical results for every mask", "[kernels][attention][threads]") {
    // Big enough (>= 2^16 multiply-adds) for the (b, h) pairs to be shared out over two threads.
    const attention_shape shapes[] = {{2, 3, 37, 37, 64}, {1, 4, 8, 80, 64}, {3, 2, 21, 45, 40}};
    const mask_kind kinds[] = {mask_kind::none, mask_kind::causal, mask_kind::prefix_lm};
    std::uint64_t seed = 9100;
    for (const attention_shape& s : shapes)
        for (mask_kind kind : kinds)
            for (bool padding : {false, true}) {
                if (kind == mask_kind::prefix_lm && s.Tq != s.Tk) continue;
                for (bool interleaved : {true, false}) {
                    INFO("B " << s.B << " H " << s.H << " Tq " << s.Tq << " Tk " << s.Tk << " Dh " << s.Dh << " mask "
                              << kind_name(kind) << (padding ? " padded" : "") << (interleaved ? " interleaved" : " contiguous"));
                    const problem p = make_problem(s, kind, padding, vlat::test::test_seed(seed++), interleaved, 3);
                    set_default_threads(1);
                    const outputs one = run_fused<vlat::simd::abi::native>(p, 0.125f);
                    set_default_threads(2);
                    const outputs two = run_fused<vlat::simd::abi::native>(p, 0.125f);
                    set_default_threads(1);
                    CHECK(one.o == two.o);
                    CHECK(one.lse == two.lse);
                    CHECK(one.dq == two.dq);
                    CHECK(one.dk == two.dk);
                    CHECK(one.dv == two.dv);
                    compare<vlat::simd::abi::native>(p, 0.125f, "2 threads");
                }
            }
    // A supplied prefix-LM cum that decreases is reported on the caller, not inside a task.
    problem bad = make_problem({2, 2, 40, 40, 64}, mask_kind::prefix_lm, false, vlat::test::test_seed(9200));
    std::vector<std::int32_t> cum(2 * 40);
    for (std::size_t i = 0; i < cum.size(); ++i) cum[i] = std::int32_t(i % 40);
    cum[40 + 17] = -1;
    bad.mask.cum = cum.data();
    set_default_threads(2);
    REQUIRE_THROWS_WITH(run_fused<vlat::simd::abi::native>(bad, 0.125f),
                        Catch::Contains("prefix_lm cum decreases at batch 1, token 17"));
    set_default_threads(1);
}

TEST_CASE("attention: backward matches central finite differences", "[kernels][attention]") {
    // Central differences of the double-precision loss with eps = 1e-4: truncation ~eps^2 |f'''|
    // ~1e-8 and round-off ~1e-16 / eps, both far below the float kernel's gradient error (~1e-6
    // relative), so |fd - grad| <= 1e-4 (1 + |fd|) tests the kernel's backward, not the method.
    const std::uint64_t seed = vlat::test::test_seed(304);
    INFO("seed " << seed);
    for (mask_kind kind : {mask_kind::none, mask_kind::causal, mask_kind::prefix_lm})
        for (const attention_shape& s : {attention_shape{1, 2, 5, 5, 3}, attention_shape{2, 1, 6, 6, 17}}) {
            const auto p = make_problem(s, kind, s.Dh == 17, seed + s.Dh + std::size_t(kind) * 10);
            INFO("mask " << kind_name(kind) << " Dh " << s.Dh);
            const float scale = 0.7f;
            const outputs f = run_fused<vlat::simd::abi::native>(p, scale);
            std::vector<double> q(p.q.begin(), p.q.end()), k(p.k.begin(), p.k.end()), v(p.v.begin(), p.v.end());
            std::vector<double>* xs[3] = {&q, &k, &v};
            const std::vector<float>* gs[3] = {&f.dq, &f.dk, &f.dv};
            for (int which = 0; which < 3; ++which) {
                const std::size_t T = which == 0 ? s.Tq : s.Tk;
                p.for_each(T, [&](std::size_t idx) {
                    const double eps = 1e-4, x0 = (*xs[which])[idx];
                    (*xs[which])[idx] = x0 + eps;
                    const double lp = loss_double(p, q, k, v, scale);
                    (*xs[which])[idx] = x0 - eps;
                    const double lm = loss_double(p, q, k, v, scale);
                    (*xs[which])[idx] = x0;
                    const double fd = (lp - lm) / (2 * eps);
                    INFO("operand " << "qkv"[which] << " index " << idx << " fd " << fd << " grad " << (*gs[which])[idx]);
                    CHECK(std::fabs(fd - (*gs[which])[idx]) <= 1e-4 * (1 + std::fabs(fd)));
                });
            }
        }
}
