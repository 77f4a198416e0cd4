// vlat/recipes/univla.hpp -- UniVLA: a backbone that predicts task-centric latent action tokens
// as new vocabulary entries, and a latent action decoder that turns them into the robot's chunk.
//
// Frame features (for the latent action model, recipes/latent_action_model.hpp): any type
// satisfying frame_features: `tokens`, `dim` and extract(frame, out (tokens*dim), ws) const. The
// default, backbone_patch_features<Backbone, Pool>, runs a frozen backbone on the agentview frame
// alone (wrist and proprio zero, the text slot all padding) and returns its final-normed outputs
// at the image-patch positions: per-patch tokens (n_patches, D), or with Pool their mean (1, D).
// Which weights it holds is the caller's choice (examples/univla uses the VQA-pretrained
// mini-VLM, policies::tiny_vlm from recipes/pretrained.hpp); it is never trained. instruction_embedding gives the stage-1 language
// input: the mean of the frozen backbone's word embeddings of the instruction, scaled to unit RMS.
//
// Vocabulary: V_w words, then the K latent codes ACT_0 .. ACT_{K-1} (ids V_w + k), then BOS
// (V_w + K): the backbone's text embedding and LM head have V_w + K + 1 rows.
// Sequence (the text slot holds L_w + Q + Q + 1 positions; no CLS, no proprio):
//   [ image | wrist | w_1 .. w_Lw | h_1 .. h_Q (history) | BOS y_1 .. y_Q ]
//   history: the latent tokens of the pair (o_{t-k}, o_t) (UniVLA's " History action " prompt),
//   masked out as keys (text_valid = 0) when absent (t < k) or when cfg.history is off.
//   Attention: prefix-LM flags 1 on the Q + 1 action positions, so the prefix is bidirectional
//   and the action positions are causal (position i sees the prefix and positions <= i).
//   Teacher forcing: the output at action position i (input BOS, y_1 .. y_Q shifted by one)
//   predicts y_{i+1}; logits over the K code rows of the LM head; L_ce = mean CE over B*Q.
// Latent action decoder (heads::latent_action_decoder, n_latent = Q): conditioning per sample =
//   [ the image-patch outputs | the outputs at the positions holding y_1 .. y_Q ] (UniVLA: the
//   visual hidden states and the last Q latent-token hidden states); L_1 = mean |a - target| on
//   the normalized chunk. The decoder stage minimises L_1 + ce_weight * L_ce (upstream: the
//   VLA's CE stays on unless freeze_vla; here ce_weight = 0 with a frozen backbone is freeze_vla).
// Autoregressive action tokens (Decoder = autoregressive_action_tokens<C, A>; UniVLA Table IV's
//   "auto-regressive" row, the decoding of OpenVLA and LAPA): no decoder network. The vocabulary
//   gains 256 bin tokens after BOS (ids V_w + K + 1 + b, heads/bins.hpp over the normalized
//   range [-1, 1]) and the text slot C*A more positions after y_Q, holding the chunk's values in
//   (step, dim) order, causal like the latent positions: the output at the position before value
//   j predicts its bin (the one at y_Q predicts the first), CE over the 256 bin rows of the LM
//   head. The decoder stage minimises L_ce(bins) + ce_weight * L_ce(codes); losses::l1 is then
//   the L1 of the teacher-forced argmax bins' centres. Inference decodes y_1 .. y_Q, then the C*A
//   bins greedily (C*A more backbone calls).
// Inference: greedy decoding of y_1 .. y_Q (Q backbone calls), one more call with all Q tokens,
//   then the decoder. act() keeps the codes it predicted, so at step t the history is the
//   prediction made at step t - k (the pair (o_{t-k}, o_t) of training), reset at step 0.
// Closed loop: univla has the members policy_runner needs (C, session, act), so policy_runner
// and recipes::evaluate work unchanged, temporal ensembling (weights exp(-0.1 i)) included.
// Names: "backbone.*", "decoder.*".
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/control.hpp"
#include "vlat/sim/eval.hpp"
#include "vlat/sim/image.hpp"
#include "vlat/train/optim.hpp"

namespace vlat::recipes {

using policies::backbone;
using policies::encode_text_slot;
using policies::fill_language_slot;
using policies::libero_action_dim;
using policies::libero_proprio_dim;
using policies::normalizer;
using policies::policy;
using policies::word_tokenizer;


// ---------------------------------------------------------------------------------------------
// Frame features

template <class X>
concept frame_features = requires(const X& x, const sim::rgb_image& img, std::span<float> out, workspace& ws) {
    { X::tokens } -> std::convertible_to<std::size_t>;
    { X::dim } -> std::convertible_to<std::size_t>;
    x.extract(img, out, ws);  // out: (tokens, dim) row-major
};

template <class Backbone, bool Pool = false>
struct backbone_patch_features {
    static constexpr std::size_t tokens = Pool ? 1 : Backbone::n_patches;
    static constexpr std::size_t dim = Backbone::D;
    Backbone backbone;

    void extract(const sim::rgb_image& img, std::span<float> out, workspace& ws) const {
        constexpr std::size_t S = Backbone::image_size, L = Backbone::text_tokens;
        VLAT_CHECK(std::size_t(img.width) == S && std::size_t(img.height) == S && img.pixels.size() == Backbone::image_dim,
                   "backbone_patch_features: frame is " << img.width << "x" << img.height << ", the backbone takes " << S << "x"
                                                        << S << " RGB");
        VLAT_CHECK(out.size() == tokens * dim, "backbone_patch_features: out holds " << out.size() << " floats, need " << tokens
                                                                                     << " x " << dim);
        workspace_scope scope(ws);
        auto image = ws.alloc_span<float>(Backbone::image_dim);
        Backbone::pixels_to_float(img.pixels, image);
        typename Backbone::input in;
        in.batch = 1;
        in.image = {image.data(), 1};
        if constexpr (Backbone::has_wrist) {
            auto wrist = ws.alloc_span<float>(Backbone::image_dim);
            std::fill(wrist.begin(), wrist.end(), 0.f);
            in.wrist = {wrist.data(), 1};
        }
        if constexpr (Backbone::has_proprio) {
            auto pr = ws.alloc_span<float>(Backbone::proprio_cols);
            std::fill(pr.begin(), pr.end(), 0.f);
            in.proprio = {pr.data(), 1};
        }
        auto text = ws.alloc_span<std::int32_t>(L);
        auto* valid = ws.alloc<std::uint8_t>(L);
        for (std::size_t t = 0; t < L; ++t) {
            text[t] = word_tokenizer::pad_id;
            valid[t] = 0;
        }
        in.text = text;
        in.text_valid = valid;
        typename Backbone::cache c;
        backbone.forward(in, c, ws);
        constexpr auto lay = Backbone::layout();
        if constexpr (Pool) {
            std::fill(out.begin(), out.end(), 0.f);
            for (std::size_t t = lay.image.begin; t < lay.image.end; ++t)
                for (std::size_t j = 0; j < dim; ++j) out[j] += c.out(t, j) / float(Backbone::n_patches);
        } else {
            for (std::size_t t = 0; t < tokens; ++t) std::memcpy(out.data() + t * dim, c.out.row(lay.image.begin + t), dim * sizeof(float));
        }
    }
};

// Mean of the backbone's text-embedding rows of the instruction's words (the first L), scaled to
// unit RMS: out (D).
template <class Backbone>
void instruction_embedding(const Backbone& bb, const word_tokenizer& tok, std::string_view text, std::span<float> out) {
    constexpr std::size_t D = Backbone::D;
    VLAT_CHECK(out.size() == D, "instruction_embedding: out holds " << out.size() << " floats, the backbone width is " << D);
    std::vector<std::int32_t> ids(std::max<std::size_t>(Backbone::text_tokens, 32));
    std::vector<std::uint8_t> valid(ids.size());
    encode_text_slot(tok, text, ids, valid);
    std::fill(out.begin(), out.end(), 0.f);
    std::size_t n = 0;
    const auto w = bb.text_embed.weight.view();
    for (std::size_t t = 0; t < ids.size(); ++t) {
        if (!valid[t]) continue;
        VLAT_CHECK(std::size_t(ids[t]) < w.rows(), "instruction_embedding: word id " << ids[t] << " outside the table of "
                                                                                     << w.rows() << " rows");
        for (std::size_t j = 0; j < D; ++j) out[j] += w(std::size_t(ids[t]), j);
        ++n;
    }
    double ss = 0;
    for (float v : out) ss += double(v) * v;
    const double rms = std::sqrt(ss / double(D));
    if (n == 0 || rms == 0) return;
    for (float& v : out) v = float(v / rms);
}

// ---------------------------------------------------------------------------------------------
// The policy

// The autoregressive action decoder (see the header): the chunk's C*A values as 256-bin tokens
// the backbone predicts one after another. It has no parameters; univla recognises it by
// `autoregressive`.
template <std::size_t Chunk, std::size_t ActionDim>
struct autoregressive_action_tokens {
    static constexpr bool autoregressive = true;
    static constexpr std::size_t chunk_len = Chunk, action_dim = ActionDim;
    static constexpr std::size_t tokens = Chunk * ActionDim;             // action positions in the text slot
    static constexpr std::size_t bins = heads::uniform_bins::num_classes;  // vocabulary rows
    std::size_t n_latent = 0;                                            // set by univla (unused)
    void init(rng&) {}
    template <class F>
    void visit_params(F&&) {}
};

template <class X>
inline constexpr bool is_autoregressive_decoder = requires { requires X::autoregressive; };

struct univla_config {
    bool history = true;          // the previous pair's latent tokens in the prompt
    std::size_t frame_gap = 8;    // k: latents of (o_t, o_{t+k}); history = the pair (o_{t-k}, o_t)
    float ce_weight = 1.f;        // decoder stage: L_1 + ce_weight * L_ce
    bool train_backbone = true;   // decoder stage: false = the backbone is neither updated nor back-propagated
};

template <class Backbone, class Decoder, std::size_t Words, std::size_t K = 16, std::size_t Q = 4>
struct univla {
    using backbone_t = Backbone;
    using decoder_t = Decoder;
    static constexpr std::size_t D = Backbone::D, T = Backbone::T;
    static constexpr std::size_t L = Words;  // the instruction slot
    static constexpr std::size_t C = Decoder::chunk_len, A = Decoder::action_dim;
    static constexpr std::size_t codes = K, queries = Q;
    static constexpr std::size_t image_dim = Backbone::image_dim;
    static constexpr std::size_t text_len = Backbone::text_tokens;
    static constexpr std::size_t n_vis = Backbone::n_patches;
    static constexpr std::size_t n_cond = n_vis + Q;  // decoder conditioning rows per sample
    static constexpr bool autoregressive = is_autoregressive_decoder<Decoder>;
    static constexpr std::size_t n_bin_tokens = [] {  // C*A action positions (autoregressive), else 0
        if constexpr (autoregressive) return Decoder::tokens;
        else return std::size_t(0);
    }();
    static constexpr std::size_t n_bins = autoregressive ? heads::uniform_bins::num_classes : 0;
    static constexpr std::size_t act_len = Q + 1 + n_bin_tokens;  // BOS, y_1 .. y_Q, then the bin tokens
    static_assert(Backbone::text_tokens == Words + 2 * Q + 1 + n_bin_tokens,
                  "univla: the backbone's text slot must hold the instruction words, Q history and Q + 1 action positions "
                  "(+ C*A bin positions with the autoregressive decoder)");
    static_assert(Backbone::n_cls_tokens == 0, "univla: the backbone must have no CLS tokens (n_cls = 0)");
    static_assert(!Backbone::has_proprio, "univla: the latent-token policy reads images and language only (ProprioDim = 0)");
    static constexpr bool decoder_fits = [] {
        if constexpr (autoregressive) return true;
        else return Decoder::cond_dim == D;
    }();
    static_assert(decoder_fits, "univla: the decoder's cond_dim must equal the backbone width D");
    static constexpr std::size_t hist_begin = Backbone::layout().text.begin + Words;
    static constexpr std::size_t act_begin = hist_begin + Q;  // BOS, then y_1 .. y_Q (then the bin tokens)
    static constexpr std::size_t bin_begin = act_begin + Q;   // the output here predicts the first bin

    Backbone backbone;
    Decoder decoder;
    normalizer action_norm = normalizer::identity(A);
    normalizer proprio_norm = normalizer::identity(libero_proprio_dim);  // unused (no proprio); fit_normalizers sets it
    word_tokenizer tokenizer;
    univla_config cfg;

    univla() { decoder.n_latent = Q; }
    explicit univla(word_tokenizer tok, univla_config c = {}) : tokenizer(std::move(tok)), cfg(c) {
        backbone.set_vocab(vocab_size());
        decoder.n_latent = Q;
    }

    std::size_t words() const noexcept { return tokenizer.size(); }
    std::size_t vocab_size() const noexcept { return tokenizer.size() + K + 1 + n_bins; }
    std::int32_t code_id(std::int32_t k) const noexcept { return std::int32_t(words()) + k; }
    std::int32_t bos_id() const noexcept { return std::int32_t(words() + K); }
    std::int32_t bin_id(std::int32_t b) const noexcept { return std::int32_t(words() + K + 1) + b; }

    void init(rng& r) {
        if (backbone.vocab_size() != vocab_size()) backbone.set_vocab(vocab_size());
        backbone.init(r);
        decoder.init(r);
        decoder.n_latent = Q;
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("backbone", backbone, f);
        visit_prefixed("decoder", decoder, f);
    }
    void set_backbone_frozen(bool on) {
        train::set_frozen(backbone, "", on);
    }
    void set_decoder_frozen(bool on) {
        train::set_frozen(decoder, "", on);
    }

    struct batch {
        std::size_t size = 0;
        std::vector<float> image;              // (B, H*W*3) in [0, 1]
        std::vector<float> wrist;              // (B, H*W*3), Backbone::has_wrist only
        std::vector<std::int32_t> text;        // (B*L) word ids
        std::vector<std::uint8_t> text_valid;  // (B*L)
        std::vector<std::int32_t> latents;     // (B*Q) target codes in [0, K)
        std::vector<std::int32_t> history;     // (B*Q) codes of the previous pair, -1 = none
        std::vector<float> actions;            // (B*C, A) normalized target chunks (decoder stage)
        void resize(std::size_t B) {
            size = B;
            image.resize(B * image_dim);
            if constexpr (Backbone::has_wrist) wrist.resize(B * image_dim);
            text.resize(B * L);
            text_valid.resize(B * L);
            latents.assign(B * Q, 0);
            history.assign(B * Q, -1);
            actions.resize(B * C * A);
        }
    };
    struct losses {
        float ce = 0, l1 = 0, total = 0;
        float bin_ce = 0;  // autoregressive decoder stage: CE over the bin tokens
    };

    // Latent-token pretraining: L_ce with teacher forcing; gradients ACCUMULATE into the backbone.
    losses latent_loss_and_backward(const batch& b, workspace& ws) { return run(b, ws, true, false); }
    // Decoder stage: L_1 + ce_weight * L_ce; gradients into the decoder and (train_backbone) the backbone.
    losses decoder_loss_and_backward(const batch& b, workspace& ws) { return run(b, ws, true, true); }
    losses eval_latent_loss(const batch& b, workspace& ws) { return run(b, ws, false, false); }
    losses eval_decoder_loss(const batch& b, workspace& ws) { return run(b, ws, false, true); }

    // Backbone input of samples [first, first + n) with action-position ids act (n*act_len).
    typename Backbone::input backbone_input(const batch& b, std::size_t first, std::size_t n, std::span<const std::int32_t> act,
                                            workspace& ws) const {
        check_batch(b);
        VLAT_CHECK(first + n <= b.size && act.size() == n * act_len,
                   "univla::backbone_input: samples [" << first << ", " << first + n << ") of " << b.size << ", " << act.size()
                                                        << " action-position ids (need " << n * act_len << ")");
        auto text = ws.alloc_span<std::int32_t>(n * text_len);
        auto* valid = ws.alloc<std::uint8_t>(n * text_len);
        auto* flags = ws.alloc<std::uint8_t>(n * T);
        constexpr std::size_t tb = Backbone::layout().text.begin;
        for (std::size_t i = 0; i < n; ++i) {
            const std::size_t s = first + i;
            for (std::size_t t = 0; t < L; ++t) {
                text[i * text_len + t] = b.text[s * L + t];
                valid[i * text_len + t] = b.text_valid[s * L + t];
            }
            for (std::size_t q = 0; q < Q; ++q) {
                const std::int32_t h = b.history[s * Q + q];
                VLAT_CHECK(h >= -1 && h < std::int32_t(K), "univla: history code " << h << " of sample " << s << " outside [-1, " << K << ")");
                const bool on = cfg.history && h >= 0;
                text[i * text_len + L + q] = on ? code_id(h) : bos_id();
                valid[i * text_len + L + q] = on ? 1 : 0;
            }
            for (std::size_t q = 0; q < act_len; ++q) {
                text[i * text_len + L + Q + q] = act[i * act_len + q];
                valid[i * text_len + L + Q + q] = 1;
            }
            for (std::size_t t = 0; t < T; ++t) flags[i * T + t] = t >= tb + L + Q ? 1 : 0;
        }
        typename Backbone::input in;
        in.batch = n;
        in.image = {b.image.data() + first * image_dim, n};
        if constexpr (Backbone::has_wrist) in.wrist = {b.wrist.data() + first * image_dim, n};
        in.text = text;
        in.text_valid = valid;
        in.ar_flags = flags;
        return in;
    }

    // Code logits z (N, K) = h W_codes^T, h (N, D).
    void code_logits(matrix_view<const float, D> h, dmatrix_view<float> z) const {
        VLAT_CHECK(z.rows() == h.rows() && z.cols() == K,
                   "univla::code_logits: z (" << z.rows() << ", " << z.cols() << ") for " << h.rows() << " rows and " << K << " codes");
        kernels::gemm_nt(h, codes_weight(), z);
    }

    // Greedy latent codes of sample i (Q backbone calls) -> codes (Q).
    void decode_latents(const batch& b, std::size_t i, std::span<std::int32_t> codes, workspace& ws) const {
        VLAT_CHECK(codes.size() == Q, "univla::decode_latents: codes has " << codes.size() << " entries, need " << Q);
        workspace_scope scope(ws);
        auto act = ws.alloc_span<std::int32_t>(act_len);
        for (auto& a : act) a = bos_id();
        for (std::size_t q = 0; q < Q; ++q) {
            workspace_scope s(ws);
            typename Backbone::cache c;
            backbone.forward(backbone_input(b, i, 1, act, ws), c, ws);
            auto h = ws.alloc_matrix<float, D>(1);
            std::memcpy(h.row(0), c.out.row(act_begin + q), D * sizeof(float));
            auto z = ws.alloc_dmatrix<float>(1, K);
            code_logits(h, z);
            std::int32_t best = 0;
            for (std::size_t k = 1; k < K; ++k)
                if (z(0, k) > z(0, std::size_t(best))) best = std::int32_t(k);
            codes[q] = best;
            act[q + 1] = code_id(best);
        }
    }

    // Normalized chunks (B*C, A) (actions ignored); codes_out (B*Q, optional) gets the decoded codes.
    void predict(const batch& b, matrix_view<float, A> chunk, workspace& ws, std::span<std::int32_t> codes_out = {}) const {
        VLAT_CHECK(chunk.rows() == b.size * C, "univla::predict: chunk has " << chunk.rows() << " rows, expected " << b.size * C);
        VLAT_CHECK(codes_out.empty() || codes_out.size() == b.size * Q,
                   "univla::predict: codes_out has " << codes_out.size() << " entries, need " << b.size * Q);
        for (std::size_t i = 0; i < b.size; ++i) {
            workspace_scope scope(ws);
            auto codes = ws.alloc_span<std::int32_t>(Q);
            decode_latents(b, i, codes, ws);
            if (!codes_out.empty()) std::memcpy(codes_out.data() + i * Q, codes.data(), Q * sizeof(std::int32_t));
            auto act = ws.alloc_span<std::int32_t>(act_len);
            for (auto& a : act) a = bos_id();
            for (std::size_t q = 0; q < Q; ++q) act[q + 1] = code_id(codes[q]);
            if constexpr (autoregressive) {
                decode_bins(b, i, act, chunk.middle_rows(i * C, C), ws);
            } else {
                typename Backbone::cache c;
                backbone.forward(backbone_input(b, i, 1, act, ws), c, ws);
                auto cond = ws.alloc_matrix<float, D>(n_cond);
                gather_cond(c.out, 1, cond);
                decoder.predict(cond, chunk.middle_rows(i * C, C), ws, dummy_rng());
            }
        }
    }

    // Autoregressive decoder: the C*A bins of sample i after its latent tokens (act holds BOS and
    // y_1 .. y_Q; C*A backbone calls, greedy) -> chunk (C, A), the bins' centres.
    void decode_bins(const batch& b, std::size_t i, std::span<std::int32_t> act, matrix_view<float, A> chunk, workspace& ws) const
        requires(autoregressive)
    {
        VLAT_CHECK(act.size() == act_len && chunk.rows() == C,
                   "univla::decode_bins: " << act.size() << " action-position ids (need " << act_len << "), chunk of " << chunk.rows()
                                           << " rows (need " << C << ")");
        for (std::size_t j = 0; j < n_bin_tokens; ++j) {
            workspace_scope s(ws);
            typename Backbone::cache c;
            backbone.forward(backbone_input(b, i, 1, act, ws), c, ws);
            auto h = ws.alloc_matrix<float, D>(1);
            std::memcpy(h.row(0), c.out.row(bin_begin + j), D * sizeof(float));
            auto z = ws.alloc_dmatrix<float>(1, n_bins);
            kernels::gemm_nt(h, bins_weight(), z);
            std::int32_t best = 0;
            for (std::size_t k = 1; k < n_bins; ++k)
                if (z(0, k) > z(0, std::size_t(best))) best = std::int32_t(k);
            act[Q + 1 + j] = bin_id(best);
            chunk(j / A, j % A) = heads::uniform_bins::decode(best);
        }
    }

    // ---- closed loop (the members policy_runner uses) ----------------------------------------------
    struct session {
        workspace ws;
        batch in;
        std::string language;
        bool has_language = false;
        std::vector<float> chunk;                 // (C, A)
        std::vector<std::int32_t> past;           // (gap * Q) codes predicted at recent steps
        std::vector<int> past_step;               // (gap) the step of each entry, -1 = none
        float noise_scale = 0.f;                  // unused (policy_runner sets it)
        session() {
            in.resize(1);
            chunk.resize(C * A);
        }
    };

    void act(const sim::observation& obs, session& s, std::span<sim::action> out, rng&) const
        requires(A == libero_action_dim)
    {
        VLAT_CHECK(out.size() == C, "univla::act: out holds " << out.size() << " actions, the chunk has " << C);
        const std::size_t gap = std::max<std::size_t>(1, cfg.frame_gap);
        if (s.past_step.size() != gap || obs.step == 0) {
            s.past.assign(gap * Q, 0);
            s.past_step.assign(gap, -1);
        }
        fill_observation(obs, s.in, 0, s);
        const int want = obs.step - int(gap);
        const std::size_t slot = std::size_t(obs.step) % gap;
        const bool have = want >= 0 && s.past_step[std::size_t(want) % gap] == want;
        for (std::size_t q = 0; q < Q; ++q) s.in.history[q] = have ? s.past[(std::size_t(want) % gap) * Q + q] : -1;
        s.ws.reset();
        predict(s.in, {s.chunk.data(), C}, s.ws, std::span<std::int32_t>(s.past.data() + slot * Q, Q));
        s.past_step[slot] = obs.step;
        for (std::size_t i = 0; i < C; ++i)
            for (std::size_t k = 0; k < A; ++k) out[i][k] = action_norm.unnormalize(s.chunk[i * A + k], k);
    }

    void fill_observation(const sim::observation& obs, batch& bt, std::size_t b, session& s) const {
        put_image(obs.agentview, bt.image.data() + b * image_dim, "agentview");
        if constexpr (Backbone::has_wrist) put_image(obs.wrist, bt.wrist.data() + b * image_dim, "wrist");
        fill_language_slot<L>(tokenizer, obs.language, bt, b, s);
    }

    static void put_image(const sim::rgb_image& img, float* dst, const char* which) {
        VLAT_CHECK(std::size_t(img.width) == Backbone::image_size && std::size_t(img.height) == Backbone::image_size &&
                       img.pixels.size() == image_dim,
                   "univla: " << which << " image is " << img.width << "x" << img.height << ", the backbone takes "
                              << Backbone::image_size << "x" << Backbone::image_size << " RGB");
        for (std::size_t i = 0; i < image_dim; ++i) dst[i] = float(img.pixels[i]) * (1.f / 255.f);
    }

    // Decoder conditioning from the backbone output (B*T, D): per sample the image-patch rows,
    // then the rows of the positions holding y_1 .. y_Q -> cond (B*n_cond, D).
    static void gather_cond(matrix_view<const float, D> out, std::size_t B, matrix_view<float, D> cond) {
        VLAT_CHECK(out.rows() == B * T && cond.rows() == B * n_cond,
                   "univla::gather_cond: out has " << out.rows() << " rows (need " << B * T << "), cond " << cond.rows() << " (need "
                                                   << B * n_cond << ")");
        constexpr auto lay = Backbone::layout();
        for (std::size_t b = 0; b < B; ++b) {
            for (std::size_t t = 0; t < n_vis; ++t)
                std::memcpy(cond.row(b * n_cond + t), out.row(Backbone::row(b, lay.image.begin + t)), D * sizeof(float));
            for (std::size_t q = 0; q < Q; ++q)
                std::memcpy(cond.row(b * n_cond + n_vis + q), out.row(Backbone::row(b, act_begin + 1 + q)), D * sizeof(float));
        }
    }

private:
    static rng& dummy_rng() {
        thread_local rng r(0);
        return r;
    }
    void check_batch(const batch& b) const {
        const std::size_t B = b.size;
        VLAT_CHECK(B > 0, "univla: empty batch");
        VLAT_CHECK(b.image.size() == B * image_dim && (!Backbone::has_wrist || b.wrist.size() == B * image_dim),
                   "univla: batch image/wrist hold " << b.image.size() << "/" << b.wrist.size() << " floats for " << B << " samples");
        VLAT_CHECK(b.text.size() == B * L && b.text_valid.size() == B * L,
                   "univla: batch text holds " << b.text.size() << " ids / " << b.text_valid.size() << " flags, expected " << B << " x " << L);
        VLAT_CHECK(b.latents.size() == B * Q && b.history.size() == B * Q,
                   "univla: batch latents/history hold " << b.latents.size() << "/" << b.history.size() << " codes, expected " << B
                                                         << " x " << Q);
        VLAT_CHECK(b.actions.size() == B * C * A, "univla: batch actions hold " << b.actions.size() << " floats, expected " << B
                                                                                << " x " << C << " x " << A);
    }
    dmatrix_view<const float> codes_weight() const { return dmatrix_view<const float>(backbone.lm_weight().row(words()), K, D); }
    dmatrix_view<const float> bins_weight() const {
        return dmatrix_view<const float>(backbone.lm_weight().row(words() + K + 1), n_bins, D);
    }

    // Mean CE of the outputs at positions pos0 + j, j < per, of every sample against `labels`
    // (B*per) over the vocabulary rows [row0, row0 + classes) of the LM head; with back, the
    // gradient (times w) into those rows and into dout at the same positions. logits (B*per,
    // classes) is left filled.
    float vocab_ce(const typename Backbone::cache& c, std::size_t B, std::size_t pos0, std::size_t per, std::size_t row0,
                   std::size_t classes, std::span<const std::int32_t> labels, float w, bool back, matrix_view<float, D> dout,
                   dmatrix_view<float> logits, workspace& ws) {
        const std::size_t n = B * per;
        auto h = ws.alloc_matrix<float, D>(n);
        for (std::size_t s = 0; s < B; ++s)
            for (std::size_t q = 0; q < per; ++q)
                std::memcpy(h.row(s * per + q), c.out.row(Backbone::row(s, pos0 + q)), D * sizeof(float));
        const dmatrix_view<const float> W(backbone.lm_weight().row(row0), classes, D);
        kernels::gemm_nt(h, W, logits);
        auto dz = ws.alloc_dmatrix<float>(n, classes);
        const float ce = heads::cross_entropy_rows(logits, labels, {}, dz, double(n));
        if (back) {
            for (std::size_t i = 0; i < n * classes; ++i) dz.data()[i] *= w;
            auto& lw = lm_param();
            if (!lw.frozen) kernels::gemm_tn(dz, h, dmatrix_view<float>(lw.grad.data() + row0 * D, classes, D), 1.f);
            auto dh = ws.alloc_matrix<float, D>(n);
            kernels::gemm_nn(dz, W, dh);
            for (std::size_t s = 0; s < B; ++s)
                for (std::size_t q = 0; q < per; ++q) {
                    float* d = dout.row(Backbone::row(s, pos0 + q));
                    for (std::size_t j = 0; j < D; ++j) d[j] += dh(s * per + q, j);
                }
        }
        return ce;
    }
    dparam<float>& lm_param() {
        if constexpr (Backbone::tied_lm_head)
            return backbone.text_embed.weight;
        else
            return backbone.lm_head_weight;
    }

    losses run(const batch& b, workspace& ws, bool back, bool decoder_stage) {
        check_batch(b);
        VLAT_CHECK(!(autoregressive && decoder_stage) || cfg.train_backbone,
                   "univla: the autoregressive decoder is the backbone's bin tokens; its decoder stage needs train_backbone");
        workspace_scope scope(ws);
        const std::size_t B = b.size, n = B * Q;
        auto act = ws.alloc_span<std::int32_t>(B * act_len);
        auto labels = ws.alloc_span<std::int32_t>(n);
        auto bin_labels = ws.alloc_span<std::int32_t>(B * n_bin_tokens);
        for (std::size_t s = 0; s < B; ++s) {
            act[s * act_len] = bos_id();
            for (std::size_t q = 0; q < Q; ++q) {
                const std::int32_t y = b.latents[s * Q + q];
                VLAT_CHECK(y >= 0 && y < std::int32_t(K), "univla: latent code " << y << " of sample " << s << " outside [0, " << K << ")");
                act[s * act_len + 1 + q] = code_id(y);
                labels[s * Q + q] = y;
            }
            for (std::size_t j = 0; j < n_bin_tokens; ++j) {  // teacher forcing on the target chunk's bins
                const std::int32_t y = decoder_stage ? heads::uniform_bins::encode(b.actions[s * n_bin_tokens + j]) : 0;
                bin_labels[s * n_bin_tokens + j] = y;
                act[s * act_len + Q + 1 + j] = decoder_stage ? bin_id(y) : bos_id();
            }
        }
        typename Backbone::cache c;
        backbone.forward(backbone_input(b, 0, B, act, ws), c, ws);
        const bool ce_on = !decoder_stage || cfg.ce_weight > 0.f;
        const bool back_bb = back && (!decoder_stage || cfg.train_backbone);
        const float ce_w = decoder_stage ? cfg.ce_weight : 1.f;
        auto dout = ws.alloc_matrix<float, D>(B * T);
        std::memset(dout.data(), 0, dout.size() * sizeof(float));
        losses Ls;
        if (ce_on) {
            auto z = ws.alloc_dmatrix<float>(n, K);
            Ls.ce = vocab_ce(c, B, act_begin, Q, words(), K, labels, ce_w, back_bb, dout, z, ws);
        }
        if constexpr (autoregressive) {
            if (decoder_stage) {
                auto z = ws.alloc_dmatrix<float>(B * n_bin_tokens, n_bins);
                Ls.bin_ce = vocab_ce(c, B, bin_begin, n_bin_tokens, words() + K + 1, n_bins, bin_labels, 1.f, back_bb, dout, z, ws);
                double l1 = 0;  // the teacher-forced argmax bins' centres against the target
                for (std::size_t r = 0; r < B * n_bin_tokens; ++r) {
                    std::size_t best = 0;
                    for (std::size_t k = 1; k < n_bins; ++k)
                        if (z(r, k) > z(r, best)) best = k;
                    l1 += std::fabs(double(heads::uniform_bins::decode(std::int32_t(best))) - double(b.actions[r]));
                }
                Ls.l1 = float(l1 / double(B * n_bin_tokens));
            }
            Ls.total = Ls.bin_ce + ce_w * Ls.ce;
        } else {
            if (decoder_stage) {
                auto cond = ws.alloc_matrix<float, D>(B * n_cond);
                gather_cond(c.out, B, cond);
                typename Decoder::cache dc;
                Ls.l1 = decoder.loss(cond, {b.actions.data(), B * C}, dc, ws, dummy_rng());
                if (back) {
                    auto dcond = ws.alloc_matrix<float, D>(B * n_cond);
                    decoder.backward(dc, back_bb ? dcond : matrix_view<float, D>{}, ws);
                    if (back_bb) {
                        constexpr auto lay = Backbone::layout();
                        for (std::size_t s = 0; s < B; ++s) {
                            for (std::size_t t = 0; t < n_vis; ++t) {
                                float* d = dout.row(Backbone::row(s, lay.image.begin + t));
                                for (std::size_t j = 0; j < D; ++j) d[j] += dcond(s * n_cond + t, j);
                            }
                            for (std::size_t q = 0; q < Q; ++q) {
                                float* d = dout.row(Backbone::row(s, act_begin + 1 + q));
                                for (std::size_t j = 0; j < D; ++j) d[j] += dcond(s * n_cond + n_vis + q, j);
                            }
                        }
                    }
                }
            }
            Ls.total = Ls.l1 + ce_w * Ls.ce;
        }
        if (back_bb) backbone.backward(c, dout, ws);
        return Ls;
    }
};

// ---------------------------------------------------------------------------------------------
// Training samples: frames of episodes with per-step latent labels (and actions when labelled)

// One episode: its frames (not copied; they must outlive the set), instruction, the latent codes
// of every step t (the pair (o_t, o_{min(t+k, T-1)}), T*Q), and its actions if labelled.
struct univla_clip {
    const std::vector<sim::rgb_image>* agentview = nullptr;
    const std::vector<sim::rgb_image>* wrist = nullptr;
    std::string language;
    std::vector<std::int32_t> latents;             // (T*Q)
    const std::vector<sim::action>* actions = nullptr;  // (T) or null (video)
    std::size_t steps() const noexcept { return agentview ? agentview->size() : 0; }
};

// Every step of every clip is a sample: the frame at t, the instruction, the codes of step t, the
// history (the codes of step t - k, none for t < k) and, for labelled clips, the chunk a[t .. t+C)
// (past the end: zero motion, the last gripper command), normalized.
template <class Model>
class univla_samples {
public:
    static constexpr std::size_t C = Model::C, A = Model::A, L = Model::L, Q = Model::queries;
    univla_samples(std::vector<univla_clip> clips, const Model& m, bool need_actions) : clips_(std::move(clips)) {
        gap_ = std::max<std::size_t>(1, m.cfg.frame_gap);
        anorm_ = m.action_norm;
        for (std::size_t e = 0; e < clips_.size(); ++e) {
            const auto& c = clips_[e];
            VLAT_CHECK(c.agentview && c.steps() > 0, "univla_samples: clip " << e << " has no frames");
            VLAT_CHECK(!Model::backbone_t::has_wrist || (c.wrist && c.wrist->size() == c.steps()),
                       "univla_samples: clip " << e << " has " << (c.wrist ? c.wrist->size() : 0) << " wrist frames for "
                                               << c.steps() << " steps");
            VLAT_CHECK(c.latents.size() == c.steps() * Q, "univla_samples: clip " << e << " has " << c.latents.size()
                                                                                 << " codes for " << c.steps() << " steps x " << Q);
            VLAT_CHECK(!need_actions || (c.actions && c.actions->size() == c.steps()),
                       "univla_samples: clip " << e << " needs " << c.steps() << " actions, has "
                                               << (c.actions ? c.actions->size() : 0));
            std::vector<std::int32_t> ids(L);
            std::vector<std::uint8_t> valid(L);
            encode_text_slot(m.tokenizer, c.language, ids, valid);
            text_.insert(text_.end(), ids.begin(), ids.end());
            valid_.insert(valid_.end(), valid.begin(), valid.end());
            for (std::size_t t = 0; t < c.steps(); ++t) samples_.push_back({std::uint32_t(e), std::uint32_t(t)});
        }
        VLAT_CHECK(!samples_.empty(), "univla_samples: no steps");
    }
    std::size_t size() const noexcept { return samples_.size(); }

    template <class Batch>
    void fill(Batch& bt, std::size_t b, std::size_t i) const {
        const auto [e, t] = samples_[i];
        const univla_clip& c = clips_[e];
        Model::put_image((*c.agentview)[t], bt.image.data() + b * Model::image_dim, "agentview");
        if constexpr (Model::backbone_t::has_wrist) Model::put_image((*c.wrist)[t], bt.wrist.data() + b * Model::image_dim, "wrist");
        std::memcpy(bt.text.data() + b * L, text_.data() + std::size_t(e) * L, L * sizeof(std::int32_t));
        std::memcpy(bt.text_valid.data() + b * L, valid_.data() + std::size_t(e) * L, L);
        for (std::size_t q = 0; q < Q; ++q) {
            bt.latents[b * Q + q] = c.latents[std::size_t(t) * Q + q];
            bt.history[b * Q + q] = t >= gap_ ? c.latents[(std::size_t(t) - gap_) * Q + q] : -1;
        }
        if (!c.actions) return;
        const auto& acts = *c.actions;
        const std::size_t n = acts.size();
        for (std::size_t k = 0; k < C; ++k) {
            float* dst = bt.actions.data() + (b * C + k) * A;
            for (std::size_t j = 0; j < A; ++j)
                dst[j] = t + k < n ? anorm_.normalize(acts[t + k][j], j) : anorm_.normalize(j + 1 == A ? acts[n - 1][j] : 0.f, j);
        }
    }
    template <class Batch>
    void sample(Batch& bt, std::size_t B, rng& r) const {
        if (bt.size != B) bt.resize(B);
        for (std::size_t b = 0; b < B; ++b) fill(bt, b, std::size_t(r.below(samples_.size())));
    }

private:
    struct ref {
        std::uint32_t clip, step;
    };
    std::vector<univla_clip> clips_;
    std::vector<ref> samples_;
    std::vector<std::int32_t> text_;
    std::vector<std::uint8_t> valid_;
    std::size_t gap_ = 1;
    normalizer anorm_;
};

}  // namespace vlat::recipes
