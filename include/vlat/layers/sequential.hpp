// vlat/layers/sequential.hpp -- a chain of row-wise layers, read left to right:
//   sequential<linear<8, 16>, activation_layer<16, relu>, linear<16, 2>>
// Widths are checked at compile time: out_dim of layer I must equal in_dim of layer I+1, and the
// error names I and both widths (width_check<I, out_dim, in_dim>). Parameters are named as by
// torch.nn.Sequential: "<index>.<name>" ("0.weight", "2.bias"), parameter-free layers included in
// the numbering. Intermediate activations and their gradients live in the workspace.
#pragma once

#include <cstddef>
#include <string>
#include <tuple>
#include <utility>

#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"

namespace vlat {

namespace detail {
// Instantiated once per junction; a mismatch names the junction index and both widths.
template <std::size_t Index, std::size_t OutOfLayer, std::size_t InOfNext>
struct width_check {
    static_assert(OutOfLayer == InOfNext,
                  "sequential: out_dim of layer <Index> must equal in_dim of layer <Index + 1> "
                  "(see width_check<Index, out_dim, in_dim> in this error)");
    static constexpr bool value = true;
};
template <class Tuple, std::size_t... I>
constexpr bool widths_chain(std::index_sequence<I...>) {
    return (width_check<I, std::tuple_element_t<I, Tuple>::out_dim, std::tuple_element_t<I + 1, Tuple>::in_dim>::value && ... && true);
}
}  // namespace detail

// A parameter-free activation as a layer, for use inside sequential (torch.nn.ReLU/GELU/SiLU).
template <std::size_t D, activation Act>
struct activation_layer {
    using scalar = float;
    static constexpr std::size_t in_dim = D;
    static constexpr std::size_t out_dim = D;
    struct cache {
        matrix_view<const float, D> x;
    };
    // x: (N, D) -> y: (N, D). Overwrites y.
    void forward(matrix_view<const float, D> x, matrix_view<float, D> y, cache& c, workspace&) const {
        check_same_rows(x, y, "activation_layer::forward");
        activation_rows<Act, float>(x, y);
        c.x = x;
    }
    // dy: (N, D) -> dx: (N, D). Overwrites dx.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, D> dx, workspace&) {
        check_same_rows(c.x, dy, "activation_layer::backward cached x vs dy");
        if (wanted(dx)) {
            check_same_rows(dx, dy, "activation_layer::backward dx vs dy");
            activation_rows_backward<Act, float>(c.x, dy, dx);
        }
    }
    template <class F>
    void visit_params(F&&) const {}
    void init(rng&) {}
};

template <layer... Ls>
struct sequential {
    static_assert(sizeof...(Ls) >= 1, "sequential: needs at least one layer");
    using layers_tuple = std::tuple<Ls...>;
    static constexpr std::size_t n_layers = sizeof...(Ls);
    static_assert(detail::widths_chain<layers_tuple>(std::make_index_sequence<n_layers - 1>{}),
                  "sequential: layer widths do not chain");

    using scalar = typename std::tuple_element_t<0, layers_tuple>::scalar;
    static constexpr std::size_t in_dim = std::tuple_element_t<0, layers_tuple>::in_dim;
    static constexpr std::size_t out_dim = std::tuple_element_t<n_layers - 1, layers_tuple>::out_dim;

    layers_tuple layers;

    template <std::size_t I>
    auto& get() noexcept { return std::get<I>(layers); }
    template <std::size_t I>
    const auto& get() const noexcept { return std::get<I>(layers); }

    struct cache {
        std::tuple<typename Ls::cache...> sub;
    };

    void init(rng& r) {
        std::apply([&](auto&... l) { (l.init(r), ...); }, layers);
    }

    // x: (N, in_dim) -> y: (N, out_dim). Overwrites y; intermediates in ws.
    void forward(matrix_view<const scalar, in_dim> x, matrix_view<scalar, out_dim> y, cache& c, workspace& ws) const {
        check_same_rows(x, y, "sequential::forward x vs y");
        forward_from<0>(x, y, c, ws);
    }

    // dy: (N, out_dim) -> dx: (N, in_dim). Overwrites dx; ACCUMULATES into param grads.
    void backward(const cache& c, matrix_view<const scalar, out_dim> dy, matrix_view<scalar, in_dim> dx, workspace& ws) {
        workspace_scope scope(ws);
        backward_from<n_layers - 1>(c, dy, dx, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_each(f, std::make_index_sequence<n_layers>{});
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_each(f, std::make_index_sequence<n_layers>{});
    }

private:
    template <std::size_t I>
    using layer_t = std::tuple_element_t<I, layers_tuple>;

    template <std::size_t I>
    void forward_from(matrix_view<const scalar, layer_t<I>::in_dim> x, matrix_view<scalar, out_dim> y, cache& c,
                      workspace& ws) const {
        if constexpr (I + 1 == n_layers) {
            std::get<I>(layers).forward(x, y, std::get<I>(c.sub), ws);
        } else {
            auto h = ws.alloc_matrix<scalar, layer_t<I>::out_dim>(x.rows());
            std::get<I>(layers).forward(x, h, std::get<I>(c.sub), ws);
            forward_from<I + 1>(h, y, c, ws);
        }
    }

    template <std::size_t I>
    void backward_from(const cache& c, matrix_view<const scalar, layer_t<I>::out_dim> dy, matrix_view<scalar, in_dim> dx,
                       workspace& ws) {
        if constexpr (I == 0) {
            std::get<0>(layers).backward(std::get<0>(c.sub), dy, dx, ws);
        } else {
            auto dh = ws.alloc_matrix<scalar, layer_t<I>::in_dim>(dy.rows());
            std::get<I>(layers).backward(std::get<I>(c.sub), dy, dh, ws);
            backward_from<I - 1>(c, dh, dx, ws);
        }
    }

    template <class F, std::size_t... I>
    void visit_each(F& f, std::index_sequence<I...>) {
        (visit_prefixed(std::to_string(I), std::get<I>(layers), f), ...);
    }
    template <class F, std::size_t... I>
    void visit_each(F& f, std::index_sequence<I...>) const {
        (visit_prefixed(std::to_string(I), std::get<I>(layers), f), ...);
    }
};

static_assert(trainable<activation_layer<4, relu>>);

}  // namespace vlat
