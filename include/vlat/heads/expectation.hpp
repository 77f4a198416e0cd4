// vlat/heads/expectation.hpp -- logit-weighted expectation over K anchors per action dimension.
//
// Regression-head study (paper 003, Sec. "Logit-Weighted Expectation"): for every (step c, dim a)
// logits z_1..z_K over fixed anchor values v_1..v_K (uniform in [-1, 1] by default),
//   p = softmax(z),   a_hat = sum_k p_k v_k
//   loss = mean (a_hat - a)^2 + lambda * mean H(p),   H(p) = -sum_k p_k log p_k
// The entropy term (weight lambda, default 1e-3) sharpens the distributions ("regularized with
// entropy terms for sharper predictions"); lambda < 0 would instead spread them. No public code
// exists; this is the standard soft-argmax form. Gradients:
//   d a_hat / d z_j = p_j (v_j - a_hat),   d H / d z_j = -p_j (log p_j + H)
// Slots: one per chunk step (C), decoder output A * K logits (dim a owns [a K, (a + 1) K)).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/mlp.hpp"

namespace vlat::heads {

template <std::size_t CondDim, std::size_t C, std::size_t A, std::size_t K = 32, std::size_t Width = 64,
          class Decoder = mlp<Width, 2 * Width, A * K, gelu_erf>, class Trunk = pooled_trunk>
struct expectation_head {
    static_assert(K >= 2, "expectation_head: needs at least 2 anchors");
    static_assert(Decoder::in_dim == Width && Decoder::out_dim == A * K,
                  "expectation_head: the decoder must map the query width to A * K logits");
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr std::size_t num_anchors = K;
    using network = slot_network<CondDim, C, Width, Decoder, Trunk>;

    network net;
    std::array<float, A * K> anchors = uniform_anchors();  // (A, K) fixed values, not trained
    float entropy_weight = 1e-3f;

    struct cache {
        typename network::cache net;
        matrix_view<const float, A * K> dlogits;  // (B * C, A * K), workspace
    };
    struct terms {
        float mse = 0, entropy = 0;
        float total = 0;  // mse + entropy_weight * entropy
    };

    static std::array<float, A * K> uniform_anchors() {
        std::array<float, A * K> v{};
        for (std::size_t a = 0; a < A; ++a)
            for (std::size_t k = 0; k < K; ++k) v[a * K + k] = static_cast<float>(-1.0 + 2.0 * double(k) / double(K - 1));
        return v;
    }

    void init(rng& r) { net.init(r); }
    template <class F>
    void visit_params(F&& f) {
        net.visit_params(f);
    }

    // z: (rows, A * K) logits -> p (same shape) and a_hat (rows, A). Returns the mean entropy.
    double expect(matrix_view<const float, A * K> z, float* p, matrix_view<float, A> out) const {
        double hsum = 0;
        for (std::size_t r = 0; r < z.rows(); ++r)
            for (std::size_t a = 0; a < A; ++a) {
                const float* zr = z.row(r) + a * K;
                float* pr = p + (r * A + a) * K;
                double mx = zr[0];
                for (std::size_t k = 1; k < K; ++k) mx = zr[k] > mx ? zr[k] : mx;
                double s = 0;
                for (std::size_t k = 0; k < K; ++k) s += std::exp(double(zr[k]) - mx);
                double e = 0, h = 0;
                for (std::size_t k = 0; k < K; ++k) {
                    const double pk = std::exp(double(zr[k]) - mx) / s;
                    pr[k] = static_cast<float>(pk);
                    e += pk * anchors[a * K + k];
                    if (pk > 0) h -= pk * std::log(pk);
                }
                out(r, a) = static_cast<float>(e);
                hsum += h;
            }
        return z.rows() ? hsum / double(z.rows() * A) : 0.0;
    }

    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng&) const {
        return loss_terms(cond, target, c, ws).total;
    }
    // Same as loss(), also returning the two terms.
    terms loss_terms(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c,
                     workspace& ws) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "expectation_head::loss");
        const std::size_t rows = bd.B * C, n = rows * A;
        auto z = ws.alloc_matrix<float, A * K>(rows);
        net.forward(cond, bd, z, c.net, ws);
        float* p = ws.alloc<float>(n * K);
        auto pred = ws.alloc_matrix<float, A>(rows);
        const double h = expect(z, p, pred);
        double se = 0;
        for (std::size_t r = 0; r < rows; ++r)
            for (std::size_t a = 0; a < A; ++a) se += (double(pred(r, a)) - target(r, a)) * (double(pred(r, a)) - target(r, a));
        auto dz = ws.alloc_matrix<float, A * K>(rows);
        for (std::size_t r = 0; r < rows; ++r)
            for (std::size_t a = 0; a < A; ++a) {
                const float* pr = p + (r * A + a) * K;
                double hr = 0;
                for (std::size_t k = 0; k < K; ++k)
                    if (pr[k] > 0) hr -= double(pr[k]) * std::log(double(pr[k]));
                const double dmse = 2.0 * (double(pred(r, a)) - target(r, a)) / double(n);
                for (std::size_t k = 0; k < K; ++k) {
                    const double pk = pr[k];
                    const double lp = pk > 0 ? std::log(pk) : 0.0;
                    const double d = dmse * pk * (anchors[a * K + k] - double(pred(r, a))) -
                                     double(entropy_weight) * pk * (lp + hr) / double(n);
                    dz(r, a * K + k) = static_cast<float>(d);
                }
            }
        c.dlogits = dz;
        terms t;
        t.mse = static_cast<float>(se / double(n));
        t.entropy = static_cast<float>(h);
        t.total = t.mse + entropy_weight * t.entropy;
        return t;
    }
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, A * K>(c.dlogits.rows());
        for (std::size_t i = 0; i < d.size(); ++i) d.data()[i] = scale * c.dlogits.data()[i];
        net.backward(c.net, d, dcond, ws);
    }
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "expectation_head::predict");
        workspace_scope scope(ws);
        auto z = ws.alloc_matrix<float, A * K>(bd.B * C);
        typename network::cache nc;
        net.forward(cond, bd, z, nc, ws);
        float* p = ws.alloc<float>(bd.B * C * A * K);
        expect(z, p, chunk);
    }
};

}  // namespace vlat::heads
