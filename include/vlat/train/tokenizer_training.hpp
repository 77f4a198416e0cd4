// vlat/train/tokenizer_training.hpp -- the cold start of a VQ action tokenizer (DIVA's stage 1).
//
// fit_action_tokenizer(tok, chunks, options, rng) trains a VQ-VAE over normalized action chunks:
//   1. `warmup` autoencoder steps with the quantizer bypassed (tok.bypass_quantizer = true);
//   2. k-means init of the codebook from the encoder's latents of (up to) max(64, 8 K / L) chunks;
//   3. VQ steps (AdamW, minibatches of `batch` chunks drawn with replacement, codebook updates by
//      tok.update) with dead-code restart, until the reconstruction MSE on a fixed subset of
//      `eval_chunks` chunks improves by less than `tol` (relative) between checks every
//      `check_every` steps (after `min_steps`), or `max_steps`.
// A frozen codebook (tok.vq.embed.frozen: codes fixed in advance) skips step 2 and is never
// restarted; the encoder and decoder learn around it.
// Tok is any tokenizer with the members of heads::action_tokenizer: chunk_len, action_dim,
// num_tokens, latent_dim, vocab_size, cache, forward / backward / update / encode / encode_latents
// / reconstruction_error, bypass_quantizer, vq (kmeans_init, cfg.dead_threshold) and visit_params.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/train/optim.hpp"

namespace vlat::train {

struct tokenizer_training {
    std::size_t batch = 32;           // chunks per step
    std::size_t warmup = 100;         // autoencoder steps (quantizer bypassed) before k-means init
    std::size_t min_steps = 400;      // VQ steps before convergence is tested
    std::size_t max_steps = 3000;     // VQ steps at most
    std::size_t check_every = 100;    // VQ steps between reconstruction checks
    double tol = 0.02;                // converged when the MSE improves by less than this fraction
    double lr = 1e-3;
    std::size_t eval_chunks = 256;    // fixed subset for the checks
    float dead_threshold = 0.1f;      // dead-code restart (vq_config)
};
struct tokenizer_report {
    std::size_t steps = 0;            // warm-up + VQ steps run
    bool converged = false;
    double mse = 0;                   // decode(encode(x)) MSE on every chunk
    double used_fraction = 0;         // codes used over all chunks / K
    std::vector<std::pair<std::size_t, double>> curve;  // (step, subset MSE)
};

// Trains tok on chunks (N*C, A) (normalized) and reports its reconstruction error.
template <class Tok>
tokenizer_report fit_action_tokenizer(Tok& tok, matrix_view<const float, Tok::action_dim> chunks, const tokenizer_training& o,
                                      rng& r) {
    constexpr std::size_t C = Tok::chunk_len, A = Tok::action_dim, L = Tok::num_tokens, Dz = Tok::latent_dim;
    VLAT_CHECK(chunks.rows() >= C && chunks.rows() % C == 0,
               "fit_action_tokenizer: chunks has " << chunks.rows() << " rows, not a positive multiple of C = " << C);
    VLAT_CHECK(o.batch > 0 && o.check_every > 0, "fit_action_tokenizer: batch and check_every must be > 0");
    const std::size_t N = chunks.rows() / C;
    tokenizer_report rep;
    std::vector<float> xb(o.batch * C * A);
    std::vector<std::int32_t> ids(o.batch * L);
    std::vector<float> sub;
    for (std::size_t i = 0; i < std::min(N, o.eval_chunks); ++i) {
        const std::size_t k = i * N / std::min(N, o.eval_chunks);
        sub.insert(sub.end(), chunks.row(k * C), chunks.row(k * C) + C * A);
    }
    const matrix_view<const float, A> subv(sub.data(), sub.size() / A);
    adamw opt(tok, adamw_config{.lr = o.lr, .weight_decay = 0.0});
    workspace ws;
    auto draw = [&] {
        for (std::size_t b = 0; b < o.batch; ++b) {
            const std::size_t k = std::size_t(r.below(N));
            std::memcpy(xb.data() + b * C * A, chunks.row(k * C), C * A * sizeof(float));
        }
    };
    auto step = [&] {
        draw();
        zero_grad(tok);
        ws.reset();
        typename Tok::cache c;
        tok.forward(matrix_view<const float, A>(xb.data(), o.batch * C), ids, c, ws);
        tok.backward(c, ws);
        opt.step(tok);
        if (!tok.bypass_quantizer) tok.update(c, r);
        ++rep.steps;
    };
    tok.bypass_quantizer = true;
    for (std::size_t s = 0; s < o.warmup; ++s) step();
    {
        // k-means init of the codebook from the latents of (up to) 64 K rows of chunks.
        const std::size_t n = std::min(N, std::max<std::size_t>(64, (8 * Tok::vocab_size + L - 1) / L));
        ws.reset();
        typename Tok::cache c;
        std::vector<float> x(n * C * A);
        for (std::size_t b = 0; b < n; ++b) std::memcpy(x.data() + b * C * A, chunks.row((b * N / n) * C), C * A * sizeof(float));
        auto z = ws.alloc_matrix<float, Dz>(n * L);
        tok.encode_latents(matrix_view<const float, A>(x.data(), n * C), n, z, c, ws);
        if (n * L >= Tok::vocab_size && !tok.vq.embed.frozen) tok.vq.kmeans_init(z, r);
    }
    tok.bypass_quantizer = false;
    tok.vq.cfg.dead_threshold = o.dead_threshold;
    double prev = tok.reconstruction_error(subv, ws);
    rep.curve.push_back({rep.steps, prev});
    for (std::size_t s = 1; s <= o.max_steps; ++s) {
        step();
        if (s % o.check_every == 0) {
            const double e = tok.reconstruction_error(subv, ws);
            rep.curve.push_back({rep.steps, e});
            if (s >= o.min_steps && e > (1.0 - o.tol) * prev) {
                rep.converged = true;
                break;
            }
            prev = std::min(prev, e);
        }
    }
    rep.mse = tok.reconstruction_error(chunks, ws);
    std::vector<char> used(Tok::vocab_size, 0);
    std::vector<std::int32_t> one(L);
    for (std::size_t k = 0; k < N; ++k) {
        tok.encode(chunks.middle_rows(k * C, C), one, ws);
        for (auto id : one) used[std::size_t(id)] = 1;
    }
    std::size_t nu = 0;
    for (char u : used) nu += u != 0;
    rep.used_fraction = double(nu) / double(Tok::vocab_size);
    return rep;
}

}  // namespace vlat::train
