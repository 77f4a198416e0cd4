// bench_gemm -- SGEMM: vlat beside Eigen, OpenBLAS and oneDNN (when found) in one binary, with a
// measured FMA peak so "% of peak" comes from this machine in this run.
// Names: <op>/<impl>/<M>/<N>/<K>/threads:<t>, op in gemm_nn, gemm_nt, gemm_tn; impl in vlat,
// eigen, openblas, onednn, naive (ref::gemm); fma_peak/vlat/threads:<t> is the register-only peak;
// pool_run and pool_pingpong time the hand-off to a second thread (below).
// Counters (wall-clock, over the timed loop): GFLOP/s (2 M N K per call), pct_peak (of the
// fma_peak measured at start-up with the same thread count), GB/s of weights (op(B), N x K
// floats) for M = 1; for one thread also cpu_GFLOP/s, cpu_pct_peak and cpu_GB/s, per CPU-second
// of the calling thread (robust to time slicing on a shared machine).
// OpenBLAS reads OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE at load time; for its own best kernel run
//   env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE ./bench_gemm
#include <benchmark/benchmark.h>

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

#include <time.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/arch/cpu_relax.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/thread_pool.hpp"

#if defined(VLAT_HAVE_OPENBLAS)
#include <cblas.h>
#if !defined(OPENBLAS_VERSION)
#error "bench_gemm: cblas.h is not OpenBLAS's (openblas_set_num_threads is needed)"
#endif
#endif
#if defined(VLAT_HAVE_ONEDNN)
#include <oneapi/dnnl/dnnl.h>
#endif
#if defined(_OPENMP)
#include <omp.h>
#endif

namespace {

using vlat::kernels::transpose;

// ------------------------------------------------------------------------------------------------
// FMA peak: 24 independent accumulator chains (> 2 ports x 4 cycles latency) of register-only
// FMAs, x = x * m + s, no loads or stores in the loop.
using V = vlat::simd::vec<float>;
constexpr int peak_chains = 24;

[[gnu::noinline]] float fma_loop(long iters, float seed) {
    V acc[peak_chains];
    for (int i = 0; i < peak_chains; ++i) acc[i] = V::broadcast(seed + float(i));
    const V m = V::broadcast(0.9999f), s = V::broadcast(1e-4f);
    for (long it = 0; it < iters; ++it) {
#pragma GCC unroll 24
        for (int i = 0; i < peak_chains; ++i) acc[i] = fma(acc[i], m, s);
    }
    V t = acc[0];
    for (int i = 1; i < peak_chains; ++i) t = t + acc[i];
    return reduce_add(t);
}
constexpr double flops_per_iter = 2.0 * peak_chains * V::lanes;

vlat::kernels::thread_pool& pool(int threads) {
    static std::unique_ptr<vlat::kernels::thread_pool> pools[3];
    if (!pools[threads]) pools[threads] = std::make_unique<vlat::kernels::thread_pool>(std::size_t(threads));
    return *pools[threads];
}

// CPU time of the calling thread: on a shared machine, single-thread rates per CPU-second are
// immune to time slicing (the wall-clock rates are reported beside them).
double thread_cpu_seconds() {
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

// One timed round of `iters` loop iterations on every thread; returns wall-clock FLOP/s and,
// for one thread, FLOP per CPU-second in *cpu_rate.
double fma_round(int threads, long iters, double* cpu_rate = nullptr) {
    std::vector<float> sink(static_cast<std::size_t>(threads));
    const double c0 = thread_cpu_seconds();
    const auto t0 = std::chrono::steady_clock::now();
    pool(threads).run(std::size_t(threads), [&](std::size_t t) { sink[t] = fma_loop(iters, float(t)); });
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (cpu_rate) *cpu_rate = flops_per_iter * double(iters) / (thread_cpu_seconds() - c0);
    benchmark::DoNotOptimize(sink.data());
    return flops_per_iter * double(iters) * threads / s;
}

double measured_peak[3] = {0, 0, 0};  // wall-clock FLOP/s, measured in main() before the benchmarks
double measured_peak_cpu = 0;         // one thread, FLOP per CPU-second

void measure_peaks() {
    for (int t : {1, 2}) {
        fma_round(t, 1'000'000);  // warm-up (clocks, thread start)
        for (int r = 0; r < 5; ++r) {
            double cpu = 0;
            measured_peak[t] = std::max(measured_peak[t], fma_round(t, 4'000'000, t == 1 ? &cpu : nullptr));
            measured_peak_cpu = std::max(measured_peak_cpu, cpu);
        }
    }
}

void bm_fma_peak(benchmark::State& st, int threads) {
    const long iters = 200'000;
    const auto t0 = std::chrono::steady_clock::now();
    for (auto _ : st) benchmark::DoNotOptimize(fma_round(threads, iters));
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    st.counters["GFLOP/s"] = flops_per_iter * double(iters) * threads * double(st.iterations()) / secs * 1e-9;
}

// ------------------------------------------------------------------------------------------------
enum class impl { vlat, eigen, openblas, onednn, naive };

// Tile study (AVX-512 builds): the same driver with other register tiles / blocks, registered as
// gemm_nn_tiles/vlat_<mr>x<nr>_kc<kc>[_ar]/<M>/<N>/<K>/threads:1 (ar = A panel L1-resident).
#if defined(VLAT_SIMD_AVX512)
template <std::size_t MR, std::size_t NV, std::size_t KC, std::size_t MC, std::size_t NC, bool AR>
struct tile_variant : vlat::kernels::gemm_traits<vlat::simd::abi::avx512> {
    static constexpr std::size_t mr = MR, nr_vecs = NV, nr = NV * lanes, kc = KC, mc = MC, nc = NC;
    static constexpr bool a_resident = AR;
};
template <class Tr>
void bm_tile(benchmark::State& st, std::size_t n) {
    vlat::rng r(42);
    vlat::aligned_buffer<float> A(n * n), B(n * n), C(n * n);
    for (float& x : A) x = r.uniform(-1.f, 1.f);
    for (float& x : B) x = r.uniform(-1.f, 1.f);
    const double c0 = thread_cpu_seconds();
    const auto t0 = std::chrono::steady_clock::now();
    for (auto _ : st) {
        vlat::kernels::gemm_tiled<Tr>(transpose::no, transpose::no, n, n, n, 1.f, A.data(), n, B.data(), n, 0.f,
                                      C.data(), n, pool(1));
        benchmark::ClobberMemory();
    }
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double flops = 2.0 * double(n) * double(n) * double(n) * double(st.iterations());
    st.counters["GFLOP/s"] = flops / secs * 1e-9;
    st.counters["cpu_GFLOP/s"] = flops / (thread_cpu_seconds() - c0) * 1e-9;
    st.counters["cpu_pct_peak"] = 100.0 * flops / (thread_cpu_seconds() - c0) / measured_peak_cpu;
}
template <class Tr>
void add_tile(const char* name) {
    for (std::size_t n : {256u, 512u, 1024u, 2048u}) {
        const std::string full = std::string("gemm_nn_tiles/") + name + "/" + std::to_string(n) + "/" +
                                 std::to_string(n) + "/" + std::to_string(n) + "/threads:1";
        benchmark::RegisterBenchmark(full.c_str(), bm_tile<Tr>, n)->UseRealTime()->Unit(benchmark::kMicrosecond);
    }
}
void add_tile_study() {
    add_tile<tile_variant<14, 2, 256, 336, 2048, false>>("vlat_14x32_kc256_nc2048");
    add_tile<tile_variant<12, 2, 256, 336, 2048, false>>("vlat_12x32_kc256_nc2048");
    add_tile<tile_variant<8, 3, 192, 320, 2048, false>>("vlat_8x48_kc192_nc2048");
    add_tile<tile_variant<6, 4, 128, 240, 1024, true>>("vlat_6x64_kc128_nc1024_ar");
    add_tile<tile_variant<6, 4, 128, 240, 1024, false>>("vlat_6x64_kc128_nc1024");
    add_tile<tile_variant<6, 4, 256, 240, 1024, false>>("vlat_6x64_kc256_nc1024");
    add_tile<tile_variant<6, 4, 256, 240, 1024, true>>("vlat_6x64_kc256_nc1024_ar");
    add_tile<tile_variant<6, 4, 256, 240, 512, true>>("vlat_6x64_kc256_nc512_ar");
    add_tile<tile_variant<6, 4, 256, 240, 256, true>>("vlat_6x64_kc256_nc256_ar");
    add_tile<tile_variant<6, 4, 384, 240, 512, true>>("vlat_6x64_kc384_nc512_ar");
}
#else
void add_tile_study() {}
#endif
const char* impl_name(impl i) {
    switch (i) {
        case impl::vlat: return "vlat";
        case impl::eigen: return "eigen";
        case impl::openblas: return "openblas";
        case impl::onednn: return "onednn";
        case impl::naive: return "naive";
    }
    return "?";
}

struct shape {
    transpose ta, tb;
    std::size_t M, N, K;
};
const char* op_name(const shape& s) {
    if (s.ta == transpose::no) return s.tb == transpose::no ? "gemm_nn" : "gemm_nt";
    return s.tb == transpose::no ? "gemm_tn" : "gemm_tt";
}

void set_threads(impl i, int threads) {
    switch (i) {
        case impl::eigen: Eigen::setNbThreads(threads); break;
#if defined(VLAT_HAVE_OPENBLAS)
        case impl::openblas: openblas_set_num_threads(threads); break;
#endif
#if defined(_OPENMP)
        case impl::onednn: omp_set_num_threads(threads); break;
#endif
        default: break;
    }
}

using rmat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// C = op(A) op(B) with beta = 0 through the chosen implementation.
void call(impl i, const shape& s, const float* A, std::size_t lda, const float* B, std::size_t ldb, float* C,
          int threads) {
    const auto m = Eigen::Index(s.M), n = Eigen::Index(s.N), k = Eigen::Index(s.K);
    const bool at = s.ta == transpose::yes, bt = s.tb == transpose::yes;
    switch (i) {
        case impl::vlat:
            vlat::kernels::gemm(s.ta, s.tb, s.M, s.N, s.K, 1.f, A, lda, B, ldb, 0.f, C, s.N, pool(threads));
            break;
        case impl::naive: vlat::kernels::ref::gemm(s.ta, s.tb, s.M, s.N, s.K, 1.f, A, lda, B, ldb, 0.f, C, s.N); break;
        case impl::eigen: {
            Eigen::Map<rmat> c(C, m, n);
            const Eigen::Map<const rmat> a(A, at ? k : m, at ? m : k), b(B, bt ? n : k, bt ? k : n);
            if (!at && !bt) c.noalias() = a * b;
            else if (!at && bt) c.noalias() = a * b.transpose();
            else if (at && !bt) c.noalias() = a.transpose() * b;
            else c.noalias() = a.transpose() * b.transpose();
            break;
        }
#if defined(VLAT_HAVE_OPENBLAS)
        case impl::openblas:
            cblas_sgemm(CblasRowMajor, at ? CblasTrans : CblasNoTrans, bt ? CblasTrans : CblasNoTrans, int(s.M),
                        int(s.N), int(s.K), 1.f, A, int(lda), B, int(ldb), 0.f, C, int(s.N));
            break;
#endif
#if defined(VLAT_HAVE_ONEDNN)
        case impl::onednn:
            dnnl_sgemm(at ? 'T' : 'N', bt ? 'T' : 'N', dnnl_dim_t(s.M), dnnl_dim_t(s.N), dnnl_dim_t(s.K), 1.f, A,
                       dnnl_dim_t(lda), B, dnnl_dim_t(ldb), 0.f, C, dnnl_dim_t(s.N));
            break;
#endif
        default: break;
    }
}

void bm_gemm(benchmark::State& st, impl which, shape s, int threads) {
    const bool at = s.ta == transpose::yes, bt = s.tb == transpose::yes;
    const std::size_t lda = at ? s.M : s.K, ldb = bt ? s.K : s.N;
    vlat::rng r(42);
    vlat::aligned_buffer<float> A(s.M * s.K), B(s.K * s.N), C(s.M * s.N);
    for (float& x : A) x = r.uniform(-1.f, 1.f);
    for (float& x : B) x = r.uniform(-1.f, 1.f);
    set_threads(which, threads);

    // Validate once, outside the timed loop: 64 sampled entries against a double dot product;
    // float accumulation over K terms of |a b| <= 1 stays within (K + 2) 2^-24 K.
    call(which, s, A.data(), lda, B.data(), ldb, C.data(), threads);
    for (int t = 0; t < 64; ++t) {
        const std::size_t i = r.below(std::uint32_t(s.M)), j = r.below(std::uint32_t(s.N));
        double want = 0;
        for (std::size_t p = 0; p < s.K; ++p)
            want += double(at ? A[p * lda + i] : A[i * lda + p]) * double(bt ? B[j * ldb + p] : B[p * ldb + j]);
        if (std::fabs(want - double(C[i * s.N + j])) > double(s.K + 2) * std::ldexp(1.0, -24) * double(s.K)) {
            st.SkipWithError("result does not match the double-precision reference");
            return;
        }
    }

    const double c0 = thread_cpu_seconds();
    const auto t0 = std::chrono::steady_clock::now();
    for (auto _ : st) {
        call(which, s, A.data(), lda, B.data(), ldb, C.data(), threads);
        benchmark::DoNotOptimize(C.data());
        benchmark::ClobberMemory();
    }
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double cpu_secs = thread_cpu_seconds() - c0;
    const double flops = 2.0 * double(s.M) * double(s.N) * double(s.K) * double(st.iterations());
    st.counters["GFLOP/s"] = flops / secs * 1e-9;
    st.counters["pct_peak"] = 100.0 * flops / secs / measured_peak[threads];
    if (threads == 1) {  // every implementation runs on the calling thread when given one thread
        st.counters["cpu_GFLOP/s"] = flops / cpu_secs * 1e-9;
        st.counters["cpu_pct_peak"] = 100.0 * flops / cpu_secs / measured_peak_cpu;
        if (s.M == 1)
            st.counters["cpu_GB/s"] = double(s.N * s.K * sizeof(float)) * double(st.iterations()) / cpu_secs * 1e-9;
    }
    if (s.M == 1) st.counters["GB/s"] = double(s.N * s.K * sizeof(float)) * double(st.iterations()) / secs * 1e-9;
}

std::vector<impl> peers() {
    std::vector<impl> v{impl::vlat, impl::eigen};
#if defined(VLAT_HAVE_OPENBLAS)
    v.push_back(impl::openblas);
#endif
#if defined(VLAT_HAVE_ONEDNN)
    v.push_back(impl::onednn);
#endif
    return v;
}

void add(impl i, const shape& s, int threads) {
#if !defined(_OPENMP)
    if (threads > 1 && (i == impl::eigen || i == impl::onednn)) return;  // no OpenMP: no thread control
#endif
    const std::string name = std::string(op_name(s)) + "/" + impl_name(i) + "/" + std::to_string(s.M) + "/" +
                             std::to_string(s.N) + "/" + std::to_string(s.K) + "/threads:" + std::to_string(threads);
    benchmark::RegisterBenchmark(name.c_str(), bm_gemm, i, s, threads)->UseRealTime()->Unit(benchmark::kMicrosecond);
}

// The cost of handing work to the second thread, which bounds two-thread speed-ups of the short
// GEMMs of batch-1 inference (about 150 per policy chunk).
//   pool_run/vlat/threads:2        one thread_pool::run of two empty tasks, issue to return
//   pool_pingpong/atomic/threads:2 the floor: two threads spinning on two atomics, one
//                                  round trip of a cache line each way per iteration
void bm_pool_run(benchmark::State& st) {
    auto& p = pool(2);
    std::atomic<std::size_t> hits{0};
    for (auto _ : st) p.run(2, [&](std::size_t) { hits.fetch_add(1, std::memory_order_relaxed); });
    if (hits.load() != 2 * std::size_t(st.iterations())) st.SkipWithError("pool_run: a task was lost");
}
void bm_pool_pingpong(benchmark::State& st) {
    alignas(64) std::atomic<std::uint64_t> ping{0};
    alignas(64) std::atomic<std::uint64_t> pong{0};
    std::atomic<bool> stop{false};
    std::thread partner([&] {
        std::uint64_t seen = 0;
        while (!stop.load(std::memory_order_relaxed)) {
            const std::uint64_t g = ping.load(std::memory_order_acquire);
            if (g == seen) {
                vlat::kernels::arch::cpu_relax();
                continue;
            }
            seen = g;
            pong.store(g, std::memory_order_release);
        }
    });
    std::uint64_t i = 0;
    for (auto _ : st) {
        ping.store(++i, std::memory_order_release);
        while (pong.load(std::memory_order_acquire) != i) vlat::kernels::arch::cpu_relax();
    }
    stop.store(true);
    partner.join();
}

}  // namespace

int main(int argc, char** argv) {
    for (int t : {1, 2})
        benchmark::RegisterBenchmark(("fma_peak/vlat/threads:" + std::to_string(t)).c_str(), bm_fma_peak, t)
            ->UseRealTime();
    const transpose N = transpose::no, T = transpose::yes;
    // Square shapes, every op.
    for (std::size_t n : {64u, 128u, 256u, 512u, 1024u, 2048u})
        for (auto [ta, tb] : {std::pair{N, N}, {N, T}, {T, N}})
            for (int t : {1, 2}) {
                for (impl i : peers()) add(i, {ta, tb, n, n, n}, t);
                if (n <= 256 && t == 1 && ta == N && tb == N) add(impl::naive, {ta, tb, n, n, n}, t);
            }
    // Policy shapes: M rows (batch x tokens) through a (K -> N) layer, forward (NT: x W^T) and NN.
    for (std::size_t m : {1u, 8u, 16u, 80u, 640u, 2560u})
        for (std::size_t n : {256u, 1024u})
            for (std::size_t k : {256u, 1024u})
                for (auto [ta, tb] : {std::pair{N, T}, {N, N}})
                    for (int t : {1, 2})
                        for (impl i : peers()) add(i, {ta, tb, m, n, k}, t);

    add_tile_study();
    benchmark::RegisterBenchmark("pool_run/vlat/threads:2", bm_pool_run)->UseRealTime()->Unit(benchmark::kNanosecond);
    benchmark::RegisterBenchmark("pool_pingpong/atomic/threads:2", bm_pool_pingpong)
        ->UseRealTime()
        ->Unit(benchmark::kNanosecond);

    measure_peaks();
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::AddCustomContext("fma_peak_gflops_1thread", std::to_string(measured_peak[1] * 1e-9));
    benchmark::AddCustomContext("fma_peak_gflops_2threads", std::to_string(measured_peak[2] * 1e-9));
    benchmark::AddCustomContext("fma_peak_gflops_per_cpu_second", std::to_string(measured_peak_cpu * 1e-9));
#if defined(VLAT_HAVE_OPENBLAS)
    benchmark::AddCustomContext("openblas_config", openblas_get_config());
    benchmark::AddCustomContext("openblas_corename", openblas_get_corename());
#endif
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
