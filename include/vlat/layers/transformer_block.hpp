// vlat/layers/transformer_block.hpp -- one pre-norm transformer block with optional
// cross-attention and optional conditioning (FiLM or adaptive norm), LoRA as a compile-time option.
//
//   x1 = x  + g1 * attn(norm1(x))                       self-attention (mask from the context)
//   x2 = x1 + gc * cross_attn(norm_cross(x1), ctx)      only with Cfg::cross_attention
//   y  = x2 + g2 * mlp(norm2(x2))
// Conditioning by a per-sequence vector c (B, cond_dim), applied by every norm:
//   none:     norm(x) with its affine weight; g = 1.
//   film:     norm(x) * (1 + gamma) + beta, [gamma, beta] = film(c) (Linear(cond_dim, 2D), zero
//             init, so training starts from the unconditioned block); g = 1.
//   ada_rms:  normalise without affine weight, then x * (1 + scale) + shift and a gated residual,
//             [scale, shift, gate] = dense(c) (Linear(cond_dim, 3D), zero init) -- pi0.5's adaRMS
//             (openpi gemma.py RMSNorm(cond) and _gated_residual).
// Names as timm's ViT Block: "norm1", "attn", "norm_cross", "cross_attn", "norm2", "mlp.fc1",
// "mlp.fc2"; attention projections as multi_head_attention; modulation "norm1.film.*" (FiLM) or
// "norm1.dense.*" (adaRMS, as openpi's PyTorch port).
// The output y is the block's hidden state: a model keeps one output buffer per block (they
// live until backward anyway), so every per-block state is observable without copies.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/attention_types.hpp"
#include "vlat/kernels/norm.hpp"
#include "vlat/layers/attention.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/lora.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/layers/norm.hpp"

namespace vlat {

enum class conditioning : std::uint8_t { none, film, ada_rms };
enum class norm_kind : std::uint8_t { layer_norm, rms_norm };

// The block's compile-time configuration. Any type with these members works as Cfg.
template <std::size_t Dim, std::size_t Heads, std::size_t MlpDim, activation Act = gelu_erf,
          norm_kind Norm = norm_kind::layer_norm, bool Cross = false, std::size_t CrossDim = Dim,
          conditioning Cond = conditioning::none, std::size_t CondDim = 1, lora_config Lora = lora_config{.rank = 0}>
struct block_config {
    static constexpr std::size_t dim = Dim, n_heads = Heads, mlp_dim = MlpDim;
    using act = Act;
    static constexpr norm_kind norm = Norm;
    static constexpr bool cross_attention = Cross;
    static constexpr std::size_t cross_dim = CrossDim;
    static constexpr conditioning cond = Cond;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr lora_config lora = Lora;  // rank 0: plain linear layers
};

// A norm followed by optional conditioning; see the file header. Inputs are (B*T, D) with the
// condition (B, CondDim) broadcast over the T rows of each sequence.
template <std::size_t D, norm_kind Norm, conditioning Cond, std::size_t CondDim>
struct modulated_norm {
    static constexpr bool affine = Cond != conditioning::ada_rms;
    static constexpr std::size_t n_mod = Cond == conditioning::film ? 2 : Cond == conditioning::ada_rms ? 3 : 0;
    using norm_t = std::conditional_t<Norm == norm_kind::layer_norm, layer_norm<D>, rms_norm<D>>;
    using mod_t = linear<CondDim, (n_mod ? n_mod : 1) * D>;

    [[no_unique_address]] std::conditional_t<affine, norm_t, no_param> norm;
    [[no_unique_address]] std::conditional_t<n_mod != 0, mod_t, no_param> mod;
    float eps = Norm == norm_kind::layer_norm ? 1e-5f : 1e-6f;  // used by the non-affine (adaRMS) path

    struct cache {
        typename norm_t::cache norm;
        typename mod_t::cache mod;
        matrix_view<const float, D> x, xn;          // input, normalised input (before modulation)
        const float *mean = nullptr, *rstd = nullptr;  // non-affine path, (N)
        const float* m = nullptr;                   // (B, n_mod D) modulation
        std::size_t tokens = 0;
    };

    void init(rng& r) {
        if constexpr (affine) norm.init(r);
        if constexpr (n_mod != 0) {
            mod.init(r);
            mod.weight.value.fill(0.f);
            mod.bias.value.fill(0.f);
        }
    }

    // (D) gate of sequence b (adaRMS), or null.
    static const float* gate([[maybe_unused]] const cache& c, [[maybe_unused]] std::size_t b) {
        if constexpr (Cond == conditioning::ada_rms)
            return c.m + b * 3 * D + 2 * D;
        else
            return nullptr;
    }

    // x: (B*T, D), cond: (B, CondDim) -> y: (B*T, D). Overwrites y.
    void forward(matrix_view<const float, D> x, std::size_t batch, matrix_view<const float, CondDim> cond,
                 matrix_view<float, D> y, cache& c, workspace& ws) const {
        c.x = x;
        c.tokens = x.rows() / batch;
        if constexpr (Cond == conditioning::none) {
            (void)cond;
            norm.forward(x, y, c.norm, ws);
        } else {
            VLAT_CHECK(cond.rows() == batch, "modulated_norm: condition has " << cond.rows() << " rows, batch is " << batch);
            auto xn = ws.alloc_matrix<float, D>(x.rows());
            if constexpr (affine) {
                norm.forward(x, xn, c.norm, ws);
            } else {
                float* mean = ws.alloc<float>(x.rows() + 1);
                float* rstd = ws.alloc<float>(x.rows() + 1);
                if constexpr (Norm == norm_kind::layer_norm)
                    kernels::layer_norm_forward(x, nullptr, nullptr, eps, xn, mean, rstd);
                else
                    kernels::rms_norm_forward(x, nullptr, eps, xn, rstd);
                c.mean = mean;
                c.rstd = rstd;
            }
            auto m = ws.alloc_matrix<float, n_mod * D>(batch);
            mod.forward(cond, m, c.mod, ws);
            for (std::size_t r = 0; r < x.rows(); ++r) {
                const float* mr = m.row(r / c.tokens);  // [scale | shift (| gate)]
                for (std::size_t j = 0; j < D; ++j) y(r, j) = xn(r, j) * (1.f + mr[j]) + mr[D + j];
            }
            c.xn = xn;
            c.m = m.data();
        }
    }

    // dy: (B*T, D), dgate: (B, D) gradient of the gate (adaRMS; may be null) -> dx: (B*T, D)
    // (overwritten, required); dcond: (B, CondDim) ACCUMULATED (may have no data).
    void backward(const cache& c, matrix_view<const float, D> dy, const float* dgate, matrix_view<float, D> dx,
                  matrix_view<float, CondDim> dcond, workspace& ws) {
        if constexpr (Cond == conditioning::none) {
            (void)dgate, (void)dcond;
            norm.backward(c.norm, dy, dx, ws);
        } else {
            workspace_scope scope(ws);
            const std::size_t n = dy.rows(), batch = n / c.tokens;
            auto dxn = ws.alloc_matrix<float, D>(n);
            auto dm = ws.alloc_matrix<float, n_mod * D>(batch);
            std::fill(dm.data(), dm.data() + batch * n_mod * D, 0.f);
            for (std::size_t r = 0; r < n; ++r) {
                const std::size_t b = r / c.tokens;
                const float* mr = c.m + b * n_mod * D;
                float* dmr = dm.row(b);
                for (std::size_t j = 0; j < D; ++j) {
                    dxn(r, j) = dy(r, j) * (1.f + mr[j]);
                    dmr[j] += dy(r, j) * c.xn(r, j);  // d scale
                    dmr[D + j] += dy(r, j);           // d shift
                }
            }
            if constexpr (Cond == conditioning::ada_rms)
                if (dgate)
                    for (std::size_t b = 0; b < batch; ++b)
                        for (std::size_t j = 0; j < D; ++j) dm(b, 2 * D + j) = dgate[b * D + j];
            if (wanted(dcond)) {
                auto dc = ws.alloc_matrix<float, CondDim>(batch);
                mod.backward(c.mod, dm, dc, ws);
                for (std::size_t b = 0; b < batch; ++b)
                    for (std::size_t j = 0; j < CondDim; ++j) dcond(b, j) += dc(b, j);
            } else {
                mod.backward(c.mod, dm, {}, ws);
            }
            if constexpr (affine) {
                norm.backward(c.norm, dxn, dx, ws);
            } else if constexpr (Norm == norm_kind::layer_norm) {
                kernels::layer_norm_backward(c.x, nullptr, c.mean, c.rstd, dxn, dx, nullptr, nullptr);
            } else {
                kernels::rms_norm_backward(c.x, nullptr, c.rstd, dxn, dx, nullptr);
            }
        }
    }

    template <class F>
    void visit_params(F&& f) {
        if constexpr (affine) norm.visit_params(f);
        if constexpr (n_mod != 0) visit_prefixed(Cond == conditioning::film ? "film" : "dense", mod, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        if constexpr (affine) norm.visit_params(f);
        if constexpr (n_mod != 0) visit_prefixed(Cond == conditioning::film ? "film" : "dense", mod, f);
    }
};

template <class Cfg>
struct transformer_block {
    static constexpr std::size_t D = Cfg::dim;
    static constexpr std::size_t cross_dim = Cfg::cross_dim;
    static constexpr std::size_t cond_dim = Cfg::cond_dim;
    static constexpr bool has_cross = Cfg::cross_attention;
    static constexpr conditioning cond_kind = Cfg::cond;
    static constexpr bool conditioned = Cfg::cond != conditioning::none;
    static_assert(D % Cfg::n_heads == 0, "transformer_block: dim must be a multiple of n_heads");

    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = D;

    template <std::size_t I, std::size_t O>
    using lin = std::conditional_t<Cfg::lora.rank == 0, linear<I, O, true>, lora_linear<I, O, Cfg::lora, true>>;
    using norm_t = modulated_norm<D, Cfg::norm, Cfg::cond, cond_dim>;
    using attn_t = multi_head_attention<D, Cfg::n_heads, D, lin>;
    using cross_t = multi_head_attention<D, Cfg::n_heads, cross_dim, lin>;
    using mlp_t = vlat::mlp<D, Cfg::mlp_dim, D, typename Cfg::act, lin>;

    norm_t norm1;
    attn_t attn;
    [[no_unique_address]] std::conditional_t<has_cross, norm_t, no_param> norm_cross;
    [[no_unique_address]] std::conditional_t<has_cross, cross_t, no_param> cross_attn;
    norm_t norm2;
    mlp_t ffn;  // named "mlp"

    // The block's extra inputs; members unused by Cfg are ignored.
    struct context {
        std::size_t batch = 1;
        kernels::attention_mask mask{};                   // self-attention
        matrix_view<const float, cross_dim> cross;        // (B*Tc, cross_dim) cross-attention source
        kernels::attention_mask cross_mask{};             // over the Tc source tokens
        matrix_view<const float, cond_dim> cond;          // (B, cond_dim) conditioning vectors
    };
    // Gradients of the extra inputs; overwritten; a view without data is not computed.
    struct context_grad {
        matrix_view<float, cross_dim> dcross;  // (B*Tc, cross_dim)
        matrix_view<float, cond_dim> dcond;    // (B, cond_dim)
    };

    struct cache {
        typename norm_t::cache n1, nc, n2;
        typename attn_t::cache a1;
        typename cross_t::cache ca;
        typename mlp_t::cache m;
        matrix_view<const float, D> a1_out, ca_out, m_out;  // branch outputs (for gate gradients)
        std::size_t batch = 1, tokens = 0;
        bool cross_from_kv_cache = false;
    };

    void init(rng& r) {
        norm1.init(r);
        attn.init(r);
        if constexpr (has_cross) {
            norm_cross.init(r);
            cross_attn.init(r);
        }
        norm2.init(r);
        ffn.init(r);
    }

    // x: (B*T, D) -> y: (B*T, D). Overwrites y.
    void forward(matrix_view<const float, D> x, const context& ctx, matrix_view<float, D> y, cache& c, workspace& ws) const {
        forward_impl(x, ctx, nullptr, y, c, ws);
    }
    // The uniform layer interface: one sequence, no mask, no cross-attention, no condition.
    void forward(matrix_view<const float, D> x, matrix_view<float, D> y, cache& c, workspace& ws) const
        requires(!has_cross && !conditioned)
    {
        forward_impl(x, context{}, nullptr, y, c, ws);
    }
    // Inference with the cross-attention source projected once (project_cross). No backward.
    void forward_cached(matrix_view<const float, D> x, const context& ctx, const typename cross_t::kv_cache& kv,
                        matrix_view<float, D> y, workspace& ws) const
        requires(has_cross)
    {
        workspace_scope scope(ws);
        cache c;
        forward_impl(x, ctx, &kv, y, c, ws);
    }
    // src: (B*Tc, cross_dim) -> kv. Once per conditioning source.
    void project_cross(matrix_view<const float, cross_dim> src, std::size_t batch, typename cross_t::kv_cache& kv,
                       workspace& ws) const
        requires(has_cross)
    {
        cross_attn.project_kv(src, batch, kv, ws);
    }

    // dy: (B*T, D) -> dx: (B*T, D) (overwritten; skipped without data), context gradients
    // (overwritten). ACCUMULATES into param grads. Residual branches are summed explicitly.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx, const context_grad& g,
                  workspace& ws) {
        VLAT_CHECK(!c.cross_from_kv_cache, "transformer_block::backward: the forward used a KV cache (inference only)");
        workspace_scope scope(ws);
        const std::size_t n = dy.rows(), B = c.batch;
        if constexpr (conditioned)
            if (wanted(g.dcond)) std::fill(g.dcond.data(), g.dcond.data() + B * cond_dim, 0.f);
        auto dgate = ws.alloc_matrix<float, D>(B);
        auto dbranch = ws.alloc_matrix<float, D>(n);
        auto dh = ws.alloc_matrix<float, D>(n);
        auto dnorm = ws.alloc_matrix<float, D>(n);
        auto dres = ws.alloc_matrix<float, D>(n);  // gradient flowing along the residual stream
        copy_rows(dy, dres);

        // y = x2 + g2 * mlp(norm2(x2))
        gated_branch_grad(dres, c.m_out, c.n2, c.tokens, dbranch, dgate);
        ffn.backward(c.m, dbranch, dh, ws);
        norm2.backward(c.n2, dh, gate_grad_ptr(dgate), dnorm, g.dcond, ws);
        add_rows(dnorm, dres);
        // x2 = x1 + gc * cross_attn(norm_cross(x1), src)
        if constexpr (has_cross) {
            gated_branch_grad(dres, c.ca_out, c.nc, c.tokens, dbranch, dgate);
            cross_attn.backward_cross(c.ca, dbranch, dh, g.dcross, ws);
            norm_cross.backward(c.nc, dh, gate_grad_ptr(dgate), dnorm, g.dcond, ws);
            add_rows(dnorm, dres);
        }
        // x1 = x + g1 * attn(norm1(x))
        gated_branch_grad(dres, c.a1_out, c.n1, c.tokens, dbranch, dgate);
        attn.backward(c.a1, dbranch, dh, ws);
        norm1.backward(c.n1, dh, gate_grad_ptr(dgate), dnorm, g.dcond, ws);
        if (wanted(dx)) {
            check_same_rows(dx, dy, "transformer_block::backward dx vs dy");
            for (std::size_t r = 0; r < n; ++r)
                for (std::size_t j = 0; j < D; ++j) dx(r, j) = dres(r, j) + dnorm(r, j);
        }
    }
    // The uniform layer interface (see forward).
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx, workspace& ws)
        requires(!has_cross && !conditioned)
    {
        backward(c, dy, dx, context_grad{}, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_all(*this, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_all(*this, f);
    }

private:
    template <class Self, class F>
    static void visit_all(Self& s, F& f) {
        visit_prefixed("norm1", s.norm1, f);
        visit_prefixed("attn", s.attn, f);
        if constexpr (has_cross) {
            visit_prefixed("norm_cross", s.norm_cross, f);
            visit_prefixed("cross_attn", s.cross_attn, f);
        }
        visit_prefixed("norm2", s.norm2, f);
        visit_prefixed("mlp", s.ffn, f);
    }

    static const float* gate_grad_ptr(matrix_view<float, D> dgate) {
        return cond_kind == conditioning::ada_rms ? dgate.data() : nullptr;
    }
    static void copy_rows(matrix_view<const float, D> a, matrix_view<float, D> b) {
        for (std::size_t r = 0; r < a.rows(); ++r)
            for (std::size_t j = 0; j < D; ++j) b(r, j) = a(r, j);
    }
    static void add_rows(matrix_view<const float, D> a, matrix_view<float, D> b) {
        for (std::size_t r = 0; r < a.rows(); ++r)
            for (std::size_t j = 0; j < D; ++j) b(r, j) += a(r, j);
    }
    // out = base + gate_b * branch (gate = 1 unless adaRMS). out may alias base.
    static void gated_add(matrix_view<const float, D> base, matrix_view<const float, D> branch,
                          const typename norm_t::cache& nc, std::size_t tokens, matrix_view<float, D> out) {
        for (std::size_t r = 0; r < base.rows(); ++r) {
            const float* g = norm_t::gate(nc, r / tokens);
            for (std::size_t j = 0; j < D; ++j) out(r, j) = base(r, j) + (g ? g[j] : 1.f) * branch(r, j);
        }
    }
    // dbranch = gate * dres; dgate (B, D) = sum over each sequence's rows of dres * branch.
    static void gated_branch_grad(matrix_view<const float, D> dres, matrix_view<const float, D> branch,
                                  const typename norm_t::cache& nc, std::size_t tokens, matrix_view<float, D> dbranch,
                                  matrix_view<float, D> dgate) {
        if constexpr (cond_kind == conditioning::ada_rms) std::fill(dgate.data(), dgate.data() + dgate.size(), 0.f);
        for (std::size_t r = 0; r < dres.rows(); ++r) {
            const float* g = norm_t::gate(nc, r / tokens);
            for (std::size_t j = 0; j < D; ++j) {
                dbranch(r, j) = (g ? g[j] : 1.f) * dres(r, j);
                if constexpr (cond_kind == conditioning::ada_rms) dgate(r / tokens, j) += dres(r, j) * branch(r, j);
            }
        }
    }

    void forward_impl(matrix_view<const float, D> x, const context& ctx, const typename cross_t::kv_cache* kv,
                      matrix_view<float, D> y, cache& c, workspace& ws) const {
        const std::size_t n = x.rows(), B = ctx.batch;
        VLAT_CHECK(B > 0 && n % B == 0, "transformer_block: " << n << " rows are not a multiple of batch " << B);
        check_same_rows(x, y, "transformer_block x vs y");
        if constexpr (conditioned)
            VLAT_CHECK(ctx.cond.rows() == B, "transformer_block: cond has " << ctx.cond.rows() << " rows, batch is " << B);
        c.batch = B;
        c.tokens = n / B;
        c.cross_from_kv_cache = kv != nullptr;
        auto h = ws.alloc_matrix<float, D>(n);
        auto a1 = ws.alloc_matrix<float, D>(n);
        auto x1 = ws.alloc_matrix<float, D>(n);
        norm1.forward(x, B, ctx.cond, h, c.n1, ws);
        attn.forward(h, B, ctx.mask, a1, c.a1, ws);
        gated_add(x, a1, c.n1, c.tokens, x1);
        c.a1_out = a1;
        matrix_view<const float, D> x2 = x1;
        if constexpr (has_cross) {
            auto hc = ws.alloc_matrix<float, D>(n);
            auto ac = ws.alloc_matrix<float, D>(n);
            auto x2w = ws.alloc_matrix<float, D>(n);
            norm_cross.forward(x1, B, ctx.cond, hc, c.nc, ws);
            if (kv) {
                VLAT_CHECK(kv->batch == B, "transformer_block: kv cache batch " << kv->batch << " vs batch " << B);
                cross_attn.forward_cached(hc, *kv, ctx.cross_mask, ac, ws);
            } else {
                VLAT_CHECK(ctx.cross.data() != nullptr, "transformer_block: cross-attention source missing from context");
                cross_attn.forward_cross(hc, ctx.cross, B, ctx.cross_mask, ac, c.ca, ws);
            }
            gated_add(x1, ac, c.nc, c.tokens, x2w);
            c.ca_out = ac;
            x2 = x2w;
        }
        auto h2 = ws.alloc_matrix<float, D>(n);
        auto m = ws.alloc_matrix<float, D>(n);
        norm2.forward(x2, B, ctx.cond, h2, c.n2, ws);
        ffn.forward(h2, m, c.m, ws);
        gated_add(x2, m, c.n2, c.tokens, y);
        c.m_out = m;
    }
};

static_assert(trainable<transformer_block<block_config<8, 2, 16>>>);

}  // namespace vlat
