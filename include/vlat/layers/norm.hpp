// vlat/layers/norm.hpp -- LayerNorm and RMSNorm over the feature dim of each row.
//   layer_norm: y = (x - mean) / sqrt(var + eps) * weight + bias   (torch.nn.LayerNorm, biased var)
//   rms_norm:   y = x / sqrt(mean(x^2) + eps) * weight              (torch.nn.RMSNorm)
// Names "weight", "bias" as torch; weight starts at 1, bias at 0. eps is a runtime member.
#pragma once

#include <cstddef>

#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/norm.hpp"
#include "vlat/layers/common.hpp"

namespace vlat {

template <std::size_t D>
struct layer_norm {
    static_assert(D > 0, "layer_norm: width must be > 0");
    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = D;

    param<float, D> weight;  // (D)
    param<float, D> bias;    // (D)
    float eps = 1e-5f;       // torch default

    layer_norm() { fill_value(weight, 1.f); }
    // torch's initialisation (weight 1, bias 0); the rng is unused.
    void init(rng&) {
        fill_value(weight, 1.f);
        fill_value(bias, 0.f);
    }

    struct cache {
        matrix_view<const float, D> x;  // input, kept alive by the caller
        const float* mean = nullptr;    // (N), workspace
        const float* rstd = nullptr;    // (N), workspace
    };

    // x: (N, D) -> y: (N, D). Overwrites y.
    void forward(matrix_view<const float, D> x, matrix_view<float, D> y, cache& c, workspace& ws) const {
        check_same_rows(x, y, "layer_norm::forward x vs y");
        float* mean = ws.alloc<float>(x.rows() + 1);
        float* rstd = ws.alloc<float>(x.rows() + 1);
        kernels::layer_norm_forward(x, weight.value.data(), bias.value.data(), eps, y, mean, rstd);
        c = {x, mean, rstd};
    }

    // dy: (N, D) -> dx: (N, D). Overwrites dx; ACCUMULATES into weight.grad, bias.grad.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx, workspace& ws) {
        check_same_rows(c.x, dy, "layer_norm::backward cached x vs dy");
        workspace_scope scope(ws);
        matrix_view<float, D> out = wanted(dx) ? dx : ws.alloc_matrix<float, D>(dy.rows());
        kernels::layer_norm_backward(c.x, weight.value.data(), c.mean, c.rstd, dy, out,
                                     weight.frozen ? nullptr : weight.grad.data(), bias.frozen ? nullptr : bias.grad.data());
    }

    template <class F>
    void visit_params(F&& f) {
        f("weight", weight);
        f("bias", bias);
    }
    template <class F>
    void visit_params(F&& f) const {
        f("weight", weight);
        f("bias", bias);
    }
};

template <std::size_t D>
struct rms_norm {
    static_assert(D > 0, "rms_norm: width must be > 0");
    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = D;

    param<float, D> weight;  // (D)
    float eps = 1e-6f;

    rms_norm() { fill_value(weight, 1.f); }
    void init(rng&) { fill_value(weight, 1.f); }  // torch's initialisation; the rng is unused

    struct cache {
        matrix_view<const float, D> x;
        const float* rstd = nullptr;  // (N), workspace
    };

    // x: (N, D) -> y: (N, D). Overwrites y.
    void forward(matrix_view<const float, D> x, matrix_view<float, D> y, cache& c, workspace& ws) const {
        check_same_rows(x, y, "rms_norm::forward x vs y");
        float* rstd = ws.alloc<float>(x.rows() + 1);
        kernels::rms_norm_forward(x, weight.value.data(), eps, y, rstd);
        c = {x, rstd};
    }

    // dy: (N, D) -> dx: (N, D). Overwrites dx; ACCUMULATES into weight.grad.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx, workspace& ws) {
        check_same_rows(c.x, dy, "rms_norm::backward cached x vs dy");
        workspace_scope scope(ws);
        matrix_view<float, D> out = wanted(dx) ? dx : ws.alloc_matrix<float, D>(dy.rows());
        kernels::rms_norm_backward(c.x, weight.value.data(), c.rstd, dy, out, weight.frozen ? nullptr : weight.grad.data());
    }

    template <class F>
    void visit_params(F&& f) {
        f("weight", weight);
    }
    template <class F>
    void visit_params(F&& f) const {
        f("weight", weight);
    }
};

static_assert(trainable<layer_norm<4>>);
static_assert(trainable<rms_norm<4>>);

}  // namespace vlat
