// vlat/layers/mlp.hpp -- two-layer perceptrons.
//   mlp<In, Hidden, Out, Act>:  y = fc2(act(fc1(x)))                     (timm Mlp: "fc1.*", "fc2.*")
//   gated_mlp<In, Hidden, Out>: y = down_proj(silu(gate_proj(x)) * up_proj(x))   (SwiGLU, LLaMA/Gemma
//                               naming "gate_proj", "up_proj", "down_proj"; bias off by default)
// The activation is a compile-time tag from layers/common.hpp (gelu_tanh, gelu_erf, silu, relu).
// Lin is the linear template used for every projection (linear, or a LoRA-wrapped linear).
#pragma once

#include <cstddef>

#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"

namespace vlat {

template <std::size_t I, std::size_t O>
using dense = linear<I, O, true>;
template <std::size_t I, std::size_t O>
using dense_no_bias = linear<I, O, false>;

template <std::size_t In, std::size_t Hidden, std::size_t Out, activation Act = gelu_erf,
          template <std::size_t, std::size_t> class Lin = dense>
struct mlp {
    using scalar = float;
    using act = Act;
    static constexpr std::size_t in_dim = In;
    static constexpr std::size_t hidden_dim = Hidden;
    static constexpr std::size_t out_dim = Out;

    Lin<In, Hidden> fc1;
    Lin<Hidden, Out> fc2;

    struct cache {
        typename Lin<In, Hidden>::cache fc1;
        typename Lin<Hidden, Out>::cache fc2;
        matrix_view<const float, Hidden> h;  // (N, Hidden) pre-activation, workspace
    };

    void init(rng& r) {
        fc1.init(r);
        fc2.init(r);
    }

    // x: (N, In) -> y: (N, Out). Overwrites y.
    void forward(matrix_view<const float, In> x, matrix_view<float, Out> y, cache& c, workspace& ws) const {
        check_same_rows(x, y, "mlp::forward x vs y");
        auto h = ws.alloc_matrix<float, Hidden>(x.rows());
        auto a = ws.alloc_matrix<float, Hidden>(x.rows());
        fc1.forward(x, h, c.fc1, ws);
        activation_rows<Act, float>(h, a);
        fc2.forward(a, y, c.fc2, ws);
        c.h = h;
    }

    // dy: (N, Out) -> dx: (N, In). Overwrites dx; ACCUMULATES into param grads.
    void backward(const cache& c, matrix_view<const float, Out> dy, matrix_view<float, In> dx, workspace& ws) {
        check_same_rows(c.h, dy, "mlp::backward cached activations vs dy");
        workspace_scope scope(ws);
        auto da = ws.alloc_matrix<float, Hidden>(dy.rows());
        fc2.backward(c.fc2, dy, da, ws);
        activation_rows_backward<Act, float>(c.h, da, da);  // dh = da * f'(h), in place
        fc1.backward(c.fc1, da, dx, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("fc1", fc1, f);
        visit_prefixed("fc2", fc2, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_prefixed("fc1", fc1, f);
        visit_prefixed("fc2", fc2, f);
    }
};

template <std::size_t In, std::size_t Hidden, std::size_t Out, template <std::size_t, std::size_t> class Lin = dense_no_bias>
struct gated_mlp {
    using scalar = float;
    static constexpr std::size_t in_dim = In;
    static constexpr std::size_t hidden_dim = Hidden;
    static constexpr std::size_t out_dim = Out;

    Lin<In, Hidden> gate_proj;
    Lin<In, Hidden> up_proj;
    Lin<Hidden, Out> down_proj;

    struct cache {
        typename Lin<In, Hidden>::cache gate, up;
        typename Lin<Hidden, Out>::cache down;
        matrix_view<const float, Hidden> g;  // (N, Hidden) gate pre-activation
        matrix_view<const float, Hidden> u;  // (N, Hidden) up projection
        matrix_view<const float, Hidden> s;  // (N, Hidden) silu(g)
    };

    void init(rng& r) {
        gate_proj.init(r);
        up_proj.init(r);
        down_proj.init(r);
    }

    // x: (N, In) -> y: (N, Out). Overwrites y.
    void forward(matrix_view<const float, In> x, matrix_view<float, Out> y, cache& c, workspace& ws) const {
        check_same_rows(x, y, "gated_mlp::forward x vs y");
        const std::size_t n = x.rows();
        auto g = ws.alloc_matrix<float, Hidden>(n);
        auto u = ws.alloc_matrix<float, Hidden>(n);
        auto s = ws.alloc_matrix<float, Hidden>(n);
        auto p = ws.alloc_matrix<float, Hidden>(n);
        gate_proj.forward(x, g, c.gate, ws);
        up_proj.forward(x, u, c.up, ws);
        silu::forward(g.data(), s.data(), n * Hidden);
        for (std::size_t i = 0; i < n * Hidden; ++i) p.data()[i] = s.data()[i] * u.data()[i];
        down_proj.forward(p, y, c.down, ws);
        c.g = g;
        c.u = u;
        c.s = s;
    }

    // dy: (N, Out) -> dx: (N, In). Overwrites dx; ACCUMULATES into param grads.
    //   dp = dy Wd;  du = dp * silu(g);  dg = dp * u * silu'(g);  dx = dg Wg + du Wu
    void backward(const cache& c, matrix_view<const float, Out> dy, matrix_view<float, In> dx, workspace& ws) {
        check_same_rows(c.g, dy, "gated_mlp::backward cached activations vs dy");
        workspace_scope scope(ws);
        const std::size_t n = dy.rows();
        auto dp = ws.alloc_matrix<float, Hidden>(n);
        auto du = ws.alloc_matrix<float, Hidden>(n);
        auto dg = ws.alloc_matrix<float, Hidden>(n);
        down_proj.backward(c.down, dy, dp, ws);
        for (std::size_t i = 0; i < n * Hidden; ++i) {
            du.data()[i] = dp.data()[i] * c.s.data()[i];
            dg.data()[i] = dp.data()[i] * c.u.data()[i];
        }
        silu::backward(c.g.data(), dg.data(), dg.data(), n * Hidden);
        if (!wanted(dx)) {
            gate_proj.backward(c.gate, dg, {}, ws);
            up_proj.backward(c.up, du, {}, ws);
            return;
        }
        auto dxu = ws.alloc_matrix<float, In>(n);
        gate_proj.backward(c.gate, dg, dx, ws);
        up_proj.backward(c.up, du, dxu, ws);
        for (std::size_t r = 0; r < n; ++r)
            for (std::size_t j = 0; j < In; ++j) dx(r, j) += dxu(r, j);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("gate_proj", gate_proj, f);
        visit_prefixed("up_proj", up_proj, f);
        visit_prefixed("down_proj", down_proj, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_prefixed("gate_proj", gate_proj, f);
        visit_prefixed("up_proj", up_proj, f);
        visit_prefixed("down_proj", down_proj, f);
    }
};

static_assert(trainable<mlp<4, 8, 3, gelu_tanh>>);
static_assert(trainable<gated_mlp<4, 8, 3>>);

}  // namespace vlat
