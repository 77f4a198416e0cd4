// vlat/heads/action_trunk.hpp -- the attention trunk: learned action queries that read every
// conditioning token, the reading mechanism of the flow head, for any slot head.
//
//   attention_trunk<CondDim, Slots, Width, Heads, MlpDim, Blocks>
//     h0[b, s] = queries[s]                              learned (Slots, Width), init N(0, 1)
//     h = Blocks x transformer_block(h): bidirectional self-attention over the Slots of each
//         sample, cross-attention to cond (B * N_cond, CondDim), GELU(tanh) MLP; pre-LayerNorm
//     out = final_norm(h)                                          (B * Slots, Width)
//   The block type is flow_matching_head's (heads/flow_matching.hpp) with the same Heads, MlpDim
//   and Blocks; the trunk has learned queries where the flow head has the embedded noisy actions
//   plus the time, and no time input. Names: "queries", "blocks.<i>.*", "final_norm.*".
//
//   attention_trunk_of<Heads, MlpDim, Blocks>   the tag a slot head takes as its Trunk parameter
//                                                (heads/common.hpp: pooled_trunk is the default);
//                                                MlpDim = 0 means 4 * Width
// Every slot head of the library (regression, bin tokens, expectation, xVal, FoNE) reads the
// backbone through `Trunk::type<CondDim, Slots, Width>`, so a head study can hold the reading
// mechanism fixed and vary only the output parameterization.
#pragma once

#include <array>
#include <cstddef>
#include <string>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/transformer_block.hpp"

namespace vlat::heads {

template <std::size_t CondDim, std::size_t Slots, std::size_t Width, std::size_t Heads = 4, std::size_t MlpDim = 4 * Width,
          std::size_t Blocks = 2>
struct attention_trunk {
    static_assert(Blocks >= 1, "attention_trunk: needs at least one block");
    static_assert(Width % Heads == 0, "attention_trunk: the width must be a multiple of the head count");
    using scalar = float;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr std::size_t slots = Slots;
    static constexpr std::size_t width = Width;
    static constexpr std::size_t num_blocks = Blocks;
    using block_t = transformer_block<block_config<Width, Heads, MlpDim, gelu_tanh, norm_kind::layer_norm, true, CondDim>>;

    param<float, Slots, Width> queries;  // (Slots, Width)
    std::array<block_t, Blocks> blocks;
    layer_norm<Width> final_norm;

    struct cache {
        std::array<typename block_t::cache, Blocks> blk;
        typename layer_norm<Width>::cache norm;
        batch_dims bd;
    };

    void init(rng& r) {
        r.fill_normal(queries.value.span(), 0.f, 1.f);  // torch.nn.Embedding's N(0, 1), DETR's query_embed
        for (auto& b : blocks) b.init(r);
        final_norm.init(r);
    }

    // cond: (B * n_cond, CondDim) -> h: (B * Slots, Width). Overwrites h.
    void forward(matrix_view<const float, CondDim> cond, batch_dims bd, matrix_view<float, Width> h, cache& c,
                 workspace& ws) const {
        VLAT_CHECK(h.rows() == bd.B * Slots, "attention_trunk: h has " << h.rows() << " rows, need B * slots = " << bd.B * Slots);
        VLAT_CHECK(cond.rows() == bd.B * bd.n_cond,
                   "attention_trunk: cond has " << cond.rows() << " rows, need B * n_cond = " << bd.B * bd.n_cond);
        const std::size_t n = bd.B * Slots;
        auto x = ws.alloc_matrix<float, Width>(n);
        for (std::size_t b = 0; b < bd.B; ++b)
            for (std::size_t s = 0; s < Slots; ++s) {
                float* o = x.row(b * Slots + s);
                const float* q = queries.value.data() + s * Width;
                for (std::size_t j = 0; j < Width; ++j) o[j] = q[j];
            }
        typename block_t::context ctx;
        ctx.batch = bd.B;
        ctx.cross = cond;
        matrix_view<const float, Width> cur = x;
        for (std::size_t i = 0; i < Blocks; ++i) {
            auto out = ws.alloc_matrix<float, Width>(n);
            blocks[i].forward(cur, ctx, out, c.blk[i], ws);
            cur = out;
        }
        final_norm.forward(cur, h, c.norm, ws);
        c.bd = bd;
    }

    // dh: (B * Slots, Width) -> dcond: (B * n_cond, CondDim) (overwritten; skipped if no data);
    // parameter grads +=.
    void backward(const cache& c, matrix_view<const float, Width> dh, matrix_view<float, CondDim> dcond, workspace& ws) {
        const auto bd = c.bd;
        const std::size_t n = bd.B * Slots;
        VLAT_CHECK(dh.rows() == n, "attention_trunk::backward: dh has " << dh.rows() << " rows, the forward had " << n);
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, Width>(n);
        final_norm.backward(c.norm, dh, d, ws);
        const bool want = wanted(dcond);
        if (want) {
            VLAT_CHECK(dcond.rows() == bd.B * bd.n_cond,
                       "attention_trunk::backward: dcond has " << dcond.rows() << " rows, need " << bd.B * bd.n_cond);
            for (std::size_t r = 0; r < dcond.rows(); ++r)
                for (std::size_t j = 0; j < CondDim; ++j) dcond(r, j) = 0.f;
        }
        auto dsrc = ws.alloc_matrix<float, CondDim>(bd.B * bd.n_cond);
        auto dprev = ws.alloc_matrix<float, Width>(n);
        for (std::size_t i = Blocks; i-- > 0;) {
            typename block_t::context_grad g;
            g.dcross = want ? dsrc : matrix_view<float, CondDim>{};
            blocks[i].backward(c.blk[i], d, dprev, g, ws);
            if (want)
                for (std::size_t r = 0; r < dcond.rows(); ++r)
                    for (std::size_t j = 0; j < CondDim; ++j) dcond(r, j) += dsrc(r, j);
            for (std::size_t k = 0; k < n * Width; ++k) d.data()[k] = dprev.data()[k];
        }
        if (!queries.frozen)
            for (std::size_t r = 0; r < n; ++r) {
                float* dq = queries.grad.data() + (r % Slots) * Width;
                for (std::size_t j = 0; j < Width; ++j) dq[j] += d(r, j);
            }
    }

    template <class F>
    void visit_params(F&& f) {
        f("queries", queries);
        for (std::size_t i = 0; i < Blocks; ++i) visit_prefixed("blocks." + std::to_string(i), blocks[i], f);
        visit_prefixed("final_norm", final_norm, f);
    }
};

// The Trunk tag of a slot head: attention_trunk with these Heads, MlpDim (0 = 4 * Width), Blocks.
template <std::size_t Heads = 4, std::size_t MlpDim = 0, std::size_t Blocks = 2>
struct attention_trunk_of {
    template <std::size_t CondDim, std::size_t Slots, std::size_t Width>
    using type = attention_trunk<CondDim, Slots, Width, Heads, MlpDim ? MlpDim : 4 * Width, Blocks>;
};

}  // namespace vlat::heads
