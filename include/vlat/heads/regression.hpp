// vlat/heads/regression.hpp -- direct regression of the whole chunk in one pass.
//
// Regression-head study (paper 003) and OpenVLA-OFT: learned action queries, one per chunk step,
// read the conditioning through the Trunk and a row-wise decoder maps each query to the A action
// values:
//   a[b, c] = decoder(trunk(cond)[b, c])
// pooled_trunk (the default): trunk(cond)[b, c] = q_c + W mean_n cond[b, n] + b_W;
// attention_trunk_of (heads/action_trunk.hpp): the queries cross-attend over every token.
// Decoder: a two-layer GELU mlp by default, or OFT's mlp_resnet (LN -> fc1 -> ReLU -> 2 residual
// blocks -> LN -> fc2, prismatic/models/action_heads.py). Losses (regression_loss_kind): MSE,
// RMSE, L1 (OFT's L1RegressionActionHead), Huber with delta = 1.0.
#pragma once

#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/mlp.hpp"

namespace vlat::heads {

template <std::size_t CondDim, std::size_t C, std::size_t A, std::size_t Width = 64,
          class Decoder = mlp<Width, 2 * Width, A, gelu_erf>, class Trunk = pooled_trunk>
struct regression_head {
    static_assert(Decoder::in_dim == Width && Decoder::out_dim == A,
                  "regression_head: the decoder must map the query width to the action dim");
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = CondDim;

    using network = slot_network<CondDim, C, Width, Decoder, Trunk>;

    network net;
    regression_loss_kind loss_kind = regression_loss_kind::l1;
    float huber_delta = 1.f;

    struct cache {
        typename network::cache net;
        const float* dpred = nullptr;  // (B * C * A), workspace: dL/dprediction
        std::size_t rows = 0;
    };

    void init(rng& r) { net.init(r); }
    template <class F>
    void visit_params(F&& f) {
        net.visit_params(f);
    }

    // cond: (B * N_cond, CondDim), target: (B * C, A). Returns the loss; the cache keeps views
    // into ws for backward.
    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng&) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "regression_head::loss");
        const std::size_t n = bd.B * C * A;
        auto pred = ws.alloc_matrix<float, A>(bd.B * C);
        net.forward(cond, bd, pred, c.net, ws);
        float* t = ws.alloc<float>(n);
        copy_rows(target, t);
        float* d = ws.alloc<float>(n);
        c.dpred = d;
        c.rows = bd.B * C;
        return regression_loss(loss_kind, {pred.data(), n}, {t, n}, {d, n}, huber_delta);
    }
    // dcond: (B * N_cond, CondDim) = scale * dL/dcond; parameter grads += scale * dL/dparam.
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, A>(c.rows);
        for (std::size_t i = 0; i < c.rows * A; ++i) d.data()[i] = scale * c.dpred[i];
        net.backward(c.net, d, dcond, ws);
    }
    // cond: (B * N_cond, CondDim) -> chunk: (B * C, A). Workspace scratch only.
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "regression_head::predict");
        workspace_scope scope(ws);
        typename network::cache nc;
        net.forward(cond, bd, chunk, nc, ws);
    }
};

}  // namespace vlat::heads
