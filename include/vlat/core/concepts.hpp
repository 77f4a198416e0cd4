// vlat/core/concepts.hpp -- the interfaces every layer, head and policy promises.
//
// Each layer is checked against these with a static_assert right after its definition, so this
// file is the interface's documentation and cannot drift from the code.
//
// Gradient convention (all of vlat):
//   * parameter gradients ACCUMULATE (+=) into param.grad, so micro-batches and shared weights
//     need no extra code; zero_grad(model) clears them;
//   * data gradients OVERWRITE (=) the dx the caller passes, so a chain needs no zeroing;
//   * a block that fans out (a residual, a module used twice) sums the branches explicitly;
//   * stop-gradient = do not propagate; frozen = do not call backward (or mark param.frozen so
//     optimizers skip it); straight-through = pass dy on unchanged.
// forward(x, y, cache&, workspace&) is const: everything backward needs is written into the
// caller-owned cache (views into caller memory or into the workspace), never into the layer.
#pragma once

#include <concepts>
#include <cstddef>
#include <span>
#include <string_view>

#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"

namespace vlat {

// Anything with named parameters: visit_params(f) calls f(name, param&) once per parameter, with
// PyTorch/PEFT-compatible names ("blocks.0.attn.q_proj.weight"). Optimizers, zero_grad,
// save/load, freezing and counting are all built on this one list.
template <class M>
concept parameterized = requires(M& m) {
    m.visit_params([](std::string_view, auto&) {});
};

// A param-like tensor as seen by visitors.
template <class P>
concept param_like = requires(P& p) {
    p.value.data();
    p.grad.data();
    { p.size() } -> std::convertible_to<std::size_t>;
    p.shape();
    { p.frozen } -> std::convertible_to<bool>;
};

// A row-wise layer: static feature widths in_dim -> out_dim, rows (N = B*T) at run time.
//   forward(x: (N, in_dim), y: (N, out_dim), cache&, workspace&) const    -- overwrites y
// Layers that need activations or scratch take them from the workspace. The cache holds views
// into caller memory (x) or workspace memory; the caller keeps both alive until backward, so
// the workspace must not be reset between a forward and its backward.
template <class L>
concept layer = requires {
    typename L::scalar;
    typename L::cache;
    { L::in_dim } -> std::convertible_to<std::size_t>;
    { L::out_dim } -> std::convertible_to<std::size_t>;
} && requires(const L& l, matrix_view<const typename L::scalar, L::in_dim> x,
              matrix_view<typename L::scalar, L::out_dim> y, typename L::cache& c, workspace& ws) {
    l.forward(x, y, c, ws);
};

// A layer that also back-propagates and exposes its parameters:
//   backward(cache, dy: (N, out_dim), dx: (N, in_dim), workspace&)
//   -- overwrites dx, accumulates param grads. A dx with data() == nullptr (a default-constructed
//   view) means the input gradient is not needed (first layer, frozen input) and is not computed.
// Multi-input layers (cross-attention, conditioned blocks) are not `trainable` in this narrow
// sense: they take their extra inputs explicitly and return the extra gradients explicitly.
template <class L>
concept trainable = layer<L> && parameterized<L> &&
                    requires(L& l, const typename L::cache& c, matrix_view<const typename L::scalar, L::out_dim> dy,
                             matrix_view<typename L::scalar, L::in_dim> dx, workspace& ws) {
                        l.backward(c, dy, dx, ws);
                    };

// An action head (heads/): conditioned on backbone tokens and/or a pooled vector, it has a
// training loss whose backward reaches the conditioning, and a prediction that writes a chunk
// into caller-owned memory with workspace scratch only (no heap allocation after warm-up).
// Shapes (B batch, N_cond conditioning tokens per sample, C = chunk_len, A = action_dim):
//   cond:   (B * N_cond, cond_dim)   rows of sample b are [b N_cond, (b + 1) N_cond); a pooled
//                                    vector is N_cond = 1
//   target: (B * C, A)               ground-truth chunk (normalized actions)
//   chunk:  (B * C, A)               prediction
//   dcond:  (B * N_cond, cond_dim)   gradient of scale * loss with respect to cond
// B is target.rows() / C (chunk.rows() / C in predict); N_cond is cond.rows() / B.
//   float loss(cond, target, cache&, workspace&, rng&) const
//       forward + loss; everything backward needs goes into the cache (views into the workspace,
//       which must not be reset before backward); rng draws the head's training noise (flow
//       time and noise, diffusion masks); deterministic heads ignore it
//   void backward(const cache&, dcond, workspace&, float scale = 1)
//       parameter grads += scale * dloss/dparam; dcond = scale * dloss/dcond (overwritten)
//   void predict(cond, chunk, workspace&, rng&) const
//       inference; stochastic heads (flow noise, Gumbel decoding) draw from rng, so a seed fixes
//       the output
template <class H>
concept action_head_traits = requires {
    { H::chunk_len } -> std::convertible_to<std::size_t>;
    { H::action_dim } -> std::convertible_to<std::size_t>;
    { H::cond_dim } -> std::convertible_to<std::size_t>;
} && parameterized<H>;

template <class H>
concept action_head = action_head_traits<H> && requires {
    typename H::cache;
} && requires(const H& h, H& hm, matrix_view<const float, H::cond_dim> cond, matrix_view<const float, H::action_dim> target,
              matrix_view<float, H::action_dim> chunk, matrix_view<float, H::cond_dim> dcond, typename H::cache& c,
              const typename H::cache& cc, workspace& ws, rng& r) {
    { h.loss(cond, target, c, ws, r) } -> std::convertible_to<float>;
    hm.backward(cc, dcond, ws);
    hm.backward(cc, dcond, ws, 1.f);
    h.predict(cond, chunk, ws, r);
};

// Rows [begin, begin + B) of a training minibatch of `rows` rows: the part one rank computes in
// data-parallel training (train/comm.hpp batch_shard).
struct batch_slice {
    std::size_t rows = 0;   // the whole minibatch
    std::size_t begin = 0;  // the first row of this part
};

// A head whose training noise can be drawn for a whole minibatch and used for a slice of it:
// loss(cond, target, c, ws, r, slice) with cond and target holding the slice's B rows draws from
// r exactly what loss(...) draws for slice.rows rows and keeps the slice's part, so P ranks with
// the same generator state, each on its slice, compute the terms one process computes on the
// whole batch. loss(cond, target, c, ws, r) equals the slice {B, 0}.
template <class H>
concept sliceable_action_head =
    action_head<H> && requires(const H& h, matrix_view<const float, H::cond_dim> cond, matrix_view<const float, H::action_dim> target,
                               typename H::cache& c, workspace& ws, rng& r, batch_slice s) {
        { h.loss(cond, target, c, ws, r, s) } -> std::convertible_to<float>;
    };

}  // namespace vlat
