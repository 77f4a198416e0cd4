// univla -- UniVLA in miniature: a latent action model trained on action-free video with
// task-irrelevant dynamics from two embodiments, a latent-token policy pretrained on its codes,
// and a latent action decoder trained on a fraction of the labelled demonstrations.
//
//   univla [--quick] [--seeds N] [--tasks N] [--demos N] [--lam-steps N] [--pretrain-steps N]
//          [--decoder-steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--threads N]
//          [--jobs N] [--no-baseline] [--lam-only] [--only KEY[,KEY...]] [--cache DIR] [--out DIR]
//          [--fresh] [--json FILE] [--min-success P]
//
// Task subset: the first --tasks tasks of libero_spatial (2; --quick 1). Data per task:
//   video A   the Panda (the demonstrations' world), init ids 50 .. 50 + demos - 1 (50; --quick 10), with
//             distractors (moving box, light flicker, camera jitter; sim/distractor_video.hpp), frames only
//   video B   the second embodiment panda_b (ideal-delta controller, 0.6x expert speed, orange
//             links), the same init ids, with distractors, frames only
//   demos     the Panda's expert demonstrations of those init ids (plain render, with actions):
//             the labelled set; the decoder sees 10%, 25%, 50% or 100% of them per task
// Per seed (1..N; --quick: 1):
//   features  the pretrained mini-VLM (recipes/pretrained.hpp: policies::tiny_vlm, VQA-pretrained,
//             frozen; read from the cache in --cache DIR, default $VLAT_CACHE_DIR, else
//             <build>/vlat_cache, or pretrained into it on first use; --quick: the quick recipe)
//             on the agentview frame alone: 16 per-patch tokens of width 128 per frame; the LAM
//             table adds, as a reference, the same probes from the feature change f_{t+8} - f_t
//   LAM       frame pairs (o_t, o_{t+8}) of both videos: stage 1 (language to the decoder),
//             stage 2 (task-centric codebook, the stage-1 codebook frozen) and, for comparison,
//             a single-stage (Genie) model trained for the steps of both stages
//   policy    latent-token pretraining on both videos (CE on 4 codes of 16; --pretrain-steps,
//             3000), then the decoder stage on the labelled demos (--decoder-steps, 12000): L1 on
//             the chunk of 8 actions + CE, whole model; both stages AdamW with warmup, cosine and
//             EMA 0.999 (evaluated on the EMA weights)
//   variants  (--only keys) task-centric tc / task-irrelevant ti / Genie genie labels (Table III),
//             the decoder without visual queries tc_novisual and the autoregressive decoder
//             tc_ar (the chunk as 56 tokens of 256 bins after the codes; Table IV), with the history
//             action in the prompt tc_history (Table V; every other variant prompts with the
//             instruction only: on the tuning episodes the history cost success), task-centric
//             at 10/25/50% of the labels tc_10, tc_25, tc_50 and, unless --no-baseline, the same
//             model without the latent pretraining (trained from scratch on the labelled
//             fraction) scratch_10 .. scratch_100 for the curve
// Evaluation: init ids eval-first .. eval-first + eval-inits - 1 of every task (default 10..19;
// ids 0..9 are for choosing defaults, --eval-first 0; --quick 10..11), closed loop, temporal
// ensembling. Rates pool episodes over seeds (Wilson 95%) beside the mean over seeds with a
// Student-t 95% interval.
// --jobs N (default 2) runs N (variant, seed) runs at once on one kernel thread each; the runs of
// a seed share its LAMs and pretrained policies, computed once by the first run that needs them.
// Each finished run is stored as DIR/runs/<variant>_seed<k>.json under a fingerprint of the
// settings that shape it; the same command again resumes, --fresh recomputes all.
// --min-success P exits with 3 when the task-centric model (tc) pooled over the seeds succeeds
// less often than P.
// Under mpiexec (a build with MPI, examples/common/comm.hpp) the missing runs are spread over the
// ranks (recipes/runs.hpp); rank 0 prints the tables and writes the files.
// Files in DIR (default univla_out): runs/, data_efficiency.svg; --json FILE: every number of the tables.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "../common/args.hpp"
#include "../common/cache.hpp"
#include "../common/comm.hpp"
#include "../common/results.hpp"
#include "vlat/analysis/probe.hpp"
#include "vlat/heads/latent_action_decoder.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/latent_action_model.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/recipes/univla.hpp"
#include "vlat/sim.hpp"
#include "vlat/sim/distractor_video.hpp"
#include "vlat/train/log_plot.hpp"
#include "vlat/train/trainer.hpp"

namespace {
using namespace vlat;
using io::json::value;

// Frozen feature encoder: the pretrained mini-VLM (D = 128, 3 blocks) on the 64x64 agentview in
// 16x16 patches, the wrist camera and proprio zero, the text slot all padding.
using features_t = recipes::backbone_patch_features<policies::tiny_vlm>;
constexpr std::size_t NF = features_t::tokens, FD = features_t::dim;
// LAM: width 64, 4 heads, MLP 128, 2 + 2 blocks, 4 queries, 16 codes of width 16.
using lam_t = recipes::latent_action_model<recipes::lam_config<NF, FD, 64, 4, 128, 2, 2, FD, 4, 16, 16>>;
constexpr std::size_t Q = 4, K = 16, C = 8, GAP = 8, Lw = 20;
// Policy: agentview + wrist in 16x16 patches, the 20-word slot + 4 history + 5 action positions
// (61 tokens), D = 64, 4 heads, MLP 256, 2 blocks; decoder width 64, chunk 8 x 7. (D = 128, the
// flagship's width, costs about three times the steps' time: docs/recipes/univla.md.)
using bb_t = policies::backbone<policies::backbone_config<64, 4, 256, 2, Lw + 2 * Q + 1, 0, 1, true, false, gelu_erf, 64, 16, 0>>;
using dec_t = heads::latent_action_decoder<64, C, 7, 4, 128>;
using model_t = recipes::univla<bb_t, dec_t, Lw, K, Q>;
// The autoregressive decoder (Table IV's first row, the decoding of OpenVLA and LAPA): the same
// backbone with 8 x 7 = 56 more text positions and 256 bin tokens, started from the latent-
// pretrained backbone (policies::copy_backbone_prefix); no decoder network.
using bb_ar_t = policies::backbone<policies::backbone_config<64, 4, 256, 2, Lw + 2 * Q + 1 + C * 7, 0, 1, true, false, gelu_erf, 64, 16, 0>>;
using ar_model_t = recipes::univla<bb_ar_t, recipes::autoregressive_action_tokens<C, 7>, Lw, K, Q>;

constexpr std::uint64_t default_pretrain_steps = 3000, default_decoder_steps = 12000;  // x batch 16

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
double cpu_now() { return double(std::clock()) / CLOCKS_PER_SEC; }

struct options {
    bool quick = false, baseline = true, lam_only = false, fresh = false;
    int seeds = 3, tasks = 0, demos = 0, eval_inits = 0, eval_first = 10, threads = 2, jobs = 2;
    std::uint64_t lam_steps = 0, pretrain_steps = 0, decoder_steps = 0;
    std::size_t batch = 0;
    double lr = 1e-3, min_success = -1;
    std::string out = "univla_out", json, cache = examples::default_cache_dir();
    std::vector<std::string> only;  // variant keys; empty = all
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("univla", why,
                        "usage: univla [--quick] [--seeds N] [--tasks N] [--demos N] [--lam-steps N] [--pretrain-steps N]\n"
                        "  [--decoder-steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--threads N] [--jobs N]\n"
                        "  [--no-baseline] [--lam-only] [--only KEY[,KEY...]] [--cache DIR] [--out DIR] [--fresh] [--json FILE]\n"
                        "  [--min-success P]\n"
                        "  variant keys: tc, ti, genie, tc_novisual, tc_ar, tc_history, tc_10, tc_25, tc_50, scratch_10,\n"
                        "  scratch_25, scratch_50, scratch_100\n"
                        "  flags: docs/recipes/univla.md\n");
}

options parse(int argc, char** argv) {
    options o;
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    flags.number("--lam-steps", o.lam_steps)
        .number("--decoder-steps", o.decoder_steps)
        .number("--eval-first", o.eval_first)
        .toggle("--fresh", o.fresh)
        .toggle("--no-baseline", o.baseline, false)
        .toggle("--lam-only", o.lam_only)
        .text("--cache", o.cache)
        .parse(argc, argv);
    if (o.tasks == 0) o.tasks = o.quick ? 1 : 2;
    if (o.demos == 0) o.demos = o.quick ? 10 : 50;
    if (o.lam_steps == 0) o.lam_steps = o.quick ? 150 : 800;
    if (o.pretrain_steps == 0) o.pretrain_steps = o.quick ? 100 : default_pretrain_steps;
    if (o.decoder_steps == 0) o.decoder_steps = o.quick ? 100 : default_decoder_steps;
    if (o.batch == 0) o.batch = o.quick ? 8 : 16;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 2 : 10;
    if (o.quick && o.seeds == 3) o.seeds = 1;
    if (!examples::counts_in_range(o.seeds, o.tasks, o.demos, o.eval_inits) || o.threads < 1 || o.jobs < 1 || o.batch < 1 ||
        o.lam_steps < 1 || o.pretrain_steps < 1 || o.decoder_steps < 1 || !(o.lr > 0))
        usage("an option is out of range (tasks 1..10, demos 1..50, inits 1..50, seeds/threads/jobs/batch/steps >= 1, lr > 0)");
    examples::check_eval_window(o.eval_first, o.eval_inits, usage);
    return o;
}

// Features of every frame of an episode: (T*NF, FD).
std::vector<float> episode_features(const features_t& fx, const std::vector<sim::rgb_image>& frames, workspace& ws) {
    std::vector<float> f(frames.size() * NF * FD);
    for (std::size_t t = 0; t < frames.size(); ++t) {
        ws.reset();
        fx.extract(frames[t], {f.data() + t * NF * FD, NF * FD}, ws);
    }
    return f;
}

// One episode as LAM input: its features, instruction embedding, frame count.
struct lam_episode {
    std::vector<float> feat;  // (T*NF, FD)
    std::vector<float> lang;  // (FD)
    std::size_t steps = 0;
};

// A LAM minibatch of random pairs (t, min(t+k, T-1)).
struct lam_batch {
    std::vector<float> ft, fk, lang;
    lam_t::input input(std::size_t B) const {
        lam_t::input in;
        in.batch = B;
        in.f_t = {ft.data(), B * NF};
        in.f_k = {fk.data(), B * NF};
        in.lang = {lang.data(), B};
        return in;
    }
    void pair(const lam_episode& e, std::size_t b, std::size_t t) {
        const std::size_t k = std::min(t + GAP, e.steps - 1);
        std::copy_n(e.feat.data() + t * NF * FD, NF * FD, ft.data() + b * NF * FD);
        std::copy_n(e.feat.data() + k * NF * FD, NF * FD, fk.data() + b * NF * FD);
        std::copy_n(e.lang.data(), FD, lang.data() + b * FD);
    }
};

struct lam_report {
    double recon = 0, recon_copy = 0;  // mean MSE over the last 10% of steps; MSE of predicting f_t
    double used = 0, perplexity = 0;   // of the policy codebook over every pair
    double action_r2 = 0, distractor_r2 = 0;  // code probes (code_probes)
};

lam_report train_lam(lam_t& m, const std::vector<lam_episode>& eps, std::uint64_t steps, std::size_t B, double lr,
                     std::uint64_t seed) {
    lam_report rep;
    auto tc = recipes::recipe_trainer_config(steps, lr, seed);
    tc.ema_decay = 0;
    tc.weight_decay = 1e-2;  // upstream LAM: AdamW, wd 1e-2
    tc.progress = false;
    tc.log_every = 0;
    train::trainer<lam_t> tr(m, tc);
    workspace ws;
    lam_batch lb;
    lb.ft.resize(B * NF * FD);
    lb.fk.resize(B * NF * FD);
    lb.lang.resize(B * FD);
    m.vq_ti.cfg.dead_threshold = m.vq_tc.cfg.dead_threshold = 0.5f;
    std::uint64_t tail = 0;
    double copy = 0;
    tr.run(
        [&](lam_t& mm, std::uint64_t step, rng& r) {
            for (std::size_t b = 0; b < B; ++b) {
                const auto& e = eps[r.below(eps.size())];
                lb.pair(e, b, std::size_t(r.below(e.steps)));
            }
            ws.reset();
            lam_t::cache c;
            const auto L = mm.forward(lb.input(B), c, ws);
            mm.backward(c, ws);
            mm.update_codebooks(c, r);
            if (step + std::max<std::uint64_t>(1, steps / 10) >= steps) {
                rep.recon += L.recon;
                double s = 0;
                for (std::size_t i = 0; i < lb.ft.size(); ++i) s += double(lb.ft[i] - lb.fk[i]) * double(lb.ft[i] - lb.fk[i]);
                copy += s / double(lb.ft.size());
                ++tail;
            }
            return double(L.total);
        },
        nullptr, nullptr);
    rep.recon /= double(std::max<std::uint64_t>(tail, 1));
    rep.recon_copy = copy / double(std::max<std::uint64_t>(tail, 1));
    return rep;
}

// The policy codes of every step of an episode (T*Q): pairs (t, min(t+k, T-1)).
std::vector<std::int32_t> episode_labels(const lam_t& m, const lam_episode& e, workspace& ws) {
    std::vector<std::int32_t> ids(e.steps * Q);
    lam_batch lb;
    constexpr std::size_t chunk = 32;
    lb.ft.resize(chunk * NF * FD);
    lb.fk.resize(chunk * NF * FD);
    lb.lang.resize(chunk * FD);
    for (std::size_t t0 = 0; t0 < e.steps; t0 += chunk) {
        const std::size_t n = std::min(chunk, e.steps - t0);
        for (std::size_t b = 0; b < n; ++b) lb.pair(e, b, t0 + b);
        ws.reset();
        m.labels(lb.input(n), {ids.data() + t0 * Q, n * Q}, ws);
    }
    return ids;
}

struct labelled {
    std::vector<std::vector<std::int32_t>> video, demos;  // per episode (T*Q)
    lam_report rep;
};

// Held-out R^2 of ridge probes (lambda 1) from a pair's inputs x(t) (width d) to (a) the mean
// normalized expert action over a[t .. t+k) on the labelled demos and (b) the moving object's
// displacement y(t+k) - y(t) on the Panda's distractor video; fit on even episodes, tested on odd.
// x_demo(e, t, x) / x_video(e, t, x) append the inputs of pair t of demo / video episode e.
template <class XDemo, class XVideo>
std::pair<double, double> pair_probes(std::size_t d, const sim::dataset& demos, const std::vector<sim::video_episode>& video,
                                      XDemo&& x_demo, XVideo&& x_video) {
    const policies::normalizer an(sim::action_stats(demos), policies::norm_mode::q01_q99);
    std::pair<double, double> r2;
    {
        std::vector<double> xs[2], ys[2];
        for (std::size_t e = 0; e < demos.episodes.size(); ++e) {
            const auto& acts = demos.episodes[e].actions;
            for (std::size_t t = 0; t < acts.size(); ++t) {
                x_demo(e, t, xs[e % 2]);
                for (std::size_t j = 0; j < 7; ++j) {
                    double m = 0;
                    for (std::size_t i = t; i < std::min(acts.size(), t + GAP); ++i) m += an.normalize(acts[i][j], j);
                    ys[e % 2].push_back(m / double(std::min(acts.size(), t + GAP) - t));
                }
            }
        }
        r2.first = analysis::ridge_probe_r2(xs[0], ys[0], xs[1], ys[1], d, 7, 1.0);
    }
    {
        std::vector<double> xs[2], ys[2];
        const sim::distractor_settings ds;
        std::size_t n = 0;
        for (std::size_t e = 0; e < video.size(); ++e) {
            if (video[e].embodiment != "panda") continue;
            const auto& v = video[e];
            const int T = int(v.size());
            for (int t = 0; t < T; ++t) {
                x_video(e, std::size_t(t), xs[n % 2]);
                ys[n % 2].push_back(sim::distractor_object_y(ds, v.seed, std::min(t + int(GAP), T - 1)) -
                                    sim::distractor_object_y(ds, v.seed, t));
            }
            ++n;
        }
        r2.second = analysis::ridge_probe_r2(xs[0], ys[0], xs[1], ys[1], d, 1, 1.0);
    }
    return r2;
}

// The probes from the one-hot codes of a pair (Q x K).
void code_probes(labelled& lab, const sim::dataset& demos, const std::vector<sim::video_episode>& video) {
    auto onehot = [](const std::vector<std::int32_t>& ids, std::size_t t, std::vector<double>& x) {
        for (std::size_t q = 0; q < Q; ++q)
            for (std::size_t k = 0; k < K; ++k) x.push_back(ids[t * Q + q] == std::int32_t(k) ? 1.0 : 0.0);
    };
    std::tie(lab.rep.action_r2, lab.rep.distractor_r2) =
        pair_probes(Q * K, demos, video, [&](std::size_t e, std::size_t t, std::vector<double>& x) { onehot(lab.demos[e], t, x); },
                    [&](std::size_t e, std::size_t t, std::vector<double>& x) { onehot(lab.video[e], t, x); });
}

// The same probes from the feature change itself, f_{t+k} - f_t, without a LAM: per patch
// (NF x FD inputs) or averaged over the patches (FD inputs). What the frozen features hold about
// the action and the distractor, the reference for the codes' probes.
std::pair<double, double> feature_probes(bool pooled, const std::vector<lam_episode>& lam_demos, const std::vector<lam_episode>& lam_video,
                                         const sim::dataset& demos, const std::vector<sim::video_episode>& video) {
    auto change = [pooled](const lam_episode& e, std::size_t t, std::vector<double>& x) {
        const std::size_t k = std::min(t + GAP, e.steps - 1);
        const float* a = e.feat.data() + t * NF * FD;
        const float* b = e.feat.data() + k * NF * FD;
        if (!pooled) {
            for (std::size_t i = 0; i < NF * FD; ++i) x.push_back(double(b[i]) - double(a[i]));
            return;
        }
        for (std::size_t j = 0; j < FD; ++j) {
            double m = 0;
            for (std::size_t p = 0; p < NF; ++p) m += double(b[p * FD + j]) - double(a[p * FD + j]);
            x.push_back(m / double(NF));
        }
    };
    return pair_probes(pooled ? FD : NF * FD, demos, video,
                       [&](std::size_t e, std::size_t t, std::vector<double>& x) { change(lam_demos[e], t, x); },
                       [&](std::size_t e, std::size_t t, std::vector<double>& x) { change(lam_video[e], t, x); });
}

double tail_mean(const std::vector<double>& v) {
    if (v.empty()) return 0;
    const std::size_t n = std::max<std::size_t>(1, v.size() / 10);
    double s = 0;
    for (std::size_t i = v.size() - n; i < v.size(); ++i) s += v[i];
    return s / double(n);
}

// One policy variant: which codes it learns, its prompt and decoder, its share of the labels,
// and whether it starts from the latent-token pretraining.
struct variant {
    std::string key, label;
    std::string lam;  // "TC", "TI" or "Genie": the codes of the pretraining and of the decoder stage's CE
    bool history = false, visual = true, pretrained = true;
    double frac = 1.0;            // labelled share of the demonstrations
    bool autoregressive = false;  // the chunk as 256-bin tokens from the backbone instead of the decoder
};
std::string pct(double f) { return std::to_string(int(std::lround(100 * f))); }
const std::vector<double>& fractions() {
    static const std::vector<double> f = {0.10, 0.25, 0.50, 1.00};
    return f;
}
std::vector<variant> all_variants(bool baseline) {
    std::vector<variant> v = {
        {"tc", "task-centric latents", "TC"},
        {"ti", "task-irrelevant latents", "TI"},
        {"genie", "single-stage (Genie) latents", "Genie"},
        {"tc_novisual", "decoder w/o visual queries", "TC", false, false},
        {"tc_ar", "autoregressive decoder (256 bins)", "TC", false, true, true, 1.0, true},
        {"tc_history", "with history action", "TC", true},
    };
    for (double f : fractions())
        if (f < 1.0) v.push_back({"tc_" + pct(f), "task-centric, " + pct(f) + "% labels", "TC", false, true, true, f});
    if (baseline)
        for (double f : fractions()) v.push_back({"scratch_" + pct(f), "no latent pretraining, " + pct(f) + "% labels", "TC", false, true, false, f});
    return v;
}
std::vector<variant> variants(const options& o) {
    const auto v = all_variants(o.baseline);
    if (o.only.empty()) return v;
    std::vector<variant> picked;
    for (const auto& k : o.only) {
        const auto it = std::find_if(v.begin(), v.end(), [&](const variant& x) { return x.key == k; });
        if (it == v.end()) {
            std::string keys;
            for (const auto& x : all_variants(true)) keys += (keys.empty() ? "" : ", ") + x.key;
            usage("--only: unknown variant '" + k + "' (" + keys + "; scratch_* not with --no-baseline)");
        }
        picked.push_back(*it);
    }
    return picked;
}

// One (variant, seed) run, as stored in DIR/runs/.
struct seed_result {
    sim::rate sr;
    double ce_pre = 0, ce = 0, l1 = 0;  // tail means (ce_pre 0 without pretraining)
    double seconds = 0;                 // pretraining (when used) + decoder stage + evaluation
    lam_report lam;                     // the LAM whose codes the run learned
    double open_l1 = -1;                // open_loop_l1 (-1: a run stored before it was measured)
};

value lam_to_json(const lam_report& r) {
    value x = value::make_object();
    x.set("recon_mse", value::make_number(r.recon));
    x.set("copy_mse", value::make_number(r.recon_copy));
    x.set("codes_used", value::make_number(r.used));
    x.set("perplexity", value::make_number(r.perplexity));
    x.set("action_r2", value::make_number(r.action_r2));
    x.set("distractor_r2", value::make_number(r.distractor_r2));
    return x;
}
lam_report lam_from_json(const value& x) {
    lam_report r;
    r.recon = x.at("recon_mse").as_double();
    r.recon_copy = x.at("copy_mse").as_double();
    r.used = x.at("codes_used").as_double();
    r.perplexity = x.at("perplexity").as_double();
    r.action_r2 = x.at("action_r2").as_double();
    r.distractor_r2 = x.at("distractor_r2").as_double();
    return r;
}
value to_json(const seed_result& r) {
    value o = value::make_object();
    o.set("success", examples::rate_to_json(r.sr));
    o.set("ce_pretraining", value::make_number(r.ce_pre));
    o.set("ce_decoder_stage", value::make_number(r.ce));
    o.set("l1", value::make_number(r.l1));
    o.set("seconds", value::make_number(r.seconds));
    o.set("lam", lam_to_json(r.lam));
    o.set("open_loop_l1", value::make_number(r.open_l1));
    return o;
}
seed_result seed_result_from_json(const value& v) {
    seed_result r;
    r.sr = examples::rate_from_json(v.at("success"));
    r.ce_pre = v.at("ce_pretraining").as_double();
    r.ce = v.at("ce_decoder_stage").as_double();
    r.l1 = v.at("l1").as_double();
    r.seconds = v.at("seconds").as_double();
    r.lam = lam_from_json(v.at("lam"));
    if (const value* x = v.find("open_loop_l1")) r.open_l1 = x->as_double();
    return r;
}

// The mini-VLM whose vision side gives the frame features.
recipes::mini_vlm_recipe mini_vlm_recipe_of(const options& o) { return examples::mini_vlm_recipe_for(o.quick); }

// Everything that shapes a (variant, seed) run's result except its key (--seeds, --only,
// --threads, --jobs, --cache and --json do not; the feature encoder enters as the mini-VLM's
// cache key). Bump "format" when a run computes something else or is stored differently.
value run_fingerprint(const options& o) {
    value c = value::make_object();
    c.set("program", value::make_string("univla"));
    c.set("format", value::make_number(std::uint64_t(3)));
    c.set("quick", value::make_bool(o.quick));
    c.set("features", value::make_string("mini_vlm-" + recipes::mini_vlm_key(mini_vlm_recipe_of(o), policies::world_tokenizer())));
    c.set("tasks", value::make_number(std::uint64_t(o.tasks)));
    c.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
    c.set("lam_steps", value::make_number(o.lam_steps));
    c.set("pretrain_steps", value::make_number(o.pretrain_steps));
    c.set("decoder_steps", value::make_number(o.decoder_steps));
    c.set("batch", value::make_number(std::uint64_t(o.batch)));
    c.set("lr", value::make_number(o.lr));
    c.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
    c.set("eval_first_init", value::make_number(std::uint64_t(o.eval_first)));
    return c;
}

// Pooled over the seeds of one variant.
struct run_result {
    recipes::pooled_rate sr;
    double ce_pre = 0, ce = 0, l1 = 0;  // tail means, averaged over seeds
    double seconds = 0;
    std::vector<double> open_l1;  // per seed, where measured
};

// The value of a key computed once per process, however many runs ask for it at once: the first
// caller computes it, the others wait for it (the runs of one seed share its LAMs and pretrained
// policies). A throw leaves the key uncomputed for the next caller.
template <class V>
class computed_once {
public:
    template <class Make>
    std::shared_ptr<const V> get(const std::string& key, Make&& make) {
        std::shared_ptr<slot> s;
        {
            std::lock_guard<std::mutex> lk(m_);
            auto& p = slots_[key];
            if (!p) p = std::make_shared<slot>();
            s = p;
        }
        std::call_once(s->once, [&] { s->value = std::make_shared<const V>(make()); });
        return s->value;
    }

private:
    struct slot {
        std::once_flag once;
        std::shared_ptr<const V> value;
    };
    std::mutex m_;
    std::map<std::string, std::shared_ptr<slot>> slots_;
};

struct experiment {
    const options& o;
    const sim::dataset& demos;
    const std::vector<sim::video_episode>& video;
    std::vector<sim::episode_spec> specs;
    std::size_t kernel_threads = 1;
    int eval_threads = 1;
    policies::execution_config ex{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};

    std::vector<recipes::univla_clip> video_clips(const labelled& lab) const {
        std::vector<recipes::univla_clip> v;
        for (std::size_t e = 0; e < video.size(); ++e)
            v.push_back({&video[e].agentview, &video[e].wrist, video[e].language, lab.video[e], nullptr});
        return v;
    }
    // The first ceil(frac * demos) demonstrations of every task.
    std::vector<recipes::univla_clip> demo_clips(const labelled& lab, double frac) const {
        const std::size_t per_task = std::max<std::size_t>(1, std::size_t(std::ceil(frac * double(o.demos) - 1e-9)));
        std::map<int, std::size_t> taken;
        std::vector<recipes::univla_clip> v;
        for (std::size_t e = 0; e < demos.episodes.size(); ++e) {
            const auto& d = demos.episodes[e];
            if (taken[d.task]++ >= per_task) continue;
            v.push_back({&d.agentview, &d.wrist, d.language, lab.demos[e], &d.actions});
        }
        return v;
    }

    template <class Model = model_t>
    std::unique_ptr<Model> fresh(std::uint64_t sd, bool history) const {
        auto m = std::make_unique<Model>(policies::world_tokenizer(), recipes::univla_config{.history = history, .frame_gap = GAP});
        rng r(sd);
        m->init(r);
        recipes::sincos_patch_positions(*m);
        recipes::fit_normalizers(*m, demos);
        return m;
    }

    // The recipe trainer (AdamW, warmup, cosine, EMA 0.999; the model ends on its EMA weights).
    template <class Model, class Fn>
    double train(Model& m, const recipes::univla_samples<Model>& data, std::uint64_t steps, std::uint64_t sd, Fn&& loss_fn,
                 std::vector<double>& curve) const {
        auto tc = recipes::recipe_trainer_config(steps, o.lr, sd);
        tc.progress = false;
        tc.log_every = 0;
        train::trainer<Model> tr(m, tc);
        workspace ws;
        typename Model::batch b;
        const double t0 = now();
        tr.run(
            [&](Model& mm, std::uint64_t, rng& r) {
                data.sample(b, o.batch, r);
                ws.reset();
                const auto L = loss_fn(mm, b, ws);
                curve.push_back(L);
                return L;
            },
            nullptr, nullptr);
        return now() - t0;
    }

    // Mean |chunk - target| (normalized) of greedy decoding (the codes, then the decoder or the
    // bins) on 256 samples spread evenly over the labelled training set: beside the teacher-forced
    // L1 of training, the error when the model's own codes and bins are fed back.
    template <class Model>
    static double open_loop_l1(const Model& m, const recipes::univla_samples<Model>& data) {
        constexpr std::size_t n = 256, B = 16;
        typename Model::batch b;
        b.resize(B);
        workspace ws;
        std::vector<float> chunk(B * Model::C * Model::A);
        double sum = 0;
        for (std::size_t s = 0; s < n; s += B) {
            for (std::size_t i = 0; i < B; ++i) data.fill(b, i, (s + i) * data.size() / n);
            ws.reset();
            m.predict(b, {chunk.data(), B * Model::C}, ws);
            for (std::size_t k = 0; k < chunk.size(); ++k) sum += std::fabs(double(chunk[k]) - double(b.actions[k]));
        }
        return sum / double(n * Model::C * Model::A);
    }

    // The time of one chunk's prediction (act(): greedy latent codes, then the decoder or the bin
    // tokens), which the weights do not change: the median of 9 calls, after one that sizes the
    // session, on the first frame of the first demonstration.
    template <class Model>
    double chunk_time_ms(const Model& m) const {
        const auto& d = demos.episodes.front();
        sim::observation obs;
        obs.agentview = d.agentview.front();
        obs.wrist = d.wrist.front();
        obs.language = d.language;
        obs.step = 0;
        typename Model::session s;
        std::vector<sim::action> out(Model::C);
        rng r(1);
        std::vector<double> ms;
        for (int i = 0; i < 10; ++i) {
            const double t0 = now();
            m.act(obs, s, out, r);
            if (i > 0) ms.push_back(1e3 * (now() - t0));
        }
        std::nth_element(ms.begin(), ms.begin() + ms.size() / 2, ms.end());
        return ms[ms.size() / 2];
    }

    struct pretrained {
        model_t model;
        double ce = 0, seconds = 0;
    };
    // Latent-token pretraining on both videos.
    pretrained pretrain(const labelled& lab, std::uint64_t sd, bool history) const {
        auto m = fresh(sd, history);
        const recipes::univla_samples<model_t> data(video_clips(lab), *m, false);
        std::vector<double> curve;
        pretrained p{*m, 0, 0};
        p.seconds = train(p.model, data, o.pretrain_steps, sd, [](model_t& mm, const model_t::batch& b, workspace& ws) {
            return double(mm.latent_loss_and_backward(b, ws).ce);
        }, curve);
        p.ce = tail_mean(curve);
        return p;
    }

    // Decoder stage on a labelled fraction, then closed-loop evaluation.
    template <class Model>
    sim::rate finetune_eval(Model& m, const labelled& lab, double frac, bool visual, std::uint64_t sd, double& ce, double& l1,
                            double& open_l1, double& secs) const {
        if constexpr (!Model::autoregressive) m.decoder.use_visual = visual;
        const recipes::univla_samples<Model> data(demo_clips(lab, frac), m, true);
        std::vector<double> ces, l1s, totals;
        secs += train(m, data, o.decoder_steps, sd + 100, [&](Model& mm, const typename Model::batch& b, workspace& ws) {
            const auto L = mm.decoder_loss_and_backward(b, ws);
            ces.push_back(L.ce);
            l1s.push_back(L.l1);
            return double(L.total);
        }, totals);
        ce = tail_mean(ces);
        l1 = tail_mean(l1s);
        const double t0 = now();
        open_l1 = open_loop_l1(m, data);
        const auto r = recipes::success_of(recipes::evaluate(m, specs, ex, sd, eval_threads, kernel_threads));
        secs += now() - t0;
        return r;
    }
};

// The three LAMs of a seed and the codes they give every episode.
struct seed_lams {
    std::map<std::string, labelled> labs;  // "TI", "TC", "Genie"
    double seconds = 0;
};
seed_lams train_lams(std::uint64_t sd, const options& o, const std::vector<lam_episode>& lam_video, const std::vector<lam_episode>& lam_demos,
                     const sim::dataset& demos, const std::vector<sim::video_episode>& video) {
    const double tl = now();
    seed_lams out;
    auto& labs = out.labs;
    lam_t stage1, genie;
    {
        rng r(sd * 7919);
        stage1.init(r, recipes::lam_stage::task_irrelevant);
        rng r2(sd * 7919 + 1);
        genie.init(r2, recipes::lam_stage::single);
    }
    auto label_all = [&](const lam_t& m, labelled& lab) {
        workspace ws;
        for (const auto& e : lam_video) lab.video.push_back(episode_labels(m, e, ws));
        for (const auto& e : lam_demos) lab.demos.push_back(episode_labels(m, e, ws));
        std::vector<std::int32_t> all;
        for (const auto& v : lab.video) all.insert(all.end(), v.begin(), v.end());
        const auto st = heads::code_stats(all, K, ws);
        lab.rep.used = st.used_fraction;
        lab.rep.perplexity = st.perplexity;
        code_probes(lab, demos, video);
    };
    labs["TI"].rep = train_lam(stage1, lam_video, o.lam_steps, 32, 1e-3, sd);
    label_all(stage1, labs["TI"]);
    lam_t stage2 = stage1;
    {
        rng r(sd * 7919 + 2);
        stage2.begin_task_centric(r);
    }
    labs["TC"].rep = train_lam(stage2, lam_video, o.lam_steps, 32, 1e-3, sd + 1000);
    label_all(stage2, labs["TC"]);
    labs["Genie"].rep = train_lam(genie, lam_video, 2 * o.lam_steps, 32, 1e-3, sd + 2000);
    label_all(genie, labs["Genie"]);
    out.seconds = now() - tl;
    std::fprintf(stderr, "univla: seed %llu LAMs in %.0f s (recon TI %.4f, TC %.4f, Genie %.4f; copy %.4f)\n", (unsigned long long)sd,
                 out.seconds, labs["TI"].rep.recon, labs["TC"].rep.recon, labs["Genie"].rep.recon, labs["TC"].rep.recon_copy);
    return out;
}

const char* lam_name(const std::string& k) {
    return k == "Genie" ? "single-stage (Genie)" : k == "TI" ? "stage 1: task-irrelevant (language to the decoder)"
                                                              : "stage 2: task-centric (stage-1 codebook frozen)";
}

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        examples::launch run(argc, argv);
        train::communicator& comm = run.comm();
        const double t_start = now(), c_start = cpu_now();
        std::filesystem::create_directories(o.out);
        const std::size_t kernel_threads = o.jobs > 1 ? 1 : std::size_t(o.threads);
        const int eval_threads = o.jobs > 1 ? 1 : o.threads;
        kernels::set_default_threads(kernel_threads);
        // ---- data -----------------------------------------------------------------------------
        std::vector<sim::episode_spec> vspecs;
        for (int k = 0; k < o.tasks; ++k)
            for (int i = 0; i < o.demos; ++i) vspecs.push_back({sim::suite::spatial, k, sim::demo_pool_begin + i, {}});
        const sim::dataset demos = recipes::task_demos(sim::suite::spatial, o.tasks, o.demos);
        std::vector<sim::video_episode> video = sim::record_video(vspecs, sim::embodiment::panda(), sim::distractor_settings{});
        {
            auto vb = sim::record_video(vspecs, sim::embodiment::panda_b(), sim::distractor_settings{});
            for (auto& v : vb) video.push_back(std::move(v));
        }
        std::size_t video_frames = 0;
        for (const auto& v : video) video_frames += v.size();
        std::fprintf(stderr, "univla: %zu demonstrations (%zu steps), %zu video episodes (%zu frames, 2 embodiments) in %.1f s\n",
                     demos.episodes.size(), demos.steps(), video.size(), video_frames, now() - t_start);

        // ---- frozen features: the pretrained mini-VLM's vision side ----------------------------
        kernels::set_default_threads(std::size_t(o.threads));  // a first-use pretraining uses them all
        const auto log = [](const std::string& m) { std::fprintf(stderr, "univla: %s\n", m.c_str()); };
        auto vlm = examples::root_first(comm, [&] { return recipes::pretrained_mini_vlm(o.cache, mini_vlm_recipe_of(o), log); });
        std::fprintf(stderr, "univla: frame features from the mini-VLM %s (%s; held-out VQA accuracy %.1f %%, per-type majority %.1f %%)\n",
                     vlm.key.c_str(), vlm.path.c_str(), 100 * vlm.scores.heldout_all, 100 * vlm.scores.majority_all);
        kernels::set_default_threads(1);
        const features_t fx{std::move(vlm.pre.model)};
        const policies::word_tokenizer tok = std::move(vlm.pre.tokenizer);
        const double tf = now();
        std::vector<lam_episode> lam_video(video.size()), lam_demos(demos.episodes.size());
        // One episode per call, spread over --jobs threads (kernels on one thread each).
        recipes::run_jobs(video.size() + demos.episodes.size(), std::size_t(o.jobs), [&](std::size_t i) {
            const bool is_video = i < video.size();
            lam_episode& e = is_video ? lam_video[i] : lam_demos[i - video.size()];
            const auto& frames = is_video ? video[i].agentview : demos.episodes[i - video.size()].agentview;
            const std::string& lang = is_video ? video[i].language : demos.episodes[i - video.size()].language;
            workspace ws;
            e.feat = episode_features(fx, frames, ws);
            e.lang.resize(FD);
            recipes::instruction_embedding(fx.backbone, tok, lang, e.lang);
            e.steps = frames.size();
        });
        kernels::set_default_threads(kernel_threads);
        std::fprintf(stderr, "univla: features of %zu frames in %.1f s\n", video_frames + demos.steps(), now() - tf);

        experiment X{o, demos, video, recipes::task_specs(sim::suite::spatial, o.tasks, o.eval_first, o.eval_first + o.eval_inits),
                     kernel_threads, eval_threads};
        std::map<std::string, std::map<int, lam_report>> lam_by_seed;  // LAM -> seed -> its report
        std::map<std::string, run_result> res;
        const auto vars = variants(o);
        if (o.lam_only) {
            for (int seed = 0; seed < o.seeds; ++seed) {
                const auto L = train_lams(std::uint64_t(seed + 1), o, lam_video, lam_demos, demos, video);
                for (const auto& [k, l] : L.labs) lam_by_seed[k][seed + 1] = l.rep;
            }
        } else {
            // ---- policies: one (variant, seed) run per job ------------------------------------
            // The runs of a seed share its LAMs and its pretrained policies (computed once, by the
            // first run that needs them); each run copies the pretrained weights it starts from.
            computed_once<seed_lams> lams;
            computed_once<experiment::pretrained> pres;
            const std::size_t n_runs = vars.size() * std::size_t(o.seeds);
            auto run_key = [&](std::size_t job) {
                return vars[job / std::size_t(o.seeds)].key + "_seed" + std::to_string(job % std::size_t(o.seeds) + 1);
            };
            auto run_one = [&](std::size_t job) {
                const auto& v = vars[job / std::size_t(o.seeds)];
                const std::uint64_t sd = std::uint64_t(job % std::size_t(o.seeds) + 1);
                const auto L = lams.get(std::to_string(sd), [&] { return train_lams(sd, o, lam_video, lam_demos, demos, video); });
                const labelled& lab = L->labs.at(v.lam);
                seed_result sr;
                sr.lam = lab.rep;
                std::unique_ptr<model_t> m;
                std::unique_ptr<ar_model_t> ar;
                if (v.pretrained) {
                    const auto P = pres.get(std::to_string(sd) + "/" + v.lam + (v.history ? "/history" : ""),
                                            [&] { return X.pretrain(lab, sd, v.history); });
                    if (v.autoregressive) {  // the latent-pretrained backbone; the bin rows and positions as initialised
                        ar = X.fresh<ar_model_t>(sd, v.history);
                        policies::copy_backbone_prefix(ar->backbone, P->model.backbone);
                    } else {
                        m = std::make_unique<model_t>(P->model);
                    }
                    sr.ce_pre = P->ce;
                    sr.seconds = P->seconds;
                } else {
                    VLAT_CHECK(!v.autoregressive, "univla: the autoregressive variant starts from the latent pretraining");
                    m = X.fresh(sd, v.history);
                }
                sr.sr = ar ? X.finetune_eval(*ar, lab, v.frac, v.visual, sd, sr.ce, sr.l1, sr.open_l1, sr.seconds)
                           : X.finetune_eval(*m, lab, v.frac, v.visual, sd, sr.ce, sr.l1, sr.open_l1, sr.seconds);
                std::fprintf(stderr, "univla: seed %llu %-14s %s (CE pre %.3f, CE %.3f, L1 %.4f, greedy L1 %.4f, %.0f s)\n",
                             (unsigned long long)sd, v.key.c_str(), sim::format_rate(sr.sr).c_str(), sr.ce_pre, sr.ce, sr.l1, sr.open_l1,
                             sr.seconds);
                return to_json(sr);
            };
            const recipes::run_store store(o.out, run_fingerprint(o));
            const auto stored = recipes::run_jobs_resumable(n_runs, std::size_t(o.jobs), run_key, store, run_one,
                                                            {.fresh = o.fresh, .progress = true, .label = "univla",
                                                             .validate = [](const value& v) { (void)seed_result_from_json(v); }, .comm = &comm});
            if (!comm.is_root()) return examples::exit_ok;  // rank 0 reports
            // The LAM table from the runs that learned each LAM's codes, one report per seed.
            for (std::size_t vi = 0; vi < vars.size(); ++vi) {
                run_result& rr = res[vars[vi].key];
                for (int seed = 0; seed < o.seeds; ++seed) {
                    const seed_result sr = seed_result_from_json(stored[vi * std::size_t(o.seeds) + std::size_t(seed)]);
                    rr.sr.add(sr.sr);
                    rr.ce_pre += sr.ce_pre / o.seeds;
                    rr.ce += sr.ce / o.seeds;
                    rr.l1 += sr.l1 / o.seeds;
                    rr.seconds += sr.seconds;
                    if (sr.open_l1 >= 0) rr.open_l1.push_back(sr.open_l1);
                    lam_by_seed[vars[vi].lam].emplace(seed + 1, sr.lam);
                }
            }
        }
        // Means over the seeds that report each LAM, and the per-seed probe values.
        std::map<std::string, lam_report> lam_rep;
        std::map<std::string, std::vector<double>> action_r2, distractor_r2;  // in seed order
        for (const auto& [k, per] : lam_by_seed) {
            auto& a = lam_rep[k];
            const double n = double(per.size());
            for (const auto& [sd, r] : per) {
                a.recon += r.recon / n;
                a.recon_copy += r.recon_copy / n;
                a.used += r.used / n;
                a.perplexity += r.perplexity / n;
                a.action_r2 += r.action_r2 / n;
                a.distractor_r2 += r.distractor_r2 / n;
                action_r2[k].push_back(r.action_r2);
                distractor_r2[k].push_back(r.distractor_r2);
            }
        }
        // "0.073 ± 0.021 (t95, 3 seeds)" / "0.073 (1 seed)"; per seed "0.05 / 0.08 / 0.09".
        auto mean_cell = [](const std::vector<double>& xs) {
            double m = 0;
            for (double x : xs) m += x / double(xs.size());
            if (xs.size() < 2) return recipes::fixed(m, 3) + " (1 seed)";
            const auto [lo, hi] = recipes::mean_t95(xs);
            return recipes::fixed(m, 3) + " ± " + recipes::fixed((hi - lo) / 2, 3) + " (t95, " + std::to_string(xs.size()) + " seeds)";
        };
        auto seeds_cell = [](const std::vector<double>& xs) {
            std::string c;
            for (double x : xs) c += (c.empty() ? "" : " / ") + recipes::fixed(x, 3);
            return c;
        };
        // Paired over the seeds both LAMs report: a - b per seed.
        auto paired = [&](const std::string& a, const std::string& b) {
            std::vector<double> d;
            if (!lam_by_seed.count(a) || !lam_by_seed.count(b)) return d;
            for (const auto& [sd, r] : lam_by_seed[a])
                if (const auto it = lam_by_seed[b].find(sd); it != lam_by_seed[b].end()) d.push_back(r.action_r2 - it->second.action_r2);
            return d;
        };
        auto has = [&](const std::string& key) { return res.count(key) > 0; };
        // The reference probes (the report's only): the feature change itself, per patch and
        // averaged over the patches.
        const double tp = now();
        const auto feat_probe = feature_probes(false, lam_demos, lam_video, demos, video);
        const auto pooled_probe = feature_probes(true, lam_demos, lam_video, demos, video);
        std::fprintf(stderr, "univla: feature-change probes in %.1f s (R2 -> action %.3f per patch, %.3f pooled)\n", now() - tp,
                     feat_probe.first, pooled_probe.first);

        // The decoding time per chunk of each decoder (weight-independent: untrained models).
        std::map<std::string, double> chunk_ms;
        if (!o.lam_only) {
            kernels::set_default_threads(1);
            auto par = X.fresh(1, false);
            chunk_ms["tc"] = X.chunk_time_ms(*par);
            par->decoder.use_visual = false;
            chunk_ms["tc_novisual"] = X.chunk_time_ms(*par);
            chunk_ms["tc_ar"] = X.chunk_time_ms(*X.fresh<ar_model_t>(1, false));
            kernels::set_default_threads(kernel_threads);
        }

        // ---- tables -------------------------------------------------------------------------------
        const double wall = now() - t_start, cpu = cpu_now() - c_start;
        std::printf("## UniVLA in miniature (libero_spatial tasks 0..%d, %d demos/task, LAM %llu steps/stage, pretraining %llu and "
                    "decoder %llu steps x batch %zu, seeds 1..%d, init ids %d..%d%s)\n\n",
                    o.tasks - 1, o.demos, (unsigned long long)o.lam_steps, (unsigned long long)o.pretrain_steps,
                    (unsigned long long)o.decoder_steps, o.batch, o.seeds, o.eval_first, o.eval_first + o.eval_inits - 1,
                    o.quick ? ", --quick" : "");
        std::printf("### Latent action models (feature MSE over the last 10%% of steps; codes over every video pair)\n\n");
        {
            std::vector<std::vector<std::string>> rows;
            for (const std::string k : {"Genie", "TI", "TC"}) {
                if (!lam_rep.count(k)) continue;
                const auto& r = lam_rep[k];
                rows.push_back({lam_name(k), recipes::fixed(r.recon, 4), recipes::fixed(r.recon_copy, 4), recipes::fixed(100 * r.used, 0) + "%",
                                recipes::fixed(r.perplexity, 2), mean_cell(action_r2[k]), seeds_cell(action_r2[k]),
                                mean_cell(distractor_r2[k])});
            }
            rows.push_back({"reference: f_{t+8} - f_t, per patch (no codes)", "-", "-", "-", "-", recipes::fixed(feat_probe.first, 3), "-",
                            recipes::fixed(feat_probe.second, 3)});
            rows.push_back({"reference: f_{t+8} - f_t, mean over patches (no codes)", "-", "-", "-", "-", recipes::fixed(pooled_probe.first, 3),
                            "-", recipes::fixed(pooled_probe.second, 3)});
            std::printf("%s\n", recipes::markdown_table({"latent action model", "recon MSE", "copy-f_t MSE", "codes used", "perplexity",
                                                          "R2 codes -> expert action", "per seed", "R2 codes -> distractor motion"},
                                                         rows)
                                    .c_str());
            std::printf("(R2: held-out ridge probes from the one-hot codes, or from the feature change in the reference rows; expert action = mean normalized action over the 8 steps "
                        "of the pair, on the labelled demos; distractor motion = the moving box's y(t+8) - y(t), on the Panda video; "
                        "mean over seeds with a Student-t 95%% interval.)\n\n");
            std::vector<std::vector<std::string>> diffs;
            for (const auto& [a, b] : std::vector<std::pair<std::string, std::string>>{{"TC", "TI"}, {"TC", "Genie"}, {"Genie", "TI"}}) {
                const auto d = paired(a, b);
                if (d.empty()) continue;
                std::string verdict = "1 seed: no interval";
                if (d.size() >= 2) {
                    const auto [lo, hi] = recipes::mean_t95(d);
                    verdict = lo > 0 ? "yes (interval above 0)" : hi < 0 ? "no: reversed (interval below 0)" : "cannot tell (interval holds 0)";
                }
                diffs.push_back({std::string(a) + " - " + b, seeds_cell(d), mean_cell(d), verdict});
            }
            if (!diffs.empty())
                std::printf("%s\n", recipes::markdown_table({"R2 -> expert action, paired by seed", "per seed", "mean [t95]", "first > second?"}, diffs)
                                        .c_str());
        }
        if (!o.lam_only) {
            auto row = [&](const std::string& label, const std::string& key) {
                if (!has(key)) return std::vector<std::string>{label, "-", "-", "-", "-", "-", "-"};
                const auto& r = res[key];
                return std::vector<std::string>{label, r.sr.cell(), r.sr.seed_cell(), r.sr.seeds_cell(), recipes::fixed(r.ce_pre, 3),
                                                recipes::fixed(r.ce, 3), recipes::fixed(r.l1, 4)};
            };
            const std::vector<std::string> hdr = {"variant", "SR [Wilson 95%]", "seed mean [t95]", "per seed %", "CE (pretraining)",
                                                  "CE (decoder stage)", "L1"};
            std::printf("### Latent actions (Table III analogue): success rate, 100%% labels\n\n");
            std::printf("%s\n", recipes::markdown_table(hdr, {row("single-stage (Genie) latents", "genie"), row("task-irrelevant latents", "ti"),
                                                               row("task-centric latents", "tc")})
                                    .c_str());
            std::printf("### Latent action decoder (Table IV analogue)\n\n");
            {
                auto hdr4 = hdr;
                hdr4.push_back("L1 greedy");
                hdr4.push_back("ms per chunk");
                std::vector<std::vector<std::string>> rows;
                for (const auto& [label, key] : std::vector<std::pair<std::string, std::string>>{
                         {"autoregressive decoder (256 bins)", "tc_ar"}, {"decoder w/o visual queries", "tc_novisual"},
                         {"decoder with visual queries", "tc"}}) {
                    rows.push_back(row(label, key));
                    const auto& g = has(key) ? res[key].open_l1 : std::vector<double>{};
                    double gm = 0;
                    for (double x : g) gm += x / double(g.size());
                    rows.back().push_back(g.empty() ? "-" : recipes::fixed(gm, 4));
                    rows.back().push_back(recipes::fixed(chunk_ms.at(key), 2));
                }
                std::printf("%s\n", recipes::markdown_table(hdr4, rows).c_str());
                std::printf("(autoregressive: CE = the latent codes' CE, L1 = the teacher-forced argmax bins' centres against the target; "
                            "L1 greedy: the chunk decoded from the model's own codes (and bins) against the target on 256 training samples, "
                            "mean over seeds; ms per chunk: one act() on one kernel thread, greedy latent codes then the decoder or the %zu bin "
                            "tokens, median of 9 calls; the weights do not change it.)\n\n",
                            C * 7);
            }
            std::printf("### History latent actions (Table V analogue)\n\n");
            std::printf("%s\n", recipes::markdown_table(hdr, {row("instruction only", "tc"), row("with history action", "tc_history")}).c_str());
            std::printf("### Data efficiency: success rate against the labelled fraction\n\n");
            auto tc_key = [](double f) { return f == 1.0 ? std::string("tc") : "tc_" + pct(f); };
            {
                std::vector<std::vector<std::string>> rows;
                for (double f : fractions()) {
                    const int per_task = std::max(1, int(std::ceil(f * o.demos - 1e-9)));
                    const std::string a = tc_key(f), b = "scratch_" + pct(f);
                    rows.push_back({pct(f) + "% (" + std::to_string(per_task) + " demos/task)", has(a) ? res[a].sr.cell() : "-",
                                    has(a) ? res[a].sr.seed_cell() : "-", has(b) ? res[b].sr.cell() : "-", has(b) ? res[b].sr.seed_cell() : "-"});
                }
                std::printf("%s\n", recipes::markdown_table({"labelled demos", "UniVLA (task-centric pretraining)", "seed mean [t95]",
                                                              "no latent pretraining", "seed mean [t95]"},
                                                             rows)
                                        .c_str());
            }
            {
                train::plot_series a{"UniVLA (task-centric latent pretraining)", {}, {}, "", false};
                train::plot_series b{"no latent pretraining", {}, {}, "", false};
                for (double f : fractions()) {
                    if (has(tc_key(f))) {
                        a.x.push_back(100 * f);
                        a.y.push_back(100 * res[tc_key(f)].sr.p());
                    }
                    if (has("scratch_" + pct(f))) {
                        b.x.push_back(100 * f);
                        b.y.push_back(100 * res["scratch_" + pct(f)].sr.p());
                    }
                }
                std::vector<train::plot_series> s;
                if (!a.x.empty()) s.push_back(a);
                if (!b.x.empty()) s.push_back(b);
                train::plot_options po;
                po.title = "UniVLA in miniature: data efficiency (libero_spatial subset)";
                po.x_label = "labelled demonstrations (%)";
                po.y_label = "success rate (%)";
                if (!s.empty()) train::write_svg_plot(o.out + "/data_efficiency.svg", s, po);
            }
        }
        double train_s = 0;
        for (auto& [k, r] : res) train_s += r.seconds;
        std::printf("policy training + evaluation %.0f s (summed over runs, each counted with its pretraining); wall %.0f s, CPU %.0f s "
                    "in all (%d jobs)\n",
                    train_s, wall, cpu, o.jobs);

        if (!o.json.empty()) {
            value root = value::make_object();
            value cfg = value::make_object();
            cfg.set("suite", value::make_string("libero_spatial"));
            cfg.set("tasks", value::make_number(std::uint64_t(o.tasks)));
            cfg.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
            cfg.set("lam_steps", value::make_number(o.lam_steps));
            cfg.set("pretrain_steps", value::make_number(o.pretrain_steps));
            cfg.set("decoder_steps", value::make_number(o.decoder_steps));
            cfg.set("batch", value::make_number(std::uint64_t(o.batch)));
            cfg.set("lr", value::make_number(o.lr));
            cfg.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
            cfg.set("eval_first_init", value::make_number(std::uint64_t(o.eval_first)));
            cfg.set("seeds", value::make_number(std::uint64_t(o.seeds)));
            cfg.set("jobs", value::make_number(std::uint64_t(o.jobs)));
            cfg.set("codes", value::make_number(std::uint64_t(K)));
            cfg.set("queries", value::make_number(std::uint64_t(Q)));
            cfg.set("frame_gap", value::make_number(std::uint64_t(GAP)));
            cfg.set("chunk", value::make_number(std::uint64_t(C)));
            cfg.set("features", value::make_string("mini_vlm-" + recipes::mini_vlm_key(mini_vlm_recipe_of(o), policies::world_tokenizer())));
            root.set("config", std::move(cfg));
            value lj = value::make_object();
            for (auto& [k, r] : lam_rep) {
                value x = lam_to_json(r);
                value per = value::make_object();
                for (const auto& [sd, sr] : lam_by_seed[k]) per.set("seed" + std::to_string(sd), lam_to_json(sr));
                x.set("per_seed", std::move(per));
                lj.set(k, std::move(x));
            }
            value fp = value::make_object();
            fp.set("per_patch_action_r2", value::make_number(feat_probe.first));
            fp.set("per_patch_distractor_r2", value::make_number(feat_probe.second));
            fp.set("pooled_action_r2", value::make_number(pooled_probe.first));
            fp.set("pooled_distractor_r2", value::make_number(pooled_probe.second));
            lj.set("feature_change_reference", std::move(fp));
            root.set("lam", std::move(lj));
            value vs = value::make_object();
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                value x = value::make_object();
                x.set("label", value::make_string(v.label));
                x.set("success", r.sr.to_json());
                x.set("ce_pretraining", value::make_number(r.ce_pre));
                x.set("ce_decoder_stage", value::make_number(r.ce));
                x.set("l1", value::make_number(r.l1));
                x.set("seconds", value::make_number(r.seconds));
                if (!r.open_l1.empty()) {
                    double gm = 0;
                    for (double g : r.open_l1) gm += g / double(r.open_l1.size());
                    x.set("open_loop_l1", value::make_number(gm));
                }
                vs.set(v.key, std::move(x));
            }
            if (!o.lam_only) root.set("variants", std::move(vs));
            value cm = value::make_object();
            for (const auto& [k, ms] : chunk_ms) cm.set(k, value::make_number(ms));
            if (!o.lam_only) root.set("ms_per_chunk", std::move(cm));
            root.set("wall_seconds", value::make_number(wall));
            root.set("cpu_seconds", value::make_number(cpu));
            const std::string text = root.dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        if (o.min_success >= 0 && has("tc") && res["tc"].sr.p() < o.min_success) {
            std::fprintf(stderr, "univla: tc success %.3f is below --min-success %.3f\n", res["tc"].sr.p(), o.min_success);
            return examples::exit_below_min_success;
        }
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "univla: %s\n", e.what());
        return 1;
    }
}
