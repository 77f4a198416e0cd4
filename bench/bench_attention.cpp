// bench_attention -- fused attention (kernels/attention.hpp) against a naive unfused version in the
// same binary: S = Q K^T per head via kernels::gemm, masked row softmax (kernels::softmax_rows),
// O = P V via kernels::gemm (backward: the five GEMMs and the softmax backward). H = 4, Dh = 64,
// T in {8, 80, 256, 1024}, masks none / causal / prefix_lm / padding.
// Names: attention_fwd/<impl>/<T>/<Dh>/<mask>, attention_bwd/<impl>/<T>/<Dh>/<mask>, fma_peak/<impl>.
// Counters: GFLOP/s with FLOPs = 4 T^2 Dh H forward (two T x T x Dh products) and 8 T^2 Dh H
// backward (four), counted dense whatever the mask; pct_peak divides by the FMA peak measured by
// this binary at start-up (the same loop as fma_peak/vlat), so % of peak comes from this run.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <ctime>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/kernels/attention.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/softmax.hpp"

namespace {

using namespace vlat::kernels;
using V = vlat::simd::native_vec;

// Register-only FMA loop: 16 independent accumulators (> latency 4 x 2 ports), n iterations.
// Returns a value that depends on every accumulator so nothing is dead.
float fma_loop(std::size_t n) {
    V acc[16];
    for (int i = 0; i < 16; ++i) acc[i] = V::broadcast(0.001f * float(i));
    const V a = V::broadcast(0.999999f), b = V::broadcast(1e-7f);
    for (std::size_t it = 0; it < n; ++it) {
        for (int i = 0; i < 16; ++i) acc[i] = fma(acc[i], a, b);
        benchmark::ClobberMemory();
    }
    V s = acc[0];
    for (int i = 1; i < 16; ++i) s = s + acc[i];
    return reduce_add(s);
}
constexpr double fma_loop_flops(std::size_t n) { return double(n) * 16 * 2 * V::lanes; }

// Thread CPU time, the clock Google Benchmark's rates use by default: on a shared machine wall
// time includes the time other processes held the core.
double thread_seconds() {
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

double measured_peak_gflops = 0;
double measure_peak() {
    double best = 0;
    for (int rep = 0; rep < 5; ++rep) {
        const std::size_t n = 20'000'000;
        const double t0 = thread_seconds();
        benchmark::DoNotOptimize(fma_loop(n));
        best = std::max(best, fma_loop_flops(n) / (thread_seconds() - t0) * 1e-9);
    }
    return best;
}

struct problem {
    attention_shape s;
    std::vector<float> q, k, v, o, lse, dout, dq, dk, dv;
    std::vector<std::uint8_t> ar, valid;
    std::vector<std::int32_t> cum;
    attention_mask mask;
    std::size_t ld() const { return s.H * s.Dh; }
    strided4<float> view(std::vector<float>& x) { return heads_view(x.data(), s.Tq, s.Dh, ld()); }
};

std::vector<float> normal(std::size_t n, std::uint64_t seed) {
    vlat::rng r(seed);
    std::vector<float> x(n);
    for (auto& e : x) e = r.normal(0.f, 1.f);
    return x;
}

problem make(std::size_t T, std::size_t Dh, const std::string& mask) {
    problem p;
    p.s = {1, 4, T, T, Dh};
    const std::size_t n = T * p.ld();
    p.q = normal(n, 1), p.k = normal(n, 2), p.v = normal(n, 3), p.dout = normal(n, 4);
    p.o.assign(n, 0.f), p.dq.assign(n, 0.f), p.dk.assign(n, 0.f), p.dv.assign(n, 0.f);
    p.lse.assign(p.s.H * T, 0.f);
    if (mask == "causal") p.mask.kind = mask_kind::causal;
    if (mask == "prefix_lm") {
        // openpi layout: a bidirectional prefix over the first 80% of tokens, then causal actions.
        p.mask.kind = mask_kind::prefix_lm;
        p.ar.assign(T, 0);
        for (std::size_t t = T * 4 / 5; t < T; ++t) p.ar[t] = 1;
        p.mask.ar_flags = p.ar.data();
        // Cumulative flags once per problem, so the naive path's mask test is O(1) per score.
        p.cum.resize(T);
        prefix_lm_cumsum(p.ar.data(), 1, T, p.cum.data());
        p.mask.cum = p.cum.data();
    }
    if (mask == "padding") {
        p.valid.assign(T, 1);
        for (std::size_t t = T - T / 8; t < T; ++t) p.valid[t] = 0;  // the last eighth is padding
        p.mask.key_valid = p.valid.data();
    }
    return p;
}

// Naive unfused attention: per head, materialised scores, mask, softmax, then P V.
struct naive {
    std::vector<float> p, dp;  // (H, T, T)
    void forward(problem& x, float scale) {
        const auto& s = x.s;
        const std::size_t T = s.Tq, ld = x.ld();
        p.resize(s.H * T * T);
        for (std::size_t h = 0; h < s.H; ++h) {
            float* P = p.data() + h * T * T;
            gemm(transpose::no, transpose::yes, T, T, s.Dh, scale, x.q.data() + h * s.Dh, ld, x.k.data() + h * s.Dh,
                 ld, 0.f, P, T);
            for (std::size_t i = 0; i < T; ++i)
                for (std::size_t j = 0; j < T; ++j)
                    if (!x.mask.allowed(s, 0, i, j)) P[i * T + j] = -std::numeric_limits<float>::infinity();
            softmax_rows({P, T, T}, {P, T, T});
            gemm(transpose::no, transpose::no, T, s.Dh, T, 1.f, P, T, x.v.data() + h * s.Dh, ld, 0.f,
                 x.o.data() + h * s.Dh, ld);
        }
    }
    void backward(problem& x, float scale) {
        const auto& s = x.s;
        const std::size_t T = s.Tq, ld = x.ld();
        dp.resize(s.H * T * T);
        for (std::size_t h = 0; h < s.H; ++h) {
            const float* P = p.data() + h * T * T;
            float* dP = dp.data() + h * T * T;
            const std::size_t c = h * s.Dh;
            gemm(transpose::yes, transpose::no, T, s.Dh, T, 1.f, P, T, x.dout.data() + c, ld, 0.f, x.dv.data() + c, ld);
            gemm(transpose::no, transpose::yes, T, T, s.Dh, 1.f, x.dout.data() + c, ld, x.v.data() + c, ld, 0.f, dP, T);
            softmax_rows_backward({P, T, T}, {dP, T, T}, {dP, T, T});
            gemm(transpose::no, transpose::no, T, s.Dh, T, scale, dP, T, x.k.data() + c, ld, 0.f, x.dq.data() + c, ld);
            gemm(transpose::yes, transpose::no, T, s.Dh, T, scale, dP, T, x.q.data() + c, ld, 0.f, x.dk.data() + c, ld);
        }
    }
};

// GFLOP/s from Google Benchmark's CPU time; pct_peak from the same thread-CPU clock the peak was
// measured with (t0: thread_seconds() before the timed loop).
void counters(benchmark::State& st, double flops, double t0) {
    const double secs = thread_seconds() - t0;
    st.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    st.counters["pct_peak"] = 100.0 * flops * double(st.iterations()) * 1e-9 / secs / measured_peak_gflops;
}

}  // namespace

int main(int argc, char** argv) {
    measured_peak_gflops = measure_peak();
    benchmark::RegisterBenchmark("fma_peak/vlat", [](benchmark::State& st) {
        const std::size_t n = 1'000'000;
        for (auto _ : st) benchmark::DoNotOptimize(fma_loop(n));
        st.counters["GFLOP/s"] = benchmark::Counter(fma_loop_flops(n) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    });
    const std::size_t Dh = 64;
    for (std::size_t T : {8u, 80u, 256u, 1024u})
        for (const char* mask : {"none", "causal", "prefix_lm", "padding"}) {
            std::string tail = "/";  // appended piecewise: GCC 12 -Wrestrict misfires on "/" + std::string
            tail += std::to_string(T);
            tail += '/';
            tail += std::to_string(Dh);
            tail += '/';
            tail += mask;
            const double fwd_flops = 4.0 * double(T) * double(T) * double(Dh) * 4;
            const float scale = 1.f / std::sqrt(float(Dh));
            benchmark::RegisterBenchmark(("attention_fwd/vlat" + tail).c_str(), [=](benchmark::State& st) {
                problem p = make(T, Dh, mask);
                const double t0 = thread_seconds();
                for (auto _ : st) {
                    attention_forward(p.s, p.view(p.q), p.view(p.k), p.view(p.v), p.view(p.o), p.lse.data(), p.mask,
                                      scale);
                    benchmark::ClobberMemory();
                }
                counters(st, fwd_flops, t0);
            });
            benchmark::RegisterBenchmark(("attention_fwd/naive" + tail).c_str(), [=](benchmark::State& st) {
                problem p = make(T, Dh, mask);
                naive nv;
                const double t0 = thread_seconds();
                for (auto _ : st) {
                    nv.forward(p, scale);
                    benchmark::ClobberMemory();
                }
                counters(st, fwd_flops, t0);
            });
            benchmark::RegisterBenchmark(("attention_bwd/vlat" + tail).c_str(), [=](benchmark::State& st) {
                problem p = make(T, Dh, mask);
                attention_forward(p.s, p.view(p.q), p.view(p.k), p.view(p.v), p.view(p.o), p.lse.data(), p.mask, scale);
                const double t0 = thread_seconds();
                for (auto _ : st) {
                    attention_backward(p.s, p.view(p.q), p.view(p.k), p.view(p.v), p.view(p.o), p.lse.data(),
                                       p.view(p.dout), p.view(p.dq), p.view(p.dk), p.view(p.dv), p.mask, scale);
                    benchmark::ClobberMemory();
                }
                counters(st, 2 * fwd_flops, t0);
            });
            benchmark::RegisterBenchmark(("attention_bwd/naive" + tail).c_str(), [=](benchmark::State& st) {
                problem p = make(T, Dh, mask);
                naive nv;
                nv.forward(p, scale);
                const double t0 = thread_seconds();
                for (auto _ : st) {
                    nv.backward(p, scale);
                    benchmark::ClobberMemory();
                }
                counters(st, 2 * fwd_flops, t0);
            });
        }
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::AddCustomContext("fma_peak_gflops", std::to_string(measured_peak_gflops));
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
