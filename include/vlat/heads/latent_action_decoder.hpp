// vlat/heads/latent_action_decoder.hpp -- UniVLA's action decoder over latent-action tokens.
//
// UniVLA (vla-scripts/finetune_libero.py ActionDecoder, MAPBlock): a learnable query pools the
// visual-token embeddings, a second learnable query (plus the visual summary) pools the
// latent-action-token embeddings, and a projection with tanh gives the chunk; L1 loss.
// Per sample, the conditioning rows are [visual tokens (N_cond - n_latent); latent-action tokens
// (n_latent)] (UniVLA: the last 4 latent-action hidden states), all of width D:
//   e_v = q_v + attn_v(q_v, LN_v(vis))                 multi-head cross-attention, one query
//   q   = q_l + e_v
//   e_l = q + attn_l(q, LN_l(lat))
//   a   = tanh(proj(e_l)) as (C, A)                    proj: mlp D -> Hidden -> C*A (GELU)
//   loss = mean |a - target|
// use_visual = false (UniVLA's "w/o visual" ablation): q = q_l, the visual query, norm and attention
// are not used and the visual tokens get zero gradient.
// Names: "visual_query", "latent_query", "visual_norm.*", "visual_attn.*", "latent_norm.*",
// "latent_attn.*", "proj.*".
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/attention.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/layers/norm.hpp"

namespace vlat::heads {

template <std::size_t D, std::size_t C, std::size_t A, std::size_t Heads = 4, std::size_t Hidden = 2 * D>
struct latent_action_decoder {
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = D;
    using attn_t = multi_head_attention<D, Heads>;
    using proj_t = mlp<D, Hidden, C * A, gelu_erf>;

    param<float, 1, D> visual_query;
    param<float, 1, D> latent_query;
    layer_norm<D> visual_norm, latent_norm;
    attn_t visual_attn, latent_attn;
    proj_t proj;
    std::size_t n_latent = 4;  // latent-action tokens at the end of each sample's conditioning
    bool use_visual = true;    // false: the latent query alone (no visual summary)

    struct cache {
        typename layer_norm<D>::cache vn, ln;
        typename attn_t::cache va, la;
        typename proj_t::cache p;
        matrix_view<const float, C * A> out;  // (B, C*A) tanh outputs
        const float* dout = nullptr;          // (B C A) d loss / d a
        batch_dims bd;
    };

    void init(rng& r) {
        r.fill_uniform(visual_query.value.span(), -1.f, 1.f);  // UniVLA: queries U(-1, 1)
        r.fill_uniform(latent_query.value.span(), -1.f, 1.f);
        visual_attn.init(r);
        latent_attn.init(r);
        proj.init(r);
    }
    template <class F>
    void visit_params(F&& f) {
        f("visual_query", visual_query);
        f("latent_query", latent_query);
        visit_prefixed("visual_norm", visual_norm, f);
        visit_prefixed("visual_attn", visual_attn, f);
        visit_prefixed("latent_norm", latent_norm, f);
        visit_prefixed("latent_attn", latent_attn, f);
        visit_prefixed("proj", proj, f);
    }

    // cond (B * N_cond, D) -> a (B, C*A) in (-1, 1).
    void run(matrix_view<const float, D> cond, batch_dims bd, matrix_view<float, C * A> a, cache& c, workspace& ws) const {
        VLAT_CHECK(n_latent >= 1 && n_latent < bd.n_cond,
                   "latent_action_decoder: " << bd.n_cond << " conditioning tokens per sample cannot hold " << n_latent
                                             << " latent-action tokens and at least one visual token");
        const std::size_t nv = bd.n_cond - n_latent, B = bd.B;
        auto vis = ws.alloc_matrix<float, D>(B * nv);
        auto lat = ws.alloc_matrix<float, D>(B * n_latent);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t i = 0; i < bd.n_cond; ++i)
                for (std::size_t j = 0; j < D; ++j) {
                    const float v = cond(b * bd.n_cond + i, j);
                    if (i < nv) vis(b * nv + i, j) = v;
                    else lat(b * n_latent + i - nv, j) = v;
                }
        auto visn = ws.alloc_matrix<float, D>(B * nv);
        visual_norm.forward(vis, visn, c.vn, ws);
        auto latn = ws.alloc_matrix<float, D>(B * n_latent);
        latent_norm.forward(lat, latn, c.ln, ws);
        auto q = ws.alloc_matrix<float, D>(B);
        if (use_visual) {
            auto qv = ws.alloc_matrix<float, D>(B);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t j = 0; j < D; ++j) qv(b, j) = visual_query.value[j];
            auto av = ws.alloc_matrix<float, D>(B);
            visual_attn.forward_cross(qv, visn, B, {}, av, c.va, ws);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t j = 0; j < D; ++j) q(b, j) = latent_query.value[j] + visual_query.value[j] + av(b, j);
        } else {
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t j = 0; j < D; ++j) q(b, j) = latent_query.value[j];
        }
        auto al = ws.alloc_matrix<float, D>(B);
        latent_attn.forward_cross(q, latn, B, {}, al, c.la, ws);
        auto el = ws.alloc_matrix<float, D>(B);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t j = 0; j < D; ++j) el(b, j) = q(b, j) + al(b, j);
        proj.forward(el, a, c.p, ws);
        for (std::size_t i = 0; i < B * C * A; ++i) a.data()[i] = std::tanh(a.data()[i]);
        c.out = a;
        c.bd = bd;
    }

    float loss(matrix_view<const float, D> cond, matrix_view<const float, A> target, cache& c, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "latent_action_decoder::loss");
        const std::size_t n = bd.B * C * A;
        auto a = ws.alloc_matrix<float, C * A>(bd.B);
        run(cond, bd, a, c, ws);
        float* t = ws.alloc<float>(n);
        copy_rows(target, t);
        float* d = ws.alloc<float>(n);
        c.dout = d;
        return regression_loss(regression_loss_kind::l1, {a.data(), n}, {t, n}, {d, n});
    }

    void backward(const cache& c, matrix_view<float, D> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        const std::size_t B = c.bd.B, nv = c.bd.n_cond - n_latent;
        auto dpre = ws.alloc_matrix<float, C * A>(B);
        for (std::size_t i = 0; i < B * C * A; ++i) {
            const float y = c.out.data()[i];
            dpre.data()[i] = scale * c.dout[i] * (1.f - y * y);  // tanh' = 1 - tanh^2
        }
        auto del = ws.alloc_matrix<float, D>(B);
        proj.backward(c.p, dpre, del, ws);
        // el = q + al(q, latn): dq = del + dq_attn; dlatn from the attention.
        auto dq = ws.alloc_matrix<float, D>(B);
        auto dlatn = ws.alloc_matrix<float, D>(B * n_latent);
        latent_attn.backward_cross(c.la, del, dq, dlatn, ws);
        for (std::size_t i = 0; i < B * D; ++i) dq.data()[i] += del.data()[i];
        // q = latent_query + visual_query + av(qv, visn)
        auto dvis = ws.alloc_matrix<float, D>(B * nv);
        if (use_visual) {
            auto dqv = ws.alloc_matrix<float, D>(B);
            auto dvisn = ws.alloc_matrix<float, D>(B * nv);
            visual_attn.backward_cross(c.va, dq, dqv, dvisn, ws);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t j = 0; j < D; ++j) {
                    if (!latent_query.frozen) latent_query.grad[j] += dq(b, j);
                    if (!visual_query.frozen) visual_query.grad[j] += dq(b, j) + dqv(b, j);
                }
            visual_norm.backward(c.vn, dvisn, dvis, ws);
        } else {
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t j = 0; j < D; ++j)
                    if (!latent_query.frozen) latent_query.grad[j] += dq(b, j);
            std::fill(dvis.data(), dvis.data() + dvis.size(), 0.f);
        }
        auto dlat = ws.alloc_matrix<float, D>(B * n_latent);
        latent_norm.backward(c.ln, dlatn, dlat, ws);
        if (!wanted(dcond)) return;
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t i = 0; i < c.bd.n_cond; ++i)
                for (std::size_t j = 0; j < D; ++j)
                    dcond(b * c.bd.n_cond + i, j) = i < nv ? dvis(b * nv + i, j) : dlat(b * n_latent + i - nv, j);
    }

    void predict(matrix_view<const float, D> cond, matrix_view<float, A> chunk, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "latent_action_decoder::predict");
        workspace_scope scope(ws);
        auto a = ws.alloc_matrix<float, C * A>(bd.B);
        cache c;
        run(cond, bd, a, c, ws);
        copy_rows(a.data(), chunk);
    }
};

}  // namespace vlat::heads
