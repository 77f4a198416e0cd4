// vlat/heads/vq_codebook.hpp -- vector quantization (VQ-VAE, van den Oord et al. 2017) and
// residual VQ, with the options of lucidrains/vector-quantize-pytorch (v1.31.0).
//
// Codebook e: (K, Dim). For latents z: (N, Dim):
//   id_n   = argmin_k ||z_n - e_k||^2, with ||z||^2 - 2 z.e_k + ||e_k||^2 (one GEMM z e^T;
//            kernels::nearest_code)
//   z_q    = e_{id}; straight-through: forward z_q, backward dz = dz_q (x + sg(q - x))
//   loss   = ||sg(z) - e||^2 / (N Dim)  (codebook; omitted when the codebook follows EMA)
//          + beta ||z - sg(e)||^2 / (N Dim)  (commitment)
// EMA option (decay, default 0.8 as upstream): n_k <- lerp(n_k, count_k, 1 - decay),
//   s_k <- lerp(s_k, sum of z assigned to k, 1 - decay), e_k = s_k / laplace(n)_k with
//   laplace(n)_k = (n_k + eps) / (sum n + K eps) * sum n, eps = 1e-5.
// Usage statistics: n_k (the same EMA of counts, kept whether or not the codebook is EMA-trained)
//   and, per batch, the code histogram p_k, used fraction and perplexity exp(-sum p log p).
// k-means++ init from a first batch (Arthur & Vassilvitskii 2007) then Lloyd iterations (upstream:
//   kmeans_iters = 10; empty clusters keep their previous mean).
// Dead-code restart: codes whose n_k < threshold are replaced by random vectors of the batch and
//   n_k is reset to the threshold (upstream threshold_ema_dead_code; README recommends 2).
// A frozen codebook (embed.frozen, e.g. rows of a language model's embedding table) never
//   changes: update() keeps only the usage statistics (no EMA codes, no restarts).
// Residual VQ (ResidualVQ): r_0 = z, z_q,i = Q_i(r_i), r_{i+1} = r_i - z_q,i; output sum z_q,i
//   with one straight-through over the sum; commitment of level i is on r_i (whose gradient with
//   respect to z is the identity, since the subtracted quantizations are constants).
// Parameter names: "_codebook.embed" (upstream stores (1, K, Dim); ours is (K, Dim)), residual:
// "layers.<i>._codebook.embed".
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <string>
#include <string_view>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/codebook.hpp"

namespace vlat::heads {

struct vq_config {
    float beta = 0.25f;           // commitment weight (VQ-VAE / UniVLA 0.25; upstream default 1.0)
    bool ema = false;             // codebook follows the EMA of assigned latents instead of its loss
    float decay = 0.8f;           // EMA decay (upstream default)
    float eps = 1e-5f;            // Laplace smoothing of cluster sizes
    float dead_threshold = 0.f;   // restart codes whose EMA usage falls below this (0 = off)
};

struct vq_stats {
    double used_fraction = 0;  // codes hit at least once in the batch / K
    double perplexity = 0;     // exp(entropy of the batch code histogram)
};

inline vq_stats code_stats(std::span<const std::int32_t> ids, std::size_t K, workspace& ws) {
    workspace_scope scope(ws);
    auto* cnt = ws.alloc<std::size_t>(K);
    for (std::size_t k = 0; k < K; ++k) cnt[k] = 0;
    for (auto id : ids) {
        VLAT_CHECK(id >= 0 && std::size_t(id) < K, "code_stats: id " << id << " outside [0, " << K << ")");
        ++cnt[std::size_t(id)];
    }
    vq_stats s;
    double h = 0;
    std::size_t used = 0;
    for (std::size_t k = 0; k < K; ++k) {
        if (!cnt[k]) continue;
        ++used;
        const double p = double(cnt[k]) / double(ids.size());
        h -= p * std::log(p);
    }
    s.used_fraction = double(used) / double(K);
    s.perplexity = std::exp(h);
    return s;
}

template <std::size_t K, std::size_t Dim>
struct vq_codebook {
    static_assert(K >= 2, "vq_codebook: a codebook needs at least 2 codes");
    using scalar = float;
    static constexpr std::size_t codebook_size = K;
    static constexpr std::size_t dim = Dim;

    param<float, K, Dim> embed;
    vq_config cfg;
    // EMA state (buffers, not parameters): usage n_k (K) and the running sums s_k (K, Dim).
    aligned_buffer<float> cluster_size{K};
    aligned_buffer<float> embed_avg{K * Dim};

    struct cache {
        matrix_view<const float, Dim> z;   // (N, Dim) input latents (caller memory, must outlive backward)
        matrix_view<float, Dim> zq;        // (N, Dim) quantized output
        std::span<std::int32_t> ids;       // (N)
    };
    struct loss_terms {
        float codebook = 0, commitment = 0;
        float total = 0;  // codebook (unless EMA) + beta * commitment
    };

    // Uniform init in [-1/K, 1/K] (UniVLA's VectorQuantizer); k-means init replaces it.
    void init_uniform(rng& r) {
        const float a = 1.f / float(K);
        for (auto& v : embed.value) v = r.uniform(-a, a);
        sync_ema_from_codes(1.f);
    }

    template <class F>
    void visit_params(F&& f, std::string_view prefix = "") {
        f(std::string(prefix) + "_codebook.embed", embed);
    }

    // Nearest code per row: ids (N), zq (N, Dim) = e_ids. Distances use workspace scratch.
    void nearest(matrix_view<const float, Dim> z, std::span<std::int32_t> ids, matrix_view<float, Dim> zq,
                 workspace& ws) const {
        VLAT_CHECK(ids.size() == z.rows() && zq.rows() == z.rows(),
                   "vq_codebook: z has " << z.rows() << " rows, ids " << ids.size() << ", zq " << zq.rows());
        workspace_scope scope(ws);
        constexpr std::size_t tile = 64;  // rows per distance tile: bounds scratch to 64 K floats
        auto d = ws.alloc_dmatrix<float>(std::min(tile, z.rows()), K);
        float* norms = ws.alloc<float>(K);
        const auto e = embed.view();
        kernels::row_sq_norms(e, norms);
        for (std::size_t r0 = 0; r0 < z.rows(); r0 += tile) {
            const std::size_t n = std::min(tile, z.rows() - r0);
            kernels::nearest_code(z.middle_rows(r0, n), e, norms, d.middle_rows(0, n), ids.data() + r0);
            for (std::size_t i = 0; i < n; ++i) {
                const float* src = embed.value.data() + std::size_t(ids[r0 + i]) * Dim;
                float* dst = zq.row(r0 + i);
                for (std::size_t j = 0; j < Dim; ++j) dst[j] = src[j];
            }
        }
    }

    // zq (N, Dim) = e_ids for given ids (decoding).
    void lookup(std::span<const std::int32_t> ids, matrix_view<float, Dim> zq) const {
        VLAT_CHECK(zq.rows() == ids.size(), "vq_codebook::lookup: " << ids.size() << " ids for " << zq.rows() << " rows");
        for (std::size_t n = 0; n < ids.size(); ++n) {
            VLAT_CHECK(ids[n] >= 0 && std::size_t(ids[n]) < K, "vq_codebook::lookup: id " << ids[n] << " at " << n
                                                                                       << " outside [0, " << K << ")");
            const float* src = embed.value.data() + std::size_t(ids[n]) * Dim;
            for (std::size_t j = 0; j < Dim; ++j) zq(n, j) = src[j];
        }
    }

    // Forward: quantize z into zq and ids, return the losses; the cache keeps views for backward.
    loss_terms forward(matrix_view<const float, Dim> z, matrix_view<float, Dim> zq, std::span<std::int32_t> ids, cache& c,
                       workspace& ws) const {
        nearest(z, ids, zq, ws);
        c = {z, zq, ids};
        double se = 0;
        for (std::size_t n = 0; n < z.rows(); ++n)
            for (std::size_t j = 0; j < Dim; ++j) {
                const double t = double(z(n, j)) - zq(n, j);
                se += t * t;
            }
        loss_terms l;
        const double m = z.rows() ? se / double(z.rows() * Dim) : 0.0;
        l.commitment = static_cast<float>(m);
        l.codebook = cfg.ema ? 0.f : static_cast<float>(m);
        l.total = l.codebook + cfg.beta * l.commitment;
        return l;
    }

    // Backward: dz (N, Dim) = dzq (straight-through) + loss_scale * d(total)/dz; the codebook term
    // accumulates into embed.grad (unless EMA). dzq may alias dz.
    void backward(const cache& c, matrix_view<const float, Dim> dzq, matrix_view<float, Dim> dz, float loss_scale = 1.f) {
        const std::size_t N = c.z.rows();
        VLAT_CHECK(dzq.rows() == N && dz.rows() == N, "vq_codebook::backward: cache has " << N << " rows, dzq "
                                                                                         << dzq.rows() << ", dz " << dz.rows());
        if (N == 0) return;
        const float g = 2.f * loss_scale / float(N * Dim);
        for (std::size_t n = 0; n < N; ++n) {
            float* ge = embed.grad.data() + std::size_t(c.ids[n]) * Dim;
            for (std::size_t j = 0; j < Dim; ++j) {
                const float diff = c.z(n, j) - c.zq(n, j);
                if (!cfg.ema && !embed.frozen) ge[j] -= g * diff;
                dz(n, j) = dzq(n, j) + cfg.beta * g * diff;
            }
        }
    }

    // Training-time buffer update after a forward on a batch: usage EMA always; codebook EMA if
    // cfg.ema; then dead-code restart from batch rows if cfg.dead_threshold > 0. Returns the number
    // of restarted codes.
    std::size_t update(const cache& c, rng& r) {
        const std::size_t N = c.z.rows();
        if (N == 0) return 0;
        const float a = 1.f - cfg.decay;
        aligned_buffer<float> counts(K), sums(cfg.ema ? K * Dim : 0);
        for (std::size_t n = 0; n < N; ++n) {
            const auto k = std::size_t(c.ids[n]);
            counts[k] += 1.f;
            if (cfg.ema)
                for (std::size_t j = 0; j < Dim; ++j) sums[k * Dim + j] += c.z(n, j);
        }
        for (std::size_t k = 0; k < K; ++k) cluster_size[k] += a * (counts[k] - cluster_size[k]);
        if (cfg.ema && !embed.frozen) {
            for (std::size_t i = 0; i < K * Dim; ++i) embed_avg[i] += a * (sums[i] - embed_avg[i]);
            double total = 0;
            for (std::size_t k = 0; k < K; ++k) total += cluster_size[k];
            for (std::size_t k = 0; k < K; ++k) {
                const double smoothed = (cluster_size[k] + cfg.eps) / (total + K * double(cfg.eps)) * total;
                for (std::size_t j = 0; j < Dim; ++j)
                    embed.value[k * Dim + j] = static_cast<float>(embed_avg[k * Dim + j] / smoothed);
            }
        }
        std::size_t restarted = 0;
        if (cfg.dead_threshold > 0.f && !embed.frozen) {
            for (std::size_t k = 0; k < K; ++k) {
                if (cluster_size[k] >= cfg.dead_threshold) continue;
                const std::size_t n = r.below(N);
                for (std::size_t j = 0; j < Dim; ++j) {
                    embed.value[k * Dim + j] = c.z(n, j);
                    embed_avg[k * Dim + j] = c.z(n, j) * cfg.dead_threshold;
                }
                cluster_size[k] = cfg.dead_threshold;
                ++restarted;
            }
        }
        return restarted;
    }

    // k-means++ seeding on z (N >= K rows) followed by `iters` Lloyd iterations; sets the EMA
    // state to the resulting cluster sizes and sums (upstream: embed_avg = means * bins).
    void kmeans_init(matrix_view<const float, Dim> z, rng& r, std::size_t iters = 10) {
        const std::size_t N = z.rows();
        VLAT_CHECK(N >= K, "vq_codebook::kmeans_init: " << N << " rows for " << K << " codes (need N >= K)");
        aligned_buffer<double> d2(N);
        auto dist2 = [&](std::size_t n, const float* c) {
            double s = 0;
            for (std::size_t j = 0; j < Dim; ++j) s += (double(z(n, j)) - c[j]) * (double(z(n, j)) - c[j]);
            return s;
        };
        auto set_code = [&](std::size_t k, std::size_t n) {
            for (std::size_t j = 0; j < Dim; ++j) embed.value[k * Dim + j] = z(n, j);
        };
        set_code(0, r.below(N));
        for (std::size_t n = 0; n < N; ++n) d2[n] = dist2(n, embed.value.data());
        for (std::size_t k = 1; k < K; ++k) {
            double total = 0;
            for (std::size_t n = 0; n < N; ++n) total += d2[n];
            std::size_t pick = N - 1;
            if (total > 0) {
                double u = r.uniform_d() * total;
                for (std::size_t n = 0; n < N; ++n) {
                    if (u < d2[n]) {
                        pick = n;
                        break;
                    }
                    u -= d2[n];
                }
            } else {
                pick = r.below(N);
            }
            set_code(k, pick);
            for (std::size_t n = 0; n < N; ++n) d2[n] = std::min(d2[n], dist2(n, embed.value.data() + k * Dim));
        }
        aligned_buffer<double> sums(K * Dim);
        aligned_buffer<std::size_t> cnt(K);
        for (std::size_t it = 0; it <= iters; ++it) {
            sums.fill(0);
            cnt.fill(0);
            for (std::size_t n = 0; n < N; ++n) {
                std::size_t best = 0;
                double bd = std::numeric_limits<double>::infinity();
                for (std::size_t k = 0; k < K; ++k) {
                    const double d = dist2(n, embed.value.data() + k * Dim);
                    if (d < bd) {
                        bd = d;
                        best = k;
                    }
                }
                ++cnt[best];
                for (std::size_t j = 0; j < Dim; ++j) sums[best * Dim + j] += z(n, j);
            }
            if (it == iters) break;  // the last pass only gathers the final cluster sizes
            for (std::size_t k = 0; k < K; ++k)
                if (cnt[k])
                    for (std::size_t j = 0; j < Dim; ++j)
                        embed.value[k * Dim + j] = static_cast<float>(sums[k * Dim + j] / double(cnt[k]));
        }
        for (std::size_t k = 0; k < K; ++k) {
            cluster_size[k] = static_cast<float>(cnt[k]);
            for (std::size_t j = 0; j < Dim; ++j) embed_avg[k * Dim + j] = embed.value[k * Dim + j] * float(cnt[k]);
        }
    }

private:
    void sync_ema_from_codes(float n) {
        for (std::size_t k = 0; k < K; ++k) {
            cluster_size[k] = n;
            for (std::size_t j = 0; j < Dim; ++j) embed_avg[k * Dim + j] = embed.value[k * Dim + j] * n;
        }
    }
};

// Residual VQ with NQ quantizers of K codes each (ResidualVQ). ids are (N, NQ) row-major.
template <std::size_t NQ, std::size_t K, std::size_t Dim>
struct residual_vq {
    static_assert(NQ >= 1, "residual_vq: needs at least one quantizer");
    using scalar = float;
    static constexpr std::size_t num_quantizers = NQ;
    static constexpr std::size_t codebook_size = K;
    static constexpr std::size_t dim = Dim;
    using quantizer = vq_codebook<K, Dim>;

    std::array<quantizer, NQ> layers;

    struct cache {
        std::array<typename quantizer::cache, NQ> level;
        std::array<matrix_view<float, Dim>, NQ> residual;  // r_i (N, Dim), workspace
        std::array<matrix_view<float, Dim>, NQ> zq_level;  // z_q,i (N, Dim), workspace
    };

    void set_config(const vq_config& c) {
        for (auto& l : layers) l.cfg = c;
    }
    template <class F>
    void visit_params(F&& f, std::string_view prefix = "") {
        for (std::size_t i = 0; i < NQ; ++i)
            layers[i].visit_params(f, std::string(prefix) + "layers." + std::to_string(i) + ".");
    }

    // z (N, Dim) -> zq (N, Dim) = sum of level quantizations, ids (N * NQ). Losses are summed
    // over levels. The cache lives in ws until the caller releases it.
    typename quantizer::loss_terms forward(matrix_view<const float, Dim> z, matrix_view<float, Dim> zq,
                                       std::span<std::int32_t> ids, cache& c, workspace& ws) const {
        const std::size_t N = z.rows();
        VLAT_CHECK(ids.size() == N * NQ && zq.rows() == N,
                   "residual_vq: z has " << N << " rows; ids " << ids.size() << " (need " << N * NQ << "), zq " << zq.rows());
        typename quantizer::loss_terms total;
        for (std::size_t n = 0; n < N; ++n)
            for (std::size_t j = 0; j < Dim; ++j) zq(n, j) = 0.f;
        for (std::size_t i = 0; i < NQ; ++i) {
            c.residual[i] = ws.alloc_matrix<float, Dim>(N);
            c.zq_level[i] = ws.alloc_matrix<float, Dim>(N);
            auto lid = ws.alloc_span<std::int32_t>(N);
            for (std::size_t n = 0; n < N; ++n)
                for (std::size_t j = 0; j < Dim; ++j)
                    c.residual[i](n, j) = i == 0 ? z(n, j) : c.residual[i - 1](n, j) - c.zq_level[i - 1](n, j);
            const auto l = layers[i].forward(c.residual[i], c.zq_level[i], lid, c.level[i], ws);
            total.codebook += l.codebook;
            total.commitment += l.commitment;
            total.total += l.total;
            for (std::size_t n = 0; n < N; ++n) {
                ids[n * NQ + i] = lid[n];
                for (std::size_t j = 0; j < Dim; ++j) zq(n, j) += c.zq_level[i](n, j);
            }
        }
        return total;
    }

    // dz (N, Dim) = dzq + loss_scale * sum_i d(level i loss)/d r_i. dzq may alias dz.
    void backward(const cache& c, matrix_view<const float, Dim> dzq, matrix_view<float, Dim> dz, workspace& ws,
                  float loss_scale = 1.f) {
        const std::size_t N = dzq.rows();
        workspace_scope scope(ws);
        auto acc = ws.alloc_matrix<float, Dim>(N);
        auto zero = ws.alloc_matrix<float, Dim>(N);
        for (std::size_t n = 0; n < N; ++n)
            for (std::size_t j = 0; j < Dim; ++j) {
                acc(n, j) = dzq(n, j);
                zero(n, j) = 0.f;
            }
        auto tmp = ws.alloc_matrix<float, Dim>(N);
        for (std::size_t i = 0; i < NQ; ++i) {
            layers[i].backward(c.level[i], zero, tmp, loss_scale);
            for (std::size_t n = 0; n < N; ++n)
                for (std::size_t j = 0; j < Dim; ++j) acc(n, j) += tmp(n, j);
        }
        for (std::size_t n = 0; n < N; ++n)
            for (std::size_t j = 0; j < Dim; ++j) dz(n, j) = acc(n, j);
    }

    void decode(std::span<const std::int32_t> ids, matrix_view<float, Dim> zq, workspace& ws) const {
        const std::size_t N = zq.rows();
        VLAT_CHECK(ids.size() == N * NQ, "residual_vq::decode: " << ids.size() << " ids for " << N << " rows x " << NQ
                                                                 << " quantizers");
        workspace_scope scope(ws);
        auto lid = ws.alloc_span<std::int32_t>(N);
        auto part = ws.alloc_matrix<float, Dim>(N);
        for (std::size_t n = 0; n < N; ++n)
            for (std::size_t j = 0; j < Dim; ++j) zq(n, j) = 0.f;
        for (std::size_t i = 0; i < NQ; ++i) {
            for (std::size_t n = 0; n < N; ++n) lid[n] = ids[n * NQ + i];
            layers[i].lookup(lid, part);
            for (std::size_t n = 0; n < N; ++n)
                for (std::size_t j = 0; j < Dim; ++j) zq(n, j) += part(n, j);
        }
    }

    // Per-level buffer updates (usage EMA, codebook EMA, dead-code restart).
    std::size_t update(const cache& c, rng& r) {
        std::size_t n = 0;
        for (std::size_t i = 0; i < NQ; ++i) n += layers[i].update(c.level[i], r);
        return n;
    }
};

}  // namespace vlat::heads
