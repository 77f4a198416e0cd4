// vlat/layers/time_embedding.hpp -- sinusoidal embedding of a scalar time and its MLP.
//
// sinusoidal_time_embedding<D> is openpi's posemb_sincos (pi0.py):
//   period_j = min_period (max_period / min_period)^(j / (D/2 - 1)),  j = 0 .. D/2 - 1
//   y = [sin(2 pi t / period_j) for j] ++ [cos(2 pi t / period_j) for j]
// with min_period = 4e-3 and max_period = 4.0 by default. Computed in double.
// time_embedding_mlp<D, Out, Act> is pi0.5's time path: sinusoid -> time_mlp_in -> swish ->
// time_mlp_out -> swish (names "time_mlp_in.*", "time_mlp_out.*"), the adaRMS condition.
#pragma once

#include <cmath>
#include <cstddef>
#include <span>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"

namespace vlat {

template <std::size_t D>
struct sinusoidal_time_embedding {
    static_assert(D >= 4 && D % 2 == 0, "sinusoidal_time_embedding: width must be even and >= 4");
    using scalar = float;
    static constexpr std::size_t out_dim = D;
    static constexpr std::size_t half = D / 2;
    double min_period = 4e-3, max_period = 4.0;

    struct cache {
        std::span<const float> t;  // (N), kept alive by the caller
    };

    // 2 pi / period_j.
    double frequency(std::size_t j) const {
        const double fraction = double(j) / double(half - 1);
        return 2.0 * 3.14159265358979323846 / (min_period * std::pow(max_period / min_period, fraction));
    }

    // t: (N) -> y: (N, D). Overwrites y.
    void forward(std::span<const float> t, matrix_view<float, D> y, cache& c, workspace&) const {
        VLAT_CHECK(t.size() == y.rows(), "sinusoidal_time_embedding: " << t.size() << " times but y has " << y.rows() << " rows");
        for (std::size_t j = 0; j < half; ++j) {
            const double w = frequency(j);
            for (std::size_t n = 0; n < t.size(); ++n) {
                const double a = w * double(t[n]);
                y(n, j) = static_cast<float>(std::sin(a));
                y(n, half + j) = static_cast<float>(std::cos(a));
            }
        }
        c.t = t;
    }
    // dy: (N, D) -> dt: (N). Overwrites dt: dt = sum_j w_j (dy_sin cos(w_j t) - dy_cos sin(w_j t)).
    void backward(const cache& c, matrix_view<const float, D> dy, std::span<float> dt, workspace&) const {
        if (dt.empty()) return;
        VLAT_CHECK(dt.size() == c.t.size(), "sinusoidal_time_embedding::backward: dt has " << dt.size() << " entries, t " << c.t.size());
        for (std::size_t n = 0; n < c.t.size(); ++n) {
            double s = 0;
            for (std::size_t j = 0; j < half; ++j) {
                const double w = frequency(j), a = w * double(c.t[n]);
                s += w * (double(dy(n, j)) * std::cos(a) - double(dy(n, half + j)) * std::sin(a));
            }
            dt[n] = static_cast<float>(s);
        }
    }
    template <class F>
    void visit_params(F&&) const {}
};

template <std::size_t D, std::size_t Out = D, activation Act = silu>
struct time_embedding_mlp {
    using scalar = float;
    static constexpr std::size_t out_dim = Out;

    sinusoidal_time_embedding<D> sinusoid;
    linear<D, Out> time_mlp_in;
    linear<Out, Out> time_mlp_out;

    struct cache {
        typename sinusoidal_time_embedding<D>::cache s;
        typename linear<D, Out>::cache in;
        typename linear<Out, Out>::cache out;
        matrix_view<const float, Out> h1, h2;  // (N, Out) pre-activations
    };

    void init(rng& r) {
        time_mlp_in.init(r);
        time_mlp_out.init(r);
    }

    // t: (N) -> y: (N, Out). Overwrites y.
    void forward(std::span<const float> t, matrix_view<float, Out> y, cache& c, workspace& ws) const {
        auto e = ws.alloc_matrix<float, D>(t.size());
        auto h1 = ws.alloc_matrix<float, Out>(t.size());
        auto a1 = ws.alloc_matrix<float, Out>(t.size());
        auto h2 = ws.alloc_matrix<float, Out>(t.size());
        sinusoid.forward(t, e, c.s, ws);
        time_mlp_in.forward(e, h1, c.in, ws);
        activation_rows<Act, float>(h1, a1);
        time_mlp_out.forward(a1, h2, c.out, ws);
        activation_rows<Act, float>(h2, y);
        c.h1 = h1;
        c.h2 = h2;
    }
    // dy: (N, Out) -> dt: (N) (overwritten; empty = not needed). ACCUMULATES into param grads.
    void backward(const cache& c, matrix_view<const float, Out> dy, std::span<float> dt, workspace& ws) {
        workspace_scope scope(ws);
        const std::size_t n = dy.rows();
        auto d2 = ws.alloc_matrix<float, Out>(n);
        auto d1 = ws.alloc_matrix<float, Out>(n);
        activation_rows_backward<Act, float>(c.h2, dy, d2);
        time_mlp_out.backward(c.out, d2, d1, ws);
        activation_rows_backward<Act, float>(c.h1, d1, d1);
        if (dt.empty()) {
            time_mlp_in.backward(c.in, d1, {}, ws);
            return;
        }
        auto de = ws.alloc_matrix<float, D>(n);
        time_mlp_in.backward(c.in, d1, de, ws);
        sinusoid.backward(c.s, de, dt, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("time_mlp_in", time_mlp_in, f);
        visit_prefixed("time_mlp_out", time_mlp_out, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_prefixed("time_mlp_in", time_mlp_in, f);
        visit_prefixed("time_mlp_out", time_mlp_out, f);
    }
};

}  // namespace vlat
