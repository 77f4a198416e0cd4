// vlat/recipes/latent_action_model.hpp -- UniVLA's latent action model (LAM) over frozen frame
// features, with its two training stages and the single-stage (Genie-style) variant.
//
// Frame features (recipes/univla.hpp: frame_features concept): each frame is N tokens of width F
// from a frozen image encoder. A pair (o_t, o_{t+k}) gives f_t, f_k: (B*N, F).
// Encoder (inverse dynamics), per sample, the tokens
//   [ q_ti (Q) | q_tc (Q, stage 2 only) | proj(f_t) (N) | proj(f_k) (N) ]  + encoder.pos_embed
// through E pre-LayerNorm transformer blocks (bidirectional), encoder.norm; the outputs at the
// query positions -> to_latent (D -> Dz) -> VQ (K codes, vq_codebook: argmin, straight-through,
// codebook + 0.25 commitment loss) -> z_ti (B*Q, Dz) (and z_tc with its own queries, projection and
// codebook in stage 2).
// Decoder (forward dynamics), per sample, the tokens
//   [ proj(f_t) (N) | up(z_ti) (Q) | up(z_tc) (Q, stage 2) | lang_proj(l) (1, stage 1 only) ]
// + decoder.pos_embed through Dd blocks, decoder.norm; at the f_t positions out (D -> F) gives the
// feature change: f^_k = f_t + out(h) (the prediction is residual on f_t; upstream predicts the
// DINO features of frame t+k directly).
// Loss: L = MSE(f^_k, f_k) + sum over the quantizers in use of (codebook + 0.25 commitment).
// Stages (UniVLA, latent_action_model/genie; upstream-defaults §7):
//   single          Genie-style: one codebook, no language anywhere
//   task_irrelevant stage 1: the instruction embedding l (B, Dl) is a decoder token, so the
//                   codes need only carry what language does not explain
//   task_centric    stage 2 (begin_task_centric): new queries q_tc, to_task_latent, vq_task,
//                   task_action_up; the decoder gets z_ti and z_tc and no language. Frozen: the
//                   stage-1 codebook "vq._codebook.embed" (never restarted either) and the
//                   language projection "decoder.lang_proj.*" (unused from then on). Everything
//                   else, the shared encoder and decoder and the stage-1 queries and projections
//                   included, keeps training, as upstream (freezing them was unstable there); the
//                   commitment term of the frozen codebook still trains the encoder.
// The policy's pseudo-labels are the codes of the stage's last codebook: z_tc in stage 2, z_ti
// otherwise (labels()).
// Shapes: B batch, N feature tokens per frame, F feature width, D model width, Q queries (4), K
// codes (16), Dz latent width, Dl language width.
// Names: "action_queries", "task_queries", "encoder.{patch_proj,pos_embed,blocks.<i>,norm,
// to_latent,to_task_latent}.*", "vq._codebook.embed", "vq_task._codebook.embed",
// "decoder.{patch_proj,action_up,task_action_up,lang_proj,pos_embed,blocks.<i>,norm,out}.*".
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/vq_codebook.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/transformer_block.hpp"
#include "vlat/train/optim.hpp"

namespace vlat::recipes {

template <std::size_t FeatTokens, std::size_t FeatDim, std::size_t Dim, std::size_t Heads, std::size_t MlpDim,
          std::size_t EncBlocks, std::size_t DecBlocks, std::size_t LangDim, std::size_t Queries = 4,
          std::size_t Codes = 16, std::size_t LatentDim = 16>
struct lam_config {
    static constexpr std::size_t feat_tokens = FeatTokens, feat_dim = FeatDim;
    static constexpr std::size_t dim = Dim, n_heads = Heads, mlp_dim = MlpDim;
    static constexpr std::size_t enc_blocks = EncBlocks, dec_blocks = DecBlocks;
    static constexpr std::size_t lang_dim = LangDim, queries = Queries, codes = Codes, latent_dim = LatentDim;
};

enum class lam_stage : std::uint8_t { single, task_irrelevant, task_centric };

inline const char* lam_stage_name(lam_stage s) {
    switch (s) {
        case lam_stage::single: return "single-stage (Genie)";
        case lam_stage::task_irrelevant: return "task-irrelevant (stage 1)";
        case lam_stage::task_centric: return "task-centric (stage 2)";
    }
    return "?";
}

template <class Cfg>
struct latent_action_model {
    static constexpr std::size_t N = Cfg::feat_tokens, F = Cfg::feat_dim, D = Cfg::dim;
    static constexpr std::size_t Q = Cfg::queries, K = Cfg::codes, Dz = Cfg::latent_dim, Dl = Cfg::lang_dim;
    static constexpr std::size_t E = Cfg::enc_blocks, Dd = Cfg::dec_blocks;
    static_assert(E > 0 && Dd > 0, "latent_action_model: the encoder and the decoder need at least one block each");
    static_assert(Q > 0, "latent_action_model: needs at least one query");
    using block_t = transformer_block<block_config<D, Cfg::n_heads, Cfg::mlp_dim, gelu_erf, norm_kind::layer_norm>>;
    using vq_t = heads::vq_codebook<K, Dz>;
    // Slot rows of the position tables (fixed per slot whatever the stage).
    static constexpr std::size_t enc_rows = 2 * Q + 2 * N;  // q_ti, q_tc, f_t, f_k
    static constexpr std::size_t dec_rows = N + 2 * Q + 1;  // f_t, z_ti, z_tc, lang

    param<float, Q, D> query_ti;  // "action_queries"
    param<float, Q, D> query_tc;  // "task_queries"
    linear<F, D> enc_in;
    param<float, enc_rows, D> enc_pos;
    std::array<block_t, E> enc_blocks;
    layer_norm<D> enc_norm;
    linear<D, Dz> to_latent_ti, to_latent_tc;
    vq_t vq_ti, vq_tc;
    linear<F, D> dec_in;
    linear<Dz, D> up_ti, up_tc;
    linear<Dl, D> lang_proj;
    param<float, dec_rows, D> dec_pos;
    std::array<block_t, Dd> dec_blocks;
    layer_norm<D> dec_norm;
    linear<D, F> dec_out;
    lam_stage stage = lam_stage::task_irrelevant;

    bool has_tc() const noexcept { return stage == lam_stage::task_centric; }
    bool has_lang() const noexcept { return stage == lam_stage::task_irrelevant; }
    std::size_t enc_tokens() const noexcept { return (has_tc() ? 2 * Q : Q) + 2 * N; }
    std::size_t dec_tokens() const noexcept { return N + (has_tc() ? 2 * Q : Q) + (has_lang() ? 1 : 0); }

    // Queries U(-1, 1) (upstream), positions N(0, 0.02^2), linears and blocks at torch defaults,
    // codebooks U(-1/K, 1/K) (UniVLA's VectorQuantizer); the VQ's beta is 0.25.
    void init(rng& r, lam_stage s = lam_stage::task_irrelevant) {
        stage = s;
        r.fill_uniform(query_ti.value.span(), -1.f, 1.f);
        r.fill_uniform(query_tc.value.span(), -1.f, 1.f);
        enc_in.init(r);
        r.fill_normal(enc_pos.value.span(), 0.f, 0.02f);
        for (auto& b : enc_blocks) b.init(r);
        enc_norm.init(r);
        to_latent_ti.init(r);
        to_latent_tc.init(r);
        vq_ti.init_uniform(r);
        vq_tc.init_uniform(r);
        vq_ti.cfg.beta = vq_tc.cfg.beta = 0.25f;
        dec_in.init(r);
        up_ti.init(r);
        up_tc.init(r);
        lang_proj.init(r);
        r.fill_normal(dec_pos.value.span(), 0.f, 0.02f);
        for (auto& b : dec_blocks) b.init(r);
        dec_norm.init(r);
        dec_out.init(r);
    }

    // Stage 1 -> stage 2: fresh task queries, projections and codebook; the stage-1 codebook and
    // the language projection are frozen (see the header).
    void begin_task_centric(rng& r) {
        VLAT_CHECK(stage == lam_stage::task_irrelevant,
                   "latent_action_model::begin_task_centric: the model is in stage '" << lam_stage_name(stage)
                                                                                       << "', expected stage 1 (task-irrelevant)");
        stage = lam_stage::task_centric;
        r.fill_uniform(query_tc.value.span(), -1.f, 1.f);
        to_latent_tc.init(r);
        vq_tc.init_uniform(r);
        vq_tc.cfg = vq_ti.cfg;
        up_tc.init(r);
        vq_ti.embed.frozen = true;
        train::set_frozen(lang_proj, "");
    }

    template <class F_>
    void visit_params(F_&& f) {
        f(std::string_view("action_queries"), query_ti);
        f(std::string_view("task_queries"), query_tc);
        visit_prefixed("encoder.patch_proj", enc_in, f);
        f(std::string_view("encoder.pos_embed"), enc_pos);
        for (std::size_t l = 0; l < E; ++l) visit_prefixed("encoder.blocks." + std::to_string(l), enc_blocks[l], f);
        visit_prefixed("encoder.norm", enc_norm, f);
        visit_prefixed("encoder.to_latent", to_latent_ti, f);
        visit_prefixed("encoder.to_task_latent", to_latent_tc, f);
        visit_prefixed("vq", vq_ti, f);
        visit_prefixed("vq_task", vq_tc, f);
        visit_prefixed("decoder.patch_proj", dec_in, f);
        visit_prefixed("decoder.action_up", up_ti, f);
        visit_prefixed("decoder.task_action_up", up_tc, f);
        visit_prefixed("decoder.lang_proj", lang_proj, f);
        f(std::string_view("decoder.pos_embed"), dec_pos);
        for (std::size_t l = 0; l < Dd; ++l) visit_prefixed("decoder.blocks." + std::to_string(l), dec_blocks[l], f);
        visit_prefixed("decoder.norm", dec_norm, f);
        visit_prefixed("decoder.out", dec_out, f);
    }

    struct input {
        std::size_t batch = 0;
        matrix_view<const float, F> f_t;    // (B*N, F) features of o_t
        matrix_view<const float, F> f_k;    // (B*N, F) features of o_{t+k}
        matrix_view<const float, Dl> lang;  // (B, Dl) instruction embedding (stage 1 only)
    };
    // Input gradients, overwritten; a view without data is not computed.
    struct input_grad {
        matrix_view<float, F> df_t, df_k;  // (B*N, F)
        matrix_view<float, Dl> dlang;      // (B, Dl)
    };
    struct losses {
        float recon = 0;                 // MSE(f^_k, f_k)
        float vq = 0, vq_task = 0;       // codebook + beta * commitment of each quantizer in use
        float total = 0;
    };
    // The quantizers' stop-gradient sides held fixed for finite differences: the first forward
    // with hold = false records ids, z and e; later forwards use z_q = z + (e - z)|recorded (the
    // straight-through estimator as a function), codebook = MSE(z|recorded, e(ids)) and
    // commitment = MSE(z, e|recorded). At the recorded point the value and the gradient equal the
    // plain forward's, so check_gradients can compare them with backward.
    struct held_quantization {
        std::vector<std::int32_t> ids_ti, ids_tc;
        std::vector<float> z_ti, e_ti, z_tc, e_tc;
        bool hold = false;
    };
    struct cache {
        std::size_t batch = 0;
        input in;
        typename linear<F, D>::cache ein_t, ein_k, din;
        std::array<typename block_t::cache, E> eb;
        std::array<typename block_t::cache, Dd> db;
        typename layer_norm<D>::cache en, dn;
        typename linear<D, Dz>::cache lat_ti, lat_tc;
        typename vq_t::cache vq_ti, vq_tc;
        typename linear<Dz, D>::cache up_ti, up_tc;
        typename linear<Dl, D>::cache lang;
        typename linear<D, F>::cache out;
        std::span<std::int32_t> ids_ti, ids_tc;  // (B*Q) codes
        matrix_view<const float, F> pred;        // (B*N, F) f^_k
        losses L;
    };

    // Encoder only: the codes of both quantizers in use (ids_tc empty before stage 2).
    void encode(const input& in, cache& c, workspace& ws, held_quantization* held = nullptr) const {
        check_input(in, false);
        const std::size_t B = in.batch, Te = enc_tokens();
        c.batch = B;
        c.in = in;
        auto xe = ws.alloc_matrix<float, D>(B * Te);
        {
            auto et = ws.alloc_matrix<float, D>(B * N);
            auto ek = ws.alloc_matrix<float, D>(B * N);
            enc_in.forward(in.f_t, et, c.ein_t, ws);
            enc_in.forward(in.f_k, ek, c.ein_k, ws);
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t t = 0; t < Te; ++t) {
                    float* x = xe.row(b * Te + t);
                    const std::size_t slot = enc_slot(t);
                    const float* src = slot < Q ? query_ti.value.data() + slot * D
                                       : slot < 2 * Q ? query_tc.value.data() + (slot - Q) * D
                                       : slot < 2 * Q + N ? et.row(b * N + slot - 2 * Q)
                                                          : ek.row(b * N + slot - 2 * Q - N);
                    const float* p = enc_pos.value.data() + slot * D;
                    for (std::size_t j = 0; j < D; ++j) x[j] = src[j] + p[j];
                }
        }
        typename block_t::context ctx;
        ctx.batch = B;
        matrix_view<const float, D> h = xe;
        for (std::size_t l = 0; l < E; ++l) {
            auto y = ws.alloc_matrix<float, D>(B * Te);
            enc_blocks[l].forward(h, ctx, y, c.eb[l], ws);
            h = y;
        }
        auto ne = ws.alloc_matrix<float, D>(B * Te);
        enc_norm.forward(h, ne, c.en, ws);
        c.L = {};
        c.ids_ti = ws.alloc_span<std::int32_t>(B * Q);
        quantize(ne, 0, to_latent_ti, vq_ti, c.lat_ti, c.vq_ti, c.ids_ti, c.L.vq, held, held ? &held->ids_ti : nullptr,
                 held ? &held->z_ti : nullptr, held ? &held->e_ti : nullptr, ws);
        c.ids_tc = {};
        if (has_tc()) {
            c.ids_tc = ws.alloc_span<std::int32_t>(B * Q);
            quantize(ne, Q, to_latent_tc, vq_tc, c.lat_tc, c.vq_tc, c.ids_tc, c.L.vq_task, held, held ? &held->ids_tc : nullptr,
                     held ? &held->z_tc : nullptr, held ? &held->e_tc : nullptr, ws);
        }
    }

    // Encoder, quantizers, decoder and the loss. Activations live in ws until the caller resets it.
    losses forward(const input& in, cache& c, workspace& ws, held_quantization* held = nullptr) const {
        check_input(in, true);
        encode(in, c, ws, held);
        if (held) held->hold = true;
        const std::size_t B = in.batch, Td = dec_tokens();
        auto xd = ws.alloc_matrix<float, D>(B * Td);
        {
            auto dt = ws.alloc_matrix<float, D>(B * N);
            dec_in.forward(in.f_t, dt, c.din, ws);
            auto ui = ws.alloc_matrix<float, D>(B * Q);
            up_ti.forward(c.vq_ti.zq, ui, c.up_ti, ws);
            matrix_view<float, D> uc, lg;
            if (has_tc()) {
                uc = ws.alloc_matrix<float, D>(B * Q);
                up_tc.forward(c.vq_tc.zq, uc, c.up_tc, ws);
            }
            if (has_lang()) {
                lg = ws.alloc_matrix<float, D>(B);
                lang_proj.forward(in.lang, lg, c.lang, ws);
            }
            for (std::size_t b = 0; b < B; ++b)
                for (std::size_t t = 0; t < Td; ++t) {
                    const std::size_t slot = dec_slot(t);
                    const float* src = slot < N ? dt.row(b * N + slot)
                                       : slot < N + Q ? ui.row(b * Q + slot - N)
                                       : slot < N + 2 * Q ? uc.row(b * Q + slot - N - Q)
                                                          : lg.row(b);
                    const float* p = dec_pos.value.data() + slot * D;
                    float* x = xd.row(b * Td + t);
                    for (std::size_t j = 0; j < D; ++j) x[j] = src[j] + p[j];
                }
        }
        typename block_t::context ctx;
        ctx.batch = B;
        matrix_view<const float, D> h = xd;
        for (std::size_t l = 0; l < Dd; ++l) {
            auto y = ws.alloc_matrix<float, D>(B * Td);
            dec_blocks[l].forward(h, ctx, y, c.db[l], ws);
            h = y;
        }
        auto nd = ws.alloc_matrix<float, D>(B * Td);
        dec_norm.forward(h, nd, c.dn, ws);
        auto hf = ws.alloc_matrix<float, D>(B * N);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < N; ++t) std::memcpy(hf.row(b * N + t), nd.row(b * Td + t), D * sizeof(float));
        auto pred = ws.alloc_matrix<float, F>(B * N);
        dec_out.forward(hf, pred, c.out, ws);
        double se = 0;
        for (std::size_t i = 0; i < B * N * F; ++i) {
            pred.data()[i] += in.f_t.data()[i];
            const double d = double(pred.data()[i]) - double(in.f_k.data()[i]);
            se += d * d;
        }
        c.pred = pred;
        c.L.recon = float(se / double(B * N * F));
        c.L.total = c.L.recon + c.L.vq + c.L.vq_task;
        return c.L;
    }

    // d L_total: parameter gradients ACCUMULATE (frozen ones skipped), input gradients overwritten.
    void backward(const cache& c, workspace& ws, const input_grad& g = {}) {
        workspace_scope scope(ws);
        const std::size_t B = c.batch, Td = dec_tokens(), Te = enc_tokens();
        const auto& in = c.in;
        auto dpred = ws.alloc_matrix<float, F>(B * N);
        const float s = 2.f / float(B * N * F);
        for (std::size_t i = 0; i < B * N * F; ++i) dpred.data()[i] = s * (c.pred.data()[i] - in.f_k.data()[i]);
        // Decoder.
        auto dhf = ws.alloc_matrix<float, D>(B * N);
        dec_out.backward(c.out, dpred, dhf, ws);
        auto dnd = ws.alloc_matrix<float, D>(B * Td);
        std::memset(dnd.data(), 0, dnd.size() * sizeof(float));
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < N; ++t) std::memcpy(dnd.row(b * Td + t), dhf.row(b * N + t), D * sizeof(float));
        auto dh = ws.alloc_matrix<float, D>(B * Td);
        dec_norm.backward(c.dn, dnd, dh, ws);
        auto dx = ws.alloc_matrix<float, D>(B * Td);
        for (std::size_t l = Dd; l-- > 0;) {
            dec_blocks[l].backward(c.db[l], dh, dx, ws);
            std::swap(dh, dx);
        }
        // dh = d x_dec.
        auto ddt = ws.alloc_matrix<float, D>(B * N);
        auto dui = ws.alloc_matrix<float, D>(B * Q);
        auto duc = ws.alloc_matrix<float, D>(has_tc() ? B * Q : 0);
        auto dlg = ws.alloc_matrix<float, D>(has_lang() ? B : 0);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < Td; ++t) {
                const std::size_t slot = dec_slot(t);
                const float* d = dh.row(b * Td + t);
                if (!dec_pos.frozen) {
                    float* gp = dec_pos.grad.data() + slot * D;
                    for (std::size_t j = 0; j < D; ++j) gp[j] += d[j];
                }
                float* dst = slot < N ? ddt.row(b * N + slot)
                             : slot < N + Q ? dui.row(b * Q + slot - N)
                             : slot < N + 2 * Q ? duc.row(b * Q + slot - N - Q)
                                                : dlg.row(b);
                std::memcpy(dst, d, D * sizeof(float));
            }
        auto dft_dec = ws.alloc_matrix<float, F>(wanted(g.df_t) ? B * N : 0);
        dec_in.backward(c.din, ddt, wanted(g.df_t) ? dft_dec : matrix_view<float, F>{}, ws);
        if (has_lang()) lang_proj.backward(c.lang, dlg, g.dlang, ws);
        // Quantizers (straight-through + commitment) and the latent projections -> encoder outputs.
        auto dne = ws.alloc_matrix<float, D>(B * Te);
        std::memset(dne.data(), 0, dne.size() * sizeof(float));
        unquantize(c, dui, 0, up_ti, vq_ti, to_latent_ti, c.up_ti, c.vq_ti, c.lat_ti, dne, ws);
        if (has_tc()) unquantize(c, duc, Q, up_tc, vq_tc, to_latent_tc, c.up_tc, c.vq_tc, c.lat_tc, dne, ws);
        // Encoder.
        auto deh = ws.alloc_matrix<float, D>(B * Te);
        enc_norm.backward(c.en, dne, deh, ws);
        auto dex = ws.alloc_matrix<float, D>(B * Te);
        for (std::size_t l = E; l-- > 0;) {
            enc_blocks[l].backward(c.eb[l], deh, dex, ws);
            std::swap(deh, dex);
        }
        auto det = ws.alloc_matrix<float, D>(B * N);
        auto dek = ws.alloc_matrix<float, D>(B * N);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < Te; ++t) {
                const std::size_t slot = enc_slot(t);
                const float* d = deh.row(b * Te + t);
                if (!enc_pos.frozen) {
                    float* gp = enc_pos.grad.data() + slot * D;
                    for (std::size_t j = 0; j < D; ++j) gp[j] += d[j];
                }
                if (slot < 2 * Q) {
                    auto& qp = slot < Q ? query_ti : query_tc;
                    if (!qp.frozen) {
                        float* gq = qp.grad.data() + (slot % Q) * D;
                        for (std::size_t j = 0; j < D; ++j) gq[j] += d[j];
                    }
                } else {
                    float* dst = slot < 2 * Q + N ? det.row(b * N + slot - 2 * Q) : dek.row(b * N + slot - 2 * Q - N);
                    std::memcpy(dst, d, D * sizeof(float));
                }
            }
        enc_in.backward(c.ein_t, det, g.df_t, ws);
        if (wanted(g.df_t))
            for (std::size_t i = 0; i < B * N * F; ++i) g.df_t.data()[i] += dft_dec.data()[i] + dpred.data()[i];
        enc_in.backward(c.ein_k, dek, g.df_k, ws);
        if (wanted(g.df_k))
            for (std::size_t i = 0; i < B * N * F; ++i) g.df_k.data()[i] -= dpred.data()[i];
    }

    // Training-time codebook upkeep after a forward: usage EMA and dead-code restart of the
    // trainable codebooks in use (the frozen stage-1 codebook is left alone). Returns restarts.
    std::size_t update_codebooks(const cache& c, rng& r) {
        std::size_t n = 0;
        if (!vq_ti.embed.frozen) n += vq_ti.update(c.vq_ti, r);
        if (has_tc() && !vq_tc.embed.frozen) n += vq_tc.update(c.vq_tc, r);
        return n;
    }

    // The policy's pseudo-labels (B*Q): the stage's last codebook (task-centric in stage 2).
    void labels(const input& in, std::span<std::int32_t> ids, workspace& ws) const {
        VLAT_CHECK(ids.size() == in.batch * Q, "latent_action_model::labels: " << ids.size() << " ids for batch " << in.batch
                                                                               << " x " << Q << " queries");
        workspace_scope scope(ws);
        cache c;
        encode(in, c, ws);
        const auto src = has_tc() ? c.ids_tc : c.ids_ti;
        std::memcpy(ids.data(), src.data(), ids.size() * sizeof(std::int32_t));
    }

private:
    // Row t of a sample's encoder sequence -> its slot (position-table row).
    std::size_t enc_slot(std::size_t t) const noexcept {
        if (t < Q) return t;
        if (has_tc()) return t;               // q_tc, f_t, f_k in order
        return t + Q;                         // no q_tc: f_t starts at slot 2Q
    }
    std::size_t dec_slot(std::size_t t) const noexcept {
        if (t < N + Q) return t;
        if (has_tc()) return t;               // z_tc then (no lang in stage 2)
        return N + 2 * Q;                     // the language token
    }

    void check_input(const input& in, bool decoder) const {
        const std::size_t B = in.batch;
        VLAT_CHECK(B > 0, "latent_action_model: empty batch");
        VLAT_CHECK(in.f_t.rows() == B * N && in.f_k.rows() == B * N,
                   "latent_action_model: f_t has " << in.f_t.rows() << " rows, f_k " << in.f_k.rows() << ", expected batch " << B
                                                   << " x " << N << " feature tokens");
        if (decoder && has_lang())
            VLAT_CHECK(in.lang.rows() == B, "latent_action_model: stage 1 needs the language embedding (B, " << Dl << "), got "
                                                                                                      << in.lang.rows()
                                                                                                      << " rows for batch " << B);
    }

    // Rows [q0, q0 + Q) of each sample of ne -> to_latent -> VQ (or its held surrogate).
    void quantize(matrix_view<const float, D> ne, std::size_t q0, const linear<D, Dz>& proj, const vq_t& vq,
                  typename linear<D, Dz>::cache& pc, typename vq_t::cache& vc, std::span<std::int32_t> ids, float& loss,
                  held_quantization* held, std::vector<std::int32_t>* hid, std::vector<float>* hz, std::vector<float>* he,
                  workspace& ws) const {
        const std::size_t B = ne.rows() / enc_tokens();
        auto hq = ws.alloc_matrix<float, D>(B * Q);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t q = 0; q < Q; ++q) std::memcpy(hq.row(b * Q + q), ne.row(b * enc_tokens() + q0 + q), D * sizeof(float));
        auto z = ws.alloc_matrix<float, Dz>(B * Q);
        proj.forward(hq, z, pc, ws);
        auto zq = ws.alloc_matrix<float, Dz>(B * Q);
        if (!held || !held->hold) {
            const auto l = vq.forward(z, zq, ids, vc, ws);
            loss = l.total;
            if (held) {
                hid->assign(ids.begin(), ids.end());
                hz->assign(z.data(), z.data() + z.size());
                he->assign(zq.data(), zq.data() + zq.size());
            }
            return;
        }
        VLAT_CHECK(hid->size() == ids.size(), "latent_action_model: held quantization has " << hid->size() << " codes, need "
                                                                                          << ids.size());
        std::memcpy(ids.data(), hid->data(), ids.size() * sizeof(std::int32_t));
        double cb = 0, cm = 0;
        for (std::size_t n = 0; n < B * Q; ++n)
            for (std::size_t j = 0; j < Dz; ++j) {
                const std::size_t i = n * Dz + j;
                const float e = vq.embed.value[std::size_t(ids[n]) * Dz + j];
                zq.data()[i] = z.data()[i] + ((*he)[i] - (*hz)[i]);
                cb += (double((*hz)[i]) - e) * (double((*hz)[i]) - e);
                cm += (double(z.data()[i]) - (*he)[i]) * (double(z.data()[i]) - (*he)[i]);
            }
        const double m = double(B * Q * Dz);
        loss = float(cb / m + double(vq.cfg.beta) * cm / m);
        vc = {z, zq, ids};
    }

    void unquantize(const cache& c, matrix_view<const float, D> du, std::size_t q0, linear<Dz, D>& up, vq_t& vq,
                    linear<D, Dz>& proj, const typename linear<Dz, D>::cache& uc, const typename vq_t::cache& vc,
                    const typename linear<D, Dz>::cache& pc, matrix_view<float, D> dne, workspace& ws) {
        const std::size_t B = c.batch, Te = enc_tokens();
        auto dzq = ws.alloc_matrix<float, Dz>(B * Q);
        up.backward(uc, du, dzq, ws);
        auto dz = ws.alloc_matrix<float, Dz>(B * Q);
        vq.backward(vc, dzq, dz);
        auto dhq = ws.alloc_matrix<float, D>(B * Q);
        proj.backward(pc, dz, dhq, ws);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t q = 0; q < Q; ++q) std::memcpy(dne.row(b * Te + q0 + q), dhq.row(b * Q + q), D * sizeof(float));
    }
};

}  // namespace vlat::recipes
