// vlat/policies/runner.hpp -- a policy in the closed loop: the factories sim::run_episodes takes.
//
// Open-loop execution of the first k = replan_every actions of each chunk, then a new chunk; or
// temporal ensembling (ACT): a new chunk every step, and the executed action is
// sum_i w_i a_i / sum_i w_i over the stored chunks that cover this step, i = 0 the oldest,
// w_i = exp(-m i), m = 0.1. Run the harness with eval_options::replan_every >= C: the runner
// returns exactly the actions to execute.
//
// One seed rule for every runner (episode_seed): the noise of an episode is seeded from the
// runner's seed, the instruction, the init id and the perturbation (axis, level, variant), so
// results do not depend on the thread count, and two perturbations of one episode draw
// different noise.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <concepts>
#include <memory>
#include <span>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/sim/observation.hpp"
#include "vlat/sim/perturb.hpp"

namespace vlat::policies {

// FNV-1a over (seed, instruction, init id, perturbation axis, level, variant).
inline std::uint64_t episode_seed(std::uint64_t seed, const sim::episode& ep) {
    std::uint64_t h = 1469598103934665603ull ^ seed;
    for (unsigned char ch : ep.task.language) h = (h ^ ch) * 1099511628211ull;
    h = (h ^ std::uint64_t(ep.init_id)) * 1099511628211ull;
    h = (h ^ std::uint64_t(ep.pert.ax)) * 1099511628211ull;
    h = (h ^ std::uint64_t(ep.pert.level)) * 1099511628211ull;
    h = (h ^ std::uint64_t(ep.pert.variant)) * 1099511628211ull;
    return h;
}

struct execution_config {
    std::size_t replan_every = 0;     // actions executed per chunk (open loop); 0 = the whole chunk
    bool temporal_ensemble = false;   // a chunk every step, ensembled (ACT)
    float ensemble_decay = 0.1f;      // m in w_i = exp(-m i), i = 0 the oldest chunk
    float noise_scale = 1.f;          // flow heads: initial noise scale (policy::predict)
};

// The actions executed from the chunks (C actions each) a closed loop predicts, one chunk a call:
// open loop, the first replan_every actions of the chunk (all C when 0); or ACT temporal
// ensembling, one action a call, the mean of what the last C chunks predicted for this step,
// weighted exp(-m i) with i = 0 the oldest chunk (m = ensemble_decay).
template <std::size_t C>
class chunk_execution {
public:
    explicit chunk_execution(execution_config ex) : ex_(ex) {}

    void operator()(const std::array<sim::action, C>& chunk, std::vector<sim::action>& out) {
        if (!ex_.temporal_ensemble) {
            const std::size_t k = ex_.replan_every ? ex_.replan_every : C;
            out.assign(chunk.begin(), chunk.begin() + std::ptrdiff_t(k));
            return;
        }
        // Ring of the last C chunks; slot j holds the chunk predicted at step start_[j].
        const std::size_t slot = std::size_t(step_ % int(C));
        hist_[slot] = chunk;
        start_[slot] = step_;
        sim::action acc{};
        double wsum = 0;
        // Oldest first: the chunk from step_ - (C-1) .. step_.
        std::size_t i = 0;
        for (int age = int(C) - 1; age >= 0; --age) {
            const int st = step_ - age;
            if (st < 0) continue;
            const std::size_t j = std::size_t(st % int(C));
            if (start_[j] != st) continue;
            const double w = std::exp(-double(ex_.ensemble_decay) * double(i++));
            for (std::size_t k = 0; k < acc.size(); ++k) acc[k] += float(w * hist_[j][std::size_t(age)][k]);
            wsum += w;
        }
        for (auto& v : acc) v = float(v / wsum);
        out.assign(1, acc);
        ++step_;
    }

private:
    execution_config ex_;
    std::array<std::array<sim::action, C>, C> hist_{};
    std::array<int, C> start_ = [] {
        std::array<int, C> a{};
        a.fill(-1);
        return a;
    }();
    int step_ = 0;
};

// A policy whose act() conditions on the actions executed so far (recipes::history_policy): the
// runner clears that history at the start of each episode and pushes every executed action.
template <class P>
concept executed_action_feedback = requires(const P& p, typename P::session& s, const sim::action& a) {
    p.reset_history(s);
    p.push_executed(s, a);
};

// What policy_runner needs of a policy: a chunk length, a per-thread session, and act().
template <class P>
concept closed_loop_policy = requires(const P& p, const sim::observation& obs, typename P::session& s,
                                      std::span<sim::action> out, rng& r) {
    { P::C } -> std::convertible_to<std::size_t>;
    p.act(obs, s, out, r);
};

// The state of a closed-loop factory (policy_runner): the policy, the execution,
// the seed, and this copy's session, made on first use. A copy shares the policy, never the
// session (each harness thread copies the factory).
template <class Policy>
class runner_state {
protected:
    runner_state(const Policy& p, execution_config ex, std::uint64_t seed) : p_(&p), ex_(ex), seed_(seed) {}
    runner_state(const runner_state& o) : p_(o.p_), ex_(o.ex_), seed_(o.seed_) {}
    runner_state& operator=(const runner_state& o) {
        p_ = o.p_;
        ex_ = o.ex_;
        seed_ = o.seed_;
        s_.reset();
        return *this;
    }
    typename Policy::session& session() {
        if (!s_) s_ = std::make_unique<typename Policy::session>();
        return *s_;
    }

    const Policy* p_;
    execution_config ex_;
    std::uint64_t seed_;
    std::unique_ptr<typename Policy::session> s_;
};

// Factory for sim::run_episodes: one session per copy (each harness thread copies the factory),
// one executor per episode. A policy with executed_action_feedback gets every action handed to
// the harness pushed into its session's history; run the harness with eval_options::replan_every
// >= C so that every returned action executes. Noise is seeded per episode from (seed, instruction, init id), so
// results do not depend on the thread count.
template <closed_loop_policy Policy>
class policy_runner : runner_state<Policy> {
public:
    static constexpr std::size_t C = Policy::C;
    policy_runner(const Policy& p, execution_config ex = {}, std::uint64_t seed = 0) : runner_state<Policy>(p, ex, seed) {
        VLAT_CHECK(ex.replan_every <= C, "policy_runner: replan_every " << ex.replan_every << " exceeds the chunk length " << C);
        VLAT_CHECK(!ex.temporal_ensemble || ex.ensemble_decay >= 0, "policy_runner: ensemble_decay must be >= 0");
    }

    class executor {
    public:
        executor(const Policy& p, typename Policy::session& s, execution_config ex, std::uint64_t seed)
            : p_(&p), s_(&s), run_(ex), r_(seed) {
            if constexpr (executed_action_feedback<Policy>) p.reset_history(s);
        }
        void operator()(const sim::observation& obs, std::vector<sim::action>& out) {
            p_->act(obs, *s_, chunk_, r_);
            run_(chunk_, out);
            if constexpr (executed_action_feedback<Policy>)
                for (const auto& a : out) p_->push_executed(*s_, a);
        }

    private:
        const Policy* p_;
        typename Policy::session* s_;
        chunk_execution<C> run_;
        rng r_;
        std::array<sim::action, C> chunk_{};
    };

    executor operator()(const sim::episode& ep) {
        auto& s = this->session();
        if constexpr (requires { s.noise_scale; }) s.noise_scale = this->ex_.noise_scale;
        return executor(*this->p_, s, this->ex_, episode_seed(this->seed_, ep));
    }
};

}  // namespace vlat::policies
