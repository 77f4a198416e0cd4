// vlat/layers/lora.hpp -- LoRA adapter around a frozen linear (Hu et al. 2021; peft semantics).
//
//   y = x W^T + b + s * (drop(x) A^T) B^T,   A: (R, In), B: (Out, R),
//   s = alpha / R, or alpha / sqrt(R) with rsLoRA (peft use_rslora).
// peft init: A ~ kaiming_uniform(a = sqrt(5)) = U(-1/sqrt(In), 1/sqrt(In)), B = 0, so a fresh
// adapter computes the base model exactly; lora_init::gaussian draws A ~ N(0, 1/R) (peft
// "gaussian": std = 1/r), B = 0. Dropout (peft lora_dropout) is inverted dropout on the adapter
// input, active only when training; its mask is a counter-based hash of (dropout_seed,
// dropout_step, element), so forward stays const and reproducible: advance dropout_step once per
// training step. merge(): W += s B A (then forward is one GEMM); unmerge() subtracts it again.
// adapter_enabled = false computes the frozen base model from the same weights (peft
// disable_adapter), so no second copy of a backbone is needed for a frozen reference.
// Names follow peft: "base_layer.weight", "base_layer.bias", "lora_A.weight", "lora_B.weight";
// visit_trainable visits the adapters only.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"

namespace vlat {

// Structural, so it can be a template argument: lora_linear<64, 64, lora_config{.rank = 4, .alpha = 8}>.
struct lora_config {
    std::size_t rank = 8;   // peft r
    std::size_t alpha = 8;  // peft lora_alpha
    bool rslora = false;    // scaling alpha / sqrt(rank) instead of alpha / rank
};

enum class lora_init : std::uint8_t { peft, gaussian };

namespace detail {
// splitmix64 of (seed, step, index): a uniform in [0, 1) per element.
inline float dropout_uniform(std::uint64_t seed, std::uint64_t step, std::uint64_t i) noexcept {
    std::uint64_t z = seed * 0x9E3779B97F4A7C15ull ^ (step + 0xD1B54A32D192ED03ull) * 0xBF58476D1CE4E5B9ull ^ i;
    z += 0x9E3779B97F4A7C15ull;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    return static_cast<float>(z >> 40) * 0x1.0p-24f;
}
}  // namespace detail

template <std::size_t In, std::size_t Out, lora_config Cfg = lora_config{}, bool Bias = true>
struct lora_linear {
    static_assert(Cfg.rank > 0 && Cfg.rank <= (In < Out ? In : Out), "lora_linear: need 0 < rank <= min(In, Out)");
    static_assert(Cfg.alpha > 0, "lora_linear: alpha must be > 0");

    using scalar = float;
    static constexpr std::size_t in_dim = In;
    static constexpr std::size_t out_dim = Out;
    static constexpr std::size_t rank = Cfg.rank;
    static constexpr bool has_bias = Bias;

    linear<In, Out, Bias> base_layer;  // frozen
    param<float, rank, In> lora_A;     // (R, In)
    param<float, Out, rank> lora_B;    // (Out, R), zero-initialised
    float dropout = 0.f;               // peft lora_dropout
    bool training = false;             // dropout only while training
    bool adapter_enabled = true;
    std::uint64_t dropout_seed = 0, dropout_step = 0;

    lora_linear() { freeze_base(); }

    static float scaling() {
        return Cfg.rslora ? float(double(Cfg.alpha) / std::sqrt(double(rank))) : float(double(Cfg.alpha) / double(rank));
    }
    bool merged() const noexcept { return merged_; }

    void freeze_base() {
        base_layer.visit_params([](std::string_view, auto& p) { p.frozen = true; });
    }
    // Base weights as torch.nn.Linear, then the adapters.
    void init(rng& r, lora_init how = lora_init::peft) {
        base_layer.init(r);
        init_adapters(r, how);
    }
    void init_adapters(rng& r, lora_init how = lora_init::peft) {
        if (how == lora_init::peft)
            fill_uniform(lora_A, r, 1.f / std::sqrt(float(In)));
        else
            r.fill_normal(lora_A.value.span(), 0.f, 1.f / float(rank));
        lora_B.value.fill(0.f);
    }

    // W += s B A. Forward then runs the base GEMM only; backward is refused until unmerge().
    void merge() {
        VLAT_CHECK(!merged_, "lora_linear::merge: already merged");
        kernels::gemm_nn(lora_B.view(), lora_A.view(), base_layer.weight.view(), 1.f, scaling());
        merged_ = true;
    }
    void unmerge() {
        VLAT_CHECK(merged_, "lora_linear::unmerge: not merged");
        kernels::gemm_nn(lora_B.view(), lora_A.view(), base_layer.weight.view(), 1.f, -scaling());
        merged_ = false;
    }

    struct cache {
        typename linear<In, Out, Bias>::cache base;
        matrix_view<const float, In> xd;    // (N, In) adapter input after dropout
        matrix_view<const float, In> mask;  // (N, In) dropout factors {0, 1/(1-p)}; no data = no dropout
        matrix_view<const float, rank> xa;  // (N, R) xd A^T
        bool adapter = false;               // whether the adapter branch ran
    };

    // x: (N, In) -> y: (N, Out). Overwrites y.
    void forward(matrix_view<const float, In> x, matrix_view<float, Out> y, cache& c, workspace& ws) const {
        VLAT_CHECK(!(merged_ && !adapter_enabled), "lora_linear: adapter disabled while merged; unmerge() first");
        base_layer.forward(x, y, c.base, ws);
        c.adapter = adapter_enabled && !merged_;
        c.mask = {};
        if (!c.adapter) return;
        c.xd = x;
        if (training && dropout > 0.f) {
            VLAT_CHECK(dropout < 1.f, "lora_linear: dropout " << dropout << " must be < 1");
            auto mask = ws.alloc_matrix<float, In>(x.rows());
            auto xd = ws.alloc_matrix<float, In>(x.rows());
            const float keep = 1.f / (1.f - dropout);
            for (std::size_t r = 0; r < x.rows(); ++r)
                for (std::size_t j = 0; j < In; ++j) {
                    const float u = detail::dropout_uniform(dropout_seed, dropout_step, r * In + j);
                    mask(r, j) = u < dropout ? 0.f : keep;
                    xd(r, j) = x(r, j) * mask(r, j);
                }
            c.mask = mask;
            c.xd = xd;
        }
        auto xa = ws.alloc_matrix<float, rank>(x.rows());
        kernels::gemm_nt(c.xd, lora_A.view(), xa);                  // xa = xd A^T
        kernels::gemm_nt(xa, lora_B.view(), y, 1.f, scaling());     // y += s xa B^T
        c.xa = xa;
    }

    // dy: (N, Out) -> dx: (N, In). Overwrites dx; ACCUMULATES into lora_A.grad, lora_B.grad (and
    // into the base params only if they were unfrozen).
    void backward(const cache& c, matrix_view<const float, Out> dy, matrix_view<float, In> dx, workspace& ws) {
        VLAT_CHECK(!merged_, "lora_linear::backward: merged weights cannot separate adapter gradients; unmerge() first");
        base_layer.backward(c.base, dy, dx, ws);  // dx = dy W
        if (!c.adapter) return;
        workspace_scope scope(ws);
        const float s = scaling();
        auto dxa = ws.alloc_matrix<float, rank>(dy.rows());
        if (!lora_B.frozen) kernels::gemm_tn(dy, c.xa, lora_B.grad_view(), 1.f, s);  // dB += s dy^T xa
        kernels::gemm_nn(dy, lora_B.view(), dxa, 0.f, s);                              // dxa = s dy B
        if (!lora_A.frozen) kernels::gemm_tn(dxa, c.xd, lora_A.grad_view(), 1.f);      // dA += dxa^T xd
        if (!wanted(dx)) return;
        if (!wanted(c.mask)) {
            kernels::gemm_nn(dxa, lora_A.view(), dx, 1.f);  // dx += dxa A
            return;
        }
        auto dxd = ws.alloc_matrix<float, In>(dy.rows());
        kernels::gemm_nn(dxa, lora_A.view(), dxd);
        for (std::size_t r = 0; r < dy.rows(); ++r)
            for (std::size_t j = 0; j < In; ++j) dx(r, j) += dxd(r, j) * c.mask(r, j);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("base_layer", base_layer, f);
        f("lora_A.weight", lora_A);
        f("lora_B.weight", lora_B);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_prefixed("base_layer", base_layer, f);
        f("lora_A.weight", lora_A);
        f("lora_B.weight", lora_B);
    }
    template <class F>
    void visit_trainable(F&& f) {
        f("lora_A.weight", lora_A);
        f("lora_B.weight", lora_B);
    }

private:
    bool merged_ = false;
};

// A linear template with the LoRA option baked in: lora_dense<Cfg>::type<In, Out> (rank 0 = plain
// linear), for passing to layers that take a linear template (mlp, attention, transformer_block).
template <lora_config Cfg>
struct lora_dense {
    template <std::size_t I, std::size_t O>
    using type = lora_linear<I, O, Cfg, true>;
};

static_assert(trainable<lora_linear<8, 4, lora_config{.rank = 2, .alpha = 4}>>);

}  // namespace vlat
