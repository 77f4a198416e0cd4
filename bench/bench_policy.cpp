// bench_policy -- RefPolicy-S (DESIGN.md) chunk latency and training throughput, vlat beside LibTorch.
//
// RefPolicy-S: one 64x64 RGB frame as 64 patches of 8x8x3 -> D = 256, 16 instruction tokens
// (80 backbone tokens), 4 pre-LayerNorm blocks (4 heads, MLP 1024, GELU erf), final LayerNorm;
// flow head (heads::flow_matching_head): chunk 8 x 7, width 256, 2 blocks of self-attention over
// the 8 action tokens + cross-attention to the 80 backbone tokens + MLP 1024 (GELU tanh), 10 Euler
// steps, the cross-attention keys/values projected once per chunk. Batch 1, random weights.
//
// policy_chunk/<impl>/threads:<n>   one chunk (backbone once + 10 velocity evaluations)
// policy_train/<impl>/B32/threads:<n>  one training step at batch 32 (forward, flow-matching loss,
//                                   backward, AdamW); counter samples/s
// policy_part/vlat/{backbone,head_10_steps}/threads:<n>  the two parts of a chunk alone
// policy_optim/<impl>/adamw/threads:<n>  one AdamW step over RefPolicy-S's parameters, gradients
//                                   fixed (the optimizer part of policy_train); counter params
// actalign_chunk/{flow,actalign}    one chunk of the actalign example's policy (70 tokens, CLS
//                                   repeated to the chunk of 16) through policy::predict: the plain
//                                   flow policy, and the policy member of an ActAlign model (the
//                                   alignment module is not called at inference)
// actalign_train/{flow,actalign}/B16  one forward + backward of the same model at batch 16: the
//                                   flow loss alone, and L_flow + 0.1 L_align (shared decoder)
// fma_peak/native                    register-only FMA loop (the machine's single-core peak)
// The LibTorch model is the same architecture in torch::nn modules with the same parameter names;
// at start-up the vlat weights are copied into it and both chunks are computed from the same
// noise: their max difference is printed in the context (chunk_max_abs_diff) and the binary exits
// non-zero above 1e-3, so the two sides provably compute the same function. LibTorch also reuses
// the projected keys/values across the 10 steps, and runs under torch::NoGradGuard.
// FLOPs count 2 per multiply-add of every matrix product (projections, MLPs, QK^T, PV, patch
// embedding); norms, activations and softmax are not counted.
#include <benchmark/benchmark.h>
#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "vlat/heads/flow_matching.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "fma_peak.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/recipes/actalign.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/train/optim.hpp"

#if defined(VLAT_HAVE_LIBTORCH)
#include <torch/torch.h>
#endif

namespace {
using vlat::bench::fma_chain;
using vlat::bench::measure_peak_gflops;
using vlat::bench::peak_flops_per_call;
using vlat::bench::peak_iters;
using vlat::bench::thread_seconds;

constexpr std::size_t D = 256, H = 4, M = 1024, L = 4, n_text = 16, C = 8, A = 7, vocab = 64;
using bb_cfg = vlat::policies::backbone_config<D, H, M, L, n_text, 0, 1, false, true, vlat::gelu_erf, 64, 8, 0>;
using backbone_t = vlat::policies::backbone<bb_cfg>;
using head_t = vlat::heads::flow_matching_head<D, C, A, D, H, M, 2>;
constexpr std::size_t T = backbone_t::T;  // 80
static_assert(T == 80, "RefPolicy-S has 80 backbone tokens");
constexpr std::size_t n_steps = 10;

struct ref_policy {
    backbone_t backbone{vocab};
    head_t head;
    template <class F>
    void visit_params(F&& f) {
        vlat::visit_prefixed("backbone", backbone, f);
        vlat::visit_prefixed("head", head, f);
    }
};

// ---- FLOPs ------------------------------------------------------------------------------------------
double backbone_flops(double B) {
    const double d = D, t = T, m = M;
    const double patch = 2.0 * 64 * 192 * d;
    const double block = 2.0 * t * (4 * d * d + 2 * d * m) + 2.0 * 2 * t * t * d;
    return B * (patch + L * block);
}
double head_step_flops(double B) {
    const double d = D, c = C, m = M, a = A, tc = T;
    const double embed = 2.0 * c * a * d + 2.0 * c * 2 * d * d + 2.0 * c * d * d;
    const double block = 2.0 * c * 4 * d * d + 2.0 * 2 * c * c * d  // self-attention
                         + 2.0 * c * 2 * d * d + 2.0 * 2 * c * tc * d  // cross q, out + QK^T, PV
                         + 2.0 * c * 2 * d * m;                      // MLP
    return B * (embed + 2 * block + 2.0 * c * d * a);
}
double kv_flops(double B) { return B * 2 * (2.0 * T * 2 * D * D); }
double chunk_flops() { return backbone_flops(1) + kv_flops(1) + n_steps * head_step_flops(1); }
// Training: forward of backbone + one velocity evaluation (K/V inside), backward ~ 2x forward.
double train_flops(double B) { return 3.0 * (backbone_flops(B) + kv_flops(B) + head_step_flops(B)); }

// Untimed steps before a training benchmark's loop. The first step grows the workspace block by
// block, the second coalesces the blocks into one fresh allocation and touches it, so only from the
// third on is a step in its steady state (no allocation, no first-touch page faults). LibTorch gets
// the same two steps (its caching allocator and autograd graph settle likewise).
template <class F>
void warm_up(F&& step) {
    for (int i = 0; i < 2; ++i) step();
}

// ---- FMA peak ---------------------------------------------------------------------------------------
double g_peak_gflops = 0;

void bm_fma_peak(benchmark::State& st) {
    for (auto _ : st) {
        auto s = fma_chain(peak_iters);
        benchmark::DoNotOptimize(s);
    }
    st.counters["GFLOP/s"] = benchmark::Counter(peak_flops_per_call(), benchmark::Counter::kIsIterationInvariantRate);
}

void set_chunk_counters(benchmark::State& st, double flops, std::size_t threads) {
    st.counters["GFLOP/s"] = benchmark::Counter(flops, benchmark::Counter::kIsIterationInvariantRate);
    st.counters["MFLOP"] = flops * 1e-6;
    // % of the single-core peak times the thread count.
    st.counters["%peak"] = benchmark::Counter(100.0 * flops * 1e-9 / (g_peak_gflops * double(threads)),
                                              benchmark::Counter::kIsIterationInvariantRate);
}

// ---- inputs -----------------------------------------------------------------------------------------
struct inputs {
    std::size_t B;
    std::vector<float> image;              // (B, 64*64*3) HWC in [0, 1]
    std::vector<std::int32_t> text;        // (B*16)
    std::vector<float> noise;              // (B*C, A)
    std::vector<float> target;             // (B*C, A) action chunks
    explicit inputs(std::size_t b, std::uint64_t seed) : B(b), image(b * backbone_t::image_dim), text(b * n_text),
                                                          noise(b * C * A), target(b * C * A) {
        vlat::rng r(seed);
        r.fill_uniform(image, 0.f, 1.f);
        for (auto& t : text) t = std::int32_t(2 + r.below(vocab - 2));
        r.fill_normal(noise);
        r.fill_uniform(target, -1.f, 1.f);
    }
    backbone_t::input bb_input() const {
        backbone_t::input in;
        in.batch = B;
        in.image = {image.data(), B};
        in.text = text;
        return in;
    }
};

const ref_policy& shared_policy() {
    static const ref_policy p = [] {
        ref_policy q;
        vlat::rng r(2024);
        q.backbone.init(r);
        q.head.init(r);
        return q;
    }();
    return p;
}

// One chunk: backbone forward, K/V projection once, 10 Euler steps.
void vlat_chunk(const ref_policy& p, const inputs& x, std::array<head_t::kv_cache, 2>& kv, std::vector<float>& chunk,
                vlat::workspace& ws) {
    ws.reset();
    backbone_t::cache c;
    p.backbone.forward(x.bb_input(), c, ws);
    p.head.predict_from_noise(c.out, {x.noise.data(), x.B * C}, {chunk.data(), x.B * C}, kv, ws);
}

void bm_chunk_vlat(benchmark::State& st) {
    const auto threads = std::size_t(st.range(0));
    vlat::kernels::set_default_threads(threads);
    const auto& p = shared_policy();
    inputs x(1, 7);
    std::array<head_t::kv_cache, 2> kv;
    std::vector<float> chunk(C * A);
    vlat::workspace ws;
    vlat_chunk(p, x, kv, chunk, ws);
    for (auto _ : st) {
        vlat_chunk(p, x, kv, chunk, ws);
        benchmark::DoNotOptimize(chunk.data());
    }
    set_chunk_counters(st, chunk_flops(), threads);
    vlat::kernels::set_default_threads(1);
}

// The chunk's two parts alone (single thread): the backbone forward, and the head's K/V
// projection + 10 Euler steps from a fixed backbone output.
void bm_part_backbone(benchmark::State& st) {
    const auto threads = std::size_t(st.range(0));
    vlat::kernels::set_default_threads(threads);
    const auto& p = shared_policy();
    inputs x(1, 7);
    vlat::workspace ws;
    for (auto _ : st) {
        ws.reset();
        backbone_t::cache c;
        p.backbone.forward(x.bb_input(), c, ws);
        benchmark::DoNotOptimize(c.out.data());
    }
    set_chunk_counters(st, backbone_flops(1), threads);
    vlat::kernels::set_default_threads(1);
}
void bm_part_head(benchmark::State& st) {
    const auto threads = std::size_t(st.range(0));
    const auto& p = shared_policy();
    inputs x(1, 7);
    vlat::workspace ws;
    backbone_t::cache c;
    p.backbone.forward(x.bb_input(), c, ws);
    std::vector<float> cond(c.out.data(), c.out.data() + T * D), chunk(C * A);
    std::array<head_t::kv_cache, 2> kv;
    vlat::workspace hws;
    vlat::kernels::set_default_threads(threads);
    for (auto _ : st) {
        hws.reset();
        p.head.predict_from_noise({cond.data(), T}, {x.noise.data(), C}, {chunk.data(), C}, kv, hws);
        benchmark::DoNotOptimize(chunk.data());
    }
    set_chunk_counters(st, kv_flops(1) + n_steps * head_step_flops(1), threads);
    vlat::kernels::set_default_threads(1);
}

// ---- ActAlign: the example's policy with and without the alignment module ----------------------
namespace aa {
constexpr std::size_t D = 128, C = 16;
using bb_cfg = vlat::policies::backbone_config<D, 4, 4 * D, 2, 20, 1, C, true, false, vlat::gelu_erf, 64, 16, 8>;
using head_t = vlat::heads::flow_matching_head<D, C, 7, D, 4, 4 * D, 2, vlat::heads::time_fusion::mlp,
                                               vlat::heads::flow_mlp_decoder<D, D, 7>>;
using policy_t = vlat::policies::policy<vlat::policies::backbone<bb_cfg>, head_t>;
using model_t = vlat::recipes::actalign<policy_t>;

std::unique_ptr<model_t> make(bool align) {
    auto m = std::make_unique<model_t>(vlat::policies::world_tokenizer(),
                                       vlat::recipes::actalign_config{.align = align, .share_decoder = true, .lambda = 0.1f});
    vlat::rng r(5);
    m->init(r);
    return m;
}
policy_t::batch batch(std::size_t B) {
    policy_t::batch b;
    b.resize(B);
    vlat::rng r(6);
    r.fill_uniform(b.image, 0.f, 1.f);
    r.fill_uniform(b.wrist, 0.f, 1.f);
    r.fill_normal(b.proprio);
    r.fill_uniform(b.actions, -1.f, 1.f);
    for (std::size_t i = 0; i < b.text.size(); ++i) {
        b.text[i] = std::int32_t(2 + i % 20);
        b.text_valid[i] = 1;
    }
    return b;
}
}  // namespace aa

void bm_actalign_chunk(benchmark::State& st) {
    const auto m = aa::make(st.range(0) != 0);
    const auto b = aa::batch(1);
    std::vector<float> chunk(aa::C * 7);
    vlat::workspace ws;
    vlat::rng r(3);
    m->policy.predict(b, {chunk.data(), aa::C}, ws, r, 0.f);
    for (auto _ : st) {
        ws.reset();
        m->policy.predict(b, {chunk.data(), aa::C}, ws, r, 0.f);
        benchmark::DoNotOptimize(chunk.data());
    }
    std::size_t n = 0;
    m->policy.visit_params([&](std::string_view, auto& q) { n += q.value.size(); });
    st.counters["inference_params"] = double(n);
}
void bm_actalign_train(benchmark::State& st) {
    auto m = aa::make(st.range(0) != 0);
    const auto b = aa::batch(16);
    vlat::workspace ws;
    vlat::rng r(4);
    auto step = [&] {
        vlat::zero_grad(*m);
        ws.reset();
        return m->loss_and_backward(b, ws, r).total;
    };
    warm_up(step);
    for (auto _ : st) benchmark::DoNotOptimize(step());
    std::size_t n = 0;
    m->visit_params([&](std::string_view, auto& q) { n += q.value.size(); });
    st.counters["trained_params"] = double(n);
    st.counters["samples/s"] = benchmark::Counter(16.0, benchmark::Counter::kIsIterationInvariantRate);
}

struct vlat_trainer {
    ref_policy p = shared_policy();
    vlat::train::adamw opt{p, vlat::train::adamw_config{.lr = 1e-4}};
    vlat::workspace ws;
    vlat::rng r{11};
    std::vector<float> dcond;
    float step(const inputs& x) {
        vlat::zero_grad(p);
        ws.reset();
        backbone_t::cache c;
        p.backbone.forward(x.bb_input(), c, ws);
        head_t::cache hc;
        const float loss = p.head.loss(c.out, {x.target.data(), x.B * C}, hc, ws, r);
        dcond.assign(x.B * T * D, 0.f);
        p.head.backward(hc, {dcond.data(), x.B * T}, ws);
        p.backbone.backward(c, {dcond.data(), x.B * T}, ws);
        opt.step(p);
        return loss;
    }
};

void bm_train_vlat(benchmark::State& st) {
    const auto threads = std::size_t(st.range(0));
    vlat::kernels::set_default_threads(threads);
    constexpr std::size_t B = 32;
    inputs x(B, 9);
    auto tr = std::make_unique<vlat_trainer>();
    warm_up([&] { tr->step(x); });
    for (auto _ : st) benchmark::DoNotOptimize(tr->step(x));
    st.counters["samples/s"] = benchmark::Counter(double(B), benchmark::Counter::kIsIterationInvariantRate);
    st.counters["GFLOP/s"] = benchmark::Counter(train_flops(B), benchmark::Counter::kIsIterationInvariantRate);
    vlat::kernels::set_default_threads(1);
}

void bm_optim_vlat(benchmark::State& st) {
    const auto threads = std::size_t(st.range(0));
    vlat::kernels::set_default_threads(threads);
    auto p = std::make_unique<ref_policy>(shared_policy());
    std::size_t n = 0;
    vlat::rng r(12);
    p->visit_params([&](std::string_view, auto& q) {
        r.fill_normal(q.grad.span(), 0.f, 1e-2f);
        n += q.value.size();
    });
    vlat::train::adamw opt{*p, vlat::train::adamw_config{.lr = 1e-4}};
    opt.step(*p);
    for (auto _ : st) {
        opt.step(*p);
        benchmark::ClobberMemory();
    }
    st.counters["params"] = double(n);
    vlat::kernels::set_default_threads(1);
}

#if defined(VLAT_HAVE_LIBTORCH)
// ---- the same model in LibTorch -------------------------------------------------------------------
namespace nn = torch::nn;

struct attention_impl : nn::Module {
    nn::Linear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr}, out_proj{nullptr};
    int64_t heads;
    explicit attention_impl(int64_t d, int64_t h) : heads(h) {
        q_proj = register_module("q_proj", nn::Linear(d, d));
        k_proj = register_module("k_proj", nn::Linear(d, d));
        v_proj = register_module("v_proj", nn::Linear(d, d));
        out_proj = register_module("out_proj", nn::Linear(d, d));
    }
    // (B, T, D) -> (B, H, T, Dh)
    torch::Tensor split(const torch::Tensor& x) const {
        return x.view({x.size(0), x.size(1), heads, x.size(2) / heads}).transpose(1, 2);
    }
    std::pair<torch::Tensor, torch::Tensor> project_kv(const torch::Tensor& src) { return {split(k_proj(src)), split(v_proj(src))}; }
    torch::Tensor attend(const torch::Tensor& x, const torch::Tensor& k, const torch::Tensor& v) {
        auto q = split(q_proj(x));
        const double scale = 1.0 / std::sqrt(double(q.size(3)));
        auto att = torch::softmax(torch::matmul(q, k.transpose(2, 3)) * scale, -1);
        auto o = torch::matmul(att, v).transpose(1, 2).reshape({x.size(0), x.size(1), x.size(2)});
        return out_proj(o);
    }
    torch::Tensor forward(const torch::Tensor& x) {
        auto [k, v] = project_kv(x);
        return attend(x, k, v);
    }
};
TORCH_MODULE_IMPL(attention, attention_impl);

struct mlp_impl : nn::Module {
    nn::Linear fc1{nullptr}, fc2{nullptr};
    std::string approx;
    mlp_impl(int64_t d, int64_t m, std::string approximate) : approx(std::move(approximate)) {
        fc1 = register_module("fc1", nn::Linear(d, m));
        fc2 = register_module("fc2", nn::Linear(m, d));
    }
    torch::Tensor forward(const torch::Tensor& x) { return fc2(torch::gelu(fc1(x), approx)); }
};
TORCH_MODULE_IMPL(mlp, mlp_impl);

struct block_impl : nn::Module {
    nn::LayerNorm norm1{nullptr}, norm_cross{nullptr}, norm2{nullptr};
    attention attn{nullptr}, cross_attn{nullptr};
    mlp ffn{nullptr};
    block_impl(bool cross, std::string approx) {
        norm1 = register_module("norm1", nn::LayerNorm(nn::LayerNormOptions({D})));
        attn = register_module("attn", attention(D, H));
        if (cross) {
            norm_cross = register_module("norm_cross", nn::LayerNorm(nn::LayerNormOptions({D})));
            cross_attn = register_module("cross_attn", attention(D, H));
        }
        norm2 = register_module("norm2", nn::LayerNorm(nn::LayerNormOptions({D})));
        ffn = register_module("mlp", mlp(D, M, std::move(approx)));
    }
    torch::Tensor forward(torch::Tensor x, const torch::Tensor* ck = nullptr, const torch::Tensor* cv = nullptr) {
        x = x + attn(norm1(x));
        if (ck) x = x + cross_attn->attend(norm_cross(x), *ck, *cv);
        return x + ffn(norm2(x));
    }
};
TORCH_MODULE_IMPL(block, block_impl);

struct patch_impl : nn::Module {
    nn::Conv2d proj{nullptr};
    patch_impl() { proj = register_module("proj", nn::Conv2d(nn::Conv2dOptions(3, D, 8).stride(8))); }
};
TORCH_MODULE_IMPL(patch, patch_impl);

struct torch_backbone_impl : nn::Module {
    patch patch_embed;
    nn::Embedding text_embed{nullptr};
    torch::Tensor pos_embed;
    nn::ModuleList blocks;
    nn::LayerNorm final_norm{nullptr};
    torch_backbone_impl() {
        patch_embed = register_module("patch_embed", patch());
        text_embed = register_module("text_embed", nn::Embedding(vocab, D));
        pos_embed = register_parameter("pos_embed", torch::zeros({int64_t(T), int64_t(D)}));
        blocks = register_module("blocks", nn::ModuleList());
        for (std::size_t l = 0; l < L; ++l) blocks->push_back(block(false, "none"));
        final_norm = register_module("final_norm", nn::LayerNorm(nn::LayerNormOptions({D})));
    }
    // image: (B, 64, 64, 3) HWC, text: (B, 16) int64 -> (B, 80, D)
    torch::Tensor forward(const torch::Tensor& image, const torch::Tensor& text) {
        auto p = patch_embed->proj(image.permute({0, 3, 1, 2})).flatten(2).transpose(1, 2);  // (B, 64, D)
        auto h = torch::cat({p, text_embed(text)}, 1) + pos_embed;
        for (auto& b : *blocks) h = b->as<block_impl>()->forward(h);
        return final_norm(h);
    }
};
TORCH_MODULE_IMPL(torch_backbone, torch_backbone_impl);

struct torch_head_impl : nn::Module {
    nn::Linear action_in_proj{nullptr}, action_time_mlp_in{nullptr}, action_time_mlp_out{nullptr}, action_out_proj{nullptr};
    torch::Tensor pos_embed, freq;
    nn::ModuleList blocks;
    nn::LayerNorm final_norm{nullptr};
    torch_head_impl() {
        action_in_proj = register_module("action_in_proj", nn::Linear(A, D));
        action_time_mlp_in = register_module("action_time_mlp_in", nn::Linear(2 * D, D));
        action_time_mlp_out = register_module("action_time_mlp_out", nn::Linear(D, D));
        pos_embed = register_parameter("pos_embed", torch::zeros({int64_t(C), int64_t(D)}));
        blocks = register_module("blocks", nn::ModuleList());
        for (int i = 0; i < 2; ++i) blocks->push_back(block(true, "tanh"));
        final_norm = register_module("final_norm", nn::LayerNorm(nn::LayerNormOptions({D})));
        action_out_proj = register_module("action_out_proj", nn::Linear(D, A));
        // openpi posemb_sincos: 2 pi / (min_period (max/min)^fraction), min 4e-3, max 4.
        auto fraction = torch::linspace(0.0, 1.0, D / 2, torch::kFloat64);
        freq = (2.0 * M_PI / (4e-3 * torch::pow(4.0 / 4e-3, fraction))).to(torch::kFloat32);
    }
    // Per block (k, v) of the backbone tokens, (B, H, 80, Dh) each.
    std::vector<std::pair<torch::Tensor, torch::Tensor>> project(const torch::Tensor& cond) {
        std::vector<std::pair<torch::Tensor, torch::Tensor>> kv;
        for (auto& b : *blocks) kv.push_back(b->as<block_impl>()->cross_attn->project_kv(cond));
        return kv;
    }
    // x: (B, C, A), t: (B) -> v: (B, C, A)
    torch::Tensor velocity(const torch::Tensor& x, const torch::Tensor& t,
                           const std::vector<std::pair<torch::Tensor, torch::Tensor>>& kv) {
        auto e = action_in_proj(x);
        auto arg = t.unsqueeze(1) * freq;                                          // (B, D/2)
        auto tau = torch::cat({torch::sin(arg), torch::cos(arg)}, 1).unsqueeze(1).expand({x.size(0), x.size(1), D});
        auto h = action_time_mlp_out(torch::silu(action_time_mlp_in(torch::cat({e, tau}, 2)))) + pos_embed;
        std::size_t i = 0;
        for (auto& b : *blocks) {
            h = b->as<block_impl>()->forward(h, &kv[i].first, &kv[i].second);
            ++i;
        }
        return action_out_proj(final_norm(h));
    }
};
TORCH_MODULE_IMPL(torch_head, torch_head_impl);

struct torch_policy_impl : nn::Module {
    torch_backbone backbone;
    torch_head head;
    torch_policy_impl() {
        backbone = register_module("backbone", torch_backbone());
        head = register_module("head", torch_head());
    }
    torch::Tensor chunk(const torch::Tensor& image, const torch::Tensor& text, const torch::Tensor& noise) {
        auto kv = head->project(backbone(image, text));
        auto x = noise.clone();
        const double dt = -1.0 / double(n_steps);
        double t = 1.0;
        auto tt = torch::empty({noise.size(0)});
        while (t >= -dt / 2) {
            tt.fill_(t);
            x = x + dt * head->velocity(x, tt, kv);
            t += dt;
        }
        return x;
    }
    // Flow-matching MSE at times t (B), noise eps (B, C, A), targets a (B, C, A).
    torch::Tensor loss(const torch::Tensor& image, const torch::Tensor& text, const torch::Tensor& a,
                       const torch::Tensor& eps, const torch::Tensor& t) {
        auto kv = head->project(backbone(image, text));
        auto tb = t.view({-1, 1, 1});
        auto xt = tb * eps + (1 - tb) * a;
        return torch::mse_loss(head->velocity(xt, t, kv), eps - a);
    }
};
TORCH_MODULE_IMPL(torch_policy, torch_policy_impl);

struct torch_inputs {
    torch::Tensor image, text, noise, target;
    explicit torch_inputs(const inputs& x) {
        const auto B = int64_t(x.B);
        image = torch::from_blob(const_cast<float*>(x.image.data()), {B, 64, 64, 3}).clone();
        text = torch::from_blob(const_cast<std::int32_t*>(x.text.data()), {B, int64_t(n_text)}, torch::kInt32).to(torch::kInt64);
        noise = torch::from_blob(const_cast<float*>(x.noise.data()), {B, int64_t(C), int64_t(A)}).clone();
        target = torch::from_blob(const_cast<float*>(x.target.data()), {B, int64_t(C), int64_t(A)}).clone();
    }
};

// Copies every vlat parameter into the LibTorch parameter of the same name; throws on a name or
// size mismatch, so the two models have the same parameter set.
torch_policy make_torch_policy(const ref_policy& src) {
    ref_policy p = src;  // flow_matching_head visits its params through a non-const visitor only
    torch_policy tp;
    auto named = tp->named_parameters();
    std::size_t copied = 0;
    torch::NoGradGuard ng;
    p.visit_params([&](std::string_view name, const auto& prm) {
        auto* t = named.find(std::string(name));
        VLAT_CHECK(t != nullptr, "bench_policy: LibTorch model has no parameter '" << name << "'");
        VLAT_CHECK(std::size_t(t->numel()) == prm.size(), "bench_policy: '" << name << "' has " << t->numel()
                                                                         << " elements in LibTorch, " << prm.size() << " in vlat");
        std::copy_n(prm.value.data(), prm.size(), t->data_ptr<float>());
        ++copied;
    });
    VLAT_CHECK(copied == named.size(), "bench_policy: copied " << copied << " of " << named.size() << " LibTorch parameters");
    return tp;
}

void bm_chunk_torch(benchmark::State& st) {
    const auto threads = int(st.range(0));
    at::set_num_threads(threads);
    torch::NoGradGuard ng;
    auto tp = make_torch_policy(shared_policy());
    tp->eval();
    inputs x(1, 7);
    torch_inputs tx(x);
    for (auto _ : st) {
        auto c = tp->chunk(tx.image, tx.text, tx.noise);
        benchmark::DoNotOptimize(c.data_ptr<float>());
    }
    set_chunk_counters(st, chunk_flops(), std::size_t(threads));
}

void bm_train_torch(benchmark::State& st) {
    const auto threads = int(st.range(0));
    at::set_num_threads(threads);
    constexpr std::size_t B = 32;
    auto tp = make_torch_policy(shared_policy());
    torch::optim::AdamW opt(tp->parameters(), torch::optim::AdamWOptions(1e-4).weight_decay(1e-2));
    inputs x(B, 9);
    torch_inputs tx(x);
    auto step = [&] {
        opt.zero_grad();
        auto eps = torch::randn({int64_t(B), int64_t(C), int64_t(A)});
        auto t = torch::rand({int64_t(B)}) * 0.999 + 0.001;  // uniform t: sampling cost is negligible either way
        auto loss = tp->loss(tx.image, tx.text, tx.target, eps, t);
        loss.backward();
        opt.step();
        return loss.item<float>();
    };
    warm_up(step);
    for (auto _ : st) benchmark::DoNotOptimize(step());
    st.counters["samples/s"] = benchmark::Counter(double(B), benchmark::Counter::kIsIterationInvariantRate);
    st.counters["GFLOP/s"] = benchmark::Counter(train_flops(B), benchmark::Counter::kIsIterationInvariantRate);
}

void bm_optim_torch(benchmark::State& st) {
    const auto threads = int(st.range(0));
    at::set_num_threads(threads);
    auto tp = make_torch_policy(shared_policy());
    std::int64_t n = 0;
    for (auto& q : tp->parameters()) {
        q.mutable_grad() = torch::randn_like(q) * 1e-2;
        n += q.numel();
    }
    torch::optim::AdamW opt(tp->parameters(), torch::optim::AdamWOptions(1e-4).weight_decay(1e-2));
    opt.step();
    for (auto _ : st) {
        opt.step();
        benchmark::ClobberMemory();
    }
    st.counters["params"] = double(n);
}

// Max |vlat chunk - LibTorch chunk| from the same weights and noise.
double cross_check() {
    const auto& p = shared_policy();
    inputs x(1, 7);
    std::array<head_t::kv_cache, 2> kv;
    std::vector<float> chunk(C * A);
    vlat::workspace ws;
    vlat_chunk(p, x, kv, chunk, ws);
    torch::NoGradGuard ng;
    auto tp = make_torch_policy(p);
    torch_inputs tx(x);
    auto c = tp->chunk(tx.image, tx.text, tx.noise).contiguous();
    double m = 0;
    for (std::size_t i = 0; i < C * A; ++i) m = std::max(m, double(std::fabs(c.data_ptr<float>()[i] - chunk[i])));
    return m;
}
#endif

}  // namespace

int main(int argc, char** argv) {
    g_peak_gflops = measure_peak_gflops();
    benchmark::RegisterBenchmark("fma_peak/native", bm_fma_peak);
    for (long th : {1L, 2L}) {
        const std::string s = "/threads:" + std::to_string(th);
        benchmark::RegisterBenchmark(("policy_chunk/vlat" + s).c_str(), bm_chunk_vlat)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
#if defined(VLAT_HAVE_LIBTORCH)
        benchmark::RegisterBenchmark(("policy_chunk/libtorch" + s).c_str(), bm_chunk_torch)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
#endif
    }
    for (long th : {1L, 2L}) {
        const std::string s = "/threads:" + std::to_string(th);
        benchmark::RegisterBenchmark(("policy_part/vlat/backbone" + s).c_str(), bm_part_backbone)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
        benchmark::RegisterBenchmark(("policy_part/vlat/head_10_steps" + s).c_str(), bm_part_head)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
    }
    for (long th : {1L, 2L}) {
        const std::string s = "/B32/threads:" + std::to_string(th);
        benchmark::RegisterBenchmark(("policy_train/vlat" + s).c_str(), bm_train_vlat)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
#if defined(VLAT_HAVE_LIBTORCH)
        benchmark::RegisterBenchmark(("policy_train/libtorch" + s).c_str(), bm_train_torch)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
#endif
    }
    for (long th : {1L, 2L}) {
        const std::string s = "/adamw/threads:" + std::to_string(th);
        benchmark::RegisterBenchmark(("policy_optim/vlat" + s).c_str(), bm_optim_vlat)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
#if defined(VLAT_HAVE_LIBTORCH)
        benchmark::RegisterBenchmark(("policy_optim/libtorch" + s).c_str(), bm_optim_torch)->Arg(th)->Unit(benchmark::kMillisecond)->UseRealTime();
#endif
    }
    for (long align : {0L, 1L}) {
        const std::string k = align ? "actalign" : "flow";
        benchmark::RegisterBenchmark(("actalign_chunk/" + k).c_str(), bm_actalign_chunk)->Arg(align)->Unit(benchmark::kMillisecond)->UseRealTime();
        benchmark::RegisterBenchmark(("actalign_train/" + k + "/B16").c_str(), bm_actalign_train)->Arg(align)->Unit(benchmark::kMillisecond)->UseRealTime();
    }
    benchmark::AddCustomContext("vlat_simd_abi", vlat::simd::abi::name(vlat::simd::abi::native{}));
    benchmark::AddCustomContext("fma_peak_GFLOP/s", std::to_string(g_peak_gflops));
    benchmark::AddCustomContext("chunk_MFLOP", std::to_string(chunk_flops() * 1e-6));
    benchmark::AddCustomContext("model", "RefPolicy-S: 64 patches + 16 words, D 256, 4 heads, MLP 1024, 4 blocks; "
                                         "flow head chunk 8x7, 2 blocks, 10 Euler steps");
#if defined(VLAT_HAVE_LIBTORCH)
    const double diff = cross_check();
    benchmark::AddCustomContext("libtorch_version", TORCH_VERSION);
    benchmark::AddCustomContext("chunk_max_abs_diff", std::to_string(diff));
    if (!(diff < 1e-3)) {
        std::fprintf(stderr, "bench_policy: vlat and LibTorch chunks differ by %g\n", diff);
        return 1;
    }
#endif
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
