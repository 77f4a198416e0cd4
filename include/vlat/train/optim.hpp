// vlat/train/optim.hpp -- zero_grad, freezing, gradient clipping, SGD and AdamW over visit_params.
//
// Optimizer state is built by the same visitor as the model, one entry per parameter in visit
// order, and every step checks that the model still visits the same names and sizes. Frozen
// parameters are skipped (their value, state and step count do not change), as torch skips
// parameters whose grad is None. Update rules are torch.optim's, term for term:
//   SGD(lr, momentum mu, dampening tau, weight_decay wd, nesterov):
//     g = grad + wd p;  b = g at the first step, else b = mu b + (1 - tau) g  (when mu != 0)
//     g = g + mu b if nesterov else b;   p = p - lr g
//   AdamW(lr = 1e-3, betas = (0.9, 0.999), eps = 1e-8, weight_decay = 1e-2), per parameter step t:
//     p = p (1 - lr wd);  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
//     p = p - (lr / (1 - b1^t)) m / (sqrt(v) / sqrt(1 - b2^t) + eps)
// State and arithmetic are in float, as torch's on float32 parameters; the bias corrections are
// computed in double as torch computes them in Python floats. The AdamW update is one fused SIMD
// pass per parameter (kernels/optim.hpp), split over the default thread pool for large tensors.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/optim.hpp"

namespace vlat::train {

// zero_grad and count_params (core/param.hpp), also reachable as train::zero_grad, ...
using vlat::count_params;
using vlat::zero_grad;

// Sets frozen on every parameter whose name starts with prefix ("" = all); returns how many matched.
template <class Model>
std::size_t set_frozen(Model& m, std::string_view prefix, bool frozen = true) {
    std::size_t n = 0;
    m.visit_params([&](std::string_view name, auto& p) {
        if (name.substr(0, prefix.size()) == prefix) {
            p.frozen = frozen;
            ++n;
        }
    });
    return n;
}
template <class Model>
std::size_t freeze(Model& m, std::string_view prefix) { return set_frozen(m, prefix, true); }
template <class Model>
std::size_t unfreeze(Model& m, std::string_view prefix) { return set_frozen(m, prefix, false); }


// Global L2 norm of the gradients of the non-frozen parameters (accumulated in double).
template <class Model>
double grad_norm(Model& m) {
    double s = 0;
    m.visit_params([&](std::string_view, auto& p) {
        if (p.frozen) return;
        for (std::size_t i = 0; i < p.size(); ++i) s += double(p.grad[i]) * double(p.grad[i]);
    });
    return std::sqrt(s);
}

// torch.nn.utils.clip_grad_norm_: scales all non-frozen grads by min(1, max_norm / (norm + 1e-6)).
// Returns the norm before clipping.
template <class Model>
double clip_grad_norm(Model& m, double max_norm) {
    VLAT_CHECK(max_norm > 0, "clip_grad_norm: max_norm must be > 0, got " << max_norm);
    const double norm = grad_norm(m);
    const double coef = max_norm / (norm + 1e-6);
    if (coef < 1.0) {
        m.visit_params([&](std::string_view, auto& p) {
            if (p.frozen) return;
            for (std::size_t i = 0; i < p.size(); ++i) p.grad[i] = static_cast<std::remove_cvref_t<decltype(p.grad[i])>>(p.grad[i] * coef);
        });
    }
    return norm;
}

// One state buffer set per parameter, in visit order.
struct optimizer_slot {
    std::string name;
    std::vector<std::size_t> shape;
    std::uint64_t step = 0;
    std::vector<aligned_buffer<float>> buffers;  // e.g. exp_avg, exp_avg_sq
};

namespace detail {
template <class Model>
std::vector<optimizer_slot> build_slots(Model& m, std::size_t nbuf) {
    std::vector<optimizer_slot> slots;
    m.visit_params([&](std::string_view name, auto& p) {
        optimizer_slot s;
        s.name = std::string(name);
        const auto sh = p.shape();
        s.shape.assign(sh.begin(), sh.end());
        for (std::size_t b = 0; b < nbuf; ++b) s.buffers.emplace_back(p.size());
        slots.push_back(std::move(s));
    });
    return slots;
}
// Visits m's params alongside their slots, checking that the model still matches the state.
template <class Model, class F>
void for_each_slot(Model& m, std::vector<optimizer_slot>& slots, const char* who, F&& f) {
    std::size_t i = 0;
    m.visit_params([&](std::string_view name, auto& p) {
        VLAT_CHECK(i < slots.size(), who << ": model has more parameters than the optimizer state (" << slots.size() << "), extra '" << name << "'");
        optimizer_slot& s = slots[i++];
        VLAT_CHECK(s.name == name && (s.buffers.empty() || s.buffers[0].size() == p.size()),
                   who << ": parameter " << (i - 1) << " is '" << name << "' of " << p.size() << " elements, state was built for '"
                       << s.name << "' of " << (s.buffers.empty() ? 0 : s.buffers[0].size()));
        f(s, p);
    });
    VLAT_CHECK(i == slots.size(), who << ": model has " << i << " parameters, optimizer state has " << slots.size());
}
}  // namespace detail

// Hyperparameters are double, as torch's Python floats; each coefficient (1 - b1, lr wd, ...) is
// formed in double and rounded to float once, which is what torch's scalar arguments do.
struct sgd_config {
    double lr = 1e-2;
    double momentum = 0;
    double dampening = 0;
    double weight_decay = 0;
    bool nesterov = false;
};

class sgd {
public:
    template <class Model>
    sgd(Model& m, const sgd_config& cfg = {}) : cfg_(cfg), slots_(detail::build_slots(m, cfg.momentum != 0.f ? 1 : 0)) {
        VLAT_CHECK(cfg.lr >= 0 && cfg.momentum >= 0 && cfg.weight_decay >= 0, "sgd: lr, momentum and weight_decay must be >= 0");
        VLAT_CHECK(!cfg.nesterov || (cfg.momentum > 0 && cfg.dampening == 0), "sgd: nesterov needs momentum > 0 and dampening 0");
    }
    template <class Model>
    void step(Model& m) {
        const float lr = float(cfg_.lr), mu = float(cfg_.momentum), wd = float(cfg_.weight_decay);
        const float one_minus_tau = float(1 - cfg_.dampening);
        detail::for_each_slot(m, slots_, "sgd", [&](optimizer_slot& s, auto& p) {
            if (p.frozen) return;
            float* buf = s.buffers.empty() ? nullptr : s.buffers[0].data();
            for (std::size_t i = 0; i < p.size(); ++i) {
                float g = p.grad[i] + wd * p.value[i];
                if (buf) {
                    buf[i] = s.step == 0 ? g : mu * buf[i] + one_minus_tau * g;
                    g = cfg_.nesterov ? g + mu * buf[i] : buf[i];
                }
                p.value[i] -= lr * g;
            }
            ++s.step;
        });
    }
    void set_lr(double lr) noexcept { cfg_.lr = lr; }
    double lr() const noexcept { return cfg_.lr; }
    const sgd_config& config() const noexcept { return cfg_; }

    // visit_state(f): f(name, shape, span<float>) per state tensor; names as torch's state_dict
    // keys ("momentum_buffer.<param>").
    template <class F>
    void visit_state(F&& f) {
        for (auto& s : slots_)
            if (!s.buffers.empty()) f("momentum_buffer." + s.name, std::span<const std::size_t>(s.shape), s.buffers[0].span());
    }
    std::vector<optimizer_slot>& slots() noexcept { return slots_; }

private:
    sgd_config cfg_;
    std::vector<optimizer_slot> slots_;
};

struct adamw_config {
    double lr = 1e-3;
    double beta1 = 0.9;
    double beta2 = 0.999;
    double eps = 1e-8;
    double weight_decay = 1e-2;
};

class adamw {
public:
    template <class Model>
    adamw(Model& m, const adamw_config& cfg = {}) : cfg_(cfg), slots_(detail::build_slots(m, 2)) {
        VLAT_CHECK(cfg.lr >= 0, "adamw: lr must be >= 0, got " << cfg.lr);
        VLAT_CHECK(cfg.beta1 >= 0 && cfg.beta1 < 1 && cfg.beta2 >= 0 && cfg.beta2 < 1,
                   "adamw: betas must be in [0, 1), got (" << cfg.beta1 << ", " << cfg.beta2 << ")");
        VLAT_CHECK(cfg.eps >= 0 && cfg.weight_decay >= 0, "adamw: eps and weight_decay must be >= 0");
    }
    template <class Model>
    void step(Model& m) {
        const double lr = cfg_.lr, b1d = cfg_.beta1, b2d = cfg_.beta2;
        const float b1 = float(b1d), b2 = float(b2d), one_minus_b1 = float(1 - b1d), one_minus_b2 = float(1 - b2d);
        const float eps = float(cfg_.eps), decay = float(1 - lr * cfg_.weight_decay);
        detail::for_each_slot(m, slots_, "adamw", [&](optimizer_slot& s, auto& p) {
            if (p.frozen) return;
            const std::uint64_t t = ++s.step;
            const double bc1 = 1.0 - std::pow(b1d, double(t));
            const double bc2 = 1.0 - std::pow(b2d, double(t));
            const kernels::adamw_coeffs c{.decay = decay,
                                          .beta1 = b1,
                                          .one_minus_beta1 = one_minus_b1,
                                          .beta2 = b2,
                                          .one_minus_beta2 = one_minus_b2,
                                          .bc2_sqrt = float(std::sqrt(bc2)),
                                          .eps = eps,
                                          .step_size = float(lr / bc1)};
            kernels::adamw_update(p.value.data(), p.grad.data(), s.buffers[0].data(), s.buffers[1].data(), p.size(), c);
        });
    }
    void set_lr(double lr) noexcept { cfg_.lr = lr; }
    double lr() const noexcept { return cfg_.lr; }
    const adamw_config& config() const noexcept { return cfg_; }

    // visit_state(f): f(name, shape, span<float>); names as torch's state keys
    // ("exp_avg.<param>", "exp_avg_sq.<param>").
    template <class F>
    void visit_state(F&& f) {
        for (auto& s : slots_) {
            f("exp_avg." + s.name, std::span<const std::size_t>(s.shape), s.buffers[0].span());
            f("exp_avg_sq." + s.name, std::span<const std::size_t>(s.shape), s.buffers[1].span());
        }
    }
    std::vector<optimizer_slot>& slots() noexcept { return slots_; }

private:
    adamw_config cfg_;
    std::vector<optimizer_slot> slots_;
};

}  // namespace vlat::train
