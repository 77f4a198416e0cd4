// vlat/policies/policy.hpp -- policy<Backbone, Head>: observation -> tokens -> backbone -> head ->
// de-normalized action chunk; its training batch, per-thread session and checkpoints.
// Demonstrations as training samples: policies/demo_set.hpp; the closed loop: policies/runner.hpp.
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
// Checkpoint (save_policy / load_policy): one safetensors file: "backbone.*", "head.*" weights,
// metadata "vlat.normalization" = {"action": {...}, "proprio": {...}} (normalizer JSON),
// "vocabulary" = the tokenizer (one word per line), "vlat.config" = the caller's JSON.
// load_policy reads the file once, checks the vocabulary against the header before sizing anything
// from it, validates everything (NaN / Inf weights included) into a copy and only then replaces
// the policy.
#pragma once

#include <algorithm>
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
#include "vlat/sim/image.hpp"
#include "vlat/sim/observation.hpp"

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
        // Rows [begin, end) of `from` (e.g. one rank's part of a minibatch); no allocation once
        // the vectors have the capacity.
        void assign_rows(const batch& from, std::size_t begin, std::size_t end) {
            VLAT_CHECK(begin < end && end <= from.size,
                       "policy::batch::assign_rows: rows [" << begin << ", " << end << ") of a batch of " << from.size);
            resize(end - begin);
            auto rows = [&](auto& dst, const auto& src, std::size_t width) {
                std::copy(src.begin() + std::ptrdiff_t(begin * width), src.begin() + std::ptrdiff_t(end * width), dst.begin());
            };
            rows(image, from.image, image_dim);
            if constexpr (Backbone::has_wrist) rows(wrist, from.wrist, image_dim);
            rows(proprio, from.proprio, P);
            rows(text, from.text, L);
            rows(text_valid, from.text_valid, L);
            rows(actions, from.actions, C * A);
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

    // Backbone forward, head_loss(cond, target, head cache), head and backbone backward.
    template <class HeadLoss>
    float forward_loss_backward(const batch& b, workspace& ws, HeadLoss&& head_loss) {
        workspace_scope scope(ws);
        typename Backbone::cache c;
        backbone.forward(backbone_input(b), c, ws);
        typename Head::cache hc;
        const float loss = head_loss(matrix_view<const float, D>(c.out), matrix_view<const float, A>(b.actions.data(), b.size * C), hc);
        auto dcond = ws.alloc_matrix<float, D>(b.size * T);
        std::memset(dcond.data(), 0, dcond.size() * sizeof(float));
        head.backward(hc, dcond, ws);
        backbone.backward(c, dcond, ws);
        return loss;
    }

    // Forward, the head's loss, backward; returns the loss. Grads accumulate (zero_grad first).
    float loss_and_backward(const batch& b, workspace& ws, rng& r) {
        return forward_loss_backward(b, ws, [&](auto cond, auto target, auto& hc) { return head.loss(cond, target, hc, ws, r); });
    }

    // The same for the part b of a minibatch of s.rows rows that starts at row s.begin (data-
    // parallel training: every rank draws the whole minibatch from the same generator state and
    // computes its rows; the head draws its training noise for all s.rows rows, so the ranks'
    // mean loss and gradient are those of one process on the whole minibatch up to rounding).
    float loss_and_backward(const batch& b, workspace& ws, rng& r, batch_slice s)
        requires sliceable_action_head<Head>
    {
        return forward_loss_backward(b, ws, [&](auto cond, auto target, auto& hc) { return head.loss(cond, target, hc, ws, r, s); });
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
