// vlat/layers/history_tokens.hpp -- the last K executed actions as K conditioning tokens.
//
// x (B*K, A) normalized executed actions, oldest first -> y (B*K, D),
//   y[b K + j] = W x[b K + j] + b_W + pos_embed[j]
// Names: "proj.weight" (D, A), "proj.bias" (D), "pos_embed" (K, D).
#pragma once

#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"

namespace vlat {

template <std::size_t A, std::size_t D, std::size_t K>
struct history_tokens {
    static_assert(K >= 1, "history_tokens: needs at least one history step");
    using scalar = float;
    static constexpr std::size_t in_dim = A, out_dim = D, steps = K;

    linear<A, D> proj;
    param<float, K, D> pos_embed;

    struct cache {
        typename linear<A, D>::cache proj;
    };

    void init(rng& r) {
        proj.init(r);
        r.fill_normal(pos_embed.value.span(), 0.f, 0.02f);
    }

    // x: (N, A) -> y: (N, D), N = B * K; overwrites y.
    void forward(matrix_view<const float, A> x, matrix_view<float, D> y, cache& c, workspace& ws) const {
        VLAT_CHECK(x.rows() % K == 0, "history_tokens: x has " << x.rows() << " rows, not a multiple of the history length " << K);
        proj.forward(x, y, c.proj, ws);
        for (std::size_t i = 0; i < y.rows(); ++i) {
            float* o = y.row(i);
            const float* p = pos_embed.value.data() + (i % K) * D;
            for (std::size_t j = 0; j < D; ++j) o[j] += p[j];
        }
    }
    // dy: (N, D) -> dx: (N, A), overwritten (skipped when dx has no data); param grads +=.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, A> dx, workspace& ws) {
        if (!pos_embed.frozen)
            for (std::size_t i = 0; i < dy.rows(); ++i) {
                const float* d = dy.row(i);
                float* g = pos_embed.grad.data() + (i % K) * D;
                for (std::size_t j = 0; j < D; ++j) g[j] += d[j];
            }
        proj.backward(c.proj, dy, dx, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("proj", proj, f);
        f("pos_embed", pos_embed);
    }
};

}  // namespace vlat
