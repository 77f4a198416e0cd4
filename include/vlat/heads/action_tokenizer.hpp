// vlat/heads/action_tokenizer.hpp -- DIVA's discrete action tokenizer: a VQ-VAE over a chunk.
//
// DIVA Sec. 3.3: the chunk is segmented in time, augmented with time and action-type
// embeddings, encoded by convolutions into one latent per segment, quantized by nearest-code
// lookup, and decoded by convolutions back to the chunk. Here, for a chunk x (C, A) with
// L segments of S = C / L steps:
//   h_c   = sum_a x_{c,a} type_a + time_c                 action_type_embed (H, A), time_embed (C, H)
//   h     = gelu(enc_conv1(h))                             conv1d H -> H, kernel 3, padding 1
//   z_l   = enc_conv2(h)                                   conv1d H -> Dz, kernel S, stride S: (L, Dz)
//   z_q   = vq(z), ids = argmin ||z - e_k||                vq_codebook<K, Dz> (straight-through)
//   g     = gelu(dec_expand(z_q)) as (C, H)                linear Dz -> S H: latent l -> its S steps
//   g     = gelu(dec_conv(g))                              conv1d H -> H, kernel 3, padding 1
//   x_hat = dec_out(g)                                     linear H -> A
//   loss  = MSE(x_hat, x) + ||sg(z) - e||^2 + beta ||z - sg(e)||^2   (VQ-VAE; DIVA Eq. 4)
// encode(chunk) -> L ids; decode(ids) -> chunk (a codec for masked_diffusion_head).
// decode_latents / decode_latents_backward expose the decoder alone (DIVA's latent decoder D_lat).
// DIVA's defaults: L = 8 tokens per chunk.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/heads/vq_codebook.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/linear.hpp"

namespace vlat::heads {

template <std::size_t C, std::size_t A, std::size_t L, std::size_t K = 256, std::size_t Dz = 32, std::size_t H = 64>
struct action_tokenizer {
    static_assert(L >= 1 && C % L == 0, "action_tokenizer: the chunk length must be a multiple of the token count");
    static constexpr std::size_t S = C / L;  // time steps per token
    using scalar = float;
    static constexpr std::size_t chunk_len = C, action_dim = A;
    static constexpr std::size_t num_tokens = L, vocab_size = K, latent_dim = Dz;

    linear<A, H, false> action_type_embed;  // weight (H, A): column a is the type embedding of dim a
    param<float, C, H> time_embed;
    conv1d<H, H, 3, 1, 1> enc_conv1;
    conv1d<H, Dz, S, S, 0> enc_conv2;
    vq_codebook<K, Dz> vq;
    linear<Dz, S * H> dec_expand;
    conv1d<H, H, 3, 1, 1> dec_conv;
    linear<H, A> dec_out;
    // Autoencoder warm-up: z_q = z (ids still reported, no VQ loss terms); gradients then flow
    // exactly, which is also how the encoder's backward is checked by finite differences.
    bool bypass_quantizer = false;

    struct cache {
        typename linear<A, H, false>::cache type;
        typename conv1d<H, H, 3, 1, 1>::cache e1;
        typename conv1d<H, Dz, S, S, 0>::cache e2;
        typename vq_codebook<K, Dz>::cache q;
        typename linear<Dz, S * H>::cache dx;
        typename conv1d<H, H, 3, 1, 1>::cache dc;
        typename linear<H, A>::cache dout;
        matrix_view<const float, H> e1_pre, dx_pre, dc_pre;  // pre-activations
        const float* drecon = nullptr;                       // (B C A) d MSE / d x_hat
        std::size_t B = 0;
    };
    struct loss_terms {
        float recon = 0, codebook = 0, commitment = 0;
        float total = 0;  // recon + codebook + beta * commitment
    };

    void init(rng& r) {
        action_type_embed.init(r);
        r.fill_normal(time_embed.value.span(), 0.f, 0.1f);
        enc_conv1.init(r);
        enc_conv2.init(r);
        vq.init_uniform(r);
        dec_expand.init(r);
        dec_conv.init(r);
        dec_out.init(r);
    }
    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("action_type_embed", action_type_embed, f);
        f("time_embed", time_embed);
        visit_prefixed("encoder.conv1", enc_conv1, f);
        visit_prefixed("encoder.conv2", enc_conv2, f);
        visit_prefixed("vq", vq, f);
        visit_prefixed("decoder.expand", dec_expand, f);
        visit_prefixed("decoder.conv", dec_conv, f);
        visit_prefixed("decoder.out", dec_out, f);
    }

    // x: (B*C, A) -> z: (B*L, Dz) latents before quantization.
    void encode_latents(matrix_view<const float, A> x, std::size_t B, matrix_view<float, Dz> z, cache& c, workspace& ws) const {
        auto h0 = ws.alloc_matrix<float, H>(B * C);
        action_type_embed.forward(x, h0, c.type, ws);
        for (std::size_t r = 0; r < B * C; ++r)
            for (std::size_t j = 0; j < H; ++j) h0(r, j) += time_embed.value[(r % C) * H + j];
        auto pre = ws.alloc_matrix<float, H>(B * C);
        enc_conv1.forward(h0, B, pre, c.e1, ws);
        auto h1 = ws.alloc_matrix<float, H>(B * C);
        gelu_erf::forward(pre.data(), h1.data(), B * C * H);
        enc_conv2.forward(h1, B, z, c.e2, ws);
        c.e1_pre = pre;
        c.B = B;
    }
    // zq: (B*L, Dz) -> x_hat: (B*C, A).
    void decode_latents(matrix_view<const float, Dz> zq, matrix_view<float, A> xhat, cache& c, workspace& ws) const {
        const std::size_t B = zq.rows() / L;
        auto pre1 = ws.alloc_matrix<float, S * H>(B * L);
        dec_expand.forward(zq, pre1, c.dx, ws);
        // (B*L, S*H) row-major is (B*C, H) row-major: latent l fills steps l S .. l S + S - 1.
        matrix_view<const float, H> pre1_steps(pre1.data(), B * C);
        auto g1 = ws.alloc_matrix<float, H>(B * C);
        gelu_erf::forward(pre1.data(), g1.data(), B * C * H);
        auto pre2 = ws.alloc_matrix<float, H>(B * C);
        dec_conv.forward(g1, B, pre2, c.dc, ws);
        auto g2 = ws.alloc_matrix<float, H>(B * C);
        gelu_erf::forward(pre2.data(), g2.data(), B * C * H);
        dec_out.forward(g2, xhat, c.dout, ws);
        c.dx_pre = pre1_steps;
        c.dc_pre = pre2;
    }

    // Training forward on chunks x: (B*C, A); ids (B*L) receive the tokens.
    loss_terms forward(matrix_view<const float, A> x, std::span<std::int32_t> ids, cache& c, workspace& ws) const {
        VLAT_CHECK(x.rows() > 0 && x.rows() % C == 0, "action_tokenizer: " << x.rows() << " rows, not a multiple of C = " << C);
        const std::size_t B = x.rows() / C;
        VLAT_CHECK(ids.size() == B * L, "action_tokenizer: ids has " << ids.size() << " entries, need " << B * L);
        auto z = ws.alloc_matrix<float, Dz>(B * L);
        encode_latents(x, B, z, c, ws);
        auto zq = ws.alloc_matrix<float, Dz>(B * L);
        auto vl = vq.forward(z, zq, ids, c.q, ws);
        if (bypass_quantizer) {
            for (std::size_t i = 0; i < B * L * Dz; ++i) zq.data()[i] = z.data()[i];
            vl = {};
        }
        auto xhat = ws.alloc_matrix<float, A>(B * C);
        decode_latents(zq, xhat, c, ws);
        float* t = ws.alloc<float>(B * C * A);
        copy_rows(x, t);
        float* d = ws.alloc<float>(B * C * A);
        loss_terms l;
        l.recon = regression_loss(regression_loss_kind::mse, {xhat.data(), B * C * A}, {t, B * C * A}, {d, B * C * A});
        l.codebook = vl.codebook;
        l.commitment = vl.commitment;
        l.total = l.recon + vl.total;
        c.drecon = d;
        return l;
    }
    // Backward of decode_latents: dxhat (B*C, A) -> dzq (B*L, Dz) overwritten (skipped without
    // data); ACCUMULATES into the decoder's parameter grads. c is the cache decode_latents filled.
    void decode_latents_backward(const cache& c, matrix_view<const float, A> dxhat, matrix_view<float, Dz> dzq,
                                 workspace& ws) {
        VLAT_CHECK(dxhat.rows() == c.dc_pre.rows() && dxhat.rows() % C == 0,
                   "action_tokenizer::decode_latents_backward: dxhat has " << dxhat.rows() << " rows, the cache "
                                                                           << c.dc_pre.rows());
        workspace_scope scope(ws);
        const std::size_t n = dxhat.rows(), B = n / C;
        auto dg2 = ws.alloc_matrix<float, H>(n);
        dec_out.backward(c.dout, dxhat, dg2, ws);
        gelu_erf::backward(c.dc_pre.data(), dg2.data(), dg2.data(), n * H);
        auto dg1 = ws.alloc_matrix<float, H>(n);
        dec_conv.backward(c.dc, dg2, dg1, ws);
        gelu_erf::backward(c.dx_pre.data(), dg1.data(), dg1.data(), n * H);
        dec_expand.backward(c.dx, matrix_view<const float, S * H>(dg1.data(), B * L), dzq, ws);
    }
    // Parameter grads += d total / d params (no input gradient: the chunk is data).
    void backward(const cache& c, workspace& ws) {
        workspace_scope scope(ws);
        const std::size_t B = c.B, n = B * C;
        auto dxhat = ws.alloc_matrix<float, A>(n);
        for (std::size_t i = 0; i < n * A; ++i) dxhat.data()[i] = c.drecon[i];
        auto dzq = ws.alloc_matrix<float, Dz>(B * L);
        decode_latents_backward(c, dxhat, dzq, ws);
        auto dz = ws.alloc_matrix<float, Dz>(B * L);
        if (bypass_quantizer)
            for (std::size_t i = 0; i < B * L * Dz; ++i) dz.data()[i] = dzq.data()[i];
        else
            vq.backward(c.q, dzq, dz);  // straight-through + codebook/commitment terms
        auto dh1 = ws.alloc_matrix<float, H>(n);
        enc_conv2.backward(c.e2, dz, dh1, ws);
        gelu_erf::backward(c.e1_pre.data(), dh1.data(), dh1.data(), n * H);
        auto dh0 = ws.alloc_matrix<float, H>(n);
        enc_conv1.backward(c.e1, dh1, dh0, ws);
        for (std::size_t r = 0; r < n; ++r)
            for (std::size_t j = 0; j < H; ++j) time_embed.grad[(r % C) * H + j] += dh0(r, j);
        action_type_embed.backward(c.type, dh0, {}, ws);
    }
    // Codebook buffers after a training step (usage EMA, EMA codes, dead-code restart).
    std::size_t update(const cache& c, rng& r) { return vq.update(c.q, r); }

    // Codec interface. chunk: (C, A) -> ids (L).
    void encode(matrix_view<const float, A> chunk, std::span<std::int32_t> ids, workspace& ws) const {
        VLAT_CHECK(chunk.rows() == C && ids.size() == L,
                   "action_tokenizer::encode: chunk rows " << chunk.rows() << " (need " << C << "), ids " << ids.size());
        workspace_scope scope(ws);
        cache c;
        auto z = ws.alloc_matrix<float, Dz>(L);
        encode_latents(chunk, 1, z, c, ws);
        auto zq = ws.alloc_matrix<float, Dz>(L);
        vq.nearest(z, ids, zq, ws);
    }
    // ids (B*L) -> chunk (B*C, A).
    void decode(std::span<const std::int32_t> ids, matrix_view<float, A> chunk, workspace& ws) const {
        VLAT_CHECK(ids.size() % L == 0 && chunk.rows() == ids.size() / L * C,
                   "action_tokenizer::decode: " << ids.size() << " ids for " << chunk.rows() << " chunk rows");
        workspace_scope scope(ws);
        cache c;
        auto zq = ws.alloc_matrix<float, Dz>(ids.size());
        vq.lookup(ids, zq);
        decode_latents(zq, chunk, c, ws);
    }
    // Mean squared reconstruction error of decode(encode(x)) over chunks x: (B*C, A).
    double reconstruction_error(matrix_view<const float, A> x, workspace& ws) const {
        VLAT_CHECK(x.rows() % C == 0, "action_tokenizer::reconstruction_error: " << x.rows() << " rows");
        workspace_scope scope(ws);
        const std::size_t B = x.rows() / C;
        auto ids = ws.alloc_span<std::int32_t>(L);
        auto y = ws.alloc_matrix<float, A>(C);
        double se = 0;
        for (std::size_t b = 0; b < B; ++b) {
            encode(x.middle_rows(b * C, C), ids, ws);
            decode(ids, y, ws);
            for (std::size_t i = 0; i < C; ++i)
                for (std::size_t j = 0; j < A; ++j) se += (double(y(i, j)) - x(b * C + i, j)) * (double(y(i, j)) - x(b * C + i, j));
        }
        return B ? se / double(B * C * A) : 0.0;
    }
};

}  // namespace vlat::heads
