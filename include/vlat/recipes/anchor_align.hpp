// vlat/recipes/anchor_align.hpp -- Anchor-and-Align: LoRA finetuning of a VQA-pretrained backbone
// into an L1-regression chunk policy, with layer-wise anchoring to the pretrained backbone and
// language-action alignment through the frozen LM head.
//
// Model (B samples, T tokens, D width, N blocks, C chunk steps, A = 7 actions, V vocabulary):
//   policy: policy<backbone<Cfg>, regression_head<D, C, A>> with Cfg::lora.rank > 0: LoRA on every
//   linear of every block (q/k/v/out projections, fc1, fc2; peft names); the head reads all tokens.
//   L = L_action + lambda_anchor L_anchor + lambda_align L_align
//   L_action  = mean |pred - a| over (B, C, A), a the normalized chunk (the head's L1 loss)
//   L_anchor  = (1 / N) sum_{l=1..N} mean over m x D of (h_l - h~_l)^2
//               h_l = backbone::hidden(c, l) of the policy, h~_l the anchor's; m = the non-action
//               positions: image and wrist patches and the valid text tokens (proprio, padding
//               and CLS rows are masked out). The gradient enters backbone::backward's dhidden.
//   L_align   = mean over labelled samples of CE(W_lm W_proj h_pre, y)
//               h_pre = the final-normed last-layer state of the last valid text token (the token
//               before the CLS/action slot; the row the LM head reads in VQA), W_proj (D, D)
//               learned ("w_proj.weight", initialised to the identity so the pretrained LM head
//               starts from its own reading), W_lm the frozen LM head (lm_forward/lm_backward),
//               y the ACL direction word of the de-normalized target chunk (analysis/acl.hpp;
//               samples whose mean translation is below tau_dir carry no label).
// The anchor: the same backbone run on the same batch with every adapter disabled
// (set_adapters_enabled(false), peft's disable_adapter), which computes the pretrained backbone
// exactly because only the adapters train. No second copy of the weights; the cost is one extra
// backbone forward per step without a backward (its activations live in the workspace until the
// step ends: one more set of N + 1 (B*T, D) hidden states and the block caches).
// Trainable: lora_A / lora_B of every block, the action head, W_proj (anchor_align and align
// modes). Everything else of the backbone (embeddings, norms, base weights, LM head) is frozen
// (param::frozen); freeze() applies this and must be called after loading weights.
// Baselines (anchor_align_mode):
//   action_only           LoRA + head, L_action only
//   anchor                L_action + lambda_anchor L_anchor
//   align                 L_action + lambda_align L_align (no anchoring)
//   anchor_align          the recipe
//   frozen                only the head trains (no backbone backward)
//   knowledge_insulation  stop-gradient: L_action trains the head only, the adapters train on a
//                         VQA co-training batch (vqa_loss, weight 1) passed to loss_and_backward
// Names: "policy.backbone.*", "policy.head.*", "w_proj.weight".
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/analysis/acl.hpp"
#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/language.hpp"
#include "vlat/recipes/vqa.hpp"
#include "vlat/train/losses.hpp"
#include "vlat/train/optim.hpp"

namespace vlat::recipes {

using policies::backbone;
using policies::backbone_config;
using policies::libero_action_dim;
using policies::policy;
using policies::token_layout;
using policies::word_tokenizer;


enum class anchor_align_mode : std::uint8_t { action_only, anchor, align, anchor_align, frozen, knowledge_insulation };

inline std::string_view anchor_align_mode_name(anchor_align_mode m) {
    switch (m) {
        case anchor_align_mode::action_only: return "action_only";
        case anchor_align_mode::anchor: return "anchor";
        case anchor_align_mode::align: return "align";
        case anchor_align_mode::anchor_align: return "anchor_align";
        case anchor_align_mode::frozen: return "frozen";
        case anchor_align_mode::knowledge_insulation: return "knowledge_insulation";
    }
    return "?";
}

struct anchor_align_config {
    anchor_align_mode mode = anchor_align_mode::anchor_align;
    float lambda_anchor = 1.f;
    float lambda_align = 0.1f;
    analysis::acl_options acl{};

    bool anchoring() const noexcept { return mode == anchor_align_mode::anchor || mode == anchor_align_mode::anchor_align; }
    bool aligning() const noexcept { return mode == anchor_align_mode::align || mode == anchor_align_mode::anchor_align; }
    bool adapters_train() const noexcept { return mode != anchor_align_mode::frozen; }
    // Whether L_action's gradient enters the backbone.
    bool action_into_backbone() const noexcept {
        return mode != anchor_align_mode::frozen && mode != anchor_align_mode::knowledge_insulation;
    }
};

template <class>
struct backbone_config_of;
template <class Cfg>
struct backbone_config_of<backbone<Cfg>> {
    using type = Cfg;
};

// Copies every weight of a plain backbone into a backbone of the same shape with LoRA (names
// "x.weight" -> "x.base_layer.weight"); the adapters are left alone. Sets dst's vocabulary.
// Returns the number of tensors copied; throws naming the first tensor that is missing or differs.
template <class SrcCfg, class DstCfg>
std::size_t copy_base_weights(const backbone<SrcCfg>& src, backbone<DstCfg>& dst) {
    std::map<std::string, std::span<const float>> from;
    src.visit_params([&](std::string_view n, const auto& p) { from.emplace(std::string(n), std::span<const float>(p.value.data(), p.value.size())); });
    dst.set_vocab(src.vocab_size());
    std::size_t copied = 0;
    dst.visit_params([&](std::string_view n, auto& p) {
        std::string name(n);
        if (name.find("lora_A") != std::string::npos || name.find("lora_B") != std::string::npos) return;
        constexpr std::string_view base = ".base_layer";
        if (const auto k = name.find(base); k != std::string::npos) name.erase(k, base.size());
        const auto it = from.find(name);
        VLAT_CHECK(it != from.end(), "copy_base_weights: the source backbone has no tensor '" << name << "' (for '" << n << "')");
        VLAT_CHECK(it->second.size() == p.value.size(), "copy_base_weights: '" << name << "' has " << it->second.size()
                                                            << " values in the source, " << p.value.size() << " in the target");
        std::copy(it->second.begin(), it->second.end(), p.value.data());
        ++copied;
    });
    VLAT_CHECK(copied == from.size(), "copy_base_weights: copied " << copied << " of the source's " << from.size() << " tensors");
    return copied;
}

struct anchor_align_losses {
    float action = 0, anchor = 0, align = 0, vqa = 0;  // anchor / align / vqa = 0 when off
    float total = 0;                                   // action + lambda_anchor anchor + lambda_align align (+ vqa)
    std::size_t labelled = 0, align_correct = 0;       // ACL-labelled samples; argmax over the 6 words = label
};

template <class Policy>
struct anchor_align {
    using policy_t = Policy;
    using backbone_t = typename Policy::backbone_t;
    using head_t = typename Policy::head_t;
    using backbone_cfg = typename backbone_config_of<backbone_t>::type;
    using batch = typename Policy::batch;
    static constexpr std::size_t D = Policy::D, T = Policy::T, C = Policy::C, A = Policy::A, L = Policy::L;
    static constexpr std::size_t N = backbone_t::n_blocks;
    static_assert(backbone_t::has_lora, "anchor_align: the backbone needs LoRA (backbone_config's trailing lora_config, rank > 0)");
    static_assert(A == libero_action_dim, "anchor_align: ACL labels read LIBERO's 7-D actions");
    static_assert(L > 0, "anchor_align: the backbone needs a text slot (the pre-action token is its last word)");

    Policy policy;
    linear<D, D, false> w_proj;  // W_proj, (D, D)
    anchor_align_config cfg;

    anchor_align() = default;
    explicit anchor_align(word_tokenizer tok, anchor_align_config c = {}) : policy(std::move(tok)), cfg(c) {}

    // Random init of everything, W_proj = I, then freeze().
    void init(rng& r) {
        policy.init(r);
        reset_w_proj();
        freeze();
    }
    // The pretrained backbone's weights into the policy's base layers, fresh adapters (B = 0, so
    // the model starts as the pretrained backbone), a fresh head, W_proj = I, then freeze().
    template <class SrcCfg>
    void from_pretrained(const backbone<SrcCfg>& pre, const word_tokenizer& tok, rng& r) {
        VLAT_CHECK(tok.size() == pre.vocab_size(), "anchor_align::from_pretrained: tokenizer has " << tok.size()
                                                       << " words, the backbone " << pre.vocab_size());
        policy.tokenizer = tok;
        copy_base_weights(pre, policy.backbone);
        policy.backbone.init_adapters(r);
        policy.head.init(r);
        reset_w_proj();
        freeze();
    }
    void reset_w_proj() {
        w_proj.weight.value.fill(0.f);
        for (std::size_t i = 0; i < D; ++i) w_proj.weight.value.data()[i * D + i] = 1.f;
    }
    // Frozen: the whole backbone except lora_A / lora_B (those too in frozen mode); W_proj unless
    // aligning. The head always trains.
    void freeze() {
        policy.backbone.visit_params([&](std::string_view n, auto& p) {
            const bool adapter = n.find("lora_A") != std::string_view::npos || n.find("lora_B") != std::string_view::npos;
            p.frozen = !(adapter && cfg.adapters_train());
        });
        train::set_frozen(policy.head, "", false);
        w_proj.weight.frozen = !cfg.aligning();
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("policy", policy, f);
        visit_prefixed("w_proj", w_proj, f);
    }

    // Vocabulary ids of vocab::direction_words (the tokenizer must contain them).
    std::array<int, 6> direction_ids() const {
        std::array<int, 6> ids{};
        for (std::size_t i = 0; i < 6; ++i) ids[i] = int(policy.tokenizer.id(sim::vocab::direction_words[i], true));
        return ids;
    }
    // Token index of sample i's last valid text token, or -1 when its text slot is empty.
    static int pre_action_token(const batch& b, std::size_t i) {
        std::size_t words = 0;
        while (words < L && b.text_valid[i * L + words]) ++words;
        return words ? int(backbone_t::layout().text.begin + words - 1) : -1;
    }
    // De-normalized target chunk of sample i, (C, A).
    std::array<float, C * A> raw_chunk(const batch& b, std::size_t i) const {
        std::array<float, C * A> a{};
        for (std::size_t c = 0; c < C; ++c)
            for (std::size_t k = 0; k < A; ++k) a[c * A + k] = policy.action_norm.unnormalize(b.actions[(i * C + c) * A + k], k);
        return a;
    }
    // ACL direction label of every sample (index into vocab::direction_words, -1 = stationary).
    std::vector<int> direction_labels(const batch& b) const {
        std::vector<int> y(b.size);
        for (std::size_t i = 0; i < b.size; ++i) {
            const auto a = raw_chunk(b, i);
            y[i] = pre_action_token(b, i) < 0 ? -1 : analysis::acl_direction(a, A, cfg.acl);
        }
        return y;
    }

    // Forward, every loss of cfg.mode, backward; parameter gradients ACCUMULATE (zero_grad first).
    // vqa: the co-training batch of knowledge_insulation (required there, ignored otherwise).
    anchor_align_losses loss_and_backward(const batch& b, workspace& ws, rng& r, const vqa_batch<backbone_cfg>* vqa = nullptr) {
        return run(b, ws, r, true, vqa);
    }
    // The same losses without gradients (vqa: the knowledge_insulation VQA loss, if given).
    anchor_align_losses eval_losses(const batch& b, workspace& ws, rng& r, const vqa_batch<backbone_cfg>* vqa = nullptr) {
        return run(b, ws, r, false, vqa);
    }

    // Language channel: for every sample i, the index into cand[i] of the largest LM logit (through
    // W_proj) at its last valid text token, -1 when its text slot is empty. The answer is read
    // where the sample's own text ends, so a question set with set_text is answered at its last
    // word and an instruction at its pre-action token. Adapters as they are (on for the policy).
    std::vector<int> language_answers(const batch& b, std::span<const std::span<const int>> cand, workspace& ws) const {
        VLAT_CHECK(cand.size() == b.size, "anchor_align::language_answers: " << cand.size() << " candidate lists for a batch of " << b.size);
        const std::size_t V = policy.backbone.vocab_size();
        for (std::size_t i = 0; i < b.size; ++i) {
            VLAT_CHECK(!cand[i].empty(), "anchor_align::language_answers: sample " << i << " has no candidate words");
            for (int w : cand[i])
                VLAT_CHECK(w >= 0 && std::size_t(w) < V, "anchor_align::language_answers: sample " << i << ": word id " << w
                                                             << " is outside the vocabulary of " << V);
        }
        workspace_scope scope(ws);
        typename backbone_t::cache c;
        policy.backbone.forward(policy.backbone_input(b), c, ws);
        std::vector<int> out(b.size, -1);
        auto h = ws.alloc_matrix<float, D>(b.size);
        for (std::size_t i = 0; i < b.size; ++i) {
            const int t = pre_action_token(b, i);
            std::memcpy(h.row(i), c.out.row(backbone_t::row(i, t < 0 ? 0 : std::size_t(t))), D * sizeof(float));
        }
        auto z = ws.alloc_matrix<float, D>(b.size);
        typename linear<D, D, false>::cache pc;
        w_proj.forward(h, z, pc, ws);
        auto logits = ws.alloc_dmatrix<float>(b.size, V);
        typename backbone_t::lm_cache lc;
        policy.backbone.lm_forward(z, logits, lc, ws);
        for (std::size_t i = 0; i < b.size; ++i) {
            if (pre_action_token(b, i) < 0) continue;
            const auto ids = cand[i];
            int best = 0;
            for (std::size_t k = 1; k < ids.size(); ++k)
                if (logits(i, std::size_t(ids[k])) > logits(i, std::size_t(ids[std::size_t(best)]))) best = int(k);
            out[i] = best;
        }
        return out;
    }
    // The same candidate words for every sample.
    std::vector<int> language_words(const batch& b, std::span<const int> word_ids, workspace& ws) const {
        VLAT_CHECK(!word_ids.empty(), "anchor_align::language_words: no candidate words");
        const std::vector<std::span<const int>> cand(b.size, word_ids);
        return language_answers(b, cand, ws);
    }
    // Writes `text` into sample i's text slot (the slot rule of policies/presets.hpp, the policy's
    // tokenizer), leaving its frames, proprio and actions as they are. Throws naming the text when
    // it is empty or longer than the slot (a cut question would be answered at the wrong word).
    void set_text(batch& b, std::size_t i, std::string_view text) const {
        VLAT_CHECK(i < b.size, "anchor_align::set_text: sample " << i << " of a batch of " << b.size);
        std::size_t dropped = 0;
        const std::size_t kept = policies::encode_text_slot(policy.tokenizer, text, {b.text.data() + i * L, L},
                                                            {b.text_valid.data() + i * L, L}, &dropped);
        VLAT_CHECK(kept > 0 && dropped == 0, "anchor_align::set_text: \"" << text << "\" has " << kept + dropped
                                                 << " words, the text slot holds " << L);
    }

    // Anchoring mask of sample rows: 1 on image / wrist patches and valid text tokens, (B*T).
    static std::vector<std::uint8_t> anchor_mask(const batch& b) {
        constexpr token_layout lay = backbone_t::layout();
        std::vector<std::uint8_t> m(b.size * T, 0);
        for (std::size_t i = 0; i < b.size; ++i)
            for (std::size_t t = 0; t < T; ++t) {
                const bool text = lay.text.contains(t) && b.text_valid[i * L + (t - lay.text.begin)];
                m[i * T + t] = lay.image.contains(t) || lay.wrist.contains(t) || text;
            }
        return m;
    }

private:
    struct adapters_off {
        backbone_t& bb;
        explicit adapters_off(backbone_t& b) : bb(b) { bb.set_adapters_enabled(false); }
        ~adapters_off() { bb.set_adapters_enabled(true); }
        adapters_off(const adapters_off&) = delete;
        adapters_off& operator=(const adapters_off&) = delete;
    };

    anchor_align_losses run(const batch& b, workspace& ws, rng& r, bool back, const vqa_batch<backbone_cfg>* vqa) {
        workspace_scope scope(ws);
        const std::size_t B = b.size, n = B * T;
        const auto in = policy.backbone_input(b);
        anchor_align_losses Ls;

        // The anchor: the pretrained backbone = this backbone with its adapters off.
        typename backbone_t::cache ca;
        if (cfg.anchoring()) {
            adapters_off off(policy.backbone);
            policy.backbone.forward(in, ca, ws);
        }
        typename backbone_t::cache c;
        policy.backbone.forward(in, c, ws);

        typename head_t::cache hc;
        Ls.action = policy.head.loss(c.out, {b.actions.data(), B * C}, hc, ws, r);
        Ls.total = Ls.action;
        auto dcond = ws.alloc_matrix<float, D>(n);  // dL/d out, (B*T, D)
        std::memset(dcond.data(), 0, dcond.size() * sizeof(float));
        if (back) {
            if (cfg.action_into_backbone()) {
                policy.head.backward(hc, dcond, ws);
            } else {
                workspace_scope s2(ws);
                auto scratch = ws.alloc_matrix<float, D>(n);  // stop-gradient: dcond stays 0
                policy.head.backward(hc, scratch, ws);
            }
        }

        std::array<matrix_view<const float, D>, N + 1> dhidden{};
        if (cfg.anchoring()) {
            const auto mask = anchor_mask(b);
            std::size_t M = 0;
            for (auto v : mask) M += v;
            VLAT_CHECK(M > 0, "anchor_align: no anchoring positions in the batch");
            const double inv = 1.0 / (double(M) * double(D) * double(N));
            double sum = 0;
            for (std::size_t l = 1; l <= N; ++l) {
                const auto hs = backbone_t::hidden(c, l), ha = backbone_t::hidden(ca, l);
                auto g = ws.alloc_matrix<float, D>(n);
                for (std::size_t row = 0; row < n; ++row)
                    for (std::size_t j = 0; j < D; ++j) {
                        const float d = mask[row] ? hs(row, j) - ha(row, j) : 0.f;
                        sum += double(d) * d;
                        g(row, j) = float(2.0 * double(cfg.lambda_anchor) * inv) * d;
                    }
                dhidden[l] = g;
            }
            Ls.anchor = float(sum * inv);
            Ls.total += cfg.lambda_anchor * Ls.anchor;
        }

        if (cfg.aligning()) {
            const std::vector<int> y = direction_labels(b);
            const auto ids = direction_ids();
            std::vector<std::size_t> rows;
            std::vector<int> targets;
            for (std::size_t i = 0; i < B; ++i)
                if (y[i] >= 0) {
                    rows.push_back(backbone_t::row(i, std::size_t(pre_action_token(b, i))));
                    targets.push_back(ids[std::size_t(y[i])]);
                }
            Ls.labelled = rows.size();
            if (!rows.empty()) {
                const std::size_t m = rows.size(), V = policy.backbone.vocab_size();
                auto h = ws.alloc_matrix<float, D>(m);
                for (std::size_t k = 0; k < m; ++k) std::memcpy(h.row(k), c.out.row(rows[k]), D * sizeof(float));
                auto z = ws.alloc_matrix<float, D>(m);
                typename linear<D, D, false>::cache pc;
                w_proj.forward(h, z, pc, ws);
                auto logits = ws.alloc_dmatrix<float>(m, V);
                typename backbone_t::lm_cache lc;
                policy.backbone.lm_forward(z, logits, lc, ws);
                auto dlogits = ws.alloc_dmatrix<float>(m, V);
                Ls.align = train::cross_entropy(logits, targets, back ? dlogits : dmatrix_view<float>{});
                Ls.total += cfg.lambda_align * Ls.align;
                for (std::size_t k = 0; k < m; ++k) {
                    int best = 0;
                    for (std::size_t w = 1; w < 6; ++w)
                        if (logits(k, std::size_t(ids[w])) > logits(k, std::size_t(ids[std::size_t(best)]))) best = int(w);
                    Ls.align_correct += ids[std::size_t(best)] == targets[k];
                }
                if (back) {
                    for (std::size_t i = 0; i < m * V; ++i) dlogits.data()[i] *= cfg.lambda_align;
                    auto dz = ws.alloc_matrix<float, D>(m);
                    policy.backbone.lm_backward(lc, dlogits, dz, ws);  // the LM head is frozen: no weight grad
                    auto dh = ws.alloc_matrix<float, D>(m);
                    w_proj.backward(pc, dz, dh, ws);
                    for (std::size_t k = 0; k < m; ++k)
                        for (std::size_t j = 0; j < D; ++j) dcond(rows[k], j) += dh(k, j);
                }
            }
        }

        const bool backbone_grad = cfg.adapters_train() && (cfg.action_into_backbone() || cfg.anchoring() || cfg.aligning());
        if (back && backbone_grad)
            policy.backbone.backward(c, dcond, ws, cfg.anchoring() ? std::span<const matrix_view<const float, D>>(dhidden)
                                                                   : std::span<const matrix_view<const float, D>>{});

        if (cfg.mode == anchor_align_mode::knowledge_insulation) {
            VLAT_CHECK(vqa != nullptr || !back, "anchor_align: knowledge_insulation trains on a VQA batch; pass one");
            if (vqa) {
                Ls.vqa = vqa_loss(policy.backbone, *vqa, ws, back);
                Ls.total += Ls.vqa;
            }
        }
        return Ls;
    }
};

}  // namespace vlat::recipes
