// vlat/heads/masked_decoding.hpp -- iterative unmasking for masked discrete diffusion.
//
// A sequence of L tokens over a vocabulary of V ids starts (partly) masked (id == mask_id, by
// convention mask_id = V). Each step the model gives logits (L, V) for the current sequence; every
// still-masked position proposes a candidate and a confidence, a strategy picks which masked
// positions to commit, and committed tokens are never changed again (LLaDA generate.py; the
// maintainers note this equals low-confidence remasking, LLaDA#70).
//   candidate  x_i = argmax_v (z_iv + tau * g_iv),  g ~ Gumbel(0, 1) with a seed (tau = temperature;
//              tau = 1 is exact sampling from softmax(z), tau = 0 is argmax; LLaDA add_gumbel_noise,
//              computed in double as LLaDA insists)
//   confidence c_i = softmax(z_i)[x_i]          (low_confidence remasking)
//   max prob   m_i = max_v softmax(z_i)_v       (DIVA's M_c; used for group scores)
//   (random_order: both replaced by U(0, 1) draws, LLaDA's remasking='random')
// Strategies:
//   parallel (PD): every masked token in one step (OFT / StarVLA use_simple_max).
//   token    (STU): per step, commit the k most confident masked tokens; k from the schedule:
//              linear (LLaDA get_num_transfer_tokens: masked count split evenly over the steps,
//              remainder to the first steps) or cosine (MaskGIT: after step t of T,
//              floor(L0 cos(pi/2 (t+1)/T)) tokens stay masked; at least one commit per step).
//   group    (SGU): L tokens in G groups of L/G consecutive tokens; group score = mean over the
//              group of m_i; the best group that still holds a masked token is committed whole
//              (DIVA Sec. 3.5, Eq. 8). G steps for a fully masked start.
// Nothing is heap-allocated: scratch comes from the workspace, results go to caller memory.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <numbers>
#include <span>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"

namespace vlat::heads {

enum class unmask_strategy : std::uint8_t { parallel, token, group };
enum class unmask_schedule : std::uint8_t { linear, cosine };

struct decode_options {
    unmask_strategy strategy = unmask_strategy::group;
    std::size_t steps = 0;    // token strategy: 0 means one token per step (L steps)
    std::size_t groups = 4;   // group strategy: G (DIVA: L = 8, G = 4)
    unmask_schedule schedule = unmask_schedule::linear;
    float temperature = 0.f;  // Gumbel temperature on the candidate; 0 = argmax
    std::uint64_t seed = 0;   // noise seed (Gumbel candidates, random order)
    // LLaDA remasking='random': confidences are U(0, 1) draws instead of probabilities, so the
    // commit order is random; with temperature 1 this samples the model's joint exactly (no
    // confidence-first bias toward the majority mode).
    bool random_order = false;
};

// Number of masked tokens to commit at step `step` of `steps` (token strategy), given the number
// masked at the start (initial) and now (remaining).
inline std::size_t tokens_to_commit(unmask_schedule s, std::size_t initial, std::size_t remaining, std::size_t step,
                                    std::size_t steps) {
    if (remaining == 0) return 0;
    if (step + 1 >= steps) return remaining;
    std::size_t k = 0;
    if (s == unmask_schedule::linear) {
        k = initial / steps + (step < initial % steps ? 1 : 0);
    } else {
        const double ratio = double(step + 1) / double(steps);
        const auto keep = static_cast<std::size_t>(std::floor(double(initial) * std::cos(std::numbers::pi / 2 * ratio)));
        k = remaining > keep ? remaining - keep : 0;
    }
    if (k == 0) k = 1;
    return k < remaining ? k : remaining;
}

// MaskGIT training mask ratio for r ~ U[0, 1): cosine schedule cos(pi/2 r), clipped to [1e-6, 1].
inline float maskgit_cosine_ratio(float r) noexcept {
    const double v = std::cos(std::numbers::pi / 2 * double(r));
    return static_cast<float>(v < 1e-6 ? 1e-6 : (v > 1.0 ? 1.0 : v));
}

// Decodes in place. tokens (L): ids in [0, vocab) or mask_id; logits_fn(span<const int32_t> tokens,
// dmatrix_view<float> logits (L, vocab)) fills the logits for the current sequence. step_of (L,
// optional): the step at which each position was committed (-1 if it was given). Returns the
// number of model calls.
template <class LogitsFn>
std::size_t masked_decode(std::span<std::int32_t> tokens, std::size_t vocab, std::int32_t mask_id, LogitsFn&& logits_fn,
                          const decode_options& opt, workspace& ws, std::span<std::int32_t> step_of = {}) {
    const std::size_t L = tokens.size();
    VLAT_CHECK(vocab > 0, "masked_decode: vocabulary size is 0");
    VLAT_CHECK(step_of.empty() || step_of.size() == L,
               "masked_decode: step_of has " << step_of.size() << " entries for " << L << " tokens");
    VLAT_CHECK(opt.temperature >= 0.f, "masked_decode: temperature " << opt.temperature << " < 0");
    std::size_t initial = 0;
    for (std::size_t i = 0; i < L; ++i) {
        VLAT_CHECK(tokens[i] == mask_id || (tokens[i] >= 0 && std::size_t(tokens[i]) < vocab),
                   "masked_decode: token " << i << " = " << tokens[i] << " is neither in [0, " << vocab
                                           << ") nor the mask id " << mask_id);
        if (tokens[i] == mask_id) ++initial;
        if (!step_of.empty()) step_of[i] = -1;
    }
    std::size_t steps = 1, group_len = L;
    switch (opt.strategy) {
        case unmask_strategy::parallel: steps = 1; break;
        case unmask_strategy::token: steps = opt.steps ? opt.steps : initial; break;
        case unmask_strategy::group:
            VLAT_CHECK(opt.groups > 0 && L % opt.groups == 0,
                       "masked_decode: " << L << " tokens do not split into " << opt.groups << " equal groups");
            group_len = L / opt.groups;
            steps = opt.groups;
            break;
    }
    if (initial == 0) return 0;
    VLAT_CHECK(opt.strategy != unmask_strategy::token || steps <= initial,
               "masked_decode: " << steps << " steps for " << initial << " masked tokens (at most one step per token)");

    workspace_scope scope(ws);
    dmatrix_view<float> logits = ws.alloc_dmatrix<float>(L, vocab);
    std::int32_t* cand = ws.alloc<std::int32_t>(L);
    float* conf = ws.alloc<float>(L);
    float* maxp = ws.alloc<float>(L);
    rng noise(opt.seed);

    std::size_t remaining = initial, calls = 0;
    for (std::size_t step = 0; step < steps && remaining > 0; ++step) {
        logits_fn(std::span<const std::int32_t>(tokens.data(), L), logits);
        ++calls;
        for (std::size_t i = 0; i < L; ++i) {
            if (tokens[i] != mask_id) continue;
            const float* z = logits.row(i);
            double mx = -std::numeric_limits<double>::infinity();
            for (std::size_t v = 0; v < vocab; ++v) mx = z[v] > mx ? z[v] : mx;
            double zsum = 0;
            for (std::size_t v = 0; v < vocab; ++v) zsum += std::exp(double(z[v]) - mx);
            std::size_t best = 0;
            double best_score = -std::numeric_limits<double>::infinity();
            for (std::size_t v = 0; v < vocab; ++v) {
                // Gumbel noise is drawn for every (position, id) so the stream does not depend on ties.
                const double s = double(z[v]) + (opt.temperature > 0.f ? double(opt.temperature) * noise.gumbel_d() : 0.0);
                if (s > best_score) {
                    best_score = s;
                    best = v;
                }
            }
            cand[i] = static_cast<std::int32_t>(best);
            conf[i] = opt.random_order ? noise.uniform() : static_cast<float>(std::exp(double(z[best]) - mx) / zsum);
            maxp[i] = opt.random_order ? conf[i] : static_cast<float>(1.0 / zsum);  // exp(max - max) / sum
        }
        auto commit = [&](std::size_t i) {
            tokens[i] = cand[i];
            if (!step_of.empty()) step_of[i] = static_cast<std::int32_t>(step);
            --remaining;
        };
        if (opt.strategy == unmask_strategy::parallel) {
            for (std::size_t i = 0; i < L; ++i)
                if (tokens[i] == mask_id) commit(i);
        } else if (opt.strategy == unmask_strategy::token) {
            std::size_t k = tokens_to_commit(opt.schedule, initial, remaining, step, steps);
            // k rounds of "most confident masked token" (ties -> lowest position): O(k L), L is small.
            for (; k > 0; --k) {
                std::size_t best = L;
                for (std::size_t i = 0; i < L; ++i)
                    if (tokens[i] == mask_id && (best == L || conf[i] > conf[best])) best = i;
                commit(best);
            }
        } else {
            std::size_t best_g = opt.groups;
            double best_score = -1;
            for (std::size_t g = 0; g < opt.groups; ++g) {
                bool open = false;
                double s = 0;
                for (std::size_t i = g * group_len; i < (g + 1) * group_len; ++i) {
                    open = open || tokens[i] == mask_id;
                    s += tokens[i] == mask_id ? double(maxp[i]) : 1.0;  // a given token is certain
                }
                s /= double(group_len);
                if (open && s > best_score) {
                    best_score = s;
                    best_g = g;
                }
            }
            for (std::size_t i = best_g * group_len; i < (best_g + 1) * group_len; ++i)
                if (tokens[i] == mask_id) commit(i);
        }
    }
    return calls;
}

}  // namespace vlat::heads
