// bench_simd -- dot product: vlat (native vec ABI and scalar ABI) beside Eigen, same inputs.
// Names follow <op>/<impl>/<n>.
#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <string>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/kernels/dot.hpp"

namespace {
std::vector<float> make(std::size_t n, std::uint64_t seed) {
    vlat::rng r(seed);
    std::vector<float> v(n);
    for (auto& x : v) x = r.uniform(-1.f, 1.f);
    return v;
}
void set_counters(benchmark::State& st, std::size_t n) {
    st.counters["GFLOP/s"] = benchmark::Counter(2.0 * double(n), benchmark::Counter::kIsIterationInvariantRate);
    st.SetBytesProcessed(static_cast<int64_t>(st.iterations()) * int64_t(2 * n * sizeof(float)));
}
}  // namespace

int main(int argc, char** argv) {
    for (std::size_t n : {256u, 4096u, 65536u}) {
        const std::string sz = std::to_string(n);
        benchmark::RegisterBenchmark(("dot/vlat/" + sz).c_str(), [n](benchmark::State& st) {
            auto a = make(n, 1), b = make(n, 2);
            for (auto _ : st) benchmark::DoNotOptimize(vlat::kernels::dot(a.data(), b.data(), n));
            set_counters(st, n);
        });
        benchmark::RegisterBenchmark(("dot/naive/" + sz).c_str(), [n](benchmark::State& st) {
            auto a = make(n, 1), b = make(n, 2);
            for (auto _ : st) benchmark::DoNotOptimize(vlat::kernels::dot<vlat::simd::abi::scalar>(a.data(), b.data(), n));
            set_counters(st, n);
        });
        benchmark::RegisterBenchmark(("dot/eigen/" + sz).c_str(), [n](benchmark::State& st) {
            auto a = make(n, 1), b = make(n, 2);
            Eigen::Map<const Eigen::VectorXf> ea(a.data(), Eigen::Index(n)), eb(b.data(), Eigen::Index(n));
            for (auto _ : st) benchmark::DoNotOptimize(ea.dot(eb));
            set_counters(st, n);
        });
    }
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
