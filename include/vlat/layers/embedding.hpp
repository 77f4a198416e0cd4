// vlat/layers/embedding.hpp -- token embedding tables, y[n] = weight[ids[n]] (torch.nn.Embedding).
//   embedding<V, D>:  vocabulary V fixed at compile time, weight (V, D).
//   dembedding<D>:    vocabulary known only at run time (built from data), weight a dparam (V, D).
// Name "weight" as torch. init() draws N(0, 1) as torch does. backward scatters dy into the rows
// that were looked up (ids repeat: contributions add).
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"

namespace vlat {

namespace detail {
// y: (N, D) rows = table rows ids[n]; checks every id against the vocabulary size.
template <std::size_t D>
void embedding_gather(const float* table, std::size_t vocab, std::span<const std::int32_t> ids, matrix_view<float, D> y,
                      const char* who) {
    VLAT_CHECK(ids.size() == y.rows(), who << ": " << ids.size() << " ids but y has " << y.rows() << " rows");
    for (std::size_t n = 0; n < ids.size(); ++n) {
        VLAT_CHECK(ids[n] >= 0 && std::size_t(ids[n]) < vocab,
                   who << ": id " << ids[n] << " at position " << n << " outside vocabulary [0, " << vocab << ")");
        std::memcpy(y.row(n), table + std::size_t(ids[n]) * D, D * sizeof(float));
    }
}
template <std::size_t D>
void embedding_scatter(float* grad, std::span<const std::int32_t> ids, matrix_view<const float, D> dy) {
    for (std::size_t n = 0; n < ids.size(); ++n) {
        float* g = grad + std::size_t(ids[n]) * D;
        const float* d = dy.row(n);
        for (std::size_t j = 0; j < D; ++j) g[j] += d[j];
    }
}
}  // namespace detail

template <std::size_t V, std::size_t D>
struct embedding {
    static_assert(V > 0 && D > 0, "embedding: vocabulary and width must be > 0");
    using scalar = float;
    static constexpr std::size_t vocab_size = V;
    static constexpr std::size_t out_dim = D;

    param<float, V, D> weight;  // (V, D)

    struct cache {
        std::span<const std::int32_t> ids;  // (N), kept alive by the caller
    };

    void init(rng& r) { r.fill_normal(weight.value.span()); }

    // ids: (N) -> y: (N, D). Overwrites y; throws naming any id outside [0, V).
    void forward(std::span<const std::int32_t> ids, matrix_view<float, D> y, cache& c, workspace&) const {
        detail::embedding_gather<D>(weight.value.data(), V, ids, y, "embedding::forward");
        c.ids = ids;
    }
    // dy: (N, D). ACCUMULATES into weight.grad rows ids[n].
    void backward(const cache& c, matrix_view<const float, D> dy, workspace&) {
        VLAT_CHECK(c.ids.size() == dy.rows(), "embedding::backward: " << c.ids.size() << " ids vs dy rows " << dy.rows());
        if (!weight.frozen) detail::embedding_scatter<D>(weight.grad.data(), c.ids, dy);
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

template <std::size_t D>
struct dembedding {
    static_assert(D > 0, "dembedding: width must be > 0");
    using scalar = float;
    static constexpr std::size_t out_dim = D;

    dparam<float> weight;  // (V, D), V at run time

    dembedding() = default;
    explicit dembedding(std::size_t vocab) { resize(vocab); }
    // Sets the vocabulary size; discards the table (zero-filled).
    void resize(std::size_t vocab) {
        VLAT_CHECK(vocab > 0, "dembedding: vocabulary size must be > 0");
        weight.reshape({vocab, D});
    }
    std::size_t vocab_size() const noexcept { return weight.dims.empty() ? 0 : weight.dims[0]; }

    struct cache {
        std::span<const std::int32_t> ids;
    };

    void init(rng& r) { r.fill_normal(weight.value.span()); }

    // ids: (N) -> y: (N, D). Overwrites y; throws naming any id outside [0, V).
    void forward(std::span<const std::int32_t> ids, matrix_view<float, D> y, cache& c, workspace&) const {
        VLAT_CHECK(vocab_size() > 0, "dembedding::forward: vocabulary not set (call resize)");
        detail::embedding_gather<D>(weight.value.data(), vocab_size(), ids, y, "dembedding::forward");
        c.ids = ids;
    }
    // dy: (N, D). ACCUMULATES into weight.grad rows ids[n].
    void backward(const cache& c, matrix_view<const float, D> dy, workspace&) {
        VLAT_CHECK(c.ids.size() == dy.rows(), "dembedding::backward: " << c.ids.size() << " ids vs dy rows " << dy.rows());
        if (!weight.frozen) detail::embedding_scatter<D>(weight.grad.data(), c.ids, dy);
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

}  // namespace vlat
