// vlat/layers/common.hpp -- pieces every layer shares: name prefixing for visit_params, the
// "no input gradient" test, compile-time activation tags and PyTorch's default initialisers.
//
// Activation tags (gelu_tanh, gelu_erf, silu, relu) are types, so an mlp's activation is chosen
// at compile time: y = f(x) and dx = dy * f'(x) over n contiguous values via kernels/activation.hpp.
#pragma once

#include <cmath>
#include <cstddef>
#include <string>
#include <string_view>
#include <utility>

#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/activation.hpp"
#include "vlat/kernels/thread_pool.hpp"

namespace vlat {

// Calls sub.visit_params with every name prefixed by "<prefix>." (the torch.nn.Module naming).
template <class Sub, class F>
void visit_prefixed(std::string_view prefix, Sub& sub, F& f) {
    sub.visit_params([&](std::string_view name, auto& p) {
        std::string full;
        full.reserve(prefix.size() + 1 + name.size());
        full.append(prefix).append(".").append(name);
        f(std::string_view(full), p);
    });
}

// A dx view with no data means "input gradient not needed".
template <class View>
constexpr bool wanted(const View& dx) noexcept {
    return dx.data() != nullptr;
}

// Fills a param with U(-bound, bound).
template <class P>
void fill_uniform(P& p, rng& r, float bound) {
    for (std::size_t i = 0; i < p.size(); ++i) p.value[i] = r.uniform(-bound, bound);
}
template <class P>
void fill_value(P& p, float v) {
    for (std::size_t i = 0; i < p.size(); ++i) p.value[i] = v;
}

// Parameters-free placeholder for optional members (a linear without bias); visits nothing.
struct no_param {};

// ---- activation tags -----------------------------------------------------------------------------
struct gelu_tanh {
    static constexpr const char* name = "gelu_tanh";  // torch.nn.GELU(approximate="tanh")
    static void forward(const float* x, float* y, std::size_t n) { kernels::gelu_tanh_forward(x, y, n); }
    static void backward(const float* x, const float* dy, float* dx, std::size_t n) { kernels::gelu_tanh_backward(x, dy, dx, n); }
};
struct gelu_erf {
    static constexpr const char* name = "gelu";  // torch.nn.GELU()
    static void forward(const float* x, float* y, std::size_t n) { kernels::gelu_erf_forward(x, y, n); }
    static void backward(const float* x, const float* dy, float* dx, std::size_t n) { kernels::gelu_erf_backward(x, dy, dx, n); }
};
struct silu {
    static constexpr const char* name = "silu";  // torch.nn.SiLU (swish)
    static void forward(const float* x, float* y, std::size_t n) { kernels::silu_forward(x, y, n); }
    static void backward(const float* x, const float* dy, float* dx, std::size_t n) { kernels::silu_backward(x, dy, dx, n); }
};
struct relu {
    static constexpr const char* name = "relu";
    static void forward(const float* x, float* y, std::size_t n) { kernels::relu_forward(x, y, n); }
    static void backward(const float* x, const float* dy, float* dx, std::size_t n) { kernels::relu_backward(x, dy, dx, n); }
};

template <class A>
concept activation = requires(const float* x, float* y, std::size_t n) {
    A::forward(x, y, n);
    A::backward(x, x, y, n);
};

// Applies f row by row (views may be strided): y = f(x), both (N, C). Large inputs are split by
// rows over the default thread pool (f is elementwise: any split, one result).
template <activation Act, class T>
void activation_rows(dmatrix_view<const T> x, dmatrix_view<T> y) {
    const std::size_t C = x.cols();
    const bool flat = x.contiguous() && y.contiguous();
    kernels::parallel_ranges(kernels::default_thread_pool(), x.rows(), kernels::elementwise_grain(C),
                             [&](std::size_t r0, std::size_t r1) {
                                 if (flat) {
                                     Act::forward(x.row(r0), y.row(r0), (r1 - r0) * C);
                                     return;
                                 }
                                 for (std::size_t r = r0; r < r1; ++r) Act::forward(x.row(r), y.row(r), C);
                             });
}
// dx = dy * f'(x), all (N, C). Overwrites dx. Split by rows as activation_rows.
template <activation Act, class T>
void activation_rows_backward(dmatrix_view<const T> x, dmatrix_view<const T> dy, dmatrix_view<T> dx) {
    const std::size_t C = x.cols();
    const bool flat = x.contiguous() && dy.contiguous() && dx.contiguous();
    kernels::parallel_ranges(kernels::default_thread_pool(), x.rows(), kernels::elementwise_grain(C),
                             [&](std::size_t r0, std::size_t r1) {
                                 if (flat) {
                                     Act::backward(x.row(r0), dy.row(r0), dx.row(r0), (r1 - r0) * C);
                                     return;
                                 }
                                 for (std::size_t r = r0; r < r1; ++r) Act::backward(x.row(r), dy.row(r), dx.row(r), C);
                             });
}

}  // namespace vlat
