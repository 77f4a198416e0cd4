// bench_elementwise -- row softmax, LayerNorm forward and GELU (tanh) at policy shapes
// (80 x 256: one RefPolicy-S backbone pass; 640 x 1024: a training batch of MLP activations):
// vlat's vector kernels beside the ref/ loops and Eigen 3.4 array expressions, same inputs.
// Names: <op>/<impl>/<N>/<C>; counters: GB/s (bytes read + written once) and Gelem/s.
// GCC 12 warns falsely inside its AVX-512 intrinsics (bug 105593) when Eigen's packet code is
// instantiated here; the warning is attributed to the instantiation, so it is silenced file-wide.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif

#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/kernels/activation.hpp"
#include "vlat/kernels/norm.hpp"
#include "vlat/kernels/softmax.hpp"

namespace {

namespace k = vlat::kernels;
using rowmat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

std::vector<float> make(std::size_t n, std::uint64_t seed) {
    vlat::rng r(seed);
    std::vector<float> v(n);
    for (auto& x : v) x = r.normal(0.f, 2.f);
    return v;
}

void counters(benchmark::State& st, std::size_t elems, std::size_t bytes_per_elem) {
    st.counters["GB/s"] = benchmark::Counter(double(elems * bytes_per_elem) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    st.counters["Gelem/s"] = benchmark::Counter(double(elems) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

std::string name(const char* op, const char* impl, std::size_t N, std::size_t C) {
    std::string s = op;
    s += '/';
    s += impl;
    s += '/';
    s += std::to_string(N);
    s += '/';
    s += std::to_string(C);
    return s;
}

void register_shape(std::size_t N, std::size_t C) {
    const std::size_t n = N * C;
    // ---- softmax
    benchmark::RegisterBenchmark(name("softmax", "vlat", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 1), y = x;
        for (auto _ : st) {
            k::softmax_rows({x.data(), N, C}, {y.data(), N, C});
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    benchmark::RegisterBenchmark(name("softmax", "ref", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 1), y = x;
        for (auto _ : st) {
            k::ref::softmax_rows({x.data(), N, C}, {y.data(), N, C});
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    benchmark::RegisterBenchmark(name("softmax", "eigen", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 1), y = x;
        Eigen::Map<const rowmat> ex(x.data(), Eigen::Index(N), Eigen::Index(C));
        Eigen::Map<rowmat> ey(y.data(), Eigen::Index(N), Eigen::Index(C));
        for (auto _ : st) {
            ey = (ex.colwise() - ex.rowwise().maxCoeff()).array().exp();
            ey.array().colwise() /= ey.rowwise().sum().array();
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    // ---- layer norm (affine)
    benchmark::RegisterBenchmark(name("layer_norm", "vlat", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 2), y = x, g = make(C, 3), b = make(C, 4);
        std::vector<float> mu(N), rs(N);
        for (auto _ : st) {
            k::layer_norm_forward({x.data(), N, C}, g.data(), b.data(), 1e-5f, {y.data(), N, C}, mu.data(), rs.data());
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    benchmark::RegisterBenchmark(name("layer_norm", "ref", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 2), y = x, g = make(C, 3), b = make(C, 4);
        std::vector<float> mu(N), rs(N);
        for (auto _ : st) {
            k::ref::layer_norm_forward({x.data(), N, C}, g.data(), b.data(), 1e-5f, {y.data(), N, C}, mu.data(), rs.data());
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    benchmark::RegisterBenchmark(name("layer_norm", "eigen", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 2), y = x, g = make(C, 3), b = make(C, 4);
        Eigen::Map<const rowmat> ex(x.data(), Eigen::Index(N), Eigen::Index(C));
        Eigen::Map<rowmat> ey(y.data(), Eigen::Index(N), Eigen::Index(C));
        Eigen::Map<const Eigen::RowVectorXf> eg(g.data(), Eigen::Index(C)), eb(b.data(), Eigen::Index(C));
        Eigen::VectorXf mu(N), rs(N);
        for (auto _ : st) {
            mu = ex.rowwise().mean();
            ey = ex.colwise() - mu;
            rs = (ey.array().square().rowwise().mean() + 1e-5f).rsqrt();
            ey.array().colwise() *= rs.array();
            ey.array().rowwise() *= eg.array();
            ey.array().rowwise() += eb.array();
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    // ---- GELU (tanh)
    benchmark::RegisterBenchmark(name("gelu_tanh", "vlat", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 5), y = x;
        for (auto _ : st) {
            k::gelu_tanh_forward(x.data(), y.data(), n);
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    benchmark::RegisterBenchmark(name("gelu_tanh", "ref", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 5), y = x;
        for (auto _ : st) {
            k::ref::gelu_tanh_forward(x.data(), y.data(), n);
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
    benchmark::RegisterBenchmark(name("gelu_tanh", "eigen", N, C).c_str(), [=](benchmark::State& st) {
        auto x = make(n, 5), y = x;
        Eigen::Map<const Eigen::ArrayXf> ex(x.data(), Eigen::Index(n));
        Eigen::Map<Eigen::ArrayXf> ey(y.data(), Eigen::Index(n));
        for (auto _ : st) {
            ey = 0.5f * ex * (1.f + (0.7978845608028654f * (ex + 0.044715f * ex.cube())).tanh());
            benchmark::ClobberMemory();
        }
        counters(st, n, 8);
    });
}

}  // namespace

int main(int argc, char** argv) {
    register_shape(80, 256);
    register_shape(640, 1024);
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
