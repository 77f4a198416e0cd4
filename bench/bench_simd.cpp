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
#include <memory>
#include <string>

#if defined(VLAT_HAVE_OPENBLAS) && __has_include(<cblas.h>)
#include <cblas.h>
#define VLAT_BENCH_CBLAS 1
#endif

#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/dot.hpp"

namespace {
// Inputs live in 64-byte aligned buffers shared by every impl of one size: the same values at
// the same addresses, because axpy's speed depends on where x and y sit (split stores, 4 KiB
// aliasing between x and y) by more than the differences between implementations.
struct inputs {
    vlat::aligned_buffer<float> a, b;
    inputs(std::size_t n, std::uint64_t seed) : a(n), b(n) {
        vlat::rng r(seed);
        for (auto& x : a) x = r.uniform(-1.f, 1.f);
        for (auto& x : b) x = r.uniform(-1.f, 1.f);
    }
};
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
void register_dot(const std::string& impl, std::shared_ptr<inputs> in, F f) {
    const std::size_t n = in->a.size();
    benchmark::RegisterBenchmark(("dot/" + impl + "/" + std::to_string(n)).c_str(), [n, in, f](benchmark::State& st) {
        for (auto _ : st) benchmark::DoNotOptimize(f(in->a.data(), in->b.data(), n));
        set_counters(st, n, 2 * n * sizeof(float));
    });
}
// y = in->b accumulates across iterations and impls; alpha = 1e-9 keeps it within 1e-2 of its
// start even after 1e7 calls, so no call meets denormals or infinities and all do the same work.
template <class F>
void register_axpy(const std::string& impl, std::shared_ptr<inputs> in, F f) {
    const std::size_t n = in->a.size();
    benchmark::RegisterBenchmark(("axpy/" + impl + "/" + std::to_string(n)).c_str(), [n, in, f](benchmark::State& st) {
        for (auto _ : st) {
            f(1e-9f, in->a.data(), in->b.data(), n);
            benchmark::DoNotOptimize(in->b.data());
            benchmark::ClobberMemory();
        }
        set_counters(st, n, 3 * n * sizeof(float));
    });
}
}  // namespace

int main(int argc, char** argv) {
    using vlat::simd::abi::scalar;
    const std::size_t sizes[] = {256, 4096, 65536};
    for (std::size_t n : sizes) {
        const auto in = std::make_shared<inputs>(n, 1);
        register_dot("vlat", in, [](const float* a, const float* b, std::size_t m) { return vlat::kernels::dot(a, b, m); });
        register_dot("vlat_scalar", in,
                     [](const float* a, const float* b, std::size_t m) { return vlat::kernels::dot<scalar>(a, b, m); });
        register_dot("naive", in, naive_dot);
        register_dot("eigen", in, [](const float* a, const float* b, std::size_t m) {
            Eigen::Map<const Eigen::VectorXf> ea(a, Eigen::Index(m)), eb(b, Eigen::Index(m));
            return ea.dot(eb);
        });
#ifdef VLAT_BENCH_CBLAS
        register_dot("openblas", in, [](const float* a, const float* b, std::size_t m) {
            return cblas_sdot(static_cast<int>(m), a, 1, b, 1);
        });
#endif
    }
    for (std::size_t n : sizes) {
        const auto in = std::make_shared<inputs>(n, 2);
        register_axpy("vlat", in, [](float al, const float* x, float* y, std::size_t m) { vlat::kernels::axpy(al, x, y, m); });
        register_axpy("vlat_scalar", in,
                      [](float al, const float* x, float* y, std::size_t m) { vlat::kernels::axpy<scalar>(al, x, y, m); });
        register_axpy("naive", in, naive_axpy);
        register_axpy("eigen", in, [](float al, const float* x, float* y, std::size_t m) {
            Eigen::Map<const Eigen::VectorXf> ex(x, Eigen::Index(m));
            Eigen::Map<Eigen::VectorXf> ey(y, Eigen::Index(m));
            ey.noalias() += al * ex;
        });
#ifdef VLAT_BENCH_CBLAS
        register_axpy("openblas", in, [](float al, const float* x, float* y, std::size_t m) {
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
