// bench_simd -- dot (s = sum_i a_i b_i) and axpy (y += alpha x) over float vectors, vlat beside
// its peers on identical inputs. Names follow <op>/<impl>/<n>:
//   vlat         kernels::dot / axpy on the native ABI of this build (-march)
//   vlat_scalar  the same kernels on the scalar ABI (what a build without SIMD flags runs)
//   naive        a plain loop (for dot a serial float reduction the compiler may not reorder)
//   eigen        Eigen::Map dot / noalias() +=
//   openblas     cblas_sdot / cblas_saxpy (when CMake found BLAS and cblas.h is available)
// Sizes: 256 (a policy's D), 4096 (an MLP row of RefPolicy-S times 4), 65536 (out of L1).
// Counters: GFLOP/s (2n flops per call for both ops) and bytes/s (2n floats read for dot; 2n read
// + n written for axpy).
#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#if defined(VLAT_HAVE_OPENBLAS) && __has_include(<cblas.h>)
#include <cblas.h>
#define VLAT_BENCH_CBLAS 1
#endif

#include "vlat/core/rng.hpp"
#include "vlat/kernels/dot.hpp"

namespace {
std::vector<float> make(std::size_t n, std::uint64_t seed) {
    vlat::rng r(seed);
    std::vector<float> v(n);
    for (auto& x : v) x = r.uniform(-1.f, 1.f);
    return v;
}
void set_counters(benchmark::State& st, std::size_t n, std::size_t bytes_per_call) {
    st.counters["GFLOP/s"] = benchmark::Counter(2.0 * double(n), benchmark::Counter::kIsIterationInvariantRate);
    st.SetBytesProcessed(static_cast<int64_t>(st.iterations()) * static_cast<int64_t>(bytes_per_call));
}

float naive_dot(const float* a, const float* b, std::size_t n) {
    float s = 0.f;
    for (std::size_t i = 0; i < n; ++i) s += a[i] * b[i];
    return s;
}
void naive_axpy(float alpha, const float* x, float* y, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) y[i] += alpha * x[i];
}

template <class F>
void register_dot(const std::string& impl, std::size_t n, F f) {
    benchmark::RegisterBenchmark(("dot/" + impl + "/" + std::to_string(n)).c_str(), [n, f](benchmark::State& st) {
        const auto a = make(n, 1), b = make(n, 2);
        for (auto _ : st) benchmark::DoNotOptimize(f(a.data(), b.data(), n));
        set_counters(st, n, 2 * n * sizeof(float));
    });
}
// y accumulates across iterations; alpha = 1e-9 keeps it within 1e-2 of its start even after
// 1e7 calls, so no call meets denormals or infinities and every call does the same work.
template <class F>
void register_axpy(const std::string& impl, std::size_t n, F f) {
    benchmark::RegisterBenchmark(("axpy/" + impl + "/" + std::to_string(n)).c_str(), [n, f](benchmark::State& st) {
        const auto x = make(n, 3);
        auto y = make(n, 4);
        for (auto _ : st) {
            f(1e-9f, x.data(), y.data(), n);
            benchmark::DoNotOptimize(y.data());
            benchmark::ClobberMemory();
        }
        set_counters(st, n, 3 * n * sizeof(float));
    });
}
}  // namespace

int main(int argc, char** argv) {
    using vlat::simd::abi::scalar;
    for (std::size_t n : {std::size_t{256}, std::size_t{4096}, std::size_t{65536}}) {
        register_dot("vlat", n, [](const float* a, const float* b, std::size_t m) { return vlat::kernels::dot(a, b, m); });
        register_dot("vlat_scalar", n,
                     [](const float* a, const float* b, std::size_t m) { return vlat::kernels::dot<scalar>(a, b, m); });
        register_dot("naive", n, naive_dot);
        register_dot("eigen", n, [](const float* a, const float* b, std::size_t m) {
            Eigen::Map<const Eigen::VectorXf> ea(a, Eigen::Index(m)), eb(b, Eigen::Index(m));
            return ea.dot(eb);
        });
#ifdef VLAT_BENCH_CBLAS
        register_dot("openblas", n, [](const float* a, const float* b, std::size_t m) {
            return cblas_sdot(static_cast<int>(m), a, 1, b, 1);
        });
#endif
    }
    for (std::size_t n : {std::size_t{256}, std::size_t{4096}, std::size_t{65536}}) {
        register_axpy("vlat", n, [](float al, const float* x, float* y, std::size_t m) { vlat::kernels::axpy(al, x, y, m); });
        register_axpy("vlat_scalar", n,
                      [](float al, const float* x, float* y, std::size_t m) { vlat::kernels::axpy<scalar>(al, x, y, m); });
        register_axpy("naive", n, naive_axpy);
        register_axpy("eigen", n, [](float al, const float* x, float* y, std::size_t m) {
            Eigen::Map<const Eigen::VectorXf> ex(x, Eigen::Index(m));
            Eigen::Map<Eigen::VectorXf> ey(y, Eigen::Index(m));
            ey.noalias() += al * ex;
        });
#ifdef VLAT_BENCH_CBLAS
        register_axpy("openblas", n, [](float al, const float* x, float* y, std::size_t m) {
            cblas_saxpy(static_cast<int>(m), al, x, 1, y, 1);
        });
#endif
    }
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
