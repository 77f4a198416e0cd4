// vlat/core/param.hpp -- a trainable tensor: value + grad of the same static shape.
//
// param<T, Dims...> has a compile-time shape (Out, In) etc.; dparam<T> has a runtime shape for
// sizes known only at run time (a vocabulary built from data). Both expose the same interface to
// visitors: value, grad, size(), shape(), frozen. Layouts are row-major like torch tensors, so a
// (Out, In) param is byte-identical to torch.nn.Linear.weight.
#pragma once

#include <array>
#include <cstddef>
#include <span>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"

namespace vlat {

template <class T, std::size_t... Dims>
struct param {
    static_assert(sizeof...(Dims) >= 1, "param: needs at least one dimension");
    static_assert(((Dims > 0) && ...), "param: every dimension must be > 0");
    using scalar = T;
    static constexpr std::size_t rank = sizeof...(Dims);
    static constexpr std::array<std::size_t, rank> dims{Dims...};
    static constexpr std::size_t numel = (Dims * ... * std::size_t{1});

    aligned_buffer<T> value{numel};
    aligned_buffer<T> grad{numel};
    bool frozen = false;  // optimizers skip frozen params; backward may still accumulate into grad

    static constexpr std::size_t size() noexcept { return numel; }
    std::span<const std::size_t> shape() const noexcept { return {dims.data(), rank}; }

    // 2-D params as (dims[0], dims[1]) matrices.
    auto view() noexcept requires(rank == 2) { return matrix_view<T, dims[1]>(value.data(), dims[0]); }
    auto view() const noexcept requires(rank == 2) { return matrix_view<const T, dims[1]>(value.data(), dims[0]); }
    auto grad_view() noexcept requires(rank == 2) { return matrix_view<T, dims[1]>(grad.data(), dims[0]); }
};

template <class T>
struct dparam {
    using scalar = T;
    aligned_buffer<T> value;
    aligned_buffer<T> grad;
    std::vector<std::size_t> dims;
    bool frozen = false;

    dparam() = default;
    explicit dparam(std::vector<std::size_t> shape) { reshape(std::move(shape)); }
    void reshape(std::vector<std::size_t> shape) {
        std::size_t n = 1;
        for (std::size_t d : shape) {
            VLAT_CHECK(d == 0 || n <= std::size_t(-1) / d, "dparam: shape product overflows");
            n *= d;
        }
        dims = std::move(shape);
        value.resize(n);
        grad.resize(n);
    }
    std::size_t size() const noexcept { return value.size(); }
    std::span<const std::size_t> shape() const noexcept { return {dims.data(), dims.size()}; }
    dmatrix_view<T> view() {
        VLAT_CHECK(dims.size() == 2, "dparam::view: rank " << dims.size() << " != 2");
        return {value.data(), dims[0], dims[1]};
    }
    dmatrix_view<const T> view() const {
        VLAT_CHECK(dims.size() == 2, "dparam::view: rank " << dims.size() << " != 2");
        return {value.data(), dims[0], dims[1]};
    }
    dmatrix_view<T> grad_view() {
        VLAT_CHECK(dims.size() == 2, "dparam::grad_view: rank " << dims.size() << " != 2");
        return {grad.data(), dims[0], dims[1]};
    }
};

// ---- over a model's parameters (anything with visit_params) --------------------------------------
// Zeroes every gradient.
template <class Model>
void zero_grad(Model& m) {
    m.visit_params([](std::string_view, auto& p) { p.grad.fill(0.f); });
}

// Number of scalars over all parameters (trainable_only: the parameters not frozen).
template <class Model>
std::size_t count_params(Model& m, bool trainable_only = false) {
    std::size_t n = 0;
    m.visit_params([&](std::string_view, auto& p) {
        if (!trainable_only || !p.frozen) n += p.size();
    });
    return n;
}

}  // namespace vlat
