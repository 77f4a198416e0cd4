// vlat/heads/bin_token.hpp -- OpenVLA's 256-bin action tokens as a head.
//
// One slot per (chunk step, action dim), C * A slots, each with 256 logits (the classes of
// heads/bins.hpp: numpy digitize over linspace(-1, 1, 256), minus one). Training: mean CE over
// the C * A tokens of every sample (OpenVLA trains CE on the action tokens only). Decoding:
// argmax, then the bin center (class 255 decodes as center 254: 255 intervals). The slots read
// the conditioning through the Trunk (heads/common.hpp: pooled_trunk, the default, or
// heads/action_trunk.hpp attention_trunk_of), like OFT's placeholder action tokens read by a
// bidirectional backbone.
#pragma once

#include <cstddef>
#include <cstdint>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/mlp.hpp"

namespace vlat::heads {

template <std::size_t CondDim, std::size_t C, std::size_t A, std::size_t Width = 64,
          class Decoder = mlp<Width, 2 * Width, uniform_bins::num_classes, gelu_erf>, class Trunk = pooled_trunk>
struct bin_token_head {
    static constexpr std::size_t num_bins = uniform_bins::num_classes;
    static_assert(Decoder::in_dim == Width && Decoder::out_dim == num_bins,
                  "bin_token_head: the decoder must map the query width to 256 logits");
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = CondDim;
    using network = slot_network<CondDim, C * A, Width, Decoder, Trunk>;

    network net;

    struct cache {
        typename network::cache net;
        matrix_view<const float, num_bins> dlogits;  // (B * C * A, 256), workspace
    };

    void init(rng& r) { net.init(r); }
    template <class F>
    void visit_params(F&& f) {
        net.visit_params(f);
    }

    // Logits (B * C * A, 256) for cond (B * N_cond, CondDim); slot c * A + a is step c, dim a.
    void logits(matrix_view<const float, CondDim> cond, batch_dims bd, matrix_view<float, num_bins> z,
                typename network::cache& nc, workspace& ws) const {
        net.forward(cond, bd, z, nc, ws);
    }

    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng&) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "bin_token_head::loss");
        const std::size_t n = bd.B * C * A;
        auto z = ws.alloc_matrix<float, num_bins>(n);
        logits(cond, bd, z, c.net, ws);
        auto labels = ws.alloc_span<std::int32_t>(n);
        for (std::size_t r = 0; r < bd.B * C; ++r)
            for (std::size_t a = 0; a < A; ++a) labels[r * A + a] = uniform_bins::encode(target(r, a));
        auto dz = ws.alloc_matrix<float, num_bins>(n);
        c.dlogits = dz;
        return cross_entropy_rows(z, labels, {}, dz);
    }
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, num_bins>(c.dlogits.rows());
        for (std::size_t i = 0; i < d.size(); ++i) d.data()[i] = scale * c.dlogits.data()[i];
        net.backward(c.net, d, dcond, ws);
    }
    // Argmax bin per (step, dim), decoded to its center.
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "bin_token_head::predict");
        workspace_scope scope(ws);
        auto z = ws.alloc_matrix<float, num_bins>(bd.B * C * A);
        typename network::cache nc;
        logits(cond, bd, z, nc, ws);
        for (std::size_t r = 0; r < bd.B * C; ++r)
            for (std::size_t a = 0; a < A; ++a) {
                const float* zr = z.row(r * A + a);
                std::size_t best = 0;
                for (std::size_t k = 1; k < num_bins; ++k)
                    if (zr[k] > zr[best]) best = k;
                chunk(r, a) = uniform_bins::decode(static_cast<std::int32_t>(best));
            }
    }
};

}  // namespace vlat::heads
