// vlat/policies/backbone.hpp -- the tiny vision-language backbone (a miniature VLM).
//
// Tokens of one sequence, in this order (token_layout() returns the index ranges):
//   [ image patches | wrist patches (Cfg::wrist) | proprio | text | CLS ... ]
//     n_patches       n_patches                    1 or P    L      n_cls * cls_repeat
// Embeddings (h0, (B*T, D)):
//   image:   patch_embedding (Conv2d(3, D, P, stride P)) of the H x W RGB frame in HWC order
//            (the world's byte order, scaled to [0, 1] by pixels_to_float)
//   proprio: the P = proprio_dim numbers of the 8-D LIBERO state (eef pos 3, axis-angle 3,
//            gripper 2), as Cfg::proprio_in (the trailing backbone_config parameter) says:
//              proprio_input::linear  one token, linear(proprio_dim, D) (the default)
//              proprio_input::xval    P tokens, one [NUM] token per number (xVal, Golkar et al.
//                                     2023): v_i * num_embed + slot_embed[i]
//                                     (layers/number_embedding.hpp xval_number_embedding)
//            ProprioDim = 0 drops the slot (RefPolicy-S: 64 patches + 16 words = 80 tokens)
//   text:    embedding lookup (V, D) of word_tokenizer ids, V set at run time (dparam)
//   CLS:     cls_token (n_cls, D) learned queries; token k of the CLS slot uses query k % n_cls,
//            so cls_repeat copies tile a chunk (ActAlign's per-step queries)
//   plus pos_embed (T, D), learned, one row per slot (repeated CLS copies differ by position).
// Then h_l = block_l(h_{l-1}), l = 1..N, pre-LayerNorm transformer blocks (layers/transformer_block),
// and out = final_norm(h_N). hidden(c, l) exposes h_0 .. h_N (anchoring, CKA, probes).
//
// Mask: prefix-LM (openpi's ar_mask convention, kernels/attention_types.hpp). With no flags
// given, the flags are 0 on every prefix token and 1 on the first CLS token: image, proprio and
// text attend bidirectionally among themselves and never to the CLS tokens; the CLS tokens see
// everything. Callers may pass their own (B, T) flags (e.g. 1 on every text token for a causal
// caption). Text padding (text_valid = 0) is masked as a key for every query.
//
// LM head: logits = h W^T over the vocabulary, W (V, D): either its own "lm_head.weight" or, with
// Cfg::tied_lm_head, the text embedding table (GPT-2's weight tying). It is applied by the caller
// to the rows it needs (lm_forward), e.g. the answer position of a VQA question.
//
// Names: "patch_embed.proj.{weight,bias}", "wrist_patch_embed.proj.*", "proprio_proj.*" (linear) or
// "proprio_xval.{num_embed,slot_embed}" (xval),
// "text_embed.weight", "cls_token", "pos_embed", "blocks.<l>.{norm1,attn.q_proj,...,mlp.fc1,...}",
// "final_norm.{weight,bias}", "lm_head.weight" (untied only).
// LoRA (Cfg::lora.rank > 0, the trailing backbone_config parameter): every linear of every block
// (attn.{q,k,v,out}_proj, mlp.fc1, mlp.fc2) is a lora_linear, named as peft
// ("blocks.0.attn.q_proj.base_layer.weight", ".lora_A.weight", ".lora_B.weight"); the base weights
// start frozen; set_adapters_enabled(false) runs the base model (peft disable_adapter).
#pragma once

#include <array>
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <functional>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/attention_types.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/lora.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/number_embedding.hpp"
#include "vlat/layers/transformer_block.hpp"

namespace vlat::policies {

// How the proprio numbers enter the sequence (see the file header).
enum class proprio_input : std::uint8_t { linear, xval };
constexpr const char* proprio_input_name(proprio_input p) noexcept { return p == proprio_input::xval ? "xval" : "linear"; }

// The backbone's compile-time shape. Any type with these members works as Cfg (lora and
// proprio_in are optional: rank 0 and proprio_input::linear when absent).
template <std::size_t Dim, std::size_t Heads, std::size_t MlpDim, std::size_t Blocks, std::size_t TextTokens,
          std::size_t Cls = 1, std::size_t ClsRepeat = 1, bool Wrist = false, bool TiedLmHead = false,
          activation Act = gelu_erf, std::size_t Image = 64, std::size_t Patch = 8, std::size_t ProprioDim = 8,
          lora_config Lora = lora_config{.rank = 0}, proprio_input ProprioIn = proprio_input::linear>
struct backbone_config {
    static constexpr std::size_t dim = Dim, n_heads = Heads, mlp_dim = MlpDim, n_blocks = Blocks;
    static constexpr std::size_t text_tokens = TextTokens;          // L, fixed text slot (padded)
    static constexpr std::size_t n_cls = Cls, cls_repeat = ClsRepeat;  // learned queries, copies
    static constexpr bool wrist = Wrist;
    static constexpr bool tied_lm_head = TiedLmHead;
    using act = Act;
    static constexpr std::size_t image_size = Image, patch = Patch, proprio_dim = ProprioDim;
    static constexpr lora_config lora = Lora;  // on every linear of every block; rank 0 = plain linears
    static constexpr proprio_input proprio_in = ProprioIn;
};

// Cfg with the proprio input replaced (every other member as Cfg's): the xval twin of a config.
template <class Cfg, proprio_input P>
struct with_proprio_input : Cfg {
    static constexpr proprio_input proprio_in = P;
};

namespace detail {
// Cfg::lora when the config has one, else rank 0 (configs written before the LoRA option).
template <class Cfg>
constexpr lora_config backbone_lora() {
    if constexpr (requires { Cfg::lora; })
        return Cfg::lora;
    else
        return lora_config{.rank = 0};
}
// Cfg::proprio_in when the config has one, else linear.
template <class Cfg>
constexpr proprio_input backbone_proprio_input() {
    if constexpr (requires { Cfg::proprio_in; })
        return Cfg::proprio_in;
    else
        return proprio_input::linear;
}
}  // namespace detail

struct token_range {
    std::size_t begin = 0, end = 0;
    constexpr std::size_t size() const noexcept { return end - begin; }
    constexpr bool contains(std::size_t t) const noexcept { return t >= begin && t < end; }
};
struct token_layout {
    token_range image, wrist, proprio, text, cls;
    std::size_t total = 0;
};

template <class Cfg>
struct backbone {
    using config = Cfg;
    static constexpr std::size_t D = Cfg::dim;
    static constexpr std::size_t n_blocks = Cfg::n_blocks;
    static constexpr std::size_t image_size = Cfg::image_size;
    static constexpr std::size_t proprio_dim = Cfg::proprio_dim;
    static constexpr bool has_proprio = proprio_dim > 0;  // ProprioDim = 0: no proprio slot
    static constexpr std::size_t proprio_cols = has_proprio ? proprio_dim : 1;  // view width (unused when 0)
    static constexpr proprio_input proprio_in = detail::backbone_proprio_input<Cfg>();
    static constexpr bool xval_proprio = has_proprio && proprio_in == proprio_input::xval;
    static constexpr std::size_t n_proprio_tokens = has_proprio ? (xval_proprio ? proprio_dim : 1) : 0;
    static constexpr std::size_t text_tokens = Cfg::text_tokens;
    static constexpr std::size_t n_cls = Cfg::n_cls;
    static constexpr std::size_t n_cls_tokens = Cfg::n_cls * Cfg::cls_repeat;
    static constexpr bool has_wrist = Cfg::wrist;
    static constexpr bool tied_lm_head = Cfg::tied_lm_head;
    static_assert(n_blocks > 0, "backbone: needs at least one transformer block");
    static_assert(Cfg::cls_repeat > 0, "backbone: cls_repeat must be >= 1 (use n_cls = 0 for no CLS tokens)");

    using patch_t = patch_embedding<3, image_size, image_size, Cfg::patch, D, image_layout::hwc>;
    static constexpr lora_config lora = detail::backbone_lora<Cfg>();
    static constexpr bool has_lora = lora.rank > 0;
    using block_t = transformer_block<block_config<D, Cfg::n_heads, Cfg::mlp_dim, typename Cfg::act, norm_kind::layer_norm, false, D,
                                                   conditioning::none, 1, lora>>;
    static constexpr std::size_t image_dim = patch_t::in_dim;  // H*W*3 floats per frame
    static constexpr std::size_t n_patches = patch_t::n_patches;

    static constexpr token_layout layout() noexcept {
        token_layout l;
        std::size_t t = 0;
        l.image = {t, t + n_patches};
        t += n_patches;
        l.wrist = {t, t + (has_wrist ? n_patches : 0)};
        t = l.wrist.end;
        l.proprio = {t, t + n_proprio_tokens};
        t = l.proprio.end;
        l.text = {t, t + text_tokens};
        t += text_tokens;
        l.cls = {t, t + n_cls_tokens};
        l.total = l.cls.end;
        return l;
    }
    static constexpr std::size_t T = layout().total;  // tokens per sequence

    patch_t patch_embed;
    [[no_unique_address]] std::conditional_t<has_wrist, patch_t, no_param> wrist_patch_embed;
    using proprio_t = std::conditional_t<has_proprio && !xval_proprio, linear<proprio_cols, D>, no_param>;
    using proprio_xval_t = std::conditional_t<xval_proprio, xval_number_embedding<proprio_cols, D>, no_param>;
    [[no_unique_address]] proprio_t proprio_proj;        // linear: (proprio_dim) -> 1 token
    [[no_unique_address]] proprio_xval_t proprio_xval;   // xval: (proprio_dim) -> proprio_dim tokens
    dembedding<D> text_embed;                                                        // (V, D)
    [[no_unique_address]] std::conditional_t<(n_cls > 0), param<float, (n_cls > 0 ? n_cls : 1), D>, no_param> cls_token;
    param<float, T, D> pos_embed;                                                    // (T, D)
    std::array<block_t, n_blocks> blocks;
    layer_norm<D> final_norm;
    [[no_unique_address]] std::conditional_t<tied_lm_head, no_param, dparam<float>> lm_head_weight;  // (V, D)

    backbone() = default;
    explicit backbone(std::size_t vocab) { set_vocab(vocab); }

    // Sizes the text embedding and LM head for a vocabulary (zero-filled; call init after).
    void set_vocab(std::size_t vocab) {
        text_embed.resize(vocab);
        if constexpr (!tied_lm_head) lm_head_weight.reshape({vocab, D});
    }
    std::size_t vocab_size() const noexcept { return text_embed.vocab_size(); }

    // Every LoRA adapter of the blocks (q/k/v/out projections, fc1, fc2) on or off: off computes
    // the base model from the same weights (peft disable_adapter). No effect without LoRA.
    void set_adapters_enabled(bool on) {
        if constexpr (has_lora)
            for (auto& b : blocks) {
                for (auto* l : {&b.attn.q_proj, &b.attn.k_proj, &b.attn.v_proj, &b.attn.out_proj}) l->adapter_enabled = on;
                b.ffn.fc1.adapter_enabled = on;
                b.ffn.fc2.adapter_enabled = on;
            }
        else
            (void)on;
    }
    // Re-draws every adapter (A as peft, B = 0): the LoRA model then computes the base model.
    void init_adapters(rng& r) {
        if constexpr (has_lora)
            for (auto& b : blocks) {
                for (auto* l : {&b.attn.q_proj, &b.attn.k_proj, &b.attn.v_proj, &b.attn.out_proj}) l->init_adapters(r);
                b.ffn.fc1.init_adapters(r);
                b.ffn.fc2.init_adapters(r);
            }
        else
            (void)r;
    }

    // Weights as timm's ViT and GPT-2: patches and linears at torch defaults, token tables,
    // positions and CLS ~ N(0, 0.02^2), LM head ~ N(0, 0.02^2); xval proprio: both tables
    // N(0, 0.02^2) (xval_number_embedding::init).
    void init(rng& r) {
        VLAT_CHECK(vocab_size() > 0, "backbone::init: vocabulary size not set (construct with it or call set_vocab)");
        patch_embed.init(r);
        if constexpr (has_wrist) wrist_patch_embed.init(r);
        if constexpr (xval_proprio)
            proprio_xval.init(r);
        else if constexpr (has_proprio)
            proprio_proj.init(r);
        r.fill_normal(text_embed.weight.value.span(), 0.f, 0.02f);
        if constexpr (n_cls > 0) r.fill_normal(cls_token.value.span(), 0.f, 0.02f);
        r.fill_normal(pos_embed.value.span(), 0.f, 0.02f);
        for (auto& b : blocks) b.init(r);
        final_norm.init(r);
        if constexpr (!tied_lm_head) r.fill_normal(lm_head_weight.value.span(), 0.f, 0.02f);
    }

    // 8-bit HWC RGB (H*W*3 bytes) -> floats in [0, 1], the image input's scale.
    static void pixels_to_float(std::span<const std::uint8_t> hwc, std::span<float> out) {
        VLAT_CHECK(hwc.size() == image_dim && out.size() == image_dim,
                   "backbone::pixels_to_float: expected " << image_dim << " values (" << image_size << "x" << image_size
                                                          << "x3), got " << hwc.size() << " -> " << out.size());
        for (std::size_t i = 0; i < image_dim; ++i) out[i] = float(hwc[i]) * (1.f / 255.f);
    }

    struct input {
        std::size_t batch = 1;
        matrix_view<const float, image_dim> image;        // (B, H*W*3) third-person frame, HWC, [0, 1]
        matrix_view<const float, image_dim> wrist;        // (B, H*W*3) wrist frame (Cfg::wrist only)
        matrix_view<const float, proprio_cols> proprio;   // (B, proprio_dim) (has_proprio only)
        std::span<const std::int32_t> text;               // (B*L) token ids
        const std::uint8_t* text_valid = nullptr;         // (B*L) 1 word, 0 padding; null = all words
        const std::uint8_t* ar_flags = nullptr;           // (B*T) prefix-LM flags; null = the default (header)
    };
    // Gradients of the continuous inputs; overwritten; a view without data is not computed.
    struct input_grad {
        matrix_view<float, image_dim> dimage;      // (B, H*W*3)
        matrix_view<float, image_dim> dwrist;      // (B, H*W*3)
        matrix_view<float, proprio_cols> dproprio;  // (B, proprio_dim)
    };

    struct cache {
        typename patch_t::cache patch, wrist;
        typename linear<proprio_cols, D>::cache proprio;
        typename xval_number_embedding<proprio_cols, D>::cache proprio_xval;
        typename dembedding<D>::cache text;
        std::array<typename block_t::cache, n_blocks> block;
        typename layer_norm<D>::cache fn;
        std::array<matrix_view<const float, D>, n_blocks + 1> hidden;  // h_0 .. h_N, (B*T, D) each
        matrix_view<const float, D> out;                                // final_norm(h_N), (B*T, D)
        kernels::attention_mask mask;
        std::size_t batch = 0;
    };

    // Row of token t of sequence b in every (B*T, D) matrix of the cache.
    static constexpr std::size_t row(std::size_t b, std::size_t t) noexcept { return b * T + t; }
    // h_l, l = 0 (embeddings) .. n_blocks (last block's output), (B*T, D).
    static matrix_view<const float, D> hidden(const cache& c, std::size_t l) {
        VLAT_CHECK(l <= n_blocks, "backbone::hidden: layer " << l << " of " << n_blocks << " blocks (0 = embeddings)");
        return c.hidden[l];
    }

    // Fills c (activations live in ws until the next reset). c.out is the final-normed output.
    void forward(const input& in, cache& c, workspace& ws) const {
        constexpr token_layout lay = layout();
        const std::size_t B = in.batch, n = B * T;
        VLAT_CHECK(B > 0, "backbone::forward: batch must be > 0");
        VLAT_CHECK(vocab_size() > 0, "backbone::forward: vocabulary size not set");
        VLAT_CHECK(in.image.rows() == B, "backbone::forward: image has " << in.image.rows() << " rows, batch is " << B);
        if constexpr (has_wrist)
            VLAT_CHECK(in.wrist.rows() == B, "backbone::forward: wrist image has " << in.wrist.rows() << " rows, batch is " << B);
        if constexpr (has_proprio)
            VLAT_CHECK(in.proprio.rows() == B, "backbone::forward: proprio has " << in.proprio.rows() << " rows, batch is " << B);
        VLAT_CHECK(in.text.size() == B * text_tokens, "backbone::forward: text has " << in.text.size() << " ids, expected batch "
                                                          << B << " x " << text_tokens << " tokens");
        c.batch = B;
        auto h0 = ws.alloc_matrix<float, D>(n);
        {
            auto pe = ws.alloc_matrix<float, D>(B * n_patches);
            patch_embed.forward(in.image, pe, c.patch, ws);
            scatter_rows(pe, lay.image, h0);
            if constexpr (has_wrist) {
                auto we = ws.alloc_matrix<float, D>(B * n_patches);
                wrist_patch_embed.forward(in.wrist, we, c.wrist, ws);
                scatter_rows(we, lay.wrist, h0);
            }
            if constexpr (xval_proprio) {
                auto pr = ws.alloc_matrix<float, D>(B * n_proprio_tokens);
                proprio_xval.forward(in.proprio, pr, c.proprio_xval, ws);
                scatter_rows(pr, lay.proprio, h0);
            } else if constexpr (has_proprio) {
                auto pr = ws.alloc_matrix<float, D>(B);
                proprio_proj.forward(in.proprio, pr, c.proprio, ws);
                scatter_rows(pr, lay.proprio, h0);
            }
            if constexpr (text_tokens > 0) {
                auto te = ws.alloc_matrix<float, D>(B * text_tokens);
                text_embed.forward(in.text, te, c.text, ws);
                scatter_rows(te, lay.text, h0);
            }
            for (std::size_t b = 0; b < B; ++b) {
                for (std::size_t k = 0; k < n_cls_tokens; ++k)
                    std::memcpy(h0.row(row(b, lay.cls.begin + k)), cls_row(k % (n_cls ? n_cls : 1)), D * sizeof(float));
                for (std::size_t t = 0; t < T; ++t) {
                    float* h = h0.row(row(b, t));
                    const float* p = pos_embed.value.data() + t * D;
                    for (std::size_t j = 0; j < D; ++j) h[j] += p[j];
                }
            }
        }
        c.mask = build_mask(in, ws);
        c.hidden[0] = h0;
        typename block_t::context ctx;
        ctx.batch = B;
        ctx.mask = c.mask;
        for (std::size_t l = 0; l < n_blocks; ++l) {
            auto y = ws.alloc_matrix<float, D>(n);
            blocks[l].forward(c.hidden[l], ctx, y, c.block[l], ws);
            c.hidden[l + 1] = y;
        }
        auto out = ws.alloc_matrix<float, D>(n);
        final_norm.forward(c.hidden[n_blocks], out, c.fn, ws);
        c.out = out;
    }

    // dout: (B*T, D) gradient of c.out; dhidden: empty or n_blocks + 1 views (B*T, D) of extra
    // gradients on h_0 .. h_N (layer-wise losses; a view without data adds nothing).
    // ACCUMULATES into param grads (frozen params skipped); input gradients overwritten.
    void backward(const cache& c, matrix_view<const float, D> dout, workspace& ws,
                  std::span<const matrix_view<const float, D>> dhidden = {}, const input_grad& g = {}) {
        constexpr token_layout lay = layout();
        VLAT_CHECK(dhidden.empty() || dhidden.size() == n_blocks + 1,
                   "backbone::backward: dhidden has " << dhidden.size() << " views, expected 0 or " << n_blocks + 1);
        const std::size_t B = c.batch, n = B * T;
        VLAT_CHECK(dout.rows() == n, "backbone::backward: dout has " << dout.rows() << " rows, expected " << n);
        workspace_scope scope(ws);
        auto dh = ws.alloc_matrix<float, D>(n);
        auto dx = ws.alloc_matrix<float, D>(n);
        final_norm.backward(c.fn, dout, dh, ws);
        add_extra(dhidden, n_blocks, dh);
        for (std::size_t l = n_blocks; l-- > 0;) {
            blocks[l].backward(c.block[l], dh, dx, {}, ws);
            add_extra(dhidden, l, dx);
            std::swap(dh, dx);
        }
        // dh = dL/dh_0.
        if (!pos_embed.frozen)
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t t = 0; t < T; ++t) {
                    float* gp = pos_embed.grad.data() + t * D;
                    const float* d = dh.row(row(b, t));
                    for (std::size_t j = 0; j < D; ++j) gp[j] += d[j];
                }
        if constexpr (n_cls > 0)
            if (!cls_token.frozen)
                for (std::size_t b = 0; b < B; ++b)
                    for (std::size_t k = 0; k < n_cls_tokens; ++k) {
                        float* gc = cls_token.grad.data() + (k % n_cls) * D;
                        const float* d = dh.row(row(b, lay.cls.begin + k));
                        for (std::size_t j = 0; j < D; ++j) gc[j] += d[j];
                    }
        if constexpr (text_tokens > 0) {
            auto dt = gather_rows(dh, lay.text, B, ws);
            text_embed.backward(c.text, dt, ws);
        }
        if constexpr (xval_proprio) {
            auto dp = gather_rows(dh, lay.proprio, B, ws);
            proprio_xval.backward(c.proprio_xval, dp, g.dproprio, ws);
        } else if constexpr (has_proprio) {
            auto dp = gather_rows(dh, lay.proprio, B, ws);
            proprio_proj.backward(c.proprio, dp, g.dproprio, ws);
        }
        {
            auto di = gather_rows(dh, lay.image, B, ws);
            patch_embed.backward(c.patch, di, g.dimage, ws);
        }
        if constexpr (has_wrist) {
            auto dw = gather_rows(dh, lay.wrist, B, ws);
            wrist_patch_embed.backward(c.wrist, dw, g.dwrist, ws);
        }
    }

    // ---- LM head ------------------------------------------------------------------------------
    struct lm_cache {
        matrix_view<const float, D> h;  // (N, D), kept alive by the caller
    };
    // (V, D) table of the LM head (the text embedding when tied).
    dmatrix_view<const float> lm_weight() const {
        if constexpr (tied_lm_head)
            return text_embed.weight.view();
        else
            return lm_head_weight.view();
    }
    // h: (N, D) rows of c.out -> logits: (N, V). Overwrites logits.
    void lm_forward(matrix_view<const float, D> h, dmatrix_view<float> logits, lm_cache& lc, workspace&) const {
        VLAT_CHECK(logits.rows() == h.rows() && logits.cols() == vocab_size(),
                   "backbone::lm_forward: logits (" << logits.rows() << ", " << logits.cols() << ") for " << h.rows()
                                                    << " rows over a vocabulary of " << vocab_size());
        lc.h = h;
        kernels::gemm_nt(h, lm_weight(), logits);  // z = h W^T
    }
    // dlogits: (N, V) -> dh: (N, D) overwritten (skipped without data); ACCUMULATES into the head's
    // weight grad (text_embed.weight.grad when tied).
    void lm_backward(const lm_cache& lc, dmatrix_view<const float> dlogits, matrix_view<float, D> dh, workspace&) {
        VLAT_CHECK(dlogits.rows() == lc.h.rows() && dlogits.cols() == vocab_size(),
                   "backbone::lm_backward: dlogits (" << dlogits.rows() << ", " << dlogits.cols() << ") vs " << lc.h.rows()
                                                      << " cached rows, vocabulary " << vocab_size());
        auto& w = lm_param();
        if (!w.frozen) kernels::gemm_tn(dlogits, lc.h, w.grad_view(), 1.f);  // dW += dz^T h
        if (wanted(dh)) kernels::gemm_nn(dlogits, lm_weight(), dh);        // dh = dz W
    }

    template <class F>
    void visit_params(F&& f) {
        visit_all(*this, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_all(*this, f);
    }

private:
    template <class Self, class F>
    static void visit_all(Self& s, F& f) {
        visit_prefixed("patch_embed", s.patch_embed, f);
        if constexpr (has_wrist) visit_prefixed("wrist_patch_embed", s.wrist_patch_embed, f);
        if constexpr (xval_proprio)
            visit_prefixed("proprio_xval", s.proprio_xval, f);
        else if constexpr (has_proprio)
            visit_prefixed("proprio_proj", s.proprio_proj, f);
        visit_prefixed("text_embed", s.text_embed, f);
        if constexpr (n_cls > 0) f(std::string_view("cls_token"), s.cls_token);
        f(std::string_view("pos_embed"), s.pos_embed);
        for (std::size_t l = 0; l < n_blocks; ++l) visit_prefixed("blocks." + std::to_string(l), s.blocks[l], f);
        visit_prefixed("final_norm", s.final_norm, f);
        if constexpr (!tied_lm_head) f(std::string_view("lm_head.weight"), s.lm_head_weight);
    }

    dparam<float>& lm_param() {
        if constexpr (tied_lm_head)
            return text_embed.weight;
        else
            return lm_head_weight;
    }
    const float* cls_row(std::size_t k) const noexcept {
        if constexpr (n_cls > 0)
            return cls_token.value.data() + k * D;
        else
            return nullptr;
    }

    // src: (B*r.size(), D) -> rows r of every sequence of dst (B*T, D).
    static void scatter_rows(matrix_view<const float, D> src, token_range r, matrix_view<float, D> dst) {
        const std::size_t B = src.rows() / r.size();
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < r.size(); ++t)
                std::memcpy(dst.row(row(b, r.begin + t)), src.row(b * r.size() + t), D * sizeof(float));
    }
    // Rows r of every sequence of src (B*T, D) -> (B*r.size(), D) in ws.
    static matrix_view<float, D> gather_rows(matrix_view<const float, D> src, token_range r, std::size_t B, workspace& ws) {
        auto out = ws.alloc_matrix<float, D>(B * r.size());
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < r.size(); ++t)
                std::memcpy(out.row(b * r.size() + t), src.row(row(b, r.begin + t)), D * sizeof(float));
        return out;
    }
    static void add_extra(std::span<const matrix_view<const float, D>> dhidden, std::size_t l, matrix_view<float, D> d) {
        if (dhidden.empty() || !dhidden[l].data()) return;
        VLAT_CHECK(dhidden[l].rows() == d.rows(),
                   "backbone::backward: dhidden[" << l << "] has " << dhidden[l].rows() << " rows, expected " << d.rows());
        for (std::size_t r = 0; r < d.rows(); ++r)
            for (std::size_t j = 0; j < D; ++j) d(r, j) += dhidden[l](r, j);
    }

    // Prefix-LM flags (given or default) with their cumulative sums, and key validity from the
    // text padding; the arrays live in ws with the rest of the activations.
    static kernels::attention_mask build_mask(const input& in, workspace& ws) {
        constexpr token_layout lay = layout();
        const std::size_t B = in.batch;
        kernels::attention_mask m;
        // No CLS and no caller flags: every token sees every (valid) token.
        m.kind = n_cls_tokens == 0 && !in.ar_flags ? kernels::mask_kind::none : kernels::mask_kind::prefix_lm;
        if (m.kind == kernels::mask_kind::prefix_lm) {
            auto* flags = ws.alloc<std::uint8_t>(B * T);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t t = 0; t < T; ++t) {
                    const std::size_t i = b * T + t;
                    flags[i] = in.ar_flags ? in.ar_flags[i] : std::uint8_t(n_cls_tokens > 0 && t == lay.cls.begin);
                    VLAT_CHECK(flags[i] <= 1, "backbone::forward: ar_flags[" << i << "] = " << int(flags[i]) << " (must be 0 or 1)");
                }
            auto* cum = ws.alloc<std::int32_t>(B * T);
            kernels::prefix_lm_cumsum(flags, B, T, cum);
            m.ar_flags = flags;
            m.cum = cum;
        }
        if (in.text_valid) {
            auto* valid = ws.alloc<std::uint8_t>(B * T);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t t = 0; t < T; ++t)
                    valid[b * T + t] = lay.text.contains(t) ? in.text_valid[b * text_tokens + (t - lay.text.begin)] : 1;
            m.key_valid = valid;
        }
        return m;
    }
};

// True when backbones of configs A and B have the same shape in everything but the proprio
// input (width, heads, blocks, text slot, CLS, wrist, LM head, activation, image, patch,
// proprio_dim, LoRA): the weights of one carry over to the other (copy_backbone_weights).
template <class A, class B>
constexpr bool same_backbone_but_proprio_input() {
    using BA = backbone<A>;
    using BB = backbone<B>;
    return A::dim == B::dim && A::n_heads == B::n_heads && A::mlp_dim == B::mlp_dim && A::n_blocks == B::n_blocks &&
           A::text_tokens == B::text_tokens && A::n_cls == B::n_cls && A::cls_repeat == B::cls_repeat && A::wrist == B::wrist &&
           A::tied_lm_head == B::tied_lm_head && std::is_same_v<typename A::act, typename B::act> &&
           A::image_size == B::image_size && A::patch == B::patch && A::proprio_dim == B::proprio_dim &&
           BA::lora.rank == BB::lora.rank && BA::lora.alpha == BB::lora.alpha && BA::lora.rslora == BB::lora.rslora;
}

// True when A differs from B at most in the proprio input, in how often the CLS queries are
// repeated (cls_repeat; n_cls equal) and in having fewer blocks (A keeps B's first n_blocks):
// the parameter tensors of the same name have the same shapes, and only pos_embed's rows differ
// in number (copy_backbone_weights).
template <class A, class B>
constexpr bool backbone_carries_over() {
    using BA = backbone<A>;
    using BB = backbone<B>;
    return A::dim == B::dim && A::n_heads == B::n_heads && A::mlp_dim == B::mlp_dim && A::n_blocks <= B::n_blocks &&
           A::text_tokens == B::text_tokens && A::n_cls == B::n_cls && A::wrist == B::wrist &&
           A::tied_lm_head == B::tied_lm_head && std::is_same_v<typename A::act, typename B::act> &&
           A::image_size == B::image_size && A::patch == B::patch && A::proprio_dim == B::proprio_dim &&
           BA::lora.rank == BB::lora.rank && BA::lora.alpha == BB::lora.alpha && BA::lora.rslora == BB::lora.rslora;
}

namespace detail {
struct param_view {
    const float* data;
    std::size_t size;
};
// Copies src's parameters into dst's of the same name, pos_embed excepted (the callers copy it
// per token range): for every parameter of dst, rule(name, src's view or null, dst's size)
// returns how many leading values to copy (0 keeps dst's) and throws on what it rejects.
template <class Dst, class Src, class Rule>
void copy_params_by_name(Dst& dst, const Src& src, Rule&& rule) {
    std::map<std::string, param_view, std::less<>> from;
    src.visit_params([&](std::string_view n, const auto& p) { from.emplace(std::string(n), param_view{p.value.data(), p.size()}); });
    dst.visit_params([&](std::string_view n, auto& p) {
        if (n == "pos_embed") return;
        const auto it = from.find(n);
        const param_view* v = it == from.end() ? nullptr : &it->second;
        const std::size_t count = rule(n, v, p.size());
        if (count > 0) std::copy_n(v->data, count, p.value.data());
    });
}
}  // namespace detail

// Copies the weights of src into dst, whose config may differ in the proprio input, the CLS
// repeat count and the depth only (backbone_carries_over: a pretrained linear-proprio backbone
// into its xval twin, or a one-query VLM into a shallower policy backbone whose CLS query is
// repeated once per chunk step). Every parameter of dst is copied from src's of the same name
// (shapes are equal by construction; with fewer blocks, dst gets src's first blocks and src's
// final_norm, and src's later blocks are not used); the proprio
// parameters of the other kind ("proprio_proj.*" vs "proprio_xval.*") are dropped from src and
// left as they are in dst (as initialised: they are new). pos_embed is copied per token range
// (image, wrist, text); the proprio rows are copied row by row when both have the same number of
// proprio tokens, else every proprio row of dst gets the mean of src's proprio rows (for 1 -> P:
// the pretrained proprio position on each of the P number tokens). The CLS rows are copied row
// by row when the repeat counts agree; else copy k of query q in dst gets src's position of
// query q (the mean of its copies) plus dst's own row as it was (its initialisation), so the
// copies start at the pretrained query's position and still differ from each other (equal rows
// would give equal states and equal gradients, and the copies could never tell chunk steps
// apart). Frozen flags and grads of dst are kept.
template <class DstCfg, class SrcCfg>
void copy_backbone_weights(backbone<DstCfg>& dst, const backbone<SrcCfg>& src) {
    static_assert(backbone_carries_over<DstCfg, SrcCfg>(),
                  "copy_backbone_weights: the configs differ in more than the proprio input, the CLS repeat count and the depth");
    using BD = backbone<DstCfg>;
    using BS = backbone<SrcCfg>;
    constexpr std::size_t D = BD::D;
    VLAT_CHECK(dst.vocab_size() == src.vocab_size(), "copy_backbone_weights: the destination's vocabulary has "
                                                         << dst.vocab_size() << " words, the source's " << src.vocab_size());
    detail::copy_params_by_name(dst, src, [](std::string_view n, const detail::param_view* v, std::size_t size) -> std::size_t {
        if (n.starts_with("proprio_") && (!v || v->size != size)) return 0;  // new in dst
        VLAT_CHECK(v, "copy_backbone_weights: source has no parameter '" << n << "'");
        VLAT_CHECK(v->size == size, "copy_backbone_weights: '" << n << "' has " << size << " values, the source's " << v->size);
        return size;
    });
    constexpr token_layout ld = BD::layout(), ls = BS::layout();
    auto copy_range = [&](token_range d, token_range s) {
        for (std::size_t t = 0; t < d.size(); ++t)
            std::copy_n(src.pos_embed.value.data() + (s.begin + t) * D, D, dst.pos_embed.value.data() + (d.begin + t) * D);
    };
    copy_range(ld.image, ls.image);
    copy_range(ld.wrist, ls.wrist);
    copy_range(ld.text, ls.text);
    if constexpr (DstCfg::cls_repeat == SrcCfg::cls_repeat) {
        copy_range(ld.cls, ls.cls);
    } else {
        // CLS token t = k * n_cls + q (copy k of query q), in both layouts.
        constexpr std::size_t Q = DstCfg::n_cls, Rd = DstCfg::cls_repeat, Rs = SrcCfg::cls_repeat;
        for (std::size_t q = 0; q < Q; ++q)
            for (std::size_t j = 0; j < D; ++j) {
                double m = 0;
                for (std::size_t k = 0; k < Rs; ++k) m += src.pos_embed.value.data()[(ls.cls.begin + k * Q + q) * D + j];
                const float mean = static_cast<float>(m / double(Rs));
                for (std::size_t k = 0; k < Rd; ++k) dst.pos_embed.value.data()[(ld.cls.begin + k * Q + q) * D + j] += mean;
            }
    }
    if (ld.proprio.size() == ls.proprio.size()) {
        copy_range(ld.proprio, ls.proprio);
    } else if (ld.proprio.size() > 0 && ls.proprio.size() > 0) {
        for (std::size_t j = 0; j < D; ++j) {
            double m = 0;
            for (std::size_t t = ls.proprio.begin; t < ls.proprio.end; ++t) m += src.pos_embed.value.data()[t * D + j];
            const float mean = static_cast<float>(m / double(ls.proprio.size()));
            for (std::size_t t = ld.proprio.begin; t < ld.proprio.end; ++t) dst.pos_embed.value.data()[t * D + j] = mean;
        }
    }
}

// True when a backbone of config A extends one of config B: the same blocks, widths, cameras,
// proprio input and LoRA, with a text slot at least as long and either B's CLS queries or none.
// The weights of a B backbone then carry over to an A backbone (copy_backbone_prefix).
template <class A, class B>
constexpr bool backbone_extends() {
    using BA = backbone<A>;
    using BB = backbone<B>;
    return A::dim == B::dim && A::n_heads == B::n_heads && A::mlp_dim == B::mlp_dim && A::n_blocks == B::n_blocks &&
           A::text_tokens >= B::text_tokens && (A::n_cls == 0 || (A::n_cls == B::n_cls && A::cls_repeat == B::cls_repeat)) &&
           A::wrist == B::wrist && A::tied_lm_head == B::tied_lm_head && std::is_same_v<typename A::act, typename B::act> &&
           A::image_size == B::image_size && A::patch == B::patch && A::proprio_dim == B::proprio_dim &&
           BA::proprio_in == BB::proprio_in && BA::lora.rank == BB::lora.rank && BA::lora.alpha == BB::lora.alpha &&
           BA::lora.rslora == BB::lora.rslora;
}

// Copies a pretrained backbone src into dst, which extends it (backbone_extends): a longer text
// slot, no CLS queries, a larger vocabulary (a VLM whose vocabulary gains action tokens and
// whose text slot gains action positions). Every parameter of the same name and size is copied;
// the text embedding and an untied LM head get src's rows 0 .. V_src - 1 (dst's vocabulary
// starts with src's words: the caller's word ids must agree); pos_embed is copied per token
// range, the first src text positions into the first dst text positions. What dst has beyond src
// (the later text positions, the extra vocabulary rows) stays as initialised; src's CLS query and
// position are dropped when dst has none. Frozen flags and grads of dst are kept.
template <class DstCfg, class SrcCfg>
void copy_backbone_prefix(backbone<DstCfg>& dst, const backbone<SrcCfg>& src) {
    static_assert(backbone_extends<DstCfg, SrcCfg>(),
                  "copy_backbone_prefix: the destination config does not extend the source's (blocks, widths, cameras, "
                  "proprio and LoRA equal; text slot >= the source's; the source's CLS queries or none)");
    using BD = backbone<DstCfg>;
    using BS = backbone<SrcCfg>;
    constexpr std::size_t D = BD::D;
    const std::size_t vs = src.vocab_size();
    VLAT_CHECK(dst.vocab_size() >= vs, "copy_backbone_prefix: the destination's vocabulary has "
                                           << dst.vocab_size() << " rows, fewer than the source's " << vs);
    const std::size_t vd = dst.vocab_size();
    detail::copy_params_by_name(dst, src, [&](std::string_view n, const detail::param_view* v, std::size_t size) -> std::size_t {
        VLAT_CHECK(v, "copy_backbone_prefix: source has no parameter '" << n << "'");
        if (n == "text_embed.weight" || n == "lm_head.weight") {
            VLAT_CHECK(v->size == vs * D && size == vd * D, "copy_backbone_prefix: '" << n << "' has " << size << " values, the source's "
                                                                                       << v->size << ", for vocabularies of " << vd
                                                                                       << " and " << vs << " rows of " << D);
            return vs * D;  // the source's rows; the destination's later rows as initialised
        }
        VLAT_CHECK(v->size == size, "copy_backbone_prefix: '" << n << "' has " << size << " values, the source's " << v->size);
        return size;
    });
    constexpr token_layout ld = BD::layout(), ls = BS::layout();
    auto copy_rows = [&](std::size_t d, std::size_t s, std::size_t n) {
        std::copy_n(src.pos_embed.value.data() + s * D, n * D, dst.pos_embed.value.data() + d * D);
    };
    copy_rows(ld.image.begin, ls.image.begin, ld.image.size());
    copy_rows(ld.wrist.begin, ls.wrist.begin, ld.wrist.size());
    copy_rows(ld.proprio.begin, ls.proprio.begin, ld.proprio.size());
    copy_rows(ld.text.begin, ls.text.begin, ls.text.size());
    copy_rows(ld.cls.begin, ls.cls.begin, ld.cls.size());
}


}  // namespace vlat::policies
