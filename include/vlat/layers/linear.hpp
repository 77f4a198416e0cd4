// vlat/layers/linear.hpp -- fully connected layer, y = x W^T + b.
//
// Weight layout (Out, In) matches torch.nn.Linear, so a PyTorch state_dict loads without
// transposes and the parameter names are its keys ("weight", "bias"). init() draws torch's
// default: W, b ~ U(-1/sqrt(In), 1/sqrt(In)) (kaiming_uniform with a = sqrt(5)).
#pragma once

#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/reduce.hpp"
#include "vlat/layers/common.hpp"

namespace vlat {

template <std::size_t In, std::size_t Out, bool Bias = true>
struct linear {
    static_assert(In > 0 && Out > 0, "linear: in and out features must be > 0");

    using scalar = float;
    static constexpr std::size_t in_dim = In;
    static constexpr std::size_t out_dim = Out;
    static constexpr bool has_bias = Bias;

    param<float, Out, In> weight;                                          // (Out, In)
    [[no_unique_address]] std::conditional_t<Bias, param<float, Out>, no_param> bias;  // (Out)

    struct cache {
        matrix_view<const float, In> x;  // the input; the caller keeps it alive until backward
    };

    void init(rng& r) {
        const float bound = 1.f / std::sqrt(float(In));
        fill_uniform(weight, r, bound);
        if constexpr (Bias) fill_uniform(bias, r, bound);
    }

    // x: (N, In) -> y: (N, Out). Overwrites y.
    void forward(matrix_view<const float, In> x, matrix_view<float, Out> y, cache& c, workspace&) const {
        check_same_rows(x, y, "linear::forward x vs y");
        c.x = x;
        if constexpr (Bias)
            kernels::gemm_nt(x, weight.view(), y, 0.f, 1.f, bias.value.data());  // y = x W^T + b, one pass
        else
            kernels::gemm_nt(x, weight.view(), y);  // y = x W^T
    }

    // dy: (N, Out) -> dx: (N, In). Overwrites dx (skipped when dx has no data); ACCUMULATES into
    // weight.grad and bias.grad unless the param is frozen.
    void backward(const cache& c, matrix_view<const float, Out> dy, matrix_view<float, In> dx, workspace&) {
        check_same_rows(c.x, dy, "linear::backward cached x vs dy");
        if (!weight.frozen)
            kernels::gemm_tn(dy, c.x, matrix_view<float, In>(weight.grad.data(), Out), 1.f);  // dW += dy^T x
        if constexpr (Bias)
            if (!bias.frozen) kernels::sum_rows_acc(dy, bias.grad.data());  // db += sum_n dy
        if (wanted(dx)) {
            check_same_rows(dx, dy, "linear::backward dx vs dy");
            kernels::gemm_nn(dy, weight.view(), dx);  // dx = dy W
        }
    }

    template <class F>
    void visit_params(F&& f) {
        f("weight", weight);
        if constexpr (Bias) f("bias", bias);
    }
    template <class F>
    void visit_params(F&& f) const {
        f("weight", weight);
        if constexpr (Bias) f("bias", bias);
    }
};

static_assert(trainable<linear<3, 2>>);
static_assert(trainable<linear<3, 2, false>>);

}  // namespace vlat
