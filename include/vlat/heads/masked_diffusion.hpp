// vlat/heads/masked_diffusion.hpp -- masked discrete diffusion over action tokens (DIVA, LLaDA).
//
// A codec maps a chunk (C, A) to L token ids over a vocabulary of V (bin_codec: OpenVLA bins, one
// token per value; action_tokenizer: DIVA's VQ tokens). A bidirectional transformer reads
//   [cond_proj(cond_1 .. cond_Ncond); token_embed(x_1) + pos_1 .. token_embed(x_L) + pos_L]
// (x_i = V is the MASK token) and predicts logits (L, V) = lm_head(final_norm(h_action)).
// Training (LLaDA forward_process and loss, GUIDELINES.md):
//   per sample t ~ U(0, 1), p = (1 - eps) t + eps (eps = 1e-3); every token masked independently
//   with probability p; loss = sum over masked tokens of CE / p, divided by B * L (all tokens).
// Inference: all L tokens masked, then heads/masked_decoding.hpp (PD, STU with linear or MaskGIT
// cosine schedule, SGU with G groups; DIVA: L = 8, G = 4), then codec.decode. With a temperature
// > 0 the Gumbel seed is drawn from the rng given to predict(), so a seed fixes the output.
// Names: "cond_proj.*", "token_embed.weight" ((V + 1, D), row V = MASK), "pos_embed" (L, D),
// "blocks.<i>.*", "final_norm.*", "lm_head.*", and "codec.*" when the codec has parameters
// (action_tokenizer; freeze them to keep a pre-trained tokenizer fixed).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/heads/masked_decoding.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/transformer_block.hpp"

namespace vlat::heads {

// chunk (C, A) <-> L token ids over V.
template <class T>
concept action_codec = requires {
    { T::num_tokens } -> std::convertible_to<std::size_t>;
    { T::vocab_size } -> std::convertible_to<std::size_t>;
    { T::chunk_len } -> std::convertible_to<std::size_t>;
    { T::action_dim } -> std::convertible_to<std::size_t>;
} && requires(const T& t, matrix_view<const float, T::action_dim> chunk, std::span<std::int32_t> ids,
              std::span<const std::int32_t> cids, matrix_view<float, T::action_dim> out, workspace& ws) {
    t.encode(chunk, ids, ws);
    t.decode(cids, out, ws);
};

// OpenVLA bins as a codec: token c * A + a is the bin of value (c, a); L = C * A, V = 256.
template <std::size_t C, std::size_t A>
struct bin_codec {
    static constexpr std::size_t num_tokens = C * A, vocab_size = uniform_bins::num_classes;
    static constexpr std::size_t chunk_len = C, action_dim = A;
    void encode(matrix_view<const float, A> chunk, std::span<std::int32_t> ids, workspace&) const {
        VLAT_CHECK(chunk.rows() == C && ids.size() == C * A, "bin_codec::encode: chunk rows " << chunk.rows() << ", ids "
                                                                                              << ids.size());
        for (std::size_t c = 0; c < C; ++c)
            for (std::size_t a = 0; a < A; ++a) ids[c * A + a] = uniform_bins::encode(chunk(c, a));
    }
    void decode(std::span<const std::int32_t> ids, matrix_view<float, A> chunk, workspace&) const {
        VLAT_CHECK(chunk.rows() == C && ids.size() == C * A, "bin_codec::decode: chunk rows " << chunk.rows() << ", ids "
                                                                                              << ids.size());
        for (std::size_t c = 0; c < C; ++c)
            for (std::size_t a = 0; a < A; ++a) chunk(c, a) = uniform_bins::decode(ids[c * A + a]);
    }
};

template <std::size_t CondDim, class Codec, std::size_t D = 64, std::size_t Heads = 4, std::size_t MlpDim = 4 * D,
          std::size_t Blocks = 2>
    requires action_codec<Codec>
struct masked_diffusion_head {
    using scalar = float;
    static constexpr std::size_t chunk_len = Codec::chunk_len;
    static constexpr std::size_t action_dim = Codec::action_dim;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr std::size_t L = Codec::num_tokens;
    static constexpr std::size_t V = Codec::vocab_size;
    static constexpr std::int32_t mask_id = static_cast<std::int32_t>(V);
    static constexpr std::size_t C = chunk_len, A = action_dim;

    using block_t = transformer_block<block_config<D, Heads, MlpDim, gelu_tanh>>;

    linear<CondDim, D> cond_proj;
    embedding<V + 1, D> token_embed;
    param<float, L, D> pos_embed;
    std::array<block_t, Blocks> blocks;
    layer_norm<D> final_norm;
    linear<D, V> lm_head;
    Codec codec;
    float mask_eps = 1e-3f;      // LLaDA's eps
    decode_options decoding{};   // default: SGU with G = 4

    struct net_cache {
        typename linear<CondDim, D>::cache cp;
        typename embedding<V + 1, D>::cache emb;
        std::array<typename block_t::cache, Blocks> blk;
        typename layer_norm<D>::cache fn;
        typename linear<D, V>::cache head;
        std::size_t B = 0, n_cond = 0;
    };
    struct cache {
        net_cache net;
        matrix_view<const float, V> dlogits;  // (B * L, V), workspace
    };

    void init(rng& r) {
        cond_proj.init(r);
        token_embed.init(r);
        r.fill_normal(pos_embed.value.span(), 0.f, 0.02f);
        for (auto& b : blocks) b.init(r);
        lm_head.init(r);
    }
    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("cond_proj", cond_proj, f);
        visit_prefixed("token_embed", token_embed, f);
        f("pos_embed", pos_embed);
        for (std::size_t i = 0; i < Blocks; ++i) visit_prefixed("blocks." + std::to_string(i), blocks[i], f);
        visit_prefixed("final_norm", final_norm, f);
        visit_prefixed("lm_head", lm_head, f);
        if constexpr (parameterized<Codec>) visit_prefixed("codec", codec, f);  // a learned tokenizer
    }

    // cond (B * n_cond, CondDim), ids (B * L) with MASK = V -> logits (B * L, V).
    void logits(matrix_view<const float, CondDim> cond, std::span<const std::int32_t> ids, batch_dims bd,
                matrix_view<float, V> z, net_cache& nc, workspace& ws) const {
        const std::size_t T = bd.n_cond + L, n = bd.B * T;
        VLAT_CHECK(ids.size() == bd.B * L && z.rows() == bd.B * L,
                   "masked_diffusion_head: " << ids.size() << " ids and " << z.rows() << " logit rows for batch " << bd.B
                                             << " x " << L << " tokens");
        auto pc = ws.alloc_matrix<float, D>(cond.rows());
        cond_proj.forward(cond, pc, nc.cp, ws);
        auto te = ws.alloc_matrix<float, D>(bd.B * L);
        token_embed.forward(ids, te, nc.emb, ws);
        auto x = ws.alloc_matrix<float, D>(n);
        for (std::size_t b = 0; b < bd.B; ++b) {
            for (std::size_t i = 0; i < bd.n_cond; ++i)
                for (std::size_t j = 0; j < D; ++j) x(b * T + i, j) = pc(b * bd.n_cond + i, j);
            for (std::size_t i = 0; i < L; ++i)
                for (std::size_t j = 0; j < D; ++j) x(b * T + bd.n_cond + i, j) = te(b * L + i, j) + pos_embed.value[i * D + j];
        }
        typename block_t::context ctx;
        ctx.batch = bd.B;
        matrix_view<const float, D> cur = x;
        for (std::size_t i = 0; i < Blocks; ++i) {
            auto out = ws.alloc_matrix<float, D>(n);
            blocks[i].forward(cur, ctx, out, nc.blk[i], ws);
            cur = out;
        }
        auto act = ws.alloc_matrix<float, D>(bd.B * L);
        for (std::size_t b = 0; b < bd.B; ++b)
            for (std::size_t i = 0; i < L; ++i)
                for (std::size_t j = 0; j < D; ++j) act(b * L + i, j) = cur(b * T + bd.n_cond + i, j);
        auto hn = ws.alloc_matrix<float, D>(bd.B * L);
        final_norm.forward(act, hn, nc.fn, ws);
        lm_head.forward(hn, z, nc.head, ws);
        nc.B = bd.B;
        nc.n_cond = bd.n_cond;
    }

    // dz (B * L, V) -> dcond (B * n_cond, CondDim) overwritten (skipped without data); params +=.
    void logits_backward(const net_cache& nc, matrix_view<const float, V> dz, matrix_view<float, CondDim> dcond,
                         workspace& ws) {
        workspace_scope scope(ws);
        const std::size_t B = nc.B, T = nc.n_cond + L, n = B * T;
        auto dhn = ws.alloc_matrix<float, D>(B * L);
        lm_head.backward(nc.head, dz, dhn, ws);
        auto dact = ws.alloc_matrix<float, D>(B * L);
        final_norm.backward(nc.fn, dhn, dact, ws);
        auto dh = ws.alloc_matrix<float, D>(n);
        for (std::size_t i = 0; i < n * D; ++i) dh.data()[i] = 0.f;
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t i = 0; i < L; ++i)
                for (std::size_t j = 0; j < D; ++j) dh(b * T + nc.n_cond + i, j) = dact(b * L + i, j);
        auto dprev = ws.alloc_matrix<float, D>(n);
        for (std::size_t i = Blocks; i-- > 0;) {
            blocks[i].backward(nc.blk[i], dh, dprev, typename block_t::context_grad{}, ws);
            for (std::size_t k = 0; k < n * D; ++k) dh.data()[k] = dprev.data()[k];
        }
        auto dte = ws.alloc_matrix<float, D>(B * L);
        auto dpc = ws.alloc_matrix<float, D>(B * nc.n_cond);
        for (std::size_t b = 0; b < B; ++b) {
            for (std::size_t i = 0; i < nc.n_cond; ++i)
                for (std::size_t j = 0; j < D; ++j) dpc(b * nc.n_cond + i, j) = dh(b * T + i, j);
            for (std::size_t i = 0; i < L; ++i)
                for (std::size_t j = 0; j < D; ++j) {
                    const float g = dh(b * T + nc.n_cond + i, j);
                    dte(b * L + i, j) = g;
                    if (!pos_embed.frozen) pos_embed.grad[i * D + j] += g;
                }
        }
        token_embed.backward(nc.emb, dte, ws);
        cond_proj.backward(nc.cp, dpc, dcond, ws);
    }

    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng& r) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "masked_diffusion_head::loss");
        auto x0 = ws.alloc_span<std::int32_t>(bd.B * L);
        auto xt = ws.alloc_span<std::int32_t>(bd.B * L);
        auto labels = ws.alloc_span<std::int32_t>(bd.B * L);
        auto w = ws.alloc_span<float>(bd.B * L);
        for (std::size_t b = 0; b < bd.B; ++b) {
            codec.encode(target.middle_rows(b * C, C), x0.subspan(b * L, L), ws);
            const double p = (1.0 - mask_eps) * r.uniform_d() + mask_eps;
            for (std::size_t i = 0; i < L; ++i) {
                const std::size_t k = b * L + i;
                const bool masked = r.uniform_d() < p;
                xt[k] = masked ? mask_id : x0[k];
                labels[k] = masked ? x0[k] : ignore_index;
                w[k] = static_cast<float>(1.0 / p);
            }
        }
        auto z = ws.alloc_matrix<float, V>(bd.B * L);
        logits(cond, xt, bd, z, c.net, ws);
        auto dz = ws.alloc_matrix<float, V>(bd.B * L);
        c.dlogits = dz;
        return cross_entropy_rows(z, labels, w, dz, double(bd.B * L));
    }
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, V>(c.dlogits.rows());
        for (std::size_t i = 0; i < d.size(); ++i) d.data()[i] = scale * c.dlogits.data()[i];
        logits_backward(c.net, d, dcond, ws);
    }

    // Decodes the L tokens of every sample with `opt`; tokens (B * L) out; step_of (B * L,
    // optional) records when each token was committed. Returns the model calls per sample.
    std::size_t decode_tokens(matrix_view<const float, CondDim> cond, std::size_t B, std::span<std::int32_t> tokens,
                              const decode_options& opt, workspace& ws, std::span<std::int32_t> step_of = {}) const {
        VLAT_CHECK(B > 0 && cond.rows() % B == 0 && tokens.size() == B * L,
                   "masked_diffusion_head::decode_tokens: cond rows " << cond.rows() << ", batch " << B << ", tokens "
                                                                      << tokens.size());
        const std::size_t n_cond = cond.rows() / B;
        std::size_t calls = 0;
        for (std::size_t b = 0; b < B; ++b) {
            auto tok = tokens.subspan(b * L, L);
            for (auto& t : tok) t = mask_id;
            const auto cb = cond.middle_rows(b * n_cond, n_cond);
            auto fn = [&](std::span<const std::int32_t> ids, dmatrix_view<float> out) {
                workspace_scope s(ws);
                net_cache nc;
                logits(cb, ids, {1, n_cond}, matrix_view<float, V>(out), nc, ws);
            };
            calls = masked_decode(tok, V, mask_id, fn, opt, ws, step_of.empty() ? step_of : step_of.subspan(b * L, L));
        }
        return calls;
    }
    void predict_with(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, const decode_options& opt,
                      workspace& ws) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "masked_diffusion_head::predict");
        workspace_scope scope(ws);
        auto tok = ws.alloc_span<std::int32_t>(bd.B * L);
        decode_tokens(cond, bd.B, tok, opt, ws);
        for (std::size_t b = 0; b < bd.B; ++b) codec.decode(tok.subspan(b * L, L), chunk.middle_rows(b * C, C), ws);
    }
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng& r) const {
        decode_options opt = decoding;
        if (opt.temperature > 0.f) opt.seed = r.next();
        predict_with(cond, chunk, opt, ws);
    }
};

}  // namespace vlat::heads
