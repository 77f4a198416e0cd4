// bench_layers -- transformer_block forward and backward at RefPolicy-S shapes (DESIGN.md: D 256,
// 4 heads, MLP 1024, GELU(tanh), pre-LayerNorm, 80 tokens, batch 1 and 32), with GFLOP/s and the
// share of a measured single-core FMA peak; beside it the same block forward written with Eigen
// (GEMMs by Eigen, attention per head), validated against vlat once outside the timed loops.
//
// FLOPs per token (T tokens per sequence), counting one FMA as 2:
//   forward:  q, k, v, out projections 8 D^2 + MLP 4 D M + attention scores and mix 4 T D
//   backward: twice the GEMM work for dx and dW (16 D^2 + 8 D M) + attention 10 T D
//             (score recompute, dV, dP, dQ, dK)
// Norms, GELU and softmax are not counted. The peak is fma_peak: NAcc independent register
// accumulators of the native SIMD width, 2 * lanes FLOP per FMA, no memory traffic.
#include <benchmark/benchmark.h>

#include <cmath>
#include <ctime>
#include <cstdio>
#include <string>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "fma_peak.hpp"
#include "vlat/layers/transformer_block.hpp"

// After vlat: vlat's x86 vec header includes <immintrin.h> under GCC's -Wmaybe-uninitialized
// suppression (GCC 12 false positives in avx512fintrin.h, GCC bug 105593), which Eigen's GEBP
// kernel would otherwise trigger here.
#include <Eigen/Core>

namespace {
using vlat::bench::fma_chain;
using vlat::bench::measure_peak_gflops;
using vlat::bench::peak_flops_per_call;
using vlat::bench::peak_iters;
using vlat::bench::thread_seconds;

constexpr std::size_t D = 256, H = 4, M = 1024, T = 80;
using cfg = vlat::block_config<D, H, M, vlat::gelu_tanh>;
using block = vlat::transformer_block<cfg>;

double forward_flops(std::size_t B) { return double(B * T) * (8.0 * D * D + 4.0 * D * M + 4.0 * T * D); }
double backward_flops(std::size_t B) { return double(B * T) * (16.0 * D * D + 8.0 * D * M + 10.0 * T * D); }

// Seconds of CPU time of this thread: the machine is shared, so wall time would charge other
// processes' work to ours. Google Benchmark's rate counters use CPU time as well.

// ---- FMA peak --------------------------------------------------------------------------------------
double g_peak_gflops = 0;

void set_counters(benchmark::State& st, double flops) {
    st.counters["GFLOP/s"] = benchmark::Counter(flops, benchmark::Counter::kIsIterationInvariantRate);
    st.counters["flop"] = flops;
    st.counters["peak_GFLOP/s"] = g_peak_gflops;
}
void set_peak_share(benchmark::State& st, double flops, double seconds_per_iter) {
    st.counters["%peak"] = 100.0 * flops / seconds_per_iter * 1e-9 / g_peak_gflops;
}

struct fixture {
    block b;
    std::vector<float> x, y, dy, dx;
    vlat::workspace ws;
    std::size_t batch;
    explicit fixture(std::size_t B) : batch(B) {
        vlat::rng r(2024);
        b.init(r);
        x.resize(B * T * D);
        y.resize(x.size());
        dy.resize(x.size());
        dx.resize(x.size());
        r.fill_uniform(x, -1.f, 1.f);
        r.fill_uniform(dy, -1.f, 1.f);
    }
    block::context ctx() const {
        block::context c;
        c.batch = batch;
        return c;
    }
    void forward(block::cache& c) {
        b.forward(vlat::matrix_view<const float, D>(x.data(), batch * T), ctx(), vlat::matrix_view<float, D>(y.data(), batch * T),
                  c, ws);
    }
};

void bm_fma_peak(benchmark::State& st) {
    for (auto _ : st) {
        auto s = fma_chain(peak_iters);
        benchmark::DoNotOptimize(s);
    }
    st.counters["GFLOP/s"] = benchmark::Counter(peak_flops_per_call(), benchmark::Counter::kIsIterationInvariantRate);
}

void bm_block_forward(benchmark::State& st) {
    const auto B = static_cast<std::size_t>(st.range(0));
    fixture f(B);
    block::cache c;
    f.forward(c);  // warm-up: the workspace grows once, then reset() reuses one block
    double total = 0;
    std::size_t n = 0;
    for (auto _ : st) {
        const double t0 = thread_seconds();
        f.ws.reset();
        f.forward(c);
        benchmark::DoNotOptimize(f.y.data());
        benchmark::ClobberMemory();
        total += thread_seconds() - t0;
        ++n;
    }
    set_counters(st, forward_flops(B));
    set_peak_share(st, forward_flops(B), total / double(n));
}

void bm_block_backward(benchmark::State& st) {
    const auto B = static_cast<std::size_t>(st.range(0));
    fixture f(B);
    block::cache c;
    f.ws.reset();
    f.forward(c);  // backward releases its own scratch, so the cache stays valid across iterations
    double total = 0;
    std::size_t n = 0;
    for (auto _ : st) {
        const double t0 = thread_seconds();
        f.b.backward(c, vlat::matrix_view<const float, D>(f.dy.data(), B * T), vlat::matrix_view<float, D>(f.dx.data(), B * T),
                     block::context_grad{}, f.ws);
        benchmark::DoNotOptimize(f.dx.data());
        benchmark::ClobberMemory();
        total += thread_seconds() - t0;
        ++n;
    }
    set_counters(st, backward_flops(B));
    set_peak_share(st, backward_flops(B), total / double(n));
}

// ---- Eigen peer: the same block forward -------------------------------------------------------------
using rmat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using cmap = Eigen::Map<const rmat>;

struct eigen_block {
    rmat wq, wk, wv, wo, w1, w2;
    Eigen::RowVectorXf bq, bk, bv, bo, b1, b2, g1, be1, g2, be2;
    explicit eigen_block(const block& b) {
        auto mat = [](const auto& p, std::size_t r, std::size_t c) { return rmat(cmap(p.value.data(), Eigen::Index(r), Eigen::Index(c))); };
        auto vecf = [](const auto& p) {
            return Eigen::RowVectorXf(Eigen::Map<const Eigen::RowVectorXf>(p.value.data(), Eigen::Index(p.size())));
        };
        wq = mat(b.attn.q_proj.weight, D, D), wk = mat(b.attn.k_proj.weight, D, D), wv = mat(b.attn.v_proj.weight, D, D);
        wo = mat(b.attn.out_proj.weight, D, D), w1 = mat(b.ffn.fc1.weight, M, D), w2 = mat(b.ffn.fc2.weight, D, M);
        bq = vecf(b.attn.q_proj.bias), bk = vecf(b.attn.k_proj.bias), bv = vecf(b.attn.v_proj.bias), bo = vecf(b.attn.out_proj.bias);
        b1 = vecf(b.ffn.fc1.bias), b2 = vecf(b.ffn.fc2.bias);
        g1 = vecf(b.norm1.norm.weight), be1 = vecf(b.norm1.norm.bias), g2 = vecf(b.norm2.norm.weight), be2 = vecf(b.norm2.norm.bias);
    }
    static rmat layer_norm(const rmat& x, const Eigen::RowVectorXf& g, const Eigen::RowVectorXf& b) {
        rmat y(x.rows(), x.cols());
        for (Eigen::Index r = 0; r < x.rows(); ++r) {
            const float mu = x.row(r).mean();
            const float var = (x.row(r).array() - mu).square().mean();
            y.row(r) = ((x.row(r).array() - mu) / std::sqrt(var + 1e-5f)).matrix().cwiseProduct(g) + b;
        }
        return y;
    }
    // x: (B*T, D) -> y: (B*T, D)
    rmat forward(const rmat& x, std::size_t B) const {
        const Eigen::Index n = x.rows(), Dh = D / H;
        rmat h = layer_norm(x, g1, be1);
        rmat q = (h * wq.transpose()).rowwise() + bq, k = (h * wk.transpose()).rowwise() + bk, v = (h * wv.transpose()).rowwise() + bv;
        rmat att(n, Eigen::Index(D));
        const float scale = 1.f / std::sqrt(float(Dh));
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t hh = 0; hh < H; ++hh) {
                const auto r0 = Eigen::Index(b * T), c0 = Eigen::Index(hh) * Dh;
                rmat s = q.block(r0, c0, T, Dh) * k.block(r0, c0, T, Dh).transpose() * scale;
                for (Eigen::Index i = 0; i < s.rows(); ++i) {
                    s.row(i) = (s.row(i).array() - s.row(i).maxCoeff()).exp().matrix();
                    s.row(i) /= s.row(i).sum();
                }
                att.block(r0, c0, T, Dh) = s * v.block(r0, c0, T, Dh);
            }
        rmat x1 = x + ((att * wo.transpose()).rowwise() + bo);
        rmat a = (layer_norm(x1, g2, be2) * w1.transpose()).rowwise() + b1;
        a = a.unaryExpr([](float z) {
            return 0.5f * z * (1.f + std::tanh(0.7978845608028654f * (z + 0.044715f * z * z * z)));
        });
        return x1 + ((a * w2.transpose()).rowwise() + b2);
    }
};

void bm_block_forward_eigen(benchmark::State& st) {
    const auto B = static_cast<std::size_t>(st.range(0));
    fixture f(B);
    eigen_block e(f.b);
    const rmat x = cmap(f.x.data(), Eigen::Index(B * T), Eigen::Index(D));
    {  // validation once, outside the timed loop
        block::cache c;
        f.forward(c);
        const rmat y = e.forward(x, B);
        const float err = (y - cmap(f.y.data(), y.rows(), y.cols())).cwiseAbs().maxCoeff();
        if (!(err < 1e-3f)) {  // float32 with different summation orders over depth-1024 dots
            st.SkipWithError(("Eigen peer disagrees with vlat: max abs diff " + std::to_string(err)).c_str());
            return;
        }
    }
    double total = 0;
    std::size_t n = 0;
    for (auto _ : st) {
        const double t0 = thread_seconds();
        rmat y = e.forward(x, B);
        benchmark::DoNotOptimize(y.data());
        benchmark::ClobberMemory();
        total += thread_seconds() - t0;
        ++n;
    }
    set_counters(st, forward_flops(B));
    set_peak_share(st, forward_flops(B), total / double(n));
}

}  // namespace

int main(int argc, char** argv) {
    g_peak_gflops = measure_peak_gflops();
    benchmark::RegisterBenchmark("fma_peak/native", bm_fma_peak);
    for (long B : {1L, 32L}) {
        const std::string b = "/B" + std::to_string(B) + "_T80";
        benchmark::RegisterBenchmark(("block_forward/vlat" + b).c_str(), bm_block_forward)->Arg(B)->Unit(benchmark::kMillisecond)->MinTime(0.5);
        benchmark::RegisterBenchmark(("block_forward/eigen" + b).c_str(), bm_block_forward_eigen)->Arg(B)->Unit(benchmark::kMillisecond)->MinTime(0.5);
        benchmark::RegisterBenchmark(("block_backward/vlat" + b).c_str(), bm_block_backward)->Arg(B)->Unit(benchmark::kMillisecond)->MinTime(0.5);
    }
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::AddCustomContext("fma_peak_GFLOP/s", std::to_string(g_peak_gflops));
    benchmark::AddCustomContext("shape", "D 256, 4 heads, MLP 1024, GELU(tanh), pre-LayerNorm, T 80");
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
