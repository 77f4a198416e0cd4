// vlat/heads/common.hpp -- pieces the action heads share.
//
//   head_batch:      B and N_cond from row counts (cond rows = B * N_cond, chunk rows = B * C)
//   pooled_queries:  learned per-slot queries plus a projection of the mean-pooled conditioning,
//                    h[b, s] = q_s + W mean_n(cond[b, n]) + b_W     (B * Slots, Width)
//   pooled_trunk:    the tag of pooled_queries for a slot head's Trunk parameter (the default);
//                    heads/action_trunk.hpp has attention_trunk_of, queries that cross-attend
//                    over every conditioning token
//   slot_network:    a trunk followed by a row-wise decoder applied to every slot
//   mlp_resnet:      OpenVLA-OFT's MLPResNet (prismatic/models/action_heads.py):
//                    LN -> fc1 -> ReLU -> Blocks x (x + ReLU(Linear(LN(x)))) -> LN -> fc2
//   regression_loss: MSE, RMSE, L1, Huber(delta) over all elements, with their gradients
//   cross_entropy_rows: mean CE over rows of logits with the gradient, ignore-index aware
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/layers/norm.hpp"

namespace vlat::heads {

struct batch_dims {
    std::size_t B = 0;       // batch
    std::size_t n_cond = 0;  // conditioning tokens per sample
};

// cond rows = B * n_cond and out rows = B * C; both must divide exactly.
inline batch_dims head_batch(std::size_t cond_rows, std::size_t out_rows, std::size_t C, const char* who) {
    VLAT_CHECK(out_rows > 0 && out_rows % C == 0,
               who << ": chunk/target has " << out_rows << " rows, not a positive multiple of the chunk length " << C);
    const std::size_t B = out_rows / C;
    VLAT_CHECK(cond_rows > 0 && cond_rows % B == 0,
               who << ": cond has " << cond_rows << " rows, not a positive multiple of the batch " << B);
    return {B, cond_rows / B};
}

// ------------------------------------------------------------------------------------------------
template <std::size_t CondDim, std::size_t Slots, std::size_t Width>
struct pooled_queries {
    using scalar = float;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr std::size_t slots = Slots;
    static constexpr std::size_t width = Width;

    linear<CondDim, Width> cond_proj;
    param<float, Slots, Width> queries;  // (Slots, Width)

    struct cache {
        typename linear<CondDim, Width>::cache proj;
        batch_dims bd;
    };

    void init(rng& r) {
        cond_proj.init(r);
        r.fill_normal(queries.value.span(), 0.f, 0.5f);
    }

    // cond: (B * n_cond, CondDim) -> h: (B * Slots, Width). Overwrites h.
    void forward(matrix_view<const float, CondDim> cond, batch_dims bd, matrix_view<float, Width> h, cache& c,
                 workspace& ws) const {
        VLAT_CHECK(h.rows() == bd.B * Slots, "pooled_queries: h has " << h.rows() << " rows, need B * slots = " << bd.B * Slots);
        auto pooled = ws.alloc_matrix<float, CondDim>(bd.B);
        const float inv = 1.f / float(bd.n_cond);
        for (std::size_t b = 0; b < bd.B; ++b) {
            float* p = pooled.row(b);
            for (std::size_t j = 0; j < CondDim; ++j) p[j] = 0.f;
            for (std::size_t n = 0; n < bd.n_cond; ++n) {
                const float* x = cond.row(b * bd.n_cond + n);
                for (std::size_t j = 0; j < CondDim; ++j) p[j] += x[j];
            }
            for (std::size_t j = 0; j < CondDim; ++j) p[j] *= inv;
        }
        auto proj = ws.alloc_matrix<float, Width>(bd.B);
        cond_proj.forward(pooled, proj, c.proj, ws);
        for (std::size_t b = 0; b < bd.B; ++b)
            for (std::size_t s = 0; s < Slots; ++s) {
                float* o = h.row(b * Slots + s);
                const float* q = queries.value.data() + s * Width;
                const float* p = proj.row(b);
                for (std::size_t j = 0; j < Width; ++j) o[j] = q[j] + p[j];
            }
        c.bd = bd;
    }

    // dh: (B * Slots, Width) -> dcond: (B * n_cond, CondDim) (overwritten; skipped if no data).
    void backward(const cache& c, matrix_view<const float, Width> dh, matrix_view<float, CondDim> dcond, workspace& ws) {
        const auto bd = c.bd;
        workspace_scope scope(ws);
        auto dproj = ws.alloc_matrix<float, Width>(bd.B);
        for (std::size_t b = 0; b < bd.B; ++b) {
            float* dp = dproj.row(b);
            for (std::size_t j = 0; j < Width; ++j) dp[j] = 0.f;
            for (std::size_t s = 0; s < Slots; ++s) {
                const float* d = dh.row(b * Slots + s);
                float* dq = queries.grad.data() + s * Width;
                for (std::size_t j = 0; j < Width; ++j) {
                    dp[j] += d[j];
                    if (!queries.frozen) dq[j] += d[j];
                }
            }
        }
        if (!wanted(dcond)) {
            cond_proj.backward(c.proj, dproj, {}, ws);
            return;
        }
        auto dpool = ws.alloc_matrix<float, CondDim>(bd.B);
        cond_proj.backward(c.proj, dproj, dpool, ws);
        const float inv = 1.f / float(bd.n_cond);
        for (std::size_t b = 0; b < bd.B; ++b)
            for (std::size_t n = 0; n < bd.n_cond; ++n) {
                float* d = dcond.row(b * bd.n_cond + n);
                for (std::size_t j = 0; j < CondDim; ++j) d[j] = dpool(b, j) * inv;
            }
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("cond_proj", cond_proj, f);
        f("queries", queries);
    }
};

// A Trunk tag names a trunk template `type<CondDim, Slots, Width>` with the interface of
// pooled_queries: init(r), forward(cond, batch_dims, h, cache, ws), backward(cache, dh, dcond, ws),
// visit_params(f).
struct pooled_trunk {
    template <std::size_t CondDim, std::size_t Slots, std::size_t Width>
    using type = pooled_queries<CondDim, Slots, Width>;
};

// ------------------------------------------------------------------------------------------------
// OFT MLPResNet; parameter names follow the PyTorch module: "layer_norm1.*", "fc1.*",
// "mlp_resnet_blocks.<i>.ffn.0.*" (LayerNorm), "mlp_resnet_blocks.<i>.ffn.1.*" (Linear),
// "layer_norm2.*", "fc2.*".
// Act is ReLU in OFT; another activation tag can be given (the gradient check uses a smooth one).
template <std::size_t In, std::size_t Hidden, std::size_t Out, std::size_t Blocks = 2, activation Act = relu>
struct mlp_resnet {
    using scalar = float;
    static constexpr std::size_t in_dim = In;
    static constexpr std::size_t hidden_dim = Hidden;
    static constexpr std::size_t out_dim = Out;
    static constexpr std::size_t num_blocks = Blocks;

    struct block {
        layer_norm<Hidden> norm;
        linear<Hidden, Hidden> fc;
    };
    layer_norm<In> layer_norm1;
    linear<In, Hidden> fc1;
    std::array<block, Blocks> blocks;
    layer_norm<Hidden> layer_norm2;
    linear<Hidden, Out> fc2;

    struct cache {
        typename layer_norm<In>::cache ln1;
        typename linear<In, Hidden>::cache fc1;
        matrix_view<const float, Hidden> h1;  // fc1 pre-activation
        struct block_cache {
            typename layer_norm<Hidden>::cache norm;
            typename linear<Hidden, Hidden>::cache fc;
            matrix_view<const float, Hidden> pre;  // fc pre-activation
        };
        std::array<block_cache, Blocks> blocks;
        typename layer_norm<Hidden>::cache ln2;
        typename linear<Hidden, Out>::cache fc2;
    };

    void init(rng& r) {
        fc1.init(r);
        for (auto& b : blocks) b.fc.init(r);
        fc2.init(r);
    }

    // x: (N, In) -> y: (N, Out). Overwrites y.
    void forward(matrix_view<const float, In> x, matrix_view<float, Out> y, cache& c, workspace& ws) const {
        const std::size_t n = x.rows();
        auto a = ws.alloc_matrix<float, In>(n);
        layer_norm1.forward(x, a, c.ln1, ws);
        auto h1 = ws.alloc_matrix<float, Hidden>(n);
        fc1.forward(a, h1, c.fc1, ws);
        c.h1 = h1;
        auto h = ws.alloc_matrix<float, Hidden>(n);
        Act::forward(h1.data(), h.data(), n * Hidden);
        for (std::size_t i = 0; i < Blocks; ++i) {
            auto u = ws.alloc_matrix<float, Hidden>(n);
            blocks[i].norm.forward(h, u, c.blocks[i].norm, ws);
            auto pre = ws.alloc_matrix<float, Hidden>(n);
            blocks[i].fc.forward(u, pre, c.blocks[i].fc, ws);
            c.blocks[i].pre = pre;
            auto next = ws.alloc_matrix<float, Hidden>(n);
            Act::forward(pre.data(), next.data(), n * Hidden);
            for (std::size_t k = 0; k < n * Hidden; ++k) next.data()[k] += h.data()[k];
            h = next;
        }
        auto v = ws.alloc_matrix<float, Hidden>(n);
        layer_norm2.forward(h, v, c.ln2, ws);
        fc2.forward(v, y, c.fc2, ws);
    }

    // dy: (N, Out) -> dx: (N, In). Overwrites dx (skipped if no data); param grads +=.
    void backward(const cache& c, matrix_view<const float, Out> dy, matrix_view<float, In> dx, workspace& ws) {
        const std::size_t n = dy.rows();
        workspace_scope scope(ws);
        auto dv = ws.alloc_matrix<float, Hidden>(n);
        fc2.backward(c.fc2, dy, dv, ws);
        auto dh = ws.alloc_matrix<float, Hidden>(n);
        layer_norm2.backward(c.ln2, dv, dh, ws);
        auto dpre = ws.alloc_matrix<float, Hidden>(n);
        auto du = ws.alloc_matrix<float, Hidden>(n);
        for (std::size_t i = Blocks; i-- > 0;) {
            // h_out = h_in + act(pre): d h_in = dh + LN^T(fc^T(act'(pre) dh)).
            Act::backward(c.blocks[i].pre.data(), dh.data(), dpre.data(), n * Hidden);
            blocks[i].fc.backward(c.blocks[i].fc, dpre, du, ws);
            blocks[i].norm.backward(c.blocks[i].norm, du, dpre, ws);
            for (std::size_t k = 0; k < n * Hidden; ++k) dh.data()[k] += dpre.data()[k];
        }
        Act::backward(c.h1.data(), dh.data(), dh.data(), n * Hidden);
        auto da = ws.alloc_matrix<float, In>(n);
        fc1.backward(c.fc1, dh, da, ws);
        if (wanted(dx)) layer_norm1.backward(c.ln1, da, dx, ws);
        else layer_norm1.backward(c.ln1, da, {}, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("layer_norm1", layer_norm1, f);
        visit_prefixed("fc1", fc1, f);
        for (std::size_t i = 0; i < Blocks; ++i) {
            const std::string p = "mlp_resnet_blocks." + std::to_string(i) + ".ffn.";
            visit_prefixed(p + "0", blocks[i].norm, f);
            visit_prefixed(p + "1", blocks[i].fc, f);
        }
        visit_prefixed("layer_norm2", layer_norm2, f);
        visit_prefixed("fc2", fc2, f);
    }
};

// ------------------------------------------------------------------------------------------------
// A trunk followed by a row-wise decoder applied to every slot:
//   out[b, s] = decoder(trunk(cond)[b, s])     (B * Slots, Decoder::out_dim)
// With pooled_trunk: trunk(cond)[b, s] = q_s + W mean_n cond[b, n] (names "cond_proj.*",
// "queries"); with attention_trunk_of (heads/action_trunk.hpp): "queries", "blocks.<i>.*",
// "final_norm.*". The decoder's names are "decoder.*".
template <std::size_t CondDim, std::size_t Slots, std::size_t Width, class Decoder, class Trunk = pooled_trunk>
struct slot_network {
    static_assert(Decoder::in_dim == Width, "slot_network: decoder in_dim must equal the query width");
    using scalar = float;
    using trunk_t = typename Trunk::template type<CondDim, Slots, Width>;
    static constexpr std::size_t out_dim = Decoder::out_dim;

    trunk_t trunk;
    Decoder decoder;

    struct cache {
        typename trunk_t::cache trunk;
        typename Decoder::cache decoder;
    };

    void init(rng& r) {
        trunk.init(r);
        decoder.init(r);
    }
    // cond: (B * n_cond, CondDim) -> out: (B * Slots, out_dim). Overwrites out.
    void forward(matrix_view<const float, CondDim> cond, batch_dims bd, matrix_view<float, out_dim> out, cache& c,
                 workspace& ws) const {
        auto h = ws.alloc_matrix<float, Width>(bd.B * Slots);
        trunk.forward(cond, bd, h, c.trunk, ws);
        decoder.forward(h, out, c.decoder, ws);
    }
    // dout: (B * Slots, out_dim) -> dcond: (B * n_cond, CondDim), overwritten (skipped if no data).
    void backward(const cache& c, matrix_view<const float, out_dim> dout, matrix_view<float, CondDim> dcond, workspace& ws) {
        workspace_scope scope(ws);
        auto dh = ws.alloc_matrix<float, Width>(dout.rows());
        decoder.backward(c.decoder, dout, dh, ws);
        trunk.backward(c.trunk, dh, dcond, ws);
    }
    template <class F>
    void visit_params(F&& f) {
        trunk.visit_params(f);
        visit_prefixed("decoder", decoder, f);
    }
};

// Copies a strided (N, Cols) view into contiguous storage and back.
template <std::size_t Cols>
void copy_rows(matrix_view<const float, Cols> src, float* dst) {
    for (std::size_t r = 0; r < src.rows(); ++r)
        for (std::size_t j = 0; j < Cols; ++j) dst[r * Cols + j] = src(r, j);
}
template <std::size_t Cols>
void copy_rows(const float* src, matrix_view<float, Cols> dst) {
    for (std::size_t r = 0; r < dst.rows(); ++r)
        for (std::size_t j = 0; j < Cols; ++j) dst(r, j) = src[r * Cols + j];
}

// ------------------------------------------------------------------------------------------------
enum class regression_loss_kind : std::uint8_t { mse, rmse, l1, huber };

// Loss over all elements of pred vs target (both n values); writes dpred = dL/dpred (n values).
//   mse   = mean (p - t)^2                      d = 2 (p - t) / n
//   rmse  = sqrt(mse)                           d = (p - t) / (n rmse)   (0 when rmse == 0)
//   l1    = mean |p - t|                        d = sign(p - t) / n      (0 at p == t, torch's choice)
//   huber = mean h(p - t), h(e) = e^2/2 for |e| <= delta, delta (|e| - delta/2) otherwise
//           (torch.nn.HuberLoss, delta = 1.0)   d = clamp(e, -delta, delta) / n
inline float regression_loss(regression_loss_kind kind, std::span<const float> pred, std::span<const float> target,
                             std::span<float> dpred, float delta = 1.f) {
    const std::size_t n = pred.size();
    VLAT_CHECK(target.size() == n && (dpred.empty() || dpred.size() == n),
               "regression_loss: pred " << n << ", target " << target.size() << ", dpred " << dpred.size() << " values");
    double s = 0;
    for (std::size_t i = 0; i < n; ++i) {
        const double e = double(pred[i]) - target[i];
        switch (kind) {
            case regression_loss_kind::mse:
            case regression_loss_kind::rmse: s += e * e; break;
            case regression_loss_kind::l1: s += std::fabs(e); break;
            case regression_loss_kind::huber: s += std::fabs(e) <= delta ? 0.5 * e * e : delta * (std::fabs(e) - 0.5 * delta); break;
        }
    }
    const double mean = s / double(n);
    const double value = kind == regression_loss_kind::rmse ? std::sqrt(mean) : mean;
    if (!dpred.empty())
        for (std::size_t i = 0; i < n; ++i) {
            const double e = double(pred[i]) - target[i];
            double d = 0;
            switch (kind) {
                case regression_loss_kind::mse: d = 2 * e; break;
                case regression_loss_kind::rmse: d = value > 0 ? e / value : 0.0; break;
                case regression_loss_kind::l1: d = e > 0 ? 1.0 : (e < 0 ? -1.0 : 0.0); break;
                case regression_loss_kind::huber: d = e > delta ? delta : (e < -delta ? -delta : e); break;
            }
            dpred[i] = static_cast<float>(d / double(n));
        }
    return static_cast<float>(value);
}

inline constexpr std::int32_t ignore_index = -100;  // torch.nn.CrossEntropyLoss default

// Weighted CE over rows: logits (N, V), labels (N) in [0, V) or ignore_index, weights (N) or
// empty (1 each). Returns sum_n w_n CE_n / denom (denom = number of non-ignored rows when <= 0)
// and writes dlogits (N, V) = w_n (softmax - onehot) / denom (zero rows for ignored labels).
inline float cross_entropy_rows(dmatrix_view<const float> logits, std::span<const std::int32_t> labels,
                                std::span<const float> weights, dmatrix_view<float> dlogits, double denom = 0) {
    const std::size_t N = logits.rows(), V = logits.cols();
    VLAT_CHECK(labels.size() == N && (weights.empty() || weights.size() == N),
               "cross_entropy_rows: logits have " << N << " rows, labels " << labels.size() << ", weights " << weights.size());
    const bool grad = dlogits.data() != nullptr;
    if (grad)
        VLAT_CHECK(dlogits.rows() == N && dlogits.cols() == V, "cross_entropy_rows: dlogits (" << dlogits.rows() << ", "
                                                                                               << dlogits.cols() << ")");
    if (denom <= 0) {
        denom = 0;
        for (auto l : labels) denom += l != ignore_index;
        if (denom == 0) denom = 1;
    }
    double total = 0;
    for (std::size_t n = 0; n < N; ++n) {
        const std::int32_t y = labels[n];
        if (y == ignore_index) {
            if (grad)
                for (std::size_t v = 0; v < V; ++v) dlogits(n, v) = 0.f;
            continue;
        }
        VLAT_CHECK(y >= 0 && std::size_t(y) < V, "cross_entropy_rows: label " << y << " at row " << n << " outside [0, " << V << ")");
        const float* z = logits.row(n);
        double mx = z[0];
        for (std::size_t v = 1; v < V; ++v) mx = z[v] > mx ? z[v] : mx;
        double zs = 0;
        for (std::size_t v = 0; v < V; ++v) zs += std::exp(double(z[v]) - mx);
        const double w = weights.empty() ? 1.0 : double(weights[n]);
        total += w * (mx + std::log(zs) - z[std::size_t(y)]);
        if (grad)
            for (std::size_t v = 0; v < V; ++v)
                dlogits(n, v) = static_cast<float>(w * (std::exp(double(z[v]) - mx) / zs - (v == std::size_t(y))) / denom);
    }
    return static_cast<float>(total / denom);
}

}  // namespace vlat::heads
