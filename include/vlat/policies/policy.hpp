// vlat/policies/policy.hpp -- policy<Backbone, Head>: observation -> tokens -> backbone -> head ->
// de-normalized action chunk; its training batch, per-thread session and closed-loop executor.
//
// Data flow of one chunk (batch B; T backbone tokens, D width, C chunk length, A = 7 actions):
//   images (B, H*W*3) u8 -> [0, 1] floats; proprio (B, 8) -> proprio normalizer; instruction ->
//   word ids in the L-token text slot (+ valid mask; the first L words are kept, see presets.hpp)
//   -> backbone -> cond = final-normed tokens
//   (B*T, D) -> head -> normalized chunk (B*C, A) -> action normalizer^-1 -> LIBERO actions.
// Training (loss_and_backward): the head's loss on the normalized target chunk, its gradient into
// the conditioning, then the backbone's backward; parameter gradients ACCUMULATE (call zero_grad).
// Inference (act): a constant policy plus a per-thread `policy_session` (workspace, input buffers,
// the cached instruction ids). After the first call of a session (and of its thread: the flow
// head keeps its KV cache thread_local) act() performs no heap allocation as long as the
// instruction is unchanged; sessions on different threads may share one policy.
//
// Closed loop (policy_runner, a factory for sim::run_episodes): open-loop execution of the first
// k = replan_every actions of each chunk, then a new chunk; or temporal ensembling (ACT): a new
// chunk every step, and the executed action is sum_i w_i a_i / sum_i w_i over the stored chunks
// that cover this step, i = 0 the oldest, w_i = exp(-m i), m = 0.1. Run the harness with
// eval_options::replan_every >= C: the runner returns exactly the actions to execute.
//
// Checkpoint (save_policy / load_policy): one safetensors file: "backbone.*", "head.*" weights,
// metadata "vlat.normalization" = {"action": {...}, "proprio": {...}} (normalizer JSON),
// "vocabulary" = the tokenizer (one word per line), "vlat.config" = the caller's JSON.
// load_policy reads the file once, checks the vocabulary against the header before sizing anything
// from it, validates everything (NaN / Inf weights included) into a copy and only then replaces
// the policy.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/control.hpp"
#include "vlat/sim/dataset.hpp"
#include "vlat/sim/eval.hpp"

namespace vlat::policies {

inline constexpr std::size_t libero_action_dim = 7;
inline constexpr std::size_t libero_proprio_dim = 8;

// The instruction ids of slot b of a batch bt (text: L ids, text_valid: L flags) in the act() of a
// policy's session s. s.in slot 0 keeps the ids of the session's last instruction, encoded again
// only when the instruction changes; any other slot gets a copy of them.
template <std::size_t L, class Batch, class Session>
void fill_language_slot(const word_tokenizer& tok, const std::string& language, Batch& bt, std::size_t b, Session& s) {
    if (!s.has_language || s.language != language) {
        encode_text_slot(tok, language, {s.in.text.data(), L}, {s.in.text_valid.data(), L});
        s.language = language;
        s.has_language = true;
    }
    if (&bt != &s.in || b != 0) {
        std::memcpy(bt.text.data() + b * L, s.in.text.data(), L * sizeof(std::int32_t));
        std::memcpy(bt.text_valid.data() + b * L, s.in.text_valid.data(), L);
    }
}

template <class Backbone, class Head>
    requires action_head<Head>
struct policy {
    using backbone_t = Backbone;
    using head_t = Head;
    static constexpr std::size_t D = Backbone::D;
    static constexpr std::size_t T = Backbone::T;
    static constexpr std::size_t L = Backbone::text_tokens;
    static constexpr std::size_t C = Head::chunk_len;
    static constexpr std::size_t A = Head::action_dim;
    static constexpr std::size_t image_dim = Backbone::image_dim;
    static constexpr std::size_t P = Backbone::proprio_cols;
    static_assert(Head::cond_dim == Backbone::D, "policy: the head's cond_dim must equal the backbone width D");
    // Heads integrating from a noise sample (flow matching) expose predict_from_noise.
    static constexpr bool has_noise_input = requires { typename Head::kv_cache; Head::num_blocks; };

    Backbone backbone;
    Head head;
    normalizer action_norm = normalizer::identity(A);
    normalizer proprio_norm = normalizer::identity(libero_proprio_dim);
    word_tokenizer tokenizer;

    policy() = default;
    explicit policy(word_tokenizer tok) : backbone(tok.size()), tokenizer(std::move(tok)) {}

    void init(rng& r) {
        if (backbone.vocab_size() != tokenizer.size()) backbone.set_vocab(tokenizer.size());
        backbone.init(r);
        head.init(r);
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("backbone", backbone, f);
        visit_prefixed("head", head, f);
    }

    // ---- training --------------------------------------------------------------------------------
    // A minibatch in model units: images in [0, 1], proprio and actions already normalized.
    struct batch {
        std::size_t size = 0;
        std::vector<float> image;            // (B, H*W*3)
        std::vector<float> wrist;            // (B, H*W*3), Backbone::has_wrist only
        std::vector<float> proprio;          // (B, P)
        std::vector<std::int32_t> text;      // (B*L)
        std::vector<std::uint8_t> text_valid;  // (B*L)
        std::vector<float> actions;          // (B*C, A) normalized target chunks
        void resize(std::size_t B) {
            size = B;
            image.resize(B * image_dim);
            if constexpr (Backbone::has_wrist) wrist.resize(B * image_dim);
            proprio.resize(B * P);
            text.resize(B * L);
            text_valid.resize(B * L);
            actions.resize(B * C * A);
        }
    };

    typename Backbone::input backbone_input(const batch& b) const {
        check_batch(b, "policy");
        typename Backbone::input in;
        in.batch = b.size;
        in.image = {b.image.data(), b.size};
        if constexpr (Backbone::has_wrist) in.wrist = {b.wrist.data(), b.size};
        if constexpr (Backbone::has_proprio) in.proprio = {b.proprio.data(), b.size};
        in.text = b.text;
        in.text_valid = b.text_valid.data();
        return in;
    }

    // Forward, the head's loss, backward; returns the loss. Grads accumulate (zero_grad first).
    float loss_and_backward(const batch& b, workspace& ws, rng& r) {
        workspace_scope scope(ws);
        typename Backbone::cache c;
        backbone.forward(backbone_input(b), c, ws);
        typename Head::cache hc;
        const float loss = head.loss(c.out, {b.actions.data(), b.size * C}, hc, ws, r);
        auto dcond = ws.alloc_matrix<float, D>(b.size * T);
        std::memset(dcond.data(), 0, dcond.size() * sizeof(float));
        head.backward(hc, dcond, ws);
        backbone.backward(c, dcond, ws);
        return loss;
    }

    // Loss only (no gradients), e.g. a validation loss.
    float eval_loss(const batch& b, workspace& ws, rng& r) const {
        workspace_scope scope(ws);
        typename Backbone::cache c;
        backbone.forward(backbone_input(b), c, ws);
        typename Head::cache hc;
        return head.loss(c.out, {b.actions.data(), b.size * C}, hc, ws, r);
    }

    // ---- inference ---------------------------------------------------------------------------------
    // Normalized chunks (B*C, A) for a batch (its `actions` field is ignored). A flow head starts
    // from noise_scale * N(0, I) (1 = the trained distribution, 0 = the deterministic mode-seeking
    // path); other heads ignore noise_scale.
    void predict(const batch& b, matrix_view<float, A> chunk, workspace& ws, rng& r, float noise_scale = 1.f) const {
        VLAT_CHECK(chunk.rows() == b.size * C, "policy::predict: chunk has " << chunk.rows() << " rows, expected " << b.size * C);
        workspace_scope scope(ws);
        typename Backbone::cache c;
        backbone.forward(backbone_input(b), c, ws);
        if constexpr (has_noise_input) {
            thread_local std::array<typename Head::kv_cache, Head::num_blocks> kv;
            auto noise = ws.alloc_matrix<float, A>(chunk.rows());
            r.fill_normal({noise.data(), noise.size()});
            if (noise_scale != 1.f)
                for (std::size_t i = 0; i < noise.size(); ++i) noise.data()[i] *= noise_scale;
            head.predict_from_noise(c.out, noise, chunk, kv, ws);
        } else {
            head.predict(c.out, chunk, ws, r);
        }
    }

    // Per-thread state of act(): a session is not shared between threads.
    struct session {
        workspace ws;
        batch in;
        std::string language;  // instruction whose ids are in in.text
        bool has_language = false;
        std::vector<float> chunk;  // (C, A)
        float noise_scale = 1.f;   // see predict()
        session() {
            in.resize(1);
            chunk.resize(C * A);
        }
    };

    // One observation -> C de-normalized actions in out (C rows of A). No allocation after the first
    // call of a session unless the instruction changes.
    void act(const sim::observation& obs, session& s, std::span<sim::action> out, rng& r) const
        requires(A == libero_action_dim)
    {
        VLAT_CHECK(out.size() == C, "policy::act: out holds " << out.size() << " actions, the chunk has " << C);
        fill_observation(obs, s.in, 0, s);
        s.ws.reset();
        predict(s.in, {s.chunk.data(), C}, s.ws, r, s.noise_scale);
        for (std::size_t i = 0; i < C; ++i)
            for (std::size_t k = 0; k < A; ++k) out[i][k] = action_norm.unnormalize(s.chunk[i * A + k], k);
    }

    // Writes observation `obs` into slot b of a batch: images, normalized proprio, instruction ids.
    void fill_observation(const sim::observation& obs, batch& bt, std::size_t b, session& s) const {
        put_image(obs.agentview, bt.image.data() + b * image_dim, "agentview");
        if constexpr (Backbone::has_wrist) put_image(obs.wrist, bt.wrist.data() + b * image_dim, "wrist");
        if constexpr (Backbone::has_proprio)
            for (std::size_t k = 0; k < P; ++k) bt.proprio[b * P + k] = proprio_norm.normalize(obs.proprio[k], k);
        fill_language_slot<L>(tokenizer, obs.language, bt, b, s);
    }

    static void put_image(const sim::rgb_image& img, float* dst, const char* which) {
        VLAT_CHECK(std::size_t(img.width) == Backbone::image_size && std::size_t(img.height) == Backbone::image_size &&
                       img.pixels.size() == image_dim,
                   "policy: " << which << " image is " << img.width << "x" << img.height << " (" << img.pixels.size()
                              << " bytes), the backbone takes " << Backbone::image_size << "x" << Backbone::image_size
                              << " RGB (render the observation)");
        for (std::size_t i = 0; i < image_dim; ++i) dst[i] = float(img.pixels[i]) * (1.f / 255.f);
    }

private:
    static void check_batch(const batch& b, const char* who) {
        const std::size_t B = b.size;
        VLAT_CHECK(B > 0, who << ": empty batch");
        VLAT_CHECK(b.image.size() == B * image_dim, who << ": batch image holds " << b.image.size() << " floats, expected " << B
                                                        << " x " << image_dim);
        if constexpr (Backbone::has_wrist)
            VLAT_CHECK(b.wrist.size() == B * image_dim, who << ": batch wrist holds " << b.wrist.size() << " floats, expected "
                                                            << B << " x " << image_dim);
        VLAT_CHECK(b.proprio.size() == B * P, who << ": batch proprio holds " << b.proprio.size() << " floats, expected " << B
                                                  << " x " << P);
        VLAT_CHECK(b.text.size() == B * L && b.text_valid.size() == B * L,
                   who << ": batch text holds " << b.text.size() << " ids / " << b.text_valid.size() << " flags, expected " << B
                       << " x " << L);
        VLAT_CHECK(b.actions.size() == B * C * A, who << ": batch actions hold " << b.actions.size() << " floats, expected "
                                                      << B << " x " << C << " x " << A);
    }
};

// ---------------------------------------------------------------------------------------------
// Demonstrations as training samples

struct demo_set_options {
    int shift = 4;  // random-shift augmentation (DrQ): pad by `shift` (edge replicate), random crop back
};

// Every step t of every episode is a sample: observation at t, target chunk a[t .. t+C) (past the
// episode's end the chunk holds still: zero motion, the last gripper command), normalized.
// The set refers to the dataset's frames without copying them: the dataset must outlive it.
template <class Policy>
class demo_set {
public:
    static constexpr std::size_t C = Policy::C, A = Policy::A, L = Policy::L, P = Policy::P;
    static constexpr std::size_t S = Policy::backbone_t::image_size;

    demo_set(const sim::dataset& d, const Policy& p, demo_set_options opt = {}) : data_(&d), opt_(opt) {
        VLAT_CHECK(A == libero_action_dim, "demo_set: the policy's action dim must be " << libero_action_dim);
        VLAT_CHECK(opt.shift >= 0 && std::size_t(opt.shift) < S, "demo_set: shift " << opt.shift << " outside [0, " << S << ")");
        std::size_t e = 0;
        for (const auto& ep : d.episodes) {
            VLAT_CHECK(!ep.actions.empty(), "demo_set: episode " << e << " has no steps");
            VLAT_CHECK(ep.agentview.size() == ep.actions.size(), "demo_set: episode " << e << " has " << ep.agentview.size()
                                                                   << " agentview frames for " << ep.actions.size()
                                                                   << " steps (record with images)");
            if constexpr (Policy::backbone_t::has_wrist)
                VLAT_CHECK(ep.wrist.size() == ep.actions.size(), "demo_set: episode " << e << " has " << ep.wrist.size()
                                                                   << " wrist frames for " << ep.actions.size() << " steps");
            std::vector<std::int32_t> ids(L);
            std::vector<std::uint8_t> valid(L);
            encode_text_slot(p.tokenizer, ep.language, ids, valid);
            text_.insert(text_.end(), ids.begin(), ids.end());
            valid_.insert(valid_.end(), valid.begin(), valid.end());
            for (std::size_t t = 0; t < ep.actions.size(); ++t) samples_.push_back({std::uint32_t(e), std::uint32_t(t)});
            ++e;
        }
        VLAT_CHECK(!samples_.empty(), "demo_set: the dataset has no steps");
        anorm_ = p.action_norm;
        pnorm_ = p.proprio_norm;
    }

    std::size_t size() const noexcept { return samples_.size(); }
    std::size_t episodes() const noexcept { return data_->episodes.size(); }

    // Slot b of bt <- sample i (augmented with r when shift > 0).
    template <class Batch>
    void fill(Batch& bt, std::size_t b, std::size_t i, rng& r) const {
        const auto [e, t] = samples_[i];
        const sim::episode_record& ep = data_->episodes[e];
        int dx = 0, dy = 0;
        if (opt_.shift > 0) {
            dx = int(r.below(std::uint64_t(2 * opt_.shift + 1))) - opt_.shift;
            dy = int(r.below(std::uint64_t(2 * opt_.shift + 1))) - opt_.shift;
        }
        shifted(ep.agentview[t], dx, dy, bt.image.data() + b * Policy::image_dim);
        if constexpr (Policy::backbone_t::has_wrist) shifted(ep.wrist[t], dx, dy, bt.wrist.data() + b * Policy::image_dim);
        if constexpr (Policy::backbone_t::has_proprio)
            for (std::size_t k = 0; k < P; ++k) bt.proprio[b * P + k] = pnorm_.normalize(ep.proprio[t][k], k);
        std::memcpy(bt.text.data() + b * L, text_.data() + std::size_t(e) * L, L * sizeof(std::int32_t));
        std::memcpy(bt.text_valid.data() + b * L, valid_.data() + std::size_t(e) * L, L);
        const std::size_t n = ep.actions.size();
        for (std::size_t c = 0; c < C; ++c) {
            float* dst = bt.actions.data() + (b * C + c) * A;
            if (t + c < n) {
                for (std::size_t k = 0; k < A; ++k) dst[k] = anorm_.normalize(ep.actions[t + c][k], k);
            } else {
                const auto& last = ep.actions[n - 1];
                for (std::size_t k = 0; k < A; ++k) dst[k] = anorm_.normalize(k + 1 == A ? last[k] : 0.f, k);
            }
        }
    }
    // A minibatch of B samples drawn uniformly with replacement.
    template <class Batch>
    void sample(Batch& bt, std::size_t B, rng& r) const {
        if (bt.size != B) bt.resize(B);
        for (std::size_t b = 0; b < B; ++b) fill(bt, b, std::size_t(r.below(samples_.size())), r);
    }

private:
    struct ref {
        std::uint32_t episode, step;
    };
    // img shifted by (dx, dy) with edge replication -> floats in [0, 1].
    static void shifted(const sim::rgb_image& img, int dx, int dy, float* dst) {
        const int s = int(S);
        for (int y = 0; y < s; ++y) {
            const int sy = std::clamp(y + dy, 0, s - 1);
            for (int x = 0; x < s; ++x) {
                const int sx = std::clamp(x + dx, 0, s - 1);
                const std::uint8_t* px = img.pixel(sx, sy);
                float* o = dst + 3 * (std::size_t(y) * S + std::size_t(x));
                o[0] = float(px[0]) * (1.f / 255.f);
                o[1] = float(px[1]) * (1.f / 255.f);
                o[2] = float(px[2]) * (1.f / 255.f);
            }
        }
    }

    const sim::dataset* data_;
    demo_set_options opt_;
    std::vector<ref> samples_;
    std::vector<std::int32_t> text_;
    std::vector<std::uint8_t> valid_;
    normalizer anorm_, pnorm_;
};

// ---------------------------------------------------------------------------------------------
// Closed loop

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

// The state of a closed-loop factory (policy_runner, history_runner): the policy, the execution,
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
// one executor per episode. Noise is seeded per episode from (seed, instruction, init id), so
// results do not depend on the thread count.
template <class Policy>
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
            : p_(&p), s_(&s), run_(ex), r_(seed) {}
        void operator()(const sim::observation& obs, std::vector<sim::action>& out) {
            p_->act(obs, *s_, chunk_, r_);
            run_(chunk_, out);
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
        s.noise_scale = this->ex_.noise_scale;
        std::uint64_t h = 1469598103934665603ull ^ this->seed_;
        for (unsigned char ch : ep.task.language) h = (h ^ ch) * 1099511628211ull;
        h = (h ^ std::uint64_t(ep.init_id)) * 1099511628211ull;
        h = (h ^ std::uint64_t(ep.pert.ax)) * 1099511628211ull;
        h = (h ^ std::uint64_t(ep.pert.level)) * 1099511628211ull;
        h = (h ^ std::uint64_t(ep.pert.variant)) * 1099511628211ull;
        return executor(*this->p_, s, this->ex_, h);
    }
};

// ---------------------------------------------------------------------------------------------
// Checkpoints

template <class Policy>
io::checkpoint_meta policy_meta(const Policy& p, io::json::value config = io::json::value::make_object()) {
    io::checkpoint_meta meta;
    meta.config = std::move(config);
    meta.normalization.set("action", p.action_norm.to_json());
    meta.normalization.set("proprio", p.proprio_norm.to_json());
    meta.extra["vocabulary"] = p.tokenizer.to_string();
    return meta;
}

template <class Policy>
void save_policy(const std::string& path, const Policy& p, io::json::value config = io::json::value::make_object()) {
    io::save_checkpoint(path, p, policy_meta(p, std::move(config)));
}

// Reads normalizers, vocabulary and weights from one read of the file; on any error p is
// unchanged. The vocabulary is checked against the header (presets.hpp, checked_vocabulary) before
// the embedding is resized. Returns the config JSON.
template <class Policy>
io::json::value load_policy(const std::string& path, Policy& p, const checkpoint_options& opt = {}) {
    const io::safetensors_view f = io::safetensors_view::load(path);  // the only read of the file
    VLAT_CHECK(f.metadata().count(std::string(vocabulary_key)),
               path << ": not a policy checkpoint (metadata '" << vocabulary_key << "' missing)");
    const std::string_view vocab = detail::checked_vocabulary<typename Policy::backbone_t>(f, path, "backbone.");
    Policy tmp = p;
    io::checkpoint_meta meta;
    try {
        tmp.tokenizer = word_tokenizer::from_string(vocab);
        tmp.backbone.set_vocab(tmp.tokenizer.size());
        meta = io::load_checkpoint(f, tmp, detail::weight_load_options(opt));
    } catch (const vlat::error& e) {
        throw vlat::error(path + ": " + e.what());
    }
    const auto* a = meta.normalization.find("action");
    const auto* pr = meta.normalization.find("proprio");
    VLAT_CHECK(a && pr, path << ": metadata 'vlat.normalization' needs 'action' and 'proprio'");
    tmp.action_norm = normalizer::from_json(*a, path + ": vlat.normalization.action");
    tmp.proprio_norm = normalizer::from_json(*pr, path + ": vlat.normalization.proprio");
    VLAT_CHECK(tmp.action_norm.dims() == Policy::A, path << ": action normalizer has " << tmp.action_norm.dims()
                                                         << " dims, the policy acts in " << Policy::A);
    VLAT_CHECK(tmp.proprio_norm.dims() == libero_proprio_dim,
               path << ": proprio normalizer has " << tmp.proprio_norm.dims() << " dims, expected " << libero_proprio_dim);
    p = std::move(tmp);
    return meta.config;
}

}  // namespace vlat::policies
