// vlat/layers/attention.hpp -- multi-head scaled-dot-product attention with q/k/v/out projections.
//
//   q = x Wq^T + bq,  k = s Wk^T + bk,  v = s Wv^T + bv        (s = x for self-attention)
//   o_h = softmax(q_h k_h^T / sqrt(Dh) + mask) v_h per head h,  y = [o_1 .. o_H] Wo^T + bo
//
// Heads are interleaved in the (N, D) activations (head h = columns [h Dh, (h+1) Dh)), which is
// torch's layout after view(B, T, H, Dh); the fused kernel reads them through strided views.
// Names "q_proj", "k_proj", "v_proj", "out_proj" (each ".weight" (D, in), ".bias" (D)) as in
// HF/fairseq attention. torch.nn.MultiheadAttention packs the first three into in_proj_weight
// (3D, D) = [Wq; Wk; Wv] and in_proj_bias (3D) = [bq; bk; bv] (kdim == vdim == D only);
// split_in_proj / join_in_proj convert, and its "out_proj.*" keys match ours.
// Masks are kernels::attention_mask (none, causal, prefix_lm, key padding); the caller keeps the
// mask arrays alive until backward.
// kv_cache: the keys and values of a fixed source (conditioning tokens) projected once by
// project_kv and reused by forward_cached on every call (a flow head's 10 Euler steps).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/attention.hpp"
#include "vlat/kernels/attention_types.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/mlp.hpp"

namespace vlat {

template <std::size_t D, std::size_t H, std::size_t Dkv = D, template <std::size_t, std::size_t> class Lin = dense>
struct multi_head_attention {
    static_assert(H > 0 && D % H == 0, "multi_head_attention: model width D must be a multiple of the head count H");
    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = D;
    static constexpr std::size_t kv_dim = Dkv;
    static constexpr std::size_t n_heads = H;
    static constexpr std::size_t head_dim = D / H;

    Lin<D, D> q_proj;
    Lin<Dkv, D> k_proj;
    Lin<Dkv, D> v_proj;
    Lin<D, D> out_proj;

    struct cache {
        typename Lin<D, D>::cache q, o;
        typename Lin<Dkv, D>::cache k, v;
        matrix_view<const float, D> qh, kh, vh;  // (B*Tq, D), (B*Tk, D), (B*Tk, D) projections
        matrix_view<const float, D> att;         // (B*Tq, D) attention output before out_proj
        const float* lse = nullptr;              // (B, H, Tq)
        kernels::attention_shape shape;
        kernels::attention_mask mask;
    };

    // Projected keys and values of a fixed source, reused across calls.
    struct kv_cache {
        tensor<float, D> k, v;  // (B*Tk, D)
        std::size_t batch = 0, tokens = 0;
    };

    void init(rng& r) {
        q_proj.init(r);
        k_proj.init(r);
        v_proj.init(r);
        out_proj.init(r);
    }

    // Self-attention. x: (B*T, D) -> y: (B*T, D). Overwrites y.
    void forward(matrix_view<const float, D> x, std::size_t batch, const kernels::attention_mask& m,
                 matrix_view<float, D> y, cache& c, workspace& ws) const
        requires(Dkv == D)
    {
        forward_impl(x, x, batch, m, y, c, ws);
    }
    // Self-attention over one sequence without a mask (the uniform layer interface).
    void forward(matrix_view<const float, D> x, matrix_view<float, D> y, cache& c, workspace& ws) const
        requires(Dkv == D)
    {
        forward_impl(x, x, 1, {}, y, c, ws);
    }
    // Cross-attention. x: (B*Tq, D) queries, src: (B*Tk, Dkv) keys/values -> y: (B*Tq, D).
    void forward_cross(matrix_view<const float, D> x, matrix_view<const float, Dkv> src, std::size_t batch,
                       const kernels::attention_mask& m, matrix_view<float, D> y, cache& c, workspace& ws) const {
        forward_impl(x, src, batch, m, y, c, ws);
    }

    // Self-attention backward. dy: (B*T, D) -> dx: (B*T, D), the sum of the q, k and v paths.
    // Overwrites dx; ACCUMULATES into param grads.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx, workspace& ws)
        requires(Dkv == D)
    {
        workspace_scope scope(ws);
        matrix_view<float, D> dsrc;
        if (wanted(dx)) dsrc = ws.alloc_matrix<float, D>(c.kh.rows());
        backward_impl(c, dy, dx, dsrc, ws);
        if (wanted(dx))
            for (std::size_t r = 0; r < dx.rows(); ++r)
                for (std::size_t j = 0; j < D; ++j) dx(r, j) += dsrc(r, j);
    }
    // Cross-attention backward. dy: (B*Tq, D) -> dx: (B*Tq, D), dsrc: (B*Tk, Dkv). Overwrites both
    // (each skipped when it has no data); ACCUMULATES into param grads.
    void backward_cross(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx,
                        matrix_view<float, Dkv> dsrc, workspace& ws) {
        workspace_scope scope(ws);
        backward_impl(c, dy, dx, dsrc, ws);
    }

    // Projects a source once. src: (B*Tk, Dkv). kv.k, kv.v are resized only when the shape changes.
    void project_kv(matrix_view<const float, Dkv> src, std::size_t batch, kv_cache& kv, workspace& ws) const {
        VLAT_CHECK(batch > 0 && src.rows() % batch == 0,
                   "multi_head_attention::project_kv: " << src.rows() << " source rows not divisible by batch " << batch);
        if (kv.k.rows() != src.rows()) {
            kv.k.resize(src.rows());
            kv.v.resize(src.rows());
        }
        kv.batch = batch;
        kv.tokens = src.rows() / batch;
        workspace_scope scope(ws);
        typename Lin<Dkv, D>::cache ck, cv;
        k_proj.forward(src, kv.k.view(), ck, ws);
        v_proj.forward(src, kv.v.view(), cv, ws);
    }
    // Inference against a projected source. x: (B*Tq, D) -> y: (B*Tq, D). Overwrites y; the mask
    // refers to the cached keys (Tk = kv.tokens). Scratch is released before returning.
    void forward_cached(matrix_view<const float, D> x, const kv_cache& kv, const kernels::attention_mask& m,
                        matrix_view<float, D> y, workspace& ws) const {
        VLAT_CHECK(kv.batch > 0, "multi_head_attention::forward_cached: kv cache is empty (call project_kv)");
        VLAT_CHECK(x.rows() % kv.batch == 0, "multi_head_attention::forward_cached: " << x.rows()
                                                 << " query rows not divisible by the cached batch " << kv.batch);
        check_same_rows(x, y, "multi_head_attention::forward_cached x vs y");
        workspace_scope scope(ws);
        const kernels::attention_shape s{kv.batch, H, x.rows() / kv.batch, kv.tokens, head_dim};
        auto q = ws.alloc_matrix<float, D>(x.rows());
        auto att = ws.alloc_matrix<float, D>(x.rows());
        typename Lin<D, D>::cache cq, co;
        q_proj.forward(x, q, cq, ws);
        const kernels::attention_mask mm = prepared_mask(m, s, ws);
        kernels::attention_forward(s, heads(q.data(), s.Tq), heads(kv.k.data(), s.Tk), heads(kv.v.data(), s.Tk),
                                   heads(att.data(), s.Tq), nullptr, mm, scale());
        out_proj.forward(att, y, co, ws);
    }

    static float scale() { return 1.f / std::sqrt(float(head_dim)); }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("q_proj", q_proj, f);
        visit_prefixed("k_proj", k_proj, f);
        visit_prefixed("v_proj", v_proj, f);
        visit_prefixed("out_proj", out_proj, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_prefixed("q_proj", q_proj, f);
        visit_prefixed("k_proj", k_proj, f);
        visit_prefixed("v_proj", v_proj, f);
        visit_prefixed("out_proj", out_proj, f);
    }

private:
    template <class T>
    static kernels::strided4<T> heads(T* data, std::size_t tokens) {
        return kernels::heads_view(data, tokens, head_dim, D);
    }

    // prefix_lm needs Tq == Tk; its cumulative flags are computed once into the workspace.
    static kernels::attention_mask prepared_mask(const kernels::attention_mask& m, const kernels::attention_shape& s,
                                                 workspace& ws) {
        kernels::attention_mask mm = m;
        if (m.kind == kernels::mask_kind::prefix_lm) {
            VLAT_CHECK(s.Tq == s.Tk, "multi_head_attention: prefix_lm mask needs Tq == Tk, got " << s.Tq << " vs " << s.Tk);
            VLAT_CHECK(m.ar_flags != nullptr || m.cum != nullptr, "multi_head_attention: prefix_lm mask without ar_flags");
            if (!m.cum) {
                auto* cum = ws.alloc<std::int32_t>(s.B * s.Tk);
                kernels::prefix_lm_cumsum(m.ar_flags, s.B, s.Tk, cum);
                mm.cum = cum;
            }
        }
        return mm;
    }

    void forward_impl(matrix_view<const float, D> x, matrix_view<const float, Dkv> src, std::size_t batch,
                      const kernels::attention_mask& m, matrix_view<float, D> y, cache& c, workspace& ws) const {
        VLAT_CHECK(batch > 0 && x.rows() % batch == 0 && src.rows() % batch == 0,
                   "multi_head_attention: query rows " << x.rows() << " and source rows " << src.rows()
                                                       << " must both be multiples of batch " << batch);
        check_same_rows(x, y, "multi_head_attention x vs y");
        const kernels::attention_shape s{batch, H, x.rows() / batch, src.rows() / batch, head_dim};
        auto q = ws.alloc_matrix<float, D>(x.rows());
        auto k = ws.alloc_matrix<float, D>(src.rows());
        auto v = ws.alloc_matrix<float, D>(src.rows());
        auto att = ws.alloc_matrix<float, D>(x.rows());
        float* lse = ws.alloc<float>(s.B * H * s.Tq + 1);
        q_proj.forward(x, q, c.q, ws);
        k_proj.forward(src, k, c.k, ws);
        v_proj.forward(src, v, c.v, ws);
        c.mask = prepared_mask(m, s, ws);
        kernels::attention_forward(s, heads(q.data(), s.Tq), heads(k.data(), s.Tk), heads(v.data(), s.Tk),
                                   heads(att.data(), s.Tq), lse, c.mask, scale());
        out_proj.forward(att, y, c.o, ws);
        c.qh = q;
        c.kh = k;
        c.vh = v;
        c.att = att;
        c.lse = lse;
        c.shape = s;
    }

    void backward_impl(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx,
                       matrix_view<float, Dkv> dsrc, workspace& ws) {
        check_same_rows(c.att, dy, "multi_head_attention::backward cached queries vs dy");
        if (wanted(dsrc)) check_same_rows(c.kh, dsrc, "multi_head_attention::backward cached source vs dsrc");
        const auto& s = c.shape;
        auto datt = ws.alloc_matrix<float, D>(c.att.rows());
        auto dq = ws.alloc_matrix<float, D>(c.qh.rows());
        auto dk = ws.alloc_matrix<float, D>(c.kh.rows());
        auto dv = ws.alloc_matrix<float, D>(c.vh.rows());
        out_proj.backward(c.o, dy, datt, ws);
        kernels::attention_backward(s, heads(c.qh.data(), s.Tq), heads(c.kh.data(), s.Tk), heads(c.vh.data(), s.Tk),
                                    heads(c.att.data(), s.Tq), c.lse, heads(datt.data(), s.Tq), heads(dq.data(), s.Tq),
                                    heads(dk.data(), s.Tk), heads(dv.data(), s.Tk), c.mask, scale());
        q_proj.backward(c.q, dq, dx, ws);
        k_proj.backward(c.k, dk, dsrc, ws);
        if (!wanted(dsrc)) {
            v_proj.backward(c.v, dv, {}, ws);
            return;
        }
        auto tmp = ws.alloc_matrix<float, Dkv>(dsrc.rows());
        v_proj.backward(c.v, dv, tmp, ws);
        for (std::size_t r = 0; r < dsrc.rows(); ++r)
            for (std::size_t j = 0; j < Dkv; ++j) dsrc(r, j) += tmp(r, j);
    }
};

// torch.nn.MultiheadAttention's packed input projection <-> separate q/k/v projections.
// in_proj_weight: (3D, D) rows [Wq; Wk; Wv]; in_proj_bias: (3D) = [bq; bk; bv] (may be null when
// the attention has no bias).
namespace detail {
// A LoRA-wrapped projection exchanges its base layer's weights.
template <class Lin>
void copy_proj_in(const float* w, const float* b, Lin& l) {
    if constexpr (requires { l.base_layer; }) {
        copy_proj_in(w, b, l.base_layer);
    } else {
        std::memcpy(l.weight.value.data(), w, l.weight.size() * sizeof(float));
        if constexpr (Lin::has_bias)
            if (b) std::memcpy(l.bias.value.data(), b, l.bias.size() * sizeof(float));
    }
}
template <class Lin>
void copy_proj_out(const Lin& l, float* w, float* b) {
    if constexpr (requires { l.base_layer; }) {
        copy_proj_out(l.base_layer, w, b);
    } else {
        std::memcpy(w, l.weight.value.data(), l.weight.size() * sizeof(float));
        if constexpr (Lin::has_bias)
            if (b) std::memcpy(b, l.bias.value.data(), l.bias.size() * sizeof(float));
    }
}
}  // namespace detail

template <class Mha>
void split_in_proj(const float* in_proj_weight, const float* in_proj_bias, Mha& a) {
    constexpr std::size_t D = Mha::in_dim;
    static_assert(Mha::kv_dim == D, "split_in_proj: torch packs in_proj only when kdim == vdim == embed_dim");
    const auto bias = [&](std::size_t i) { return in_proj_bias ? in_proj_bias + i * D : nullptr; };
    detail::copy_proj_in(in_proj_weight, bias(0), a.q_proj);
    detail::copy_proj_in(in_proj_weight + D * D, bias(1), a.k_proj);
    detail::copy_proj_in(in_proj_weight + 2 * D * D, bias(2), a.v_proj);
}
template <class Mha>
void join_in_proj(const Mha& a, float* in_proj_weight, float* in_proj_bias) {
    constexpr std::size_t D = Mha::in_dim;
    static_assert(Mha::kv_dim == D, "join_in_proj: torch packs in_proj only when kdim == vdim == embed_dim");
    const auto bias = [&](std::size_t i) { return in_proj_bias ? in_proj_bias + i * D : nullptr; };
    detail::copy_proj_out(a.q_proj, in_proj_weight, bias(0));
    detail::copy_proj_out(a.k_proj, in_proj_weight + D * D, bias(1));
    detail::copy_proj_out(a.v_proj, in_proj_weight + 2 * D * D, bias(2));
}

static_assert(trainable<multi_head_attention<8, 2>>);

}  // namespace vlat
