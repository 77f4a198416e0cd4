// vlat/recipes/action_heads.hpp -- the action-head study (paper 003, "regression alternatives
// for VLA action heads"): one backbone, one action trunk, the output parameterization swapped at
// compile time, equal compute.
//
//   head_study<Cfg, C, A, Width, K, Trunk>
//                        policy<backbone<Cfg>, Head> for every head of the study, all with the same
//                        backbone, chunk C and trunk. The trunk (Trunk, default
//                        heads::attention_trunk_of<4, 4 Width, 2>: learned queries, two blocks of
//                        self-attention, cross-attention over every backbone token and MLP, width
//                        Width) is the flow head's velocity network without the noisy actions and
//                        the time, so the heads differ only in what the slots output and the loss:
//                          flow         flow_matching_head   width Width, 4 heads, MLP 4 Width, 2
//                                                            blocks (the flagship's head), MSE of
//                                                            the velocity, 10 Euler steps
//                          bins         bin_token_head       256 classes per (step, dim), CE (OpenVLA)
//                          mse/rmse/l1/huber  regression_head  loss_kind = mse, rmse, l1, huber (delta 1)
//                          expectation  expectation_head     K = 32 anchors, MSE + 1e-3 * entropy
//                          xval         xval_head            MSE of one number per (step, dim), on
//                                                            the xval backbone (below)
//                          fone         fone_head            per-digit CE over 1 + 3 digits of a + 1
//                        heads::pooled_trunk as Trunk gives the mean-pooled reading instead.
//                        xVal is numbers in and numbers out (Golkar et al. 2023): xval_policy's
//                        backbone is Cfg with proprio_input::xval (xval_backbone_t), where each of
//                        the proprio_dim normalized proprio numbers is one [NUM] token,
//                        v_i * num_embed + slot_embed[i] (T = Cfg's T + proprio_dim - 1); every
//                        other policy reads proprio as Cfg says (one linear token by default)
//   head_variant         the nine variants above; set_head_variant() writes the runtime part
//                        (regression loss kind)
//   history_policy<P, K> P with the last K executed actions as K extra conditioning tokens
//                        (history_tokens: a linear A -> D projection plus learned positions),
//                        appended after the backbone's T output tokens, before the head
//   history_demo_set     demo_set plus the previous K demonstrated actions of every sample
//                        (policies::policy_runner feeds the executed actions back: the
//                        executed_action_feedback concept)
//   recording_factory    wraps any episode factory and keeps the executed actions and the
//                        end-effector positions of every episode
//   metrics              chunk_errors, bin_roundtrip_errors, chunk_latency; trajectory smoothness
//                        is analysis::trajectory_smoothness (analysis/smoothness.hpp)
//
// Metric definitions (x_t, t = 0 .. n-1, rows of the first `dims` columns of a trajectory):
//   delta variance   Delta_t = x_{t+1} - x_t (t = 0 .. n-2);
//                    delta_var = (1 / dims) sum_k Var_t(Delta_{t,k}), population variance over t
//                    (0 when n < 3)
//   RMS jerk         J_t = x_{t+3} - 3 x_{t+2} + 3 x_{t+1} - x_t (t = 0 .. n-4), the third
//                    difference per step (no division by dt^3);
//                    rms_jerk = sqrt(sum_{t,k} J_{t,k}^2 / ((n - 3) dims)) (0 when n < 4)
//   The study applies them to the executed actions (the 6 motion dims, LIBERO units; the gripper
//   command is a step function and left out) and to the end-effector position (proprio[0..3),
//   metres, reported in mm) of every closed-loop episode, then averages over episodes.
//   chunk error      predicted chunk vs demonstrated chunk (policy::predict, batch of held-out
//                    samples, all C x A values): mean |pred - target| in normalized units, and in
//                    action units after unnormalizing both (the LIBERO action scale, [-1, 1]);
//                    per dim: the normalized MAE and how often prediction and target fall in the
//                    same 256-bin class (or within 4 classes), for every head
//   bin round trip   the same errors for decode(encode(target)) of the demonstrated chunks: the
//                    quantization floor of the 256-bin head (targets outside [-1, 1], possible
//                    with mean/std normalization, are clipped by the bins)
//   latency          act() of one observation, batch 1, one kernel thread, steady_clock; the
//                    median over `repeats` calls after `warmup` calls
#pragma once

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/action_trunk.hpp"
#include "vlat/heads/bin_token.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/heads/expectation.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/heads/number.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/history_tokens.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/analysis/smoothness.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/sim/dataset.hpp"
#include "vlat/sim/eval.hpp"

namespace vlat::recipes {

using policies::backbone;
using policies::demo_set;
using policies::demo_set_options;
using policies::execution_config;
using policies::libero_action_dim;
using policies::normalizer;
using policies::policy;
using policies::policy_runner;
using policies::word_tokenizer;


// ---------------------------------------------------------------------------------------------
// The heads of the study on one backbone

template <class Cfg, std::size_t C = 16, std::size_t A = libero_action_dim, std::size_t Width = 64, std::size_t K = 32,
          class Trunk = heads::attention_trunk_of<4, 4 * Width, 2>>
struct head_study {
    static constexpr std::size_t D = Cfg::dim;
    static constexpr std::size_t chunk_len = C, action_dim = A, width = Width, anchors = K;
    using trunk_tag = Trunk;
    using backbone_t = backbone<Cfg>;
    using xval_backbone_t = backbone<policies::with_proprio_input<Cfg, policies::proprio_input::xval>>;
    using flow_head = heads::flow_matching_head<D, C, A, Width, 4, 4 * Width, 2>;
    using bin_head = heads::bin_token_head<D, C, A, Width, mlp<Width, 2 * Width, heads::uniform_bins::num_classes, gelu_erf>, Trunk>;
    using regression_head = heads::regression_head<D, C, A, Width, mlp<Width, 2 * Width, A, gelu_erf>, Trunk>;
    using expectation_head = heads::expectation_head<D, C, A, K, Width, mlp<Width, 2 * Width, A * K, gelu_erf>, Trunk>;
    using xval_head = heads::xval_head<D, C, A, Width, mlp<Width, 2 * Width, 1, gelu_erf>, Trunk>;
    using fone_digits = heads::fone_digits<1, 3, 10>;
    using fone_head = heads::fone_head<D, C, A, fone_digits, Width, mlp<Width, 2 * Width, fone_digits::features, gelu_erf>, Trunk>;
    using flow_policy = policy<backbone_t, flow_head>;
    using bin_policy = policy<backbone_t, bin_head>;
    using regression_policy = policy<backbone_t, regression_head>;  // MSE, RMSE, L1, Huber at run time
    using expectation_policy = policy<backbone_t, expectation_head>;
    using xval_policy = policy<xval_backbone_t, xval_head>;  // proprio as xVal numbers
    using fone_policy = policy<backbone_t, fone_head>;
};

enum class head_variant : std::uint8_t { flow, bins, mse, rmse, l1, huber, expectation, xval, fone };
inline constexpr std::array<head_variant, 9> all_head_variants{head_variant::flow, head_variant::bins, head_variant::mse, head_variant::rmse,
                                                               head_variant::l1, head_variant::huber, head_variant::expectation,
                                                               head_variant::xval, head_variant::fone};

inline const char* head_variant_name(head_variant v) {
    switch (v) {
        case head_variant::flow: return "flow";
        case head_variant::bins: return "bins";
        case head_variant::mse: return "mse";
        case head_variant::rmse: return "rmse";
        case head_variant::l1: return "l1";
        case head_variant::huber: return "huber";
        case head_variant::expectation: return "expectation";
        case head_variant::xval: return "xval";
        case head_variant::fone: return "fone";
    }
    return "?";
}
// The table label: "256 bins (CE)", "regression L1", ...
inline const char* head_variant_label(head_variant v) {
    switch (v) {
        case head_variant::flow: return "flow matching";
        case head_variant::bins: return "256 bins (CE)";
        case head_variant::mse: return "regression MSE";
        case head_variant::rmse: return "regression RMSE";
        case head_variant::l1: return "regression L1";
        case head_variant::huber: return "regression Huber";
        case head_variant::expectation: return "expectation K=32 (+entropy)";
        case head_variant::xval: return "xVal";
        case head_variant::fone: return "FoNE";
    }
    return "?";
}
inline bool parse_head_variant(const std::string& s, head_variant& out) {
    for (auto v : all_head_variants)
        if (s == head_variant_name(v)) {
            out = v;
            return true;
        }
    return false;
}
inline bool is_regression_variant(head_variant v) {
    return v == head_variant::mse || v == head_variant::rmse || v == head_variant::l1 || v == head_variant::huber;
}

// Runtime part of a variant: the regression loss kind. Other heads have none (no-op).
template <class Head>
void set_head_variant(Head& h, head_variant v) {
    if constexpr (requires { h.loss_kind; }) {
        VLAT_CHECK(is_regression_variant(v), "set_head_variant: variant '" << head_variant_name(v)
                                                                           << "' is not a regression loss (mse, rmse, l1, huber)");
        h.loss_kind = v == head_variant::mse    ? heads::regression_loss_kind::mse
                      : v == head_variant::rmse ? heads::regression_loss_kind::rmse
                      : v == head_variant::l1   ? heads::regression_loss_kind::l1
                                                : heads::regression_loss_kind::huber;
    } else {
        (void)h;
        (void)v;
    }
}



// ---------------------------------------------------------------------------------------------
// history_policy<P, K>: the head of P reads T + K tokens per sample,
//   cond[b (T + K) + t]     = backbone out[b T + t]      t < T
//   cond[b (T + K) + T + j] = history_tokens(x)[b K + j]  j < K
// x = the K previously executed actions, normalized with P's action normalizer, oldest first;
// before the episode start the slots hold the normalized zero action. P's behaviour is unchanged;
// names: P's ("backbone.*", "head.*") and "history.{proj.weight,proj.bias,pos_embed}".

template <class Policy, std::size_t K = 4>
    requires(!Policy::has_noise_input)
struct history_policy {
    using base_t = Policy;
    using backbone_t = typename Policy::backbone_t;
    using head_t = typename Policy::head_t;
    using history_t = history_tokens<Policy::A, Policy::D, K>;
    static constexpr std::size_t D = Policy::D;
    static constexpr std::size_t T0 = Policy::T;   // backbone tokens
    static constexpr std::size_t T = Policy::T + K;  // conditioning tokens of the head
    static constexpr std::size_t L = Policy::L, C = Policy::C, A = Policy::A, P = Policy::P;
    static constexpr std::size_t image_dim = Policy::image_dim;
    static constexpr std::size_t history_len = K;
    static constexpr bool has_noise_input = false;

    Policy base;
    history_t history;

    history_policy() = default;
    explicit history_policy(word_tokenizer tok) : base(std::move(tok)) {}

    void init(rng& r) {
        base.init(r);
        history.init(r);
    }
    template <class F>
    void visit_params(F&& f) {
        base.visit_params(f);
        visit_prefixed("history", history, f);
    }

    struct batch : Policy::batch {
        std::vector<float> hist;  // (B*K, A) normalized executed actions, oldest first
        void resize(std::size_t B) {
            Policy::batch::resize(B);
            hist.resize(B * K * A);
        }
    };

    // The normalized action that fills history slots before the episode start.
    float pad_value(std::size_t k) const { return base.action_norm.normalize(0.f, k); }

    // Forward, the head's loss, backward (explicit through the history projection); returns the
    // loss. Grads accumulate (zero_grad first).
    float loss_and_backward(const batch& b, workspace& ws, rng& r) {
        workspace_scope scope(ws);
        const std::size_t B = b.size;
        check_hist(b, "history_policy::loss_and_backward");
        typename backbone_t::cache c;
        typename history_t::cache hc;
        auto cond = ws.alloc_matrix<float, D>(B * T);
        conditioning(b, b.hist.data(), c, hc, cond, ws);
        typename head_t::cache headc;
        const float loss = base.head.loss(cond, {b.actions.data(), B * C}, headc, ws, r);
        auto dcond = ws.alloc_matrix<float, D>(B * T);
        std::memset(dcond.data(), 0, dcond.size() * sizeof(float));
        base.head.backward(headc, dcond, ws);
        // Split dcond into the backbone's rows and the history rows.
        auto dout = ws.alloc_matrix<float, D>(B * T0);
        auto dhist = ws.alloc_matrix<float, D>(B * K);
        for (std::size_t s = 0; s < B; ++s) {
            for (std::size_t t = 0; t < T0; ++t) std::memcpy(dout.row(s * T0 + t), dcond.row(s * T + t), D * sizeof(float));
            for (std::size_t j = 0; j < K; ++j) std::memcpy(dhist.row(s * K + j), dcond.row(s * T + T0 + j), D * sizeof(float));
        }
        history.backward(hc, dhist, {}, ws);
        base.backbone.backward(c, dout, ws);
        return loss;
    }

    float eval_loss(const batch& b, workspace& ws, rng& r) const {
        workspace_scope scope(ws);
        check_hist(b, "history_policy::eval_loss");
        typename backbone_t::cache c;
        typename history_t::cache hc;
        auto cond = ws.alloc_matrix<float, D>(b.size * T);
        conditioning(b, b.hist.data(), c, hc, cond, ws);
        typename head_t::cache headc;
        return base.head.loss(cond, {b.actions.data(), b.size * C}, headc, ws, r);
    }

    // Normalized chunks (B*C, A) for a batch; noise_scale is ignored (no noise input).
    void predict(const batch& b, matrix_view<float, A> chunk, workspace& ws, rng& r, float = 1.f) const {
        check_hist(b, "history_policy::predict");
        predict_with(b, b.hist.data(), chunk, ws, r);
    }

    // Per-thread state of act(): P's session plus the K executed actions (normalized).
    struct session {
        typename Policy::session inner;
        std::vector<float> hist = std::vector<float>(K * A, 0.f);  // (K, A), oldest first
        float noise_scale = 1.f;
    };
    // Empties the history (every slot = the normalized zero action): call at an episode start.
    void reset_history(session& s) const {
        for (std::size_t j = 0; j < K; ++j)
            for (std::size_t k = 0; k < A; ++k) s.hist[j * A + k] = pad_value(k);
    }
    // Appends an executed action (LIBERO units); the oldest slot drops out.
    void push_executed(session& s, const sim::action& a) const {
        std::memmove(s.hist.data(), s.hist.data() + A, (K - 1) * A * sizeof(float));
        for (std::size_t k = 0; k < A; ++k) s.hist[(K - 1) * A + k] = base.action_norm.normalize(a[k], k);
    }

    // One observation -> C de-normalized actions, conditioned on s.hist. No allocation after the
    // first call of a session unless the instruction changes.
    void act(const sim::observation& obs, session& s, std::span<sim::action> out, rng& r) const
        requires(A == libero_action_dim)
    {
        VLAT_CHECK(out.size() == C, "history_policy::act: out holds " << out.size() << " actions, the chunk has " << C);
        auto& in = s.inner;
        base.fill_observation(obs, in.in, 0, in);
        in.ws.reset();
        predict_with(in.in, s.hist.data(), {in.chunk.data(), C}, in.ws, r);
        for (std::size_t i = 0; i < C; ++i)
            for (std::size_t k = 0; k < A; ++k) out[i][k] = base.action_norm.unnormalize(in.chunk[i * A + k], k);
    }

private:
    // cond (B*T, D) <- backbone tokens and history tokens of each sample; hist: (B*K, A).
    void conditioning(const typename Policy::batch& b, const float* hist, typename backbone_t::cache& c,
                      typename history_t::cache& hc, matrix_view<float, D> cond, workspace& ws) const {
        const std::size_t B = b.size;
        base.backbone.forward(base.backbone_input(b), c, ws);
        auto htok = ws.alloc_matrix<float, D>(B * K);
        history.forward(matrix_view<const float, A>(hist, B * K), htok, hc, ws);
        for (std::size_t s = 0; s < B; ++s) {
            for (std::size_t t = 0; t < T0; ++t) std::memcpy(cond.row(s * T + t), c.out.row(s * T0 + t), D * sizeof(float));
            for (std::size_t j = 0; j < K; ++j) std::memcpy(cond.row(s * T + T0 + j), htok.row(s * K + j), D * sizeof(float));
        }
    }
    void predict_with(const typename Policy::batch& b, const float* hist, matrix_view<float, A> chunk, workspace& ws,
                      rng& r) const {
        VLAT_CHECK(chunk.rows() == b.size * C,
                   "history_policy::predict: chunk has " << chunk.rows() << " rows, expected " << b.size * C);
        workspace_scope scope(ws);
        typename backbone_t::cache c;
        typename history_t::cache hc;
        auto cond = ws.alloc_matrix<float, D>(b.size * T);
        conditioning(b, hist, c, hc, cond, ws);
        base.head.predict(cond, chunk, ws, r);
    }
    static void check_hist(const batch& b, const char* who) {
        VLAT_CHECK(b.hist.size() == b.size * K * A,
                   who << ": batch hist holds " << b.hist.size() << " floats, expected " << b.size << " x " << K << " x " << A);
    }
};

template <class P>
inline constexpr bool is_history_policy = false;
template <class P, std::size_t K>
inline constexpr bool is_history_policy<history_policy<P, K>> = true;

// The plain policy inside (normalizers, backbone, head, tokenizer).
template <class P>
auto& base_policy(P& p) {
    if constexpr (is_history_policy<std::remove_const_t<P>>) return p.base;
    else return p;
}

// demo_set plus hist: the K demonstrated actions before step t of the sample's episode
// (normalized; the normalized zero action before the episode start). The dataset must outlive it.
template <class HP>
class history_demo_set {
public:
    static constexpr std::size_t K = HP::history_len, A = HP::A;

    history_demo_set(const sim::dataset& d, const HP& p, demo_set_options opt = {})
        : base_(d, p.base, opt), data_(&d), anorm_(p.base.action_norm) {
        for (std::size_t e = 0; e < d.episodes.size(); ++e)
            for (std::size_t t = 0; t < d.episodes[e].actions.size(); ++t) refs_.push_back({std::uint32_t(e), std::uint32_t(t)});
        // demo_set numbers its samples episode by episode, step by step: the same order.
        VLAT_CHECK(refs_.size() == base_.size(), "history_demo_set: " << refs_.size() << " steps but the demo_set has "
                                                                      << base_.size() << " samples");
    }

    std::size_t size() const noexcept { return refs_.size(); }

    template <class Batch>
    void fill(Batch& bt, std::size_t b, std::size_t i, rng& r) const {
        base_.fill(bt, b, i, r);
        const auto [e, t] = refs_[i];
        const auto& acts = data_->episodes[e].actions;
        for (std::size_t j = 0; j < K; ++j) {
            float* dst = bt.hist.data() + (b * K + j) * A;
            const std::ptrdiff_t s = std::ptrdiff_t(t) - std::ptrdiff_t(K) + std::ptrdiff_t(j);
            for (std::size_t k = 0; k < A; ++k) dst[k] = anorm_.normalize(s >= 0 ? acts[std::size_t(s)][k] : 0.f, k);
        }
    }
    template <class Batch>
    void sample(Batch& bt, std::size_t B, rng& r) const {
        if (bt.size != B) bt.resize(B);
        for (std::size_t b = 0; b < B; ++b) fill(bt, b, std::size_t(r.below(refs_.size())), r);
    }

private:
    struct ref {
        std::uint32_t episode, step;
    };
    demo_set<typename HP::base_t> base_;
    const sim::dataset* data_;
    normalizer anorm_;
    std::vector<ref> refs_;
};

// The training-sample source of a policy type: demo_set, or history_demo_set for history_policy.
template <class P>
struct study_data {
    using type = demo_set<P>;
};
template <class P, std::size_t K>
struct study_data<history_policy<P, K>> {
    using type = history_demo_set<history_policy<P, K>>;
};
template <class P>
using study_data_t = typename study_data<P>::type;

// ---------------------------------------------------------------------------------------------
// Recording what was executed

struct executed_trajectory {
    std::string language;
    int init_id = 0;
    std::vector<sim::action> actions;           // every action handed to the harness
    std::vector<std::array<float, 3>> eef;      // end-effector position (m) at each observation
};

// Wraps a factory; each episode's executor appends to one executed_trajectory, kept per
// (instruction, init id) in a map shared by all copies of the factory (harness threads).
template <class Factory>
class recording_factory {
public:
    using log_t = std::map<std::pair<std::string, int>, executed_trajectory>;
    explicit recording_factory(Factory f) : f_(std::move(f)), shared_(std::make_shared<shared>()) {}

    class executor {
    public:
        executor(typename Factory::executor inner, executed_trajectory* log) : inner_(std::move(inner)), log_(log) {}
        void operator()(const sim::observation& obs, std::vector<sim::action>& out) {
            inner_(obs, out);
            for (const auto& a : out) {
                log_->actions.push_back(a);
                log_->eef.push_back({obs.proprio[0], obs.proprio[1], obs.proprio[2]});
            }
        }

    private:
        typename Factory::executor inner_;
        executed_trajectory* log_;
    };

    executor operator()(const sim::episode& ep) {
        executed_trajectory* t = nullptr;
        {
            std::lock_guard<std::mutex> lk(shared_->m);
            auto& slot = shared_->log[{ep.task.language, ep.init_id}];
            slot = executed_trajectory{ep.task.language, ep.init_id, {}, {}};
            t = &slot;  // std::map nodes are stable under later insertions
        }
        return executor(f_(ep), t);
    }
    const log_t& log() const { return shared_->log; }

private:
    struct shared {
        std::mutex m;
        log_t log;
    };
    Factory f_;
    std::shared_ptr<shared> shared_;
};

// Closed-loop episodes with recording (kernels on one thread, episodes on `threads` harness
// threads; restores `restore_threads` kernel threads afterwards). Same conventions as evaluate().
template <class Policy>
std::pair<std::vector<sim::episode_result>, std::vector<executed_trajectory>> evaluate_recorded(
    const Policy& p, const std::vector<sim::episode_spec>& specs, execution_config ex, std::uint64_t seed, int threads,
    std::size_t restore_threads = 0) {
    sim::eval_options eo;
    eo.threads = threads;
    eo.render = true;
    eo.replan_every = int(Policy::C);
    kernels::set_default_threads(1);
    recording_factory<policy_runner<Policy>> rec{policy_runner<Policy>(p, ex, seed)};
    auto r = sim::run_episodes(specs, rec, eo);
    kernels::set_default_threads(restore_threads ? restore_threads : std::size_t(threads));
    std::vector<executed_trajectory> trajs;
    for (const auto& sp : specs) {
        const auto it = rec.log().find({sim::get_task(sp.s, sp.task).language, sp.init_id});
        trajs.push_back(it != rec.log().end() ? it->second : executed_trajectory{});
    }
    return {std::move(r), std::move(trajs)};
}

// ---------------------------------------------------------------------------------------------
// Metrics

using analysis::smoothness;
using analysis::trajectory_smoothness;

// Smoothness of executed trajectories averaged over episodes: actions (motion dims 0..5) and
// end-effector positions (x, y, z in metres).
struct executed_smoothness {
    smoothness action, eef;
    std::size_t episodes = 0;
};
inline executed_smoothness executed_trajectory_smoothness(const std::vector<executed_trajectory>& trajs) {
    executed_smoothness out;
    for (const auto& t : trajs) {
        if (t.actions.size() < 4) continue;
        const auto sa = trajectory_smoothness({t.actions.front().data(), t.actions.size() * sim::action{}.size()},
                                              sim::action{}.size(), 6);
        const auto se = trajectory_smoothness({t.eef.front().data(), t.eef.size() * 3}, 3, 3);
        out.action.delta_var += sa.delta_var;
        out.action.rms_jerk += sa.rms_jerk;
        out.eef.delta_var += se.delta_var;
        out.eef.rms_jerk += se.rms_jerk;
        ++out.episodes;
    }
    if (out.episodes) {
        const double inv = 1.0 / double(out.episodes);
        out.action.delta_var *= inv;
        out.action.rms_jerk *= inv;
        out.eef.delta_var *= inv;
        out.eef.rms_jerk *= inv;
    }
    return out;
}

// Errors of chunks against the demonstrated chunks, overall and per action dim. The bin columns
// compare the 256-bin classes (heads/bins.hpp encode) of prediction and target for every head:
// bin_exact = same class, bin_near = classes at most `near_bins` apart.
struct chunk_error {
    static constexpr int near_bins = 4;  // 4 bins = 8/255 of the normalized range [-1, 1]
    double mae_norm = 0;    // mean |pred - target|, normalized units
    double mae_action = 0;  // mean |unnormalize(pred) - unnormalize(target)|, action units
    double max_action = 0;  // max of the same
    double bin_exact = 0, bin_near = 0;  // fractions of values
    std::size_t values = 0;
    std::vector<double> dim_mae_norm, dim_bin_exact, dim_bin_near;  // per dim k
    std::vector<std::size_t> dim_values;

    // Adds one (pred, target) pair of dim k.
    void add(float pred, float target, std::size_t k, const normalizer& n) {
        if (dim_values.size() <= k) {
            dim_values.resize(k + 1, 0);
            dim_mae_norm.resize(k + 1, 0.0);
            dim_bin_exact.resize(k + 1, 0.0);
            dim_bin_near.resize(k + 1, 0.0);
        }
        const double en = std::fabs(double(pred) - double(target));
        mae_norm += en;
        const double e = std::fabs(double(n.unnormalize(pred, k)) - double(n.unnormalize(target, k)));
        mae_action += e;
        max_action = std::max(max_action, e);
        const int db = std::abs(heads::uniform_bins::encode(pred) - heads::uniform_bins::encode(target));
        bin_exact += db == 0;
        bin_near += db <= near_bins;
        dim_mae_norm[k] += en;
        dim_bin_exact[k] += db == 0;
        dim_bin_near[k] += db <= near_bins;
        ++dim_values[k];
        ++values;
    }
    chunk_error finished() const {
        chunk_error e = *this;
        if (values) {
            e.mae_norm /= double(values);
            e.mae_action /= double(values);
            e.bin_exact /= double(values);
            e.bin_near /= double(values);
        }
        for (std::size_t k = 0; k < dim_values.size(); ++k)
            if (dim_values[k]) {
                e.dim_mae_norm[k] /= double(dim_values[k]);
                e.dim_bin_exact[k] /= double(dim_values[k]);
                e.dim_bin_near[k] /= double(dim_values[k]);
            }
        return e;
    }
};

// Bin round trip of normalized targets (C*A per sample, dim = index % A).
inline chunk_error bin_roundtrip_errors(std::span<const float> targets, std::size_t A, const normalizer& n) {
    VLAT_CHECK(A > 0 && targets.size() % A == 0 && n.dims() == A,
               "bin_roundtrip_errors: " << targets.size() << " values for " << A << " dims, normalizer has " << n.dims());
    chunk_error e;
    for (std::size_t i = 0; i < targets.size(); ++i)
        e.add(heads::uniform_bins::decode(heads::uniform_bins::encode(targets[i])), targets[i], i % A, n);
    return e.finished();
}

// Predicted vs demonstrated chunks over the samples [0, n) of `data` taken every `stride`-th,
// in batches of `batch`; also the bin round trip of the same targets. Returns {head, bins}.
template <class Policy>
std::pair<chunk_error, chunk_error> chunk_errors(const Policy& p, const study_data_t<Policy>& data, std::size_t stride,
                                                 std::size_t batch = 32) {
    VLAT_CHECK(stride >= 1 && batch >= 1, "chunk_errors: stride and batch must be >= 1");
    constexpr std::size_t C = Policy::C, A = Policy::A;
    const normalizer& an = base_policy(p).action_norm;
    typename Policy::batch b;
    workspace ws;
    rng r(0);
    chunk_error head, bins;
    std::vector<float> pred;
    std::vector<std::size_t> idx;
    for (std::size_t i = 0; i < data.size(); i += stride) idx.push_back(i);
    for (std::size_t at = 0; at < idx.size(); at += batch) {
        const std::size_t B = std::min(batch, idx.size() - at);
        if (b.size != B) b.resize(B);
        for (std::size_t j = 0; j < B; ++j) data.fill(b, j, idx[at + j], r);
        pred.resize(B * C * A);
        ws.reset();
        p.predict(b, {pred.data(), B * C}, ws, r, 0.f);
        for (std::size_t v = 0; v < B * C * A; ++v) {
            head.add(pred[v], b.actions[v], v % A, an);
            bins.add(heads::uniform_bins::decode(heads::uniform_bins::encode(b.actions[v])), b.actions[v], v % A, an);
        }
    }
    return {head.finished(), bins.finished()};
}

// Median act() latency (ms) of one observation, batch 1, one kernel thread (restored afterwards
// to restore_threads, 0 = leave it at 1).
template <class Policy>
double chunk_latency_ms(const Policy& p, const sim::observation& obs, int warmup, int repeats,
                        std::size_t restore_threads = 0) {
    VLAT_CHECK(warmup >= 0 && repeats >= 1, "chunk_latency_ms: warmup " << warmup << " / repeats " << repeats);
    kernels::set_default_threads(1);
    typename Policy::session s;
    if constexpr (is_history_policy<Policy>) p.reset_history(s);
    std::array<sim::action, Policy::C> out{};
    rng r(0);
    for (int i = 0; i < warmup; ++i) p.act(obs, s, out, r);
    std::vector<double> ms;
    for (int i = 0; i < repeats; ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        p.act(obs, s, out, r);
        ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(ms.begin(), ms.end());
    if (restore_threads) kernels::set_default_threads(restore_threads);
    const std::size_t m = ms.size();
    return m % 2 ? ms[m / 2] : 0.5 * (ms[m / 2 - 1] + ms[m / 2]);
}

}  // namespace vlat::recipes
