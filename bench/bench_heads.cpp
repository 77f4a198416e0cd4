// bench_heads -- time per predicted chunk (batch 1) for every action head at RefPolicy-S dims
// (DESIGN.md): width 256, 4 heads, MLP 1024, 2 blocks, chunk 8 x 7, 80 conditioning tokens.
// The flow head runs 10 Euler steps with the conditioning keys/values projected once (KV cache)
// and recomputed at every step; masked diffusion runs per decoder and number of steps over
// DIVA's L = 8 VQ tokens (action_tokenizer, 256 codes).
#include <benchmark/benchmark.h>

#include <cstddef>
#include <memory>

#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads.hpp"

namespace {
using namespace vlat;
using namespace vlat::heads;

constexpr std::size_t D = 256, C = 8, A = 7, N_cond = 80, Heads = 4, Mlp = 1024, Blocks = 2;

using flow_t = flow_matching_head<D, C, A, D, Heads, Mlp, Blocks, time_fusion::mlp>;
using flow_ada_t = flow_matching_head<D, C, A, D, Heads, Mlp, Blocks, time_fusion::ada_rms>;
using regression_t = regression_head<D, C, A, D, mlp<D, Mlp, A, gelu_erf>>;
using regression_oft_t = regression_head<D, C, A, D, mlp_resnet<D, Mlp, A, 2>>;
using bin_t = bin_token_head<D, C, A, D>;
using expectation_t = expectation_head<D, C, A, 32, D>;
using xval_t = xval_head<D, C, A, D>;
using fone_t = fone_head<D, C, A, fone_digits<1, 3, 10>, D>;
using tokenizer_t = action_tokenizer<C, A, 8, 256, 32, 64>;
using diffusion_t = masked_diffusion_head<D, tokenizer_t, D, Heads, Mlp, Blocks>;
using latent_t = latent_action_decoder<D, C, A, Heads, 512>;

tensor<float, D> conditioning() {
    tensor<float, D> cond(N_cond);
    rng r(1);
    r.fill_normal(cond.span());
    return cond;
}

template <class H>
std::unique_ptr<H> make_head() {
    auto h = std::make_unique<H>();
    rng r(2);
    h->init(r);
    return h;
}

// Generic: the concept's predict(), one chunk per iteration.
template <class H>
void BM_predict(benchmark::State& state) {
    auto h = make_head<H>();
    const auto cond = conditioning();
    tensor<float, A> chunk(C);
    workspace ws;
    rng r(3);
    h->predict(cond.cview(), chunk.view(), ws, r);  // warm-up: workspace and caches grow once
    ws.reset();
    const auto blocks = ws.block_allocations();
    for (auto _ : state) {
        h->predict(cond.cview(), chunk.view(), ws, r);
        benchmark::DoNotOptimize(chunk.data());
        benchmark::ClobberMemory();
    }
    state.counters["ws_allocs_in_loop"] = double(ws.block_allocations() - blocks);  // expected 0
}

template <class H>
void BM_flow(benchmark::State& state) {
    auto h = make_head<H>();
    h->cfg.num_steps = std::size_t(state.range(1));
    const bool kv_cache = state.range(0) != 0;
    const auto cond = conditioning();
    tensor<float, A> noise(C), chunk(C);
    rng(4).fill_normal(noise.span());
    std::array<typename H::kv_cache, Blocks> kv;
    workspace ws;
    for (auto _ : state) {
        if (kv_cache) h->predict_from_noise(cond.cview(), noise.cview(), chunk.view(), kv, ws);
        else h->predict_uncached(cond.cview(), noise.cview(), chunk.view(), ws);
        benchmark::DoNotOptimize(chunk.data());
        benchmark::ClobberMemory();
    }
    state.SetLabel(kv_cache ? "kv_cache" : "recompute_kv");
}

void BM_masked_diffusion(benchmark::State& state) {
    auto h = make_head<diffusion_t>();
    rng r(5);
    h->codec.init(r);
    decode_options o;
    o.strategy = static_cast<unmask_strategy>(state.range(0));
    o.steps = std::size_t(state.range(1));
    o.groups = std::size_t(state.range(1));
    const auto cond = conditioning();
    tensor<float, A> chunk(C);
    workspace ws;
    for (auto _ : state) {
        h->predict_with(cond.cview(), chunk.view(), o, ws);
        benchmark::DoNotOptimize(chunk.data());
        benchmark::ClobberMemory();
    }
    const char* names[] = {"PD", "STU", "SGU"};
    state.SetLabel(names[state.range(0)]);
}

void BM_tokenizer_encode_decode(benchmark::State& state) {
    auto t = make_head<tokenizer_t>();
    tensor<float, A> chunk(C), out(C);
    rng(6).fill_uniform(chunk.span(), -1.f, 1.f);
    std::int32_t ids[8];
    workspace ws;
    for (auto _ : state) {
        t->encode(chunk.cview(), ids, ws);
        t->decode(ids, out.view(), ws);
        benchmark::DoNotOptimize(out.data());
    }
}

}  // namespace

// range(0): 1 = KV cache, 0 = recompute; range(1): Euler steps.
BENCHMARK_TEMPLATE(BM_flow, flow_t)->ArgNames({"kv", "steps"})->Args({1, 10})->Args({0, 10})->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_flow, flow_ada_t)->ArgNames({"kv", "steps"})->Args({1, 10})->Args({0, 10})->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, regression_t)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, regression_oft_t)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, bin_t)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, expectation_t)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, xval_t)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, fone_t)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_predict, latent_t)->Unit(benchmark::kMicrosecond);
// range(0): 0 PD, 1 STU, 2 SGU; range(1): STU steps / SGU groups (L = 8 tokens).
BENCHMARK(BM_masked_diffusion)
    ->ArgNames({"decoder", "steps"})
    ->Args({0, 1})
    ->Args({1, 2})
    ->Args({1, 4})
    ->Args({1, 8})
    ->Args({2, 2})
    ->Args({2, 4})
    ->Args({2, 8})
    ->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_tokenizer_encode_decode)->Unit(benchmark::kMicrosecond);

BENCHMARK_MAIN();
