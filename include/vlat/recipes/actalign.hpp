// vlat/recipes/actalign.hpp -- ActAlign: action-aware representation alignment of the backbone's
// CLS states through the flow head's own action decoder.
//
// Model (per sample; B samples, C chunk steps, D backbone width, Dh flow-head width, A actions):
//   the backbone carries C CLS tokens (Cfg::n_cls * cls_repeat == C: the CLS query repeated to the
//   chunk length, copies told apart by their positions); h_cls = final-normed last-layer states of
//   those C tokens, (B*C, D), CLS token k paired with chunk step k.
//   z = W h_cls + b                          (B*C, Dh)   align_proj, the projection into the
//                                                        head's action-aware latent space
//   y = f(z)                                 (B*C, A)    f = the flow head's decoder (shared)
//                                                        or a second decoder of the same type
//   L_align = mean over (B, C, A) of (y - a)^2           a = the normalized target chunk
//   L = L_flow + lambda L_align, lambda = 0.1.
// Which module is shared: the flow head's `decoder` member, the row-wise module that turns the
// velocity network's last hidden state (width Dh) into the A-dim output: final_norm ->
// action_decoder.layer1 -> ReLU -> action_decoder.layer2 with heads::flow_mlp_decoder (the
// configuration the paper describes: a diffusion head whose output goes through a two-layer MLP
// action decoder, GR00T's layout), or final_norm -> action_out_proj with the pi0-style
// flow_action_decoder. The paper's f_phi' is exactly this decoder: the alignment branch feeds the
// projected CLS states into it, so both branches decode through one action-aware latent space;
// its parameter gradients are the sum of both losses' gradients. With share_decoder = false the
// branch gets its own decoder ("align_decoder.*", same type, trained by L_align only); with
// align = false the model is the plain flow policy on the same backbone (Table 5's baseline).
// The gradient of L_align enters the backbone at the CLS rows of its output, added to the head's
// cross-attention gradient, and one backbone backward carries both.
//
// Inference: `policy` is an ordinary policy<Backbone, Head>; the alignment module (align_proj,
// align_decoder) is never called by predict/act and is not saved by save_policy(model.policy),
// so ActAlign costs nothing at inference.
//
// Parameters: "backbone.*", "head.*" (the policy's names), "align_proj.{weight,bias}", and
// "align_decoder.*" only when share_decoder is false (set cfg before building an optimizer).
#pragma once

#include <cstddef>
#include <cstring>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/tokenizer.hpp"

namespace vlat::recipes {

using policies::backbone;
using policies::policy;
using policies::word_tokenizer;


struct actalign_config {
    bool align = true;          // L_align on
    bool share_decoder = true;  // decode through the flow head's decoder (else a separate one)
    float lambda = 0.1f;        // weight of L_align
};

template <class Policy>
struct actalign {
    using policy_t = Policy;
    using head_t = typename Policy::head_t;
    using backbone_t = typename Policy::backbone_t;
    using decoder_t = typename head_t::decoder_t;
    static constexpr std::size_t D = Policy::D, T = Policy::T, C = Policy::C, A = Policy::A;
    static constexpr std::size_t Dh = head_t::width;
    static_assert(backbone_t::n_cls_tokens == C,
                  "actalign: the backbone's CLS tokens (n_cls * cls_repeat) must equal the chunk length");
    static_assert(decoder_t::in_dim == Dh && decoder_t::out_dim == A, "actalign: the head's decoder must map Dh -> A");

    Policy policy;
    linear<D, Dh> align_proj;  // W, b
    decoder_t align_decoder;   // used only with share_decoder = false
    actalign_config cfg;

    actalign() = default;
    explicit actalign(word_tokenizer tok, actalign_config c = {}) : policy(std::move(tok)), cfg(c) {}

    void init(rng& r) {
        policy.init(r);
        align_proj.init(r);
        align_decoder.init(r);
    }

    template <class F>
    void visit_params(F&& f) {
        policy.visit_params(f);
        visit_prefixed("align_proj", align_proj, f);
        if (!cfg.share_decoder) visit_prefixed("align_decoder", align_decoder, f);
    }

    struct losses {
        float flow = 0, align = 0;  // L_flow, L_align (align = 0 when off)
        float total = 0;            // L_flow + lambda L_align
    };

    // Forward, both losses, backward; parameter gradients ACCUMULATE (zero_grad first).
    losses loss_and_backward(const typename Policy::batch& b, workspace& ws, rng& r) { return run(b, ws, r, true); }
    // Both losses without gradients.
    losses eval_losses(const typename Policy::batch& b, workspace& ws, rng& r) { return run(b, ws, r, false); }

    // h_cls rows of the backbone output: (B*C, D), row b*C + k = CLS token k of sequence b.
    static void gather_cls(matrix_view<const float, D> out, std::size_t B, matrix_view<float, D> h) {
        constexpr auto lay = backbone_t::layout();
        VLAT_CHECK(out.rows() == B * T && h.rows() == B * C,
                   "actalign::gather_cls: out has " << out.rows() << " rows (need " << B * T << "), h has " << h.rows()
                                                    << " (need " << B * C << ")");
        for (std::size_t bi = 0; bi < B; ++bi)
            for (std::size_t k = 0; k < C; ++k)
                std::memcpy(h.row(bi * C + k), out.row(backbone_t::row(bi, lay.cls.begin + k)), D * sizeof(float));
    }

private:
    losses run(const typename Policy::batch& b, workspace& ws, rng& r, bool back) {
        workspace_scope scope(ws);
        const std::size_t B = b.size;
        typename backbone_t::cache c;
        policy.backbone.forward(policy.backbone_input(b), c, ws);
        matrix_view<const float, A> target{b.actions.data(), B * C};
        typename head_t::cache hc;
        losses L;
        L.flow = policy.head.loss(c.out, target, hc, ws, r);
        L.total = L.flow;
        auto dcond = ws.alloc_matrix<float, D>(B * T);
        if (back) {
            std::memset(dcond.data(), 0, dcond.size() * sizeof(float));
            policy.head.backward(hc, dcond, ws);
        }
        if (cfg.align) {
            decoder_t& dec = cfg.share_decoder ? policy.head.decoder : align_decoder;
            auto h = ws.alloc_matrix<float, D>(B * C);
            gather_cls(c.out, B, h);
            auto z = ws.alloc_matrix<float, Dh>(B * C);
            typename linear<D, Dh>::cache pc;
            align_proj.forward(h, z, pc, ws);
            auto y = ws.alloc_matrix<float, A>(B * C);
            typename decoder_t::cache dc;
            dec.forward(z, y, dc, ws);
            auto dy = ws.alloc_matrix<float, A>(B * C);
            L.align = heads::regression_loss(heads::regression_loss_kind::mse, {y.data(), y.size()},
                                             {target.data(), target.rows() * A}, {dy.data(), dy.size()});
            L.total = L.flow + cfg.lambda * L.align;
            if (back) {
                for (std::size_t i = 0; i < dy.size(); ++i) dy.data()[i] *= cfg.lambda;
                auto dz = ws.alloc_matrix<float, Dh>(B * C);
                dec.backward(dc, dy, dz, ws);
                auto dh = ws.alloc_matrix<float, D>(B * C);
                align_proj.backward(pc, dz, dh, ws);
                constexpr auto lay = backbone_t::layout();
                for (std::size_t bi = 0; bi < B; ++bi)
                    for (std::size_t k = 0; k < C; ++k) {
                        float* d = dcond.row(backbone_t::row(bi, lay.cls.begin + k));
                        const float* g = dh.row(bi * C + k);
                        for (std::size_t j = 0; j < D; ++j) d[j] += g[j];
                    }
            }
        }
        if (back) policy.backbone.backward(c, dcond, ws);
        return L;
    }
};

}  // namespace vlat::recipes
