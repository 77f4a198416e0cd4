// vlat/heads/flow_matching.hpp -- flow-matching action head (pi0 / pi0.5 action expert).
//
// Convention (openpi pi0.py): t = 1 is noise, t = 0 is data.
//   x_t = t eps + (1 - t) a,   u = eps - a,   loss = mean over (B, C, A) of (v(x_t, t, cond) - u)^2
//   t ~ Beta(1.5, 1) * 0.999 + 0.001 (time_alpha, time_beta, time_scale, time_offset configurable)
//   inference: x_1 = eps ~ N(0, I); Euler with dt = -1/N, x <- x + dt v(x, t), t <- t + dt while
//   t >= -dt/2 (N = 10 by default).
// GR00T and ActAlign's paper use the mirrored path (t' = 0 noise, x = (1 - t') eps + t' a, target
// a - eps): with t = 1 - t' this is the same path and their target is -u, so a velocity trained
// there is -v here, and their Euler steps forward in t' are ours backward in t.
//
// Velocity network over the C action tokens of each sample:
//   e = action_in_proj(x_t)                                             (B*C, D)
//   time: tau = posemb_sincos(t) (min period 4e-3, max 4.0)              (B, D)
//     fusion::mlp (pi0):      h = action_time_mlp_out(swish(action_time_mlp_in([e, tau])))
//     fusion::ada_rms (pi0.5): h = e; c = swish(time_mlp_out(swish(time_mlp_in(tau)))) conditions
//                              every norm of every block (adaRMS, gated residuals)
//   h += pos_embed[c]                                                    learned (C, D)
//   Blocks x transformer_block: bidirectional self-attention over the chunk, cross-attention to
//     cond (B*N_cond, CondDim), MLP; pre-LayerNorm
//   v = decoder(h), a row-wise module D -> A: flow_action_decoder = final_norm -> action_out_proj
//     (pi0's action_out_proj after the expert's final norm; the default) or flow_mlp_decoder =
//     final_norm -> action_decoder.layer1 (D -> H) -> ReLU -> action_decoder.layer2 (H -> A)
//     (GR00T's two-layer action decoder after its DiT; ActAlign's "two-layer MLP action decoder")
// The cross-attention keys/values of cond are projected once per predict() and reused by all
// Euler steps (multi_head_attention::kv_cache); predict_uncached() recomputes them each step.
//
// Sharing: `decoder` (type decoder_t, params "final_norm.*" and "action_out_proj.*" or
// "action_decoder.*") is a trainable layer D -> A that another module may call on its own
// features (ActAlign maps CLS states through W, b and this decoder, recipes/actalign.hpp); its
// parameter gradients accumulate (+=) across users.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/time_embedding.hpp"
#include "vlat/layers/transformer_block.hpp"

namespace vlat::heads {

enum class time_fusion : std::uint8_t { mlp, ada_rms };

// The head's final action decoder: y = action_out_proj(final_norm(h)), h: (N, D) -> y: (N, A).
template <std::size_t D, std::size_t A>
struct flow_action_decoder {
    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = A;
    layer_norm<D> final_norm;
    linear<D, A> action_out_proj;

    struct cache {
        typename layer_norm<D>::cache norm;
        typename linear<D, A>::cache proj;
    };
    void init(rng& r) { action_out_proj.init(r); }
    void forward(matrix_view<const float, D> h, matrix_view<float, A> y, cache& c, workspace& ws) const {
        auto n = ws.alloc_matrix<float, D>(h.rows());
        final_norm.forward(h, n, c.norm, ws);
        action_out_proj.forward(n, y, c.proj, ws);
    }
    void backward(const cache& c, matrix_view<const float, A> dy, matrix_view<float, D> dh, workspace& ws) {
        workspace_scope scope(ws);
        auto dn = ws.alloc_matrix<float, D>(dy.rows());
        action_out_proj.backward(c.proj, dy, dn, ws);
        final_norm.backward(c.norm, dn, dh, ws);
    }
    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("final_norm", final_norm, f);
        visit_prefixed("action_out_proj", action_out_proj, f);
    }
};
static_assert(trainable<flow_action_decoder<8, 2>>);

// Two-layer decoder: y = action_decoder.layer2(relu(action_decoder.layer1(final_norm(h)))),
// h: (N, D) -> y: (N, A), hidden width H.
template <std::size_t D, std::size_t H, std::size_t A>
struct flow_mlp_decoder {
    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = A;
    layer_norm<D> final_norm;
    linear<D, H> layer1;
    linear<H, A> layer2;

    struct cache {
        typename layer_norm<D>::cache norm;
        typename linear<D, H>::cache l1;
        typename linear<H, A>::cache l2;
        matrix_view<const float, H> pre;  // (N, H) layer1 output
    };
    void init(rng& r) {
        layer1.init(r);
        layer2.init(r);
    }
    void forward(matrix_view<const float, D> h, matrix_view<float, A> y, cache& c, workspace& ws) const {
        auto n = ws.alloc_matrix<float, D>(h.rows());
        final_norm.forward(h, n, c.norm, ws);
        auto pre = ws.alloc_matrix<float, H>(h.rows());
        layer1.forward(n, pre, c.l1, ws);
        auto act = ws.alloc_matrix<float, H>(h.rows());
        relu::forward(pre.data(), act.data(), pre.size());
        layer2.forward(act, y, c.l2, ws);
        c.pre = pre;
    }
    void backward(const cache& c, matrix_view<const float, A> dy, matrix_view<float, D> dh, workspace& ws) {
        workspace_scope scope(ws);
        auto dact = ws.alloc_matrix<float, H>(dy.rows());
        layer2.backward(c.l2, dy, dact, ws);
        relu::backward(c.pre.data(), dact.data(), dact.data(), dact.size());
        auto dn = ws.alloc_matrix<float, D>(dy.rows());
        layer1.backward(c.l1, dact, dn, ws);
        final_norm.backward(c.norm, dn, dh, ws);
    }
    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("final_norm", final_norm, f);
        visit_prefixed("action_decoder.layer1", layer1, f);
        visit_prefixed("action_decoder.layer2", layer2, f);
    }
};
static_assert(trainable<flow_mlp_decoder<8, 8, 2>>);

struct flow_config {
    float time_alpha = 1.5f, time_beta = 1.f;      // t ~ Beta(alpha, beta) * scale + offset
    float time_scale = 0.999f, time_offset = 0.001f;
    std::size_t num_steps = 10;                     // Euler steps at inference
};

template <std::size_t CondDim, std::size_t C, std::size_t A, std::size_t D = 64, std::size_t Heads = 4,
          std::size_t MlpDim = 4 * D, std::size_t Blocks = 2, time_fusion Fusion = time_fusion::mlp,
          class Decoder = flow_action_decoder<D, A>>
struct flow_matching_head {
    static_assert(Blocks >= 1, "flow_matching_head: needs at least one block");
    static_assert(Decoder::in_dim == D && Decoder::out_dim == A, "flow_matching_head: the decoder must map D -> A");
    using decoder_t = Decoder;
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr std::size_t width = D;
    static constexpr std::size_t num_blocks = Blocks;
    static constexpr bool ada = Fusion == time_fusion::ada_rms;

    using block_t = transformer_block<block_config<D, Heads, MlpDim, gelu_tanh, norm_kind::layer_norm, true, CondDim,
                                                   ada ? conditioning::ada_rms : conditioning::none, D>>;
    using kv_cache = typename block_t::cross_t::kv_cache;

    linear<A, D> action_in_proj;
    sinusoidal_time_embedding<D> time_sinusoid;
    // fusion::mlp
    [[no_unique_address]] std::conditional_t<!ada, linear<2 * D, D>, no_param> action_time_mlp_in;
    [[no_unique_address]] std::conditional_t<!ada, linear<D, D>, no_param> action_time_mlp_out;
    // fusion::ada_rms
    [[no_unique_address]] std::conditional_t<ada, time_embedding_mlp<D, D, silu>, no_param> time_mlp;
    param<float, C, D> pos_embed;
    std::array<block_t, Blocks> blocks;
    Decoder decoder;
    flow_config cfg;

    // Activations of one velocity evaluation (training); all views into the workspace.
    struct net_cache {
        typename linear<A, D>::cache in;
        typename sinusoidal_time_embedding<D>::cache ts;
        typename linear<2 * D, D>::cache fuse_in;
        typename linear<D, D>::cache fuse_out;
        typename time_embedding_mlp<D, D, silu>::cache tmlp;
        matrix_view<const float, D> fuse_pre;        // (B*C, D) action_time_mlp_in output
        std::array<typename block_t::cache, Blocks> blk;
        typename Decoder::cache dec;
        matrix_view<const float, D> cvec;            // (B, D) adaRMS condition
        matrix_view<const float, CondDim> cond;
        std::size_t B = 0;
    };
    struct cache {
        net_cache net;
        const float* dv = nullptr;  // (B*C*A), d loss / d v
        std::size_t rows = 0;
    };

    void init(rng& r) {
        action_in_proj.init(r);
        if constexpr (!ada) {
            action_time_mlp_in.init(r);
            action_time_mlp_out.init(r);
        } else {
            time_mlp.init(r);
        }
        r.fill_normal(pos_embed.value.span(), 0.f, 0.02f);
        for (auto& b : blocks) b.init(r);
        decoder.init(r);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("action_in_proj", action_in_proj, f);
        if constexpr (!ada) {
            visit_prefixed("action_time_mlp_in", action_time_mlp_in, f);
            visit_prefixed("action_time_mlp_out", action_time_mlp_out, f);
        } else {
            time_mlp.visit_params(f);  // "time_mlp_in.*", "time_mlp_out.*"
        }
        f("pos_embed", pos_embed);
        for (std::size_t i = 0; i < Blocks; ++i) visit_prefixed("blocks." + std::to_string(i), blocks[i], f);
        decoder.visit_params(f);
    }

    // v (B*C, A) = velocity at x (B*C, A), times t (B). With kv (Blocks caches) the cross-attention
    // reads the projected conditioning (inference); otherwise cond is attended directly and the
    // activations go into nc for backward.
    void velocity(matrix_view<const float, A> x, std::span<const float> t, matrix_view<const float, CondDim> cond,
                  std::size_t B, const std::array<kv_cache, Blocks>* kv, matrix_view<float, A> v, net_cache& nc,
                  workspace& ws) const {
        const std::size_t n = B * C;
        auto e = ws.alloc_matrix<float, D>(n);
        action_in_proj.forward(x, e, nc.in, ws);
        auto h = ws.alloc_matrix<float, D>(n);
        matrix_view<const float, D> cvec;
        if constexpr (!ada) {
            auto tau = ws.alloc_matrix<float, D>(B);
            time_sinusoid.forward(t, tau, nc.ts, ws);
            auto cat = ws.alloc_matrix<float, 2 * D>(n);
            for (std::size_t r = 0; r < n; ++r)
                for (std::size_t j = 0; j < D; ++j) {
                    cat(r, j) = e(r, j);
                    cat(r, D + j) = tau(r / C, j);
                }
            auto pre = ws.alloc_matrix<float, D>(n);
            action_time_mlp_in.forward(cat, pre, nc.fuse_in, ws);
            auto act = ws.alloc_matrix<float, D>(n);
            silu::forward(pre.data(), act.data(), n * D);
            action_time_mlp_out.forward(act, h, nc.fuse_out, ws);
            nc.fuse_pre = pre;
        } else {
            auto cv = ws.alloc_matrix<float, D>(B);
            time_mlp.forward(t, cv, nc.tmlp, ws);
            cvec = cv;
            for (std::size_t i = 0; i < n * D; ++i) h.data()[i] = e.data()[i];
        }
        for (std::size_t r = 0; r < n; ++r)
            for (std::size_t j = 0; j < D; ++j) h(r, j) += pos_embed.value[(r % C) * D + j];
        typename block_t::context ctx;
        ctx.batch = B;
        ctx.cross = cond;
        ctx.cond = cvec;
        matrix_view<const float, D> cur = h;
        for (std::size_t i = 0; i < Blocks; ++i) {
            auto out = ws.alloc_matrix<float, D>(n);
            if (kv) blocks[i].forward_cached(cur, ctx, (*kv)[i], out, ws);
            else blocks[i].forward(cur, ctx, out, nc.blk[i], ws);
            cur = out;
        }
        decoder.forward(cur, v, nc.dec, ws);
        nc.cvec = cvec;
        nc.cond = cond;
        nc.B = B;
    }

    // dv (B*C, A) -> dcond (B*N_cond, CondDim) overwritten (skipped without data); params +=.
    void velocity_backward(const net_cache& nc, matrix_view<const float, A> dv, matrix_view<float, CondDim> dcond,
                           workspace& ws) {
        workspace_scope scope(ws);
        const std::size_t n = dv.rows(), B = nc.B;
        auto dh = ws.alloc_matrix<float, D>(n);
        decoder.backward(nc.dec, dv, dh, ws);
        auto dsrc = ws.alloc_matrix<float, CondDim>(nc.cond.rows());
        if (wanted(dcond))
            for (std::size_t r = 0; r < dcond.rows(); ++r)
                for (std::size_t j = 0; j < CondDim; ++j) dcond(r, j) = 0.f;
        matrix_view<float, D> dcvec;
        if constexpr (ada) {
            dcvec = ws.alloc_matrix<float, D>(B);
            for (std::size_t i = 0; i < B * D; ++i) dcvec.data()[i] = 0.f;
        }
        auto dcv_blk = ws.alloc_matrix<float, D>(B);
        auto dprev = ws.alloc_matrix<float, D>(n);
        for (std::size_t i = Blocks; i-- > 0;) {
            typename block_t::context_grad g;
            g.dcross = wanted(dcond) ? dsrc : matrix_view<float, CondDim>{};
            if constexpr (ada) g.dcond = dcv_blk;
            blocks[i].backward(nc.blk[i], dh, dprev, g, ws);
            if (wanted(dcond))
                for (std::size_t r = 0; r < dcond.rows(); ++r)
                    for (std::size_t j = 0; j < CondDim; ++j) dcond(r, j) += dsrc(r, j);
            if constexpr (ada)
                for (std::size_t k = 0; k < B * D; ++k) dcvec.data()[k] += dcv_blk.data()[k];
            for (std::size_t k = 0; k < n * D; ++k) dh.data()[k] = dprev.data()[k];
        }
        // h = fused + pos_embed
        for (std::size_t r = 0; r < n; ++r)
            for (std::size_t j = 0; j < D; ++j) pos_embed.grad[(r % C) * D + j] += dh(r, j);
        auto de = ws.alloc_matrix<float, D>(n);
        if constexpr (!ada) {
            auto dact = ws.alloc_matrix<float, D>(n);
            action_time_mlp_out.backward(nc.fuse_out, dh, dact, ws);
            silu::backward(nc.fuse_pre.data(), dact.data(), dact.data(), n * D);
            auto dcat = ws.alloc_matrix<float, 2 * D>(n);
            action_time_mlp_in.backward(nc.fuse_in, dact, dcat, ws);
            for (std::size_t r = 0; r < n; ++r)
                for (std::size_t j = 0; j < D; ++j) de(r, j) = dcat(r, j);  // the time half has no trainable input
        } else {
            time_mlp.backward(nc.tmlp, dcvec, {}, ws);
            for (std::size_t k = 0; k < n * D; ++k) de.data()[k] = dh.data()[k];
        }
        action_in_proj.backward(nc.in, de, {}, ws);
    }

    // Training loss: per sample t ~ Beta, eps ~ N(0, 1) from r (in this order: B times, then
    // B*C*A normals), then the openpi MSE.
    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng& r) const {
        return loss(cond, target, c, ws, r, batch_slice{target.rows() / C, 0});
    }
    // The same for rows [s.begin, s.begin + B) of a minibatch of s.rows rows (core/concepts.hpp
    // sliceable_action_head): s.rows times and s.rows*C*A normals are drawn in the order above,
    // and the slice's own are used.
    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng& r, batch_slice s) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "flow_matching_head::loss");
        VLAT_CHECK(s.begin + bd.B <= s.rows, "flow_matching_head::loss: rows [" << s.begin << ", " << s.begin + bd.B
                                                                                << ") of a minibatch of " << s.rows);
        const std::size_t n = bd.B * C;
        auto t = ws.alloc_span<float>(bd.B);
        for (std::size_t g = 0; g < s.rows; ++g) {
            const float tg = r.beta(cfg.time_alpha, cfg.time_beta) * cfg.time_scale + cfg.time_offset;
            if (g >= s.begin && g < s.begin + bd.B) t[g - s.begin] = tg;
        }
        auto x = ws.alloc_matrix<float, A>(n);
        auto u = ws.alloc_matrix<float, A>(n);
        for (std::size_t k = 0; k < s.begin * C * A; ++k) (void)r.normal();  // the rows before the slice
        for (std::size_t i = 0; i < n; ++i)
            for (std::size_t j = 0; j < A; ++j) {
                const float eps = r.normal();
                const float tb = t[i / C];
                x(i, j) = tb * eps + (1.f - tb) * target(i, j);
                u(i, j) = eps - target(i, j);
            }
        for (std::size_t k = (s.begin + bd.B) * C * A; k < s.rows * C * A; ++k) (void)r.normal();  // the rows after it
        auto v = ws.alloc_matrix<float, A>(n);
        velocity(x, t, cond, bd.B, nullptr, v, c.net, ws);
        float* d = ws.alloc<float>(n * A);
        c.dv = d;
        c.rows = n;
        return regression_loss(regression_loss_kind::mse, {v.data(), n * A}, {u.data(), n * A}, {d, n * A});
    }
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, A>(c.rows);
        for (std::size_t i = 0; i < c.rows * A; ++i) d.data()[i] = scale * c.dv[i];
        velocity_backward(c.net, d, dcond, ws);
    }

    // Euler integration from x_1 = noise (B*C, A) to chunk (B*C, A). kv: projected conditioning
    // (one per block) or null to recompute keys/values at every step.
    void integrate(matrix_view<const float, CondDim> cond, matrix_view<const float, A> noise, matrix_view<float, A> chunk,
                   const std::array<kv_cache, Blocks>* kv, workspace& ws) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "flow_matching_head::predict");
        check_same_rows(noise, chunk, "flow_matching_head::predict noise vs chunk");
        VLAT_CHECK(cfg.num_steps > 0, "flow_matching_head: num_steps is 0");
        const std::size_t n = bd.B * C;
        for (std::size_t i = 0; i < n; ++i)
            for (std::size_t j = 0; j < A; ++j) chunk(i, j) = noise(i, j);
        workspace_scope scope(ws);
        auto t = ws.alloc_span<float>(bd.B);
        auto v = ws.alloc_matrix<float, A>(n);
        const float dt = -1.f / float(cfg.num_steps);
        float time = 1.f;
        // openpi: while time >= -dt / 2 (robust to rounding of the accumulated time).
        while (time >= -dt / 2) {
            for (auto& ti : t) ti = time;
            {
                workspace_scope step(ws);
                net_cache nc;
                velocity(chunk, t, cond, bd.B, kv, v, nc, ws);
            }
            for (std::size_t i = 0; i < n; ++i)
                for (std::size_t j = 0; j < A; ++j) chunk(i, j) += dt * v(i, j);
            time += dt;
        }
    }

    // Projects cond through every block's cross-attention keys/values (once per chunk).
    void project_conditioning(matrix_view<const float, CondDim> cond, std::size_t B, std::array<kv_cache, Blocks>& kv,
                              workspace& ws) const {
        for (std::size_t i = 0; i < Blocks; ++i) blocks[i].project_cross(cond, B, kv[i], ws);
    }

    // Reproducible prediction from given noise (B*C, A), with the KV cache in `kv` (caller-owned;
    // resized on first use only).
    void predict_from_noise(matrix_view<const float, CondDim> cond, matrix_view<const float, A> noise,
                            matrix_view<float, A> chunk, std::array<kv_cache, Blocks>& kv, workspace& ws) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "flow_matching_head::predict");
        project_conditioning(cond, bd.B, kv, ws);
        integrate(cond, noise, chunk, &kv, ws);
    }
    // Same without the KV cache: keys and values of cond are recomputed at every Euler step.
    void predict_uncached(matrix_view<const float, CondDim> cond, matrix_view<const float, A> noise,
                          matrix_view<float, A> chunk, workspace& ws) const {
        integrate(cond, noise, chunk, nullptr, ws);
    }
    // Concept form: noise ~ N(0, 1) from r; the KV cache is per thread (allocated on the first
    // call of each thread, reused afterwards).
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng& r) const {
        thread_local std::array<kv_cache, Blocks> kv;
        workspace_scope scope(ws);
        auto noise = ws.alloc_matrix<float, A>(chunk.rows());
        r.fill_normal({noise.data(), noise.size()});
        predict_from_noise(cond, noise, chunk, kv, ws);
    }
};

}  // namespace vlat::heads
