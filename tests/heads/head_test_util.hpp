// tests/heads/head_test_util.hpp -- the synthetic conditional task, a small Adam loop and the
// gradient-check wiring shared by the head tests.
#pragma once

#include <catch2/catch.hpp>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "layers/layer_test_util.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/train/grad_check.hpp"

namespace vlat::test {

// One-hot condition -> chunk by a fixed smooth function. Sample i has class k = i % classes;
// its N_cond tokens all carry the one-hot of k in the first `classes` features (rest 0), and
// its target is a[c][j] = 0.8 sin(1.7 (k + 1) (c + 1) / C + 0.9 j) in [-0.8, 0.8].
template <std::size_t CondDim, std::size_t C, std::size_t A>
struct conditional_task {
    std::size_t classes, n_cond;
    static float value(std::size_t k, std::size_t c, std::size_t j) {
        return static_cast<float>(0.8 * std::sin(1.7 * double(k + 1) * double(c + 1) / double(C) + 0.9 * double(j)));
    }
    void fill(std::size_t B, std::size_t first, tensor<float, CondDim>& cond, tensor<float, A>& target) const {
        cond.resize(B * n_cond);
        target.resize(B * C);
        for (std::size_t b = 0; b < B; ++b) {
            const std::size_t k = (first + b) % classes;
            for (std::size_t n = 0; n < n_cond; ++n) cond(b * n_cond + n, k) = 1.f;
            for (std::size_t c = 0; c < C; ++c)
                for (std::size_t j = 0; j < A; ++j) target(b * C + c, j) = value(k, c, j);
        }
    }
};

// Adam (Kingma & Ba) over visit_params, bias-corrected, no weight decay; state keyed by visit order.
struct adam {
    float lr = 1e-2f, b1 = 0.9f, b2 = 0.999f, eps = 1e-8f;
    std::vector<std::vector<float>> m, v;
    std::size_t t = 0;
    template <class M>
    void step(M& model) {
        ++t;
        std::size_t i = 0;
        const float c1 = 1.f - std::pow(b1, float(t)), c2 = 1.f - std::pow(b2, float(t));
        model.visit_params([&](std::string_view, auto& p) {
            if (m.size() <= i) {
                m.emplace_back(p.size(), 0.f);
                v.emplace_back(p.size(), 0.f);
            }
            if (!p.frozen)
                for (std::size_t k = 0; k < p.size(); ++k) {
                    const float g = p.grad[k];
                    m[i][k] = b1 * m[i][k] + (1 - b1) * g;
                    v[i][k] = b2 * v[i][k] + (1 - b2) * g * g;
                    p.value[k] -= lr * (m[i][k] / c1) / (std::sqrt(v[i][k] / c2) + eps);
                }
            p.grad.fill(0.f);
            ++i;
        });
    }
};

// Gradient check of a head's loss with respect to its parameters and the conditioning. The
// head's training noise comes from an rng reseeded identically for every evaluation.
template <class H>
grad_check_report check_head_gradients(H& h, tensor<float, H::cond_dim>& cond, const tensor<float, H::action_dim>& target,
                                       std::uint64_t noise_seed, const grad_check_options& o = {}) {
    workspace ws;
    std::vector<float> dcond(cond.size());
    auto loss = [&]() -> double {
        ws.reset();
        rng r(noise_seed);
        typename H::cache c;
        return h.loss(cond.cview(), target.cview(), c, ws, r);
    };
    auto backward = [&]() {
        ws.reset();
        rng r(noise_seed);
        typename H::cache c;
        h.loss(cond.cview(), target.cview(), c, ws, r);
        h.backward(c, matrix_view<float, H::cond_dim>(dcond.data(), cond.rows()), ws);
    };
    const grad_input in[] = {{"cond", cond.span(), std::span<const float>(dcond)}};
    return check_gradients(h, loss, backward, std::span<const grad_input>(in), o);
}

// Trains on the task with batches of B samples for `steps` Adam steps; returns the last loss.
template <class H, class Task>
float train_head(H& h, const Task& task, std::size_t B, std::size_t steps, float lr, std::uint64_t seed,
                 float* first_loss = nullptr) {
    adam opt;
    opt.lr = lr;
    rng r(seed);
    workspace ws;
    tensor<float, H::cond_dim> cond;
    tensor<float, H::action_dim> target;
    tensor<float, H::cond_dim> dcond;
    float last = 0;
    for (std::size_t s = 0; s < steps; ++s) {
        task.fill(B, s * B, cond, target);
        dcond.resize(cond.rows());
        ws.reset();
        typename H::cache c;
        last = h.loss(cond.cview(), target.cview(), c, ws, r);
        if (s == 0 && first_loss) *first_loss = last;
        h.backward(c, dcond.view(), ws);
        opt.step(h);
    }
    return last;
}

// Largest |prediction - target| over every class of the task.
template <class H, class Task>
double max_prediction_error(const H& h, const Task& task, std::uint64_t seed) {
    tensor<float, H::cond_dim> cond;
    tensor<float, H::action_dim> target, chunk;
    task.fill(task.classes, 0, cond, target);
    chunk.resize(target.rows());
    workspace ws;
    rng r(seed);
    h.predict(cond.cview(), chunk.view(), ws, r);
    return max_abs_diff(chunk.span(), target.span());
}

}  // namespace vlat::test
