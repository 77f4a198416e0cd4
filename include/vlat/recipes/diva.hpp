// vlat/recipes/diva.hpp -- DIVA: a discrete diffusion VLA over learned action tokens that live in
// the backbone's vocabulary, with a continuous policy head on the action hidden states.
//
// Vocabulary (V_w words of the word tokenizer, K action codes of the tokenizer, one MASK):
//   ids 0 .. V_w - 1 words, V_w + k action code k (k < K), V_w + K the MASK token; the backbone's
//   text embedding and LM head have V_w + K + 1 rows (set_vocab), so the codes are K new rows of
//   both tables and the MASK one more. With diva_config::code_words the codes are K existing
//   words instead (code k = word code_words[k], MASK = V_w, V_w + 1 rows), and
//   tie_codebook_to_embeddings() makes the tokenizer quantize against their frozen embedding rows
//   (the paper's tokenizer shares the VLM's codebook); least_used_words picks such words.
// Sequence (the backbone's text slot holds L_w + L_act positions, Cfg::text_tokens):
//   [ image | wrist | proprio | w_1 .. w_Lw (instruction, padded) | a_1 .. a_Lact | (no CLS) ]
//   The instruction's padding is masked as a key (text_valid); the action positions are always
//   valid. The backbone has no CLS query (n_cls = 0) and no prefix-LM flags, so attention is
//   bidirectional over the whole sequence (the all-zero ar_flags of the prefix-LM convention).
//   H'_A = final-normed backbone output at the L_act action positions, (B*L_act, D).
//   The code logits are H'_A W_codes^T with W_codes = rows V_w .. V_w + K - 1 of the LM head: the
//   cross-entropy runs over the K codes only.
// Stage 1 (train_action_tokenizer): heads::action_tokenizer (VQ-VAE, DIVA Eq. 3) on normalized
//   demonstration chunks: an autoencoder warm-up with the quantizer bypassed, k-means init of the
//   codebook from the encoder's latents, then VQ training with dead-code restart until the
//   reconstruction MSE on a fixed subset improves by less than `tol` (relative) between checks.
// Stage 2 (diva::loss_and_backward), per sample, x_0 = tokenizer codes of the target chunk S_A:
//   p = diva_config::mask_probability: t ~ U(0, 1), p = (1 - eps) t + eps (eps = 1e-3; the default
//   schedule) or p = alpha (the paper's appendix, alpha = 0.5); each action token masked with
//   probability p.
//   L_ce    = sum over masked tokens of CE(code logits, x_0) / p, divided by B * L_act   (Eq. 4)
//   L_recon = MSE(D_lat(H_A), S_A) + MSE(sg[H_A], H'_A) + MSE(H_A, sg[H'_A])               (Eq. 5)
//             H_A = text-embedding rows of the ground-truth codes (the action token embeddings),
//             D_lat = the tokenizer's decoder after latent_proj (linear D -> Dz): the decoder and
//             the code rows are trained by it; the tokenizer's encoder and codebook are frozen.
//             Term 2 pulls the hidden states toward the embeddings, term 3 the embeddings toward
//             the hidden states (stop-gradient on the other side in each).
//   L_reg   = the policy head's loss on H'_A against S_A                                    (Eq. 6)
//             conv head: MSE(O_A, S_A); flow (diffusion-policy) head: its flow-matching MSE.
//   L_total = L_ce + L_recon + L_reg                                                        (Eq. 7)
//   Modes: plain (the action positions always hold MASK: learned queries without action tokens;
//   L_reg only), tokens (L_ce only; the chunk is the tokenizer's decoding), latent (all three),
//   and the two ablations between them: tokens_reg (L_ce + L_reg: tokens and the policy head
//   without L_recon) and tokens_recon (L_ce + L_recon: no head loss; the chunk is D_lat(H'_A)).
// Decoding: all L_act positions MASK, then heads::masked_decode (PD, STU, SGU; cfg.decoding,
//   default SGU with G = 4) with one backbone forward per step over the code logits; then in
//   every mode but tokens one more forward of the fully unmasked sequence gives H'_A, and the
//   policy head (flow head: Euler from noise_scale * N(0, I)), or D_lat in tokens_recon, turns
//   it into the chunk.
// Closed loop: diva has the members policy_runner needs (C, session, act), so
//   policy_runner<diva<...>> and recipes::evaluate work unchanged, temporal ensembling included.
// Names: "backbone.*", "action_tokenizer.*", "latent_proj.*", "head.*" ("head.conv.*",
//   "head.out.*" or "head.flow.*").
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/action_tokenizer.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/heads/diva_heads.hpp"
#include "vlat/heads/masked_decoding.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/control.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/tokenizer_training.hpp"

namespace vlat::recipes {

using policies::backbone;
using policies::fill_language_slot;
using policies::libero_action_dim;
using policies::libero_proprio_dim;
using policies::normalizer;
using policies::policy;
using policies::word_tokenizer;


// ---------------------------------------------------------------------------------------------
// Stage 1: the tokenizer's cold start (train::fit_action_tokenizer), reported beside 256 bins.

using train::tokenizer_training;
struct tokenizer_report : train::tokenizer_report {
    double bins_mse = 0, bins_mean_abs = 0;  // 256-bin round trip of the same values
};

// Trains tok on chunks (N*C, A) (normalized), reports its reconstruction beside 256 bins.
template <class Tok>
tokenizer_report train_action_tokenizer(Tok& tok, matrix_view<const float, Tok::action_dim> chunks, const tokenizer_training& o,
                                        rng& r) {
    tokenizer_report rep{train::fit_action_tokenizer(tok, chunks, o, r)};
    double se = 0, ae = 0;
    const std::size_t n = chunks.rows() * Tok::action_dim;
    for (std::size_t i = 0; i < n; ++i) {
        const float v = chunks.data()[i];
        const double d = double(v) - double(heads::uniform_bins::decode(heads::uniform_bins::encode(v)));
        se += d * d;
        ae += std::fabs(d);
    }
    rep.bins_mse = se / double(n);
    rep.bins_mean_abs = ae / double(n);
    return rep;
}

// ---------------------------------------------------------------------------------------------
// The model

enum class diva_mode : std::uint8_t {
    plain,         // the policy head on MASK-only action positions (L_reg)
    tokens,        // discrete tokens, L_ce only, decoded by the tokenizer
    latent,        // latent-driven policy learning: L_ce + L_recon + L_reg, decoded by the policy head
    tokens_reg,    // discrete tokens and the policy head without L_recon: L_ce + L_reg, decoded by the head
    tokens_recon,  // L_ce + L_recon without a head loss: the chunk is D_lat(H'_A) after decoding
};
inline const char* diva_mode_name(diva_mode m) {
    switch (m) {
        case diva_mode::plain: return "plain";
        case diva_mode::tokens: return "tokens";
        case diva_mode::latent: return "latent";
        case diva_mode::tokens_reg: return "tokens_reg";
        case diva_mode::tokens_recon: return "tokens_recon";
    }
    return "?";
}
// Which terms of L_total a mode trains.
constexpr bool diva_uses_tokens(diva_mode m) { return m != diva_mode::plain; }
constexpr bool diva_uses_reg(diva_mode m) { return m == diva_mode::plain || m == diva_mode::latent || m == diva_mode::tokens_reg; }
constexpr bool diva_uses_recon(diva_mode m) { return m == diva_mode::latent || m == diva_mode::tokens_recon; }

// The masking ratio of a training sample's action slot (mask_probability):
//   uniform  p = (1 - eps) t + eps, t ~ U(0, 1): LLaDA's forward process, and the DIVA paper's
//            Sec. 3.1 ("masked ... in probability t, t in [0, 1]")
//   fixed    p = alpha: the DIVA paper's appendix A ("the masking ratio alpha [is] set as ... 0.5")
enum class mask_schedule : std::uint8_t { uniform, fixed };

struct diva_config {
    diva_mode mode = diva_mode::latent;
    float mask_eps = 1e-3f;  // LLaDA's eps (uniform schedule)
    heads::decode_options decoding{heads::unmask_strategy::group, 0, 4};
    mask_schedule schedule = mask_schedule::uniform;
    float mask_ratio = 0.5f;  // alpha of the fixed schedule, in (0, 1]
    // Codes in the word vocabulary (the paper's tokenizer "shares the codebook" with the VLM):
    // code k is word id code_words[k], so the codes add no rows to the embedding and the LM head
    // (the vocabulary is V_w + 1: the words and MASK). Empty (the default): K new rows V_w + k.
    std::vector<std::int32_t> code_words;

    // The probability with which each action token of one sample is masked; draws one uniform
    // from r under the uniform schedule and none under the fixed one.
    double mask_probability(rng& r) const {
        if (schedule == mask_schedule::fixed) {
            VLAT_CHECK(mask_ratio > 0.f && mask_ratio <= 1.f, "diva_config: mask_ratio " << mask_ratio << " is outside (0, 1]");
            return double(mask_ratio);
        }
        VLAT_CHECK(mask_eps > 0.f && mask_eps < 1.f, "diva_config: mask_eps " << mask_eps << " is outside (0, 1)");
        return (1.0 - double(mask_eps)) * r.uniform_d() + double(mask_eps);
    }
};

inline std::string_view mask_schedule_name(mask_schedule s) { return s == mask_schedule::fixed ? "fixed" : "uniform"; }

// The k word ids of tok used least often in texts (occurrences of the split words), <pad> and
// <unk> excluded; ties go to the higher id, as OpenVLA's action tokens overwrite the vocabulary's
// last (least used) tokens. The ids come back sorted.
inline std::vector<std::int32_t> least_used_words(const word_tokenizer& tok, const std::vector<std::string>& texts, std::size_t k) {
    VLAT_CHECK(k + 2 <= tok.size(), "least_used_words: " << k << " words asked of a vocabulary of " << tok.size()
                                                         << " (<pad> and <unk> excluded)");
    std::vector<std::size_t> count(tok.size(), 0);
    for (const auto& t : texts)
        for (const auto& w : word_tokenizer::split(t)) ++count[std::size_t(tok.id(w))];
    std::vector<std::int32_t> ids;
    for (std::size_t i = 2; i < tok.size(); ++i) ids.push_back(std::int32_t(i));
    std::stable_sort(ids.begin(), ids.end(), [&](std::int32_t a, std::int32_t b) {
        return count[std::size_t(a)] != count[std::size_t(b)] ? count[std::size_t(a)] < count[std::size_t(b)] : a > b;
    });
    ids.resize(k);
    std::sort(ids.begin(), ids.end());
    return ids;
}

template <class Backbone, class Tokenizer, class Head, std::size_t Words>
struct diva {
    using backbone_t = Backbone;
    using tokenizer_t = Tokenizer;
    using head_t = Head;
    static constexpr std::size_t D = Backbone::D, T = Backbone::T;
    static constexpr std::size_t L = Words;                       // instruction words (the word slot)
    static constexpr std::size_t L_act = Tokenizer::num_tokens;   // action positions
    static constexpr std::size_t K = Tokenizer::vocab_size;       // action codes
    static constexpr std::size_t C = Tokenizer::chunk_len, A = Tokenizer::action_dim;
    static constexpr std::size_t Dz = Tokenizer::latent_dim;
    static constexpr std::size_t image_dim = Backbone::image_dim;
    static constexpr std::size_t P = Backbone::proprio_cols;
    static constexpr std::size_t text_len = Backbone::text_tokens;
    static_assert(Backbone::text_tokens == Words + Tokenizer::num_tokens,
                  "diva: the backbone's text slot must hold the instruction words plus the action positions");
    static_assert(Backbone::n_cls_tokens == 0, "diva: the backbone must have no CLS tokens (n_cls = 0)");
    static_assert(Head::cond_dim == Backbone::D, "diva: the policy head's cond_dim must equal the backbone width D");
    static_assert(Head::chunk_len == C && Head::action_dim == A, "diva: the policy head and the tokenizer disagree on (C, A)");
    static constexpr std::size_t action_begin = Backbone::layout().text.begin + Words;  // first action position

    Backbone backbone;
    Tokenizer action_tokenizer;
    linear<D, Dz> latent_proj;  // D_lat's input map H_A -> tokenizer latent
    Head head;
    normalizer action_norm = normalizer::identity(A);
    normalizer proprio_norm = normalizer::identity(libero_proprio_dim);
    word_tokenizer tokenizer;
    diva_config cfg;

    diva() = default;
    explicit diva(word_tokenizer tok, diva_config c = {}) : tokenizer(std::move(tok)), cfg(std::move(c)) {
        if (shared_codes()) {
            VLAT_CHECK(cfg.code_words.size() == K, "diva: code_words holds " << cfg.code_words.size() << " word ids, the tokenizer has "
                                                                             << K << " codes");
            std::vector<char> seen(words(), 0);
            for (std::size_t k = 0; k < K; ++k) {
                const auto w = cfg.code_words[k];
                VLAT_CHECK(w >= 2 && std::size_t(w) < words() && !seen[std::size_t(w)],
                           "diva: code_words[" << k << "] = " << w << " is not a distinct word id in 2 .. " << words() - 1
                                               << " (<pad> and <unk> excluded)");
                seen[std::size_t(w)] = 1;
            }
        }
        backbone.set_vocab(vocab_size());
    }

    std::size_t words() const noexcept { return tokenizer.size(); }  // V_w
    bool shared_codes() const noexcept { return !cfg.code_words.empty(); }
    // V_w + K + 1, or V_w + 1 with the codes in the word vocabulary.
    std::size_t vocab_size() const noexcept { return tokenizer.size() + (shared_codes() ? 0 : K) + 1; }
    std::int32_t code_id(std::int32_t k) const noexcept {
        return shared_codes() ? cfg.code_words[std::size_t(k)] : std::int32_t(words()) + k;
    }
    std::int32_t mask_token() const noexcept { return std::int32_t(vocab_size() - 1); }

    void init(rng& r) {
        if (backbone.vocab_size() != vocab_size()) backbone.set_vocab(vocab_size());
        backbone.init(r);
        action_tokenizer.init(r);
        latent_proj.init(r);
        head.init(r);
    }
    // Codes in the word vocabulary (cfg.code_words): the tokenizer's codebook becomes the text
    // embedding rows of the code words, frozen (call after the backbone's weights are final,
    // e.g. copied from a pretrained VLM, and before stage 1). Needs latent width Dz = D.
    void tie_codebook_to_embeddings()
        requires(Dz == D)
    {
        VLAT_CHECK(shared_codes(), "diva::tie_codebook_to_embeddings: the codes are not words (cfg.code_words is empty)");
        auto& e = action_tokenizer.vq.embed;
        for (std::size_t k = 0; k < K; ++k)
            std::memcpy(e.value.data() + k * D, backbone.text_embed.weight.value.data() + std::size_t(code_id(std::int32_t(k))) * D,
                        D * sizeof(float));
        e.frozen = true;
    }

    // Stage 2 keeps the codes fixed: the tokenizer's encoder and codebook are frozen.
    void freeze_tokenizer_encoder() {
        action_tokenizer.visit_params([](std::string_view n, auto& p) {
            if (n.rfind("decoder.", 0) != 0) p.frozen = true;
        });
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("backbone", backbone, f);
        visit_prefixed("action_tokenizer", action_tokenizer, f);
        visit_prefixed("latent_proj", latent_proj, f);
        visit_prefixed("head", head, f);
    }

    // Same fields as policy<...>::batch (text is the L-word instruction slot).
    struct batch {
        std::size_t size = 0;
        std::vector<float> image;              // (B, H*W*3)
        std::vector<float> wrist;              // (B, H*W*3), Backbone::has_wrist only
        std::vector<float> proprio;            // (B, P)
        std::vector<std::int32_t> text;        // (B*L) word ids
        std::vector<std::uint8_t> text_valid;  // (B*L)
        std::vector<float> actions;            // (B*C, A) normalized target chunks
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

    struct losses {
        float ce = 0, recon = 0, reg = 0;  // terms that are off in a mode stay 0
        float recon_chunk = 0, recon_to_embed = 0, recon_to_hidden = 0;  // the three terms of L_recon
        float total = 0;
        std::size_t masked = 0, positions = 0;  // masked action tokens / action tokens of the batch (0 / 0 in plain mode)
    };

    // The stop-gradient sides of L_recon's last two terms held fixed: the first eval_losses call
    // with hold = false records sg[H_A] (embed) and sg[H'_A] (hidden) and sets hold; later calls
    // use the recorded values there. Their total is then a surrogate whose gradient (at the
    // recorded point) is exactly what loss_and_backward accumulates, which finite differences
    // can check (the plain total counts both terms' dependence on every parameter).
    struct stop_gradient_sides {
        std::vector<float> embed, hidden;  // (B*L_act, D) each
        bool hold = false;
    };

    // Forward, the mode's losses, backward; parameter gradients ACCUMULATE (zero_grad first).
    losses loss_and_backward(const batch& b, workspace& ws, rng& r) { return run(b, ws, r, true, nullptr); }
    losses eval_losses(const batch& b, workspace& ws, rng& r) { return run(b, ws, r, false, nullptr); }
    losses eval_losses(const batch& b, workspace& ws, rng& r, stop_gradient_sides& sg) { return run(b, ws, r, false, &sg); }

    // Backbone input for samples [first, first + n) of b with action-slot ids act (n*L_act, vocabulary
    // ids); text and validity are written to ws.
    typename Backbone::input backbone_input(const batch& b, std::size_t first, std::size_t n, std::span<const std::int32_t> act,
                                            workspace& ws) const {
        check_batch(b);
        VLAT_CHECK(first + n <= b.size && act.size() == n * L_act,
                   "diva::backbone_input: samples [" << first << ", " << first + n << ") of " << b.size << ", " << act.size()
                                                      << " action ids (need " << n * L_act << ")");
        auto text = ws.alloc_span<std::int32_t>(n * text_len);
        auto* valid = ws.alloc<std::uint8_t>(n * text_len);
        for (std::size_t i = 0; i < n; ++i) {
            for (std::size_t t = 0; t < L; ++t) {
                text[i * text_len + t] = b.text[(first + i) * L + t];
                valid[i * text_len + t] = b.text_valid[(first + i) * L + t];
            }
            for (std::size_t t = 0; t < L_act; ++t) {
                text[i * text_len + L + t] = act[i * L_act + t];
                valid[i * text_len + L + t] = 1;
            }
        }
        typename Backbone::input in;
        in.batch = n;
        in.image = {b.image.data() + first * image_dim, n};
        if constexpr (Backbone::has_wrist) in.wrist = {b.wrist.data() + first * image_dim, n};
        if constexpr (Backbone::has_proprio) in.proprio = {b.proprio.data() + first * P, n};
        in.text = text;
        in.text_valid = valid;
        return in;
    }

    // H'_A: rows of out (B*T, D) at the action positions -> h (B*L_act, D).
    static void gather_actions(matrix_view<const float, D> out, std::size_t B, matrix_view<float, D> h) {
        VLAT_CHECK(out.rows() == B * T && h.rows() == B * L_act, "diva::gather_actions: out has " << out.rows() << " rows (need "
                                                                 << B * T << "), h " << h.rows() << " (need " << B * L_act << ")");
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t i = 0; i < L_act; ++i)
                std::memcpy(h.row(b * L_act + i), out.row(Backbone::row(b, action_begin + i)), D * sizeof(float));
    }

    // Code logits z (N, K) = h W_codes^T, h: (N, D); W_codes (K, D) = the LM head's code rows
    // (gathered into ws when the codes are words).
    void code_logits(matrix_view<const float, D> h, dmatrix_view<float> z, workspace& ws) const {
        VLAT_CHECK(z.rows() == h.rows() && z.cols() == K, "diva::code_logits: z (" << z.rows() << ", " << z.cols() << ") for "
                                                                                   << h.rows() << " rows and " << K << " codes");
        kernels::gemm_nt(h, codes_weight(ws), z);
    }

    // ---- decoding -------------------------------------------------------------------------------
    // Decodes the codes of sample i of b (codes: L_act, code space, K = MASK). observe(codes, logits)
    // is called after every model call with the sequence it saw and its (L_act, K) logits. step_of
    // (L_act, optional) as masked_decode. Returns the number of model calls.
    template <class Observer>
    std::size_t decode_codes(const batch& b, std::size_t i, std::span<std::int32_t> codes, const heads::decode_options& opt,
                             workspace& ws, Observer&& observe, std::span<std::int32_t> step_of = {}) const {
        VLAT_CHECK(codes.size() == L_act, "diva::decode_codes: codes has " << codes.size() << " entries, need " << L_act);
        for (auto& c : codes) c = std::int32_t(K);
        auto fn = [&](std::span<const std::int32_t> cur, dmatrix_view<float> out) {
            workspace_scope s(ws);
            auto ids = ws.alloc_span<std::int32_t>(L_act);
            for (std::size_t t = 0; t < L_act; ++t) ids[t] = cur[t] == std::int32_t(K) ? mask_token() : code_id(cur[t]);
            typename Backbone::cache c;
            backbone.forward(backbone_input(b, i, 1, ids, ws), c, ws);
            auto h = ws.alloc_matrix<float, D>(L_act);
            gather_actions(c.out, 1, h);
            code_logits(h, out, ws);
            observe(cur, dmatrix_view<const float>(out));
        };
        return heads::masked_decode(codes, K, std::int32_t(K), fn, opt, ws, step_of);
    }
    std::size_t decode_codes(const batch& b, std::size_t i, std::span<std::int32_t> codes, const heads::decode_options& opt,
                             workspace& ws) const {
        return decode_codes(b, i, codes, opt, ws, [](std::span<const std::int32_t>, dmatrix_view<const float>) {});
    }

    // Normalized chunks (B*C, A) for a batch (actions ignored) with cfg.decoding (or opt).
    // Returns the model calls of the last sample (decoding steps + the final forward).
    std::size_t predict(const batch& b, matrix_view<float, A> chunk, workspace& ws, rng& r, float noise_scale = 0.f,
                        const heads::decode_options* opt = nullptr) const {
        VLAT_CHECK(chunk.rows() == b.size * C, "diva::predict: chunk has " << chunk.rows() << " rows, expected " << b.size * C);
        heads::decode_options o = opt ? *opt : cfg.decoding;
        std::size_t calls = 0;
        for (std::size_t i = 0; i < b.size; ++i) {
            workspace_scope scope(ws);
            auto out = chunk.middle_rows(i * C, C);
            auto codes = ws.alloc_span<std::int32_t>(L_act);
            auto ids = ws.alloc_span<std::int32_t>(L_act);
            calls = 0;
            if (cfg.mode == diva_mode::plain) {
                for (auto& t : ids) t = mask_token();
            } else {
                if (o.temperature > 0.f || o.random_order) o.seed = r.next();
                calls = decode_codes(b, i, codes, o, ws);
                if (cfg.mode == diva_mode::tokens) {
                    action_tokenizer.decode(codes, out, ws);
                    continue;
                }
                for (std::size_t t = 0; t < L_act; ++t) ids[t] = code_id(codes[t]);
            }
            typename Backbone::cache c;
            backbone.forward(backbone_input(b, i, 1, ids, ws), c, ws);
            ++calls;
            auto h = ws.alloc_matrix<float, D>(L_act);
            gather_actions(c.out, 1, h);
            if (cfg.mode == diva_mode::tokens_recon) {
                // D_lat(H'_A): the map L_recon trains (on H_A, which H'_A is pulled toward).
                auto zl = ws.alloc_matrix<float, Dz>(L_act);
                typename linear<D, Dz>::cache pc;
                latent_proj.forward(h, zl, pc, ws);
                typename Tokenizer::cache tc;
                action_tokenizer.decode_latents(zl, out, tc, ws);
                continue;
            }
            head.predict(h, out, ws, r, noise_scale);
        }
        return calls;
    }

    // ---- closed loop (the members policy_runner uses) ----------------------------------------------
    struct session {
        workspace ws;
        batch in;
        std::string language;
        bool has_language = false;
        std::vector<float> chunk;  // (C, A)
        float noise_scale = 0.f;   // flow head: initial noise scale
        session() {
            in.resize(1);
            chunk.resize(C * A);
        }
    };

    void act(const sim::observation& obs, session& s, std::span<sim::action> out, rng& r) const
        requires(A == libero_action_dim)
    {
        VLAT_CHECK(out.size() == C, "diva::act: out holds " << out.size() << " actions, the chunk has " << C);
        fill_observation(obs, s.in, 0, s);
        s.ws.reset();
        predict(s.in, {s.chunk.data(), C}, s.ws, r, s.noise_scale);
        for (std::size_t i = 0; i < C; ++i)
            for (std::size_t k = 0; k < A; ++k) out[i][k] = action_norm.unnormalize(s.chunk[i * A + k], k);
    }

    void fill_observation(const sim::observation& obs, batch& bt, std::size_t b, session& s) const {
        put_image(obs.agentview, bt.image.data() + b * image_dim, "agentview");
        if constexpr (Backbone::has_wrist) put_image(obs.wrist, bt.wrist.data() + b * image_dim, "wrist");
        if constexpr (Backbone::has_proprio)
            for (std::size_t k = 0; k < P; ++k) bt.proprio[b * P + k] = proprio_norm.normalize(obs.proprio[k], k);
        fill_language_slot<L>(tokenizer, obs.language, bt, b, s);
    }

private:
    static void put_image(const sim::rgb_image& img, float* dst, const char* which) {
        VLAT_CHECK(std::size_t(img.width) == Backbone::image_size && std::size_t(img.height) == Backbone::image_size &&
                       img.pixels.size() == image_dim,
                   "diva: " << which << " image is " << img.width << "x" << img.height << ", the backbone takes "
                            << Backbone::image_size << "x" << Backbone::image_size << " RGB");
        for (std::size_t i = 0; i < image_dim; ++i) dst[i] = float(img.pixels[i]) * (1.f / 255.f);
    }
    static void check_batch(const batch& b) {
        const std::size_t B = b.size;
        VLAT_CHECK(B > 0, "diva: empty batch");
        VLAT_CHECK(b.image.size() == B * image_dim && (!Backbone::has_wrist || b.wrist.size() == B * image_dim) &&
                       b.proprio.size() == B * P,
                   "diva: batch image/wrist/proprio hold " << b.image.size() << "/" << b.wrist.size() << "/" << b.proprio.size()
                                                           << " floats for " << B << " samples");
        VLAT_CHECK(b.text.size() == B * L && b.text_valid.size() == B * L,
                   "diva: batch text holds " << b.text.size() << " ids / " << b.text_valid.size() << " flags, expected " << B
                                             << " x " << L);
        VLAT_CHECK(b.actions.size() == B * C * A, "diva: batch actions hold " << b.actions.size() << " floats, expected " << B
                                                                             << " x " << C << " x " << A);
    }

    // The code rows of the LM head (K, D): rows V_w .. V_w + K - 1 in place, or the rows
    // code_words gathered into ws.
    dmatrix_view<const float> codes_weight(workspace& ws) const {
        if (!shared_codes()) return dmatrix_view<const float>(backbone.lm_weight().row(words()), K, D);
        auto w = ws.alloc_dmatrix<float>(K, D);
        for (std::size_t k = 0; k < K; ++k) std::memcpy(w.row(k), backbone.lm_weight().row(std::size_t(cfg.code_words[k])), D * sizeof(float));
        return dmatrix_view<const float>(w.data(), K, D);
    }
    dparam<float>& lm_param() {
        if constexpr (Backbone::tied_lm_head)
            return backbone.text_embed.weight;
        else
            return backbone.lm_head_weight;
    }

    losses run(const batch& b, workspace& ws, rng& r, bool back, stop_gradient_sides* sg) {
        check_batch(b);
        workspace_scope scope(ws);
        const std::size_t B = b.size, n = B * L_act;
        const matrix_view<const float, A> target{b.actions.data(), B * C};
        const bool tokens_on = diva_uses_tokens(cfg.mode);
        const bool reg_on = diva_uses_reg(cfg.mode);
        const bool recon_on = diva_uses_recon(cfg.mode);
        // Codes of the targets and the masked action slot.
        auto x0 = ws.alloc_span<std::int32_t>(n);
        auto ids = ws.alloc_span<std::int32_t>(n);
        auto labels = ws.alloc_span<std::int32_t>(n);
        auto w = ws.alloc_span<float>(n);
        std::size_t n_masked = 0;
        for (std::size_t s = 0; s < B; ++s) {
            if (!tokens_on) {
                for (std::size_t i = 0; i < L_act; ++i) ids[s * L_act + i] = mask_token();
                continue;
            }
            action_tokenizer.encode(target.middle_rows(s * C, C), x0.subspan(s * L_act, L_act), ws);
            const double p = cfg.mask_probability(r);
            for (std::size_t i = 0; i < L_act; ++i) {
                const std::size_t k = s * L_act + i;
                const bool masked = r.uniform_d() < p;
                n_masked += masked;
                ids[k] = masked ? mask_token() : code_id(x0[k]);
                labels[k] = masked ? x0[k] : heads::ignore_index;
                w[k] = float(1.0 / p);
            }
        }
        typename Backbone::cache c;
        backbone.forward(backbone_input(b, 0, B, ids, ws), c, ws);
        auto h = ws.alloc_matrix<float, D>(n);  // H'_A
        gather_actions(c.out, B, h);
        auto dh = ws.alloc_matrix<float, D>(n);
        std::memset(dh.data(), 0, dh.size() * sizeof(float));
        losses Ls;
        if (tokens_on) {
            Ls.masked = n_masked;
            Ls.positions = n;
        }
        auto& emb = backbone.text_embed.weight;
        if (tokens_on) {
            const auto wc = codes_weight(ws);
            auto z = ws.alloc_dmatrix<float>(n, K);
            kernels::gemm_nt(h, wc, z);
            auto dz = ws.alloc_dmatrix<float>(n, K);
            Ls.ce = heads::cross_entropy_rows(z, labels, w, dz, double(n));
            if (back) {
                auto& lw = lm_param();
                if (!lw.frozen) {
                    if (!shared_codes()) {
                        kernels::gemm_tn(dz, h, dmatrix_view<float>(lw.grad.data() + words() * D, K, D), 1.f);
                    } else {
                        auto dw = ws.alloc_dmatrix<float>(K, D);
                        kernels::gemm_tn(dz, h, dw);
                        for (std::size_t k = 0; k < K; ++k) {
                            float* g = lw.grad.data() + std::size_t(cfg.code_words[k]) * D;
                            for (std::size_t j = 0; j < D; ++j) g[j] += dw(k, j);
                        }
                    }
                }
                kernels::gemm_nn(dz, wc, dh, 1.f);  // dh += dz W_codes
            }
        }
        if (recon_on) {
            // H_A = embedding rows of the ground-truth codes.
            auto ha = ws.alloc_matrix<float, D>(n);
            for (std::size_t k = 0; k < n; ++k) std::memcpy(ha.row(k), emb.value.data() + std::size_t(code_id(x0[k])) * D, D * sizeof(float));
            auto zl = ws.alloc_matrix<float, Dz>(n);
            typename linear<D, Dz>::cache pc;
            latent_proj.forward(ha, zl, pc, ws);
            auto xhat = ws.alloc_matrix<float, A>(B * C);
            typename Tokenizer::cache tc;
            action_tokenizer.decode_latents(zl, xhat, tc, ws);
            auto dxhat = ws.alloc_matrix<float, A>(B * C);
            Ls.recon_chunk = heads::regression_loss(heads::regression_loss_kind::mse, {xhat.data(), xhat.size()},
                                                    {target.data(), B * C * A}, {dxhat.data(), dxhat.size()});
            const float* sg_embed = ha.data();  // sg[H_A]
            const float* sg_hidden = h.data();  // sg[H'_A]
            if (sg) {
                if (!sg->hold) {
                    sg->embed.assign(ha.data(), ha.data() + n * D);
                    sg->hidden.assign(h.data(), h.data() + n * D);
                    sg->hold = true;
                }
                VLAT_CHECK(sg->embed.size() == n * D && sg->hidden.size() == n * D,
                           "diva::eval_losses: stop-gradient sides hold " << sg->embed.size() << " values, need " << n * D);
                sg_embed = sg->embed.data();
                sg_hidden = sg->hidden.data();
            }
            double se_h = 0, se_e = 0;
            for (std::size_t i = 0; i < n * D; ++i) {
                const double dh_ = double(h.data()[i]) - double(sg_embed[i]);
                const double de_ = double(ha.data()[i]) - double(sg_hidden[i]);
                se_h += dh_ * dh_;
                se_e += de_ * de_;
            }
            Ls.recon_to_embed = float(se_h / double(n * D));   // MSE(sg[H_A], H'_A): moves H'_A
            Ls.recon_to_hidden = float(se_e / double(n * D));  // MSE(H_A, sg[H'_A]): moves H_A
            Ls.recon = Ls.recon_chunk + Ls.recon_to_embed + Ls.recon_to_hidden;
            if (back) {
                const float g = 2.f / float(n * D);
                for (std::size_t i = 0; i < n * D; ++i) dh.data()[i] += g * (h.data()[i] - ha.data()[i]);
                auto dzl = ws.alloc_matrix<float, Dz>(n);
                action_tokenizer.decode_latents_backward(tc, dxhat, dzl, ws);
                auto dha = ws.alloc_matrix<float, D>(n);
                latent_proj.backward(pc, dzl, dha, ws);
                if (!emb.frozen)
                    for (std::size_t k = 0; k < n; ++k) {
                        float* ge = emb.grad.data() + std::size_t(code_id(x0[k])) * D;
                        for (std::size_t j = 0; j < D; ++j) ge[j] += dha(k, j) + g * (ha(k, j) - h(k, j));
                    }
            }
        }
        if (reg_on) {
            typename Head::cache hc;
            Ls.reg = head.loss(h, target, hc, ws, r);
            if (back) {
                auto dr = ws.alloc_matrix<float, D>(n);
                head.backward(hc, dr, ws);
                for (std::size_t i = 0; i < n * D; ++i) dh.data()[i] += dr.data()[i];
            }
        }
        Ls.total = Ls.ce + Ls.recon + Ls.reg;
        if (back) {
            auto dout = ws.alloc_matrix<float, D>(B * T);
            std::memset(dout.data(), 0, dout.size() * sizeof(float));
            for (std::size_t s = 0; s < B; ++s)
                for (std::size_t i = 0; i < L_act; ++i)
                    std::memcpy(dout.row(Backbone::row(s, action_begin + i)), dh.row(s * L_act + i), D * sizeof(float));
            backbone.backward(c, dout, ws);
        }
        return Ls;
    }
};

}  // namespace vlat::recipes
