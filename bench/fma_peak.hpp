// bench/fma_peak.hpp -- the register-only FMA peak loop and thread CPU time shared by the
// benchmark binaries that report "% of peak" from a peak measured in the same run.
#pragma once

#include <benchmark/benchmark.h>
#include <time.h>

#include <algorithm>
#include <cstddef>

#include "vlat/kernels/simd/vec.hpp"

namespace vlat::bench {

inline double thread_seconds() {
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

inline constexpr std::size_t n_acc = 12;  // > FMA latency (4) x ports (2): keeps both pipes busy on x86
inline constexpr std::size_t peak_iters = 1 << 16;

template <class V = simd::native_vec>
V fma_chain(std::size_t iters) {
    V acc[n_acc];
    for (std::size_t i = 0; i < n_acc; ++i) acc[i] = V::broadcast(1e-3f * float(i));
    const V a = V::broadcast(0.999f), b = V::broadcast(1e-4f);
    for (std::size_t it = 0; it < iters; ++it)
        for (std::size_t i = 0; i < n_acc; ++i) acc[i] = fma(acc[i], a, b);
    V s = acc[0];
    for (std::size_t i = 1; i < n_acc; ++i) s = s + acc[i];
    return s;
}

inline double peak_flops_per_call() {
    return 2.0 * double(simd::native_vec::lanes) * double(n_acc) * double(peak_iters);
}

// Best of 5 repetitions of 40 calls, GFLOP/s per thread-CPU-second (robust to a shared machine).
inline double measure_peak_gflops() {
    double best = 0;
    for (int rep = 0; rep < 5; ++rep) {
        const double t0 = thread_seconds();
        constexpr int calls = 40;
        for (int c = 0; c < calls; ++c) {
            auto s = fma_chain(peak_iters);
            benchmark::DoNotOptimize(s);
        }
        best = std::max(best, calls * peak_flops_per_call() / (thread_seconds() - t0) * 1e-9);
    }
    return best;
}

}  // namespace vlat::bench
