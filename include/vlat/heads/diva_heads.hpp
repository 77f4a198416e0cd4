// vlat/heads/diva_heads.hpp -- DIVA's two continuous policy heads on the action hidden states
// h: (B*L, D) of L action positions per sample (recipes/diva.hpp): a convolutional head and a
// flow-matching (diffusion-policy) head whose cross-attention reads those L positions.
// Names: "conv.*", "out.*" (convolutional); "flow.*" (flow matching).
#pragma once

#include <array>
#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/linear.hpp"

namespace vlat::heads {

// Policy heads on the action hidden states h: (B*L, D), L action positions per sample.

// Convolutional head: y = out(gelu(conv(h))) per sample, conv1d D -> H (kernel 3, padding 1) over
// the L positions; out: linear H -> S*A, position l gives chunk steps l S .. l S + S - 1 (S = C / L).
template <std::size_t D, std::size_t L, std::size_t C, std::size_t A, std::size_t H = 128>
struct diva_conv_head {
    static_assert(C % L == 0, "diva_conv_head: the chunk length must be a multiple of the action positions");
    static constexpr std::size_t S = C / L;
    static constexpr std::size_t cond_dim = D, num_positions = L, chunk_len = C, action_dim = A;
    conv1d<D, H, 3, 1, 1> conv;
    linear<H, S * A> out;

    struct cache {
        typename conv1d<D, H, 3, 1, 1>::cache cv;
        typename linear<H, S * A>::cache lo;
        matrix_view<const float, H> pre;  // (B*L, H) conv output
        const float* dy = nullptr;        // (B*C*A) d loss / d y
        std::size_t rows = 0;             // B*L
    };
    void init(rng& r) {
        conv.init(r);
        out.init(r);
    }
    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("conv", conv, f);
        visit_prefixed("out", out, f);
    }
    // h: (B*L, D) -> y: (B*C, A).
    void forward(matrix_view<const float, D> h, matrix_view<float, A> y, cache& c, workspace& ws) const {
        VLAT_CHECK(h.rows() % L == 0 && y.rows() == h.rows() / L * C,
                   "diva_conv_head: h has " << h.rows() << " rows (need a multiple of L = " << L << "), y " << y.rows()
                                            << " (need " << h.rows() / L * C << ")");
        const std::size_t B = h.rows() / L;
        auto pre = ws.alloc_matrix<float, H>(B * L);
        conv.forward(h, B, pre, c.cv, ws);
        auto act = ws.alloc_matrix<float, H>(B * L);
        gelu_erf::forward(pre.data(), act.data(), pre.size());
        out.forward(act, matrix_view<float, S * A>(y.data(), B * L), c.lo, ws);
        c.pre = pre;
        c.rows = B * L;
    }
    // L_reg = MSE(y, target) over (B, C, A).
    float loss(matrix_view<const float, D> h, matrix_view<const float, A> target, cache& c, workspace& ws, rng&) const {
        auto y = ws.alloc_matrix<float, A>(target.rows());
        forward(h, y, c, ws);
        float* d = ws.alloc<float>(y.size());
        c.dy = d;
        return regression_loss(regression_loss_kind::mse, {y.data(), y.size()},
                                      {target.data(), target.rows() * A}, {d, y.size()});
    }
    // dh: (B*L, D) overwritten; params +=. scale multiplies the loss gradient.
    void backward(const cache& c, matrix_view<float, D> dh, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto dy = ws.alloc_matrix<float, S * A>(c.rows);
        for (std::size_t i = 0; i < dy.size(); ++i) dy.data()[i] = scale * c.dy[i];
        auto dact = ws.alloc_matrix<float, H>(c.rows);
        out.backward(c.lo, dy, dact, ws);
        gelu_erf::backward(c.pre.data(), dact.data(), dact.data(), dact.size());
        conv.backward(c.cv, dact, dh, ws);
    }
    void predict(matrix_view<const float, D> h, matrix_view<float, A> chunk, workspace& ws, rng&, float) const {
        workspace_scope scope(ws);
        cache c;
        forward(h, chunk, c, ws);
    }
};

// Diffusion-policy head: a flow_matching_head whose cross-attention reads the L action hidden
// states of its sample (cond = h, B*L rows). L_reg is its flow-matching loss.
template <class Flow>
struct diva_flow_head {
    static constexpr std::size_t cond_dim = Flow::cond_dim, chunk_len = Flow::chunk_len, action_dim = Flow::action_dim;
    static constexpr std::size_t D = cond_dim, A = action_dim;
    Flow flow;
    using cache = typename Flow::cache;
    void init(rng& r) { flow.init(r); }
    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("flow", flow, f);
    }
    float loss(matrix_view<const float, D> h, matrix_view<const float, A> target, cache& c, workspace& ws, rng& r) const {
        return flow.loss(h, target, c, ws, r);
    }
    void backward(const cache& c, matrix_view<float, D> dh, workspace& ws, float scale = 1.f) { flow.backward(c, dh, ws, scale); }
    // Euler from noise_scale * N(0, I) (0: the deterministic path from the noise mean).
    void predict(matrix_view<const float, D> h, matrix_view<float, A> chunk, workspace& ws, rng& r, float noise_scale) const {
        thread_local std::array<typename Flow::kv_cache, Flow::num_blocks> kv;
        workspace_scope scope(ws);
        auto noise = ws.alloc_matrix<float, A>(chunk.rows());
        r.fill_normal({noise.data(), noise.size()});
        for (std::size_t i = 0; i < noise.size(); ++i) noise.data()[i] *= noise_scale;
        flow.predict_from_noise(h, noise, chunk, kv, ws);
    }
};

}  // namespace vlat::heads
