// diva -- DIVA in miniature: the learned action tokenizer against 256 bins, the ablation of
// discrete tokens and latent-driven policy learning for a convolutional and a diffusion-policy
// head, PD / STU / SGU decoding, and the latency per chunk against the decoding steps.
//
//   diva [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]
//        [--steps N] [--batch N] [--lr X] [--eval-inits N] [--threads N] [--latency-reps N]
//        [--out DIR] [--json FILE]
//
// Training set: the first --tasks tasks of each --suite (task 0 of libero_spatial and of
// libero_object by default; --quick: task 0 of libero_spatial), --demos expert demonstrations per
// task (20; --quick 10), chunks of 16 normalized actions. Per seed (1..N; --quick: 1):
//   stage 1   the action tokenizer (8 tokens over 64 codes per chunk) trained on every chunk
//             until its reconstruction converges, reported beside 256-bin quantization
//   stage 2   five models from the same initial backbone weights, same steps and batches:
//             plain-conv / plain-dp   the policy head on MASK-only action positions (L_reg)
//             tokens                  discrete tokens, L_ce only, decoded by the tokenizer
//             latent-conv / latent-dp L_ce + L_recon + L_reg, decoded by the policy head
// Evaluation (EMA weights, temporal ensembling, noise-free): init ids 0 .. eval-inits-1 of every
// training task (8; --quick 2), SGU (G = 4) unless stated; the latent models also with PD and STU (8 steps).
// Latency: batch 1, kernels on one thread, median over --latency-reps calls after 3 warm-ups,
// seed 1's latent models, for PD, STU with 2 / 4 / 8 steps and SGU with 2 / 4 groups.
// Files in DIR (default diva_out): <variant>/seed<k>/{loss.csv,loss.svg,checkpoint.safetensors};
// --json FILE: every number of the tables.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "../common/args.hpp"
#include "vlat/heads/action_tokenizer.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/diva.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/trainer.hpp"

namespace {
using namespace vlat;
using io::json::value;

// The flagship's observation path (64x64 agentview + wrist in 16x16 patches, proprio, 20-word
// slot) plus 8 action positions, no CLS (61 tokens), D = 128, 4 heads, MLP 512, 2 blocks.
// Tokenizer: chunk 16 x 7 -> 8 tokens over K = 64 codes (latent 32, width 64).
// Heads: conv1d 128 -> 128 (kernel 3) + linear to 2 steps x 7 per position; flow head of width 64,
// 2 blocks cross-attending to the 8 action hidden states, 10 Euler steps.
constexpr std::size_t D = 128, C = 16, patch = 16, Lw = 20, La = 8, K = 64;
using bb_cfg = policies::backbone_config<D, 4, 4 * D, 2, Lw + La, 0, 1, true, false, gelu_erf, 64, patch, 8>;
using bb_t = policies::backbone<bb_cfg>;
using tok_t = heads::action_tokenizer<C, 7, La, K, 32, 64>;
using conv_head = heads::diva_conv_head<D, La, C, 7, 128>;
using dp_head = heads::diva_flow_head<heads::flow_matching_head<D, C, 7, 64, 4, 256, 2>>;
using conv_model = recipes::diva<bb_t, tok_t, conv_head, Lw>;
using dp_model = recipes::diva<bb_t, tok_t, dp_head, Lw>;

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct options {
    bool quick = false;
    int seeds = 3;
    std::vector<sim::suite> suites;
    int tasks = 0, demos = 0, eval_inits = 0, threads = 2, latency_reps = 0;
    std::uint64_t steps = 0;
    std::size_t batch = 0;
    double lr = 1e-3;
    std::string out = "diva_out", json;
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("diva", why,
                        "usage: diva [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]\n"
                        "  [--steps N] [--batch N] [--lr X] [--eval-inits N] [--threads N] [--latency-reps N] [--out DIR] [--json FILE]\n"
                        "  flags: docs/recipes/diva.md\n");
}

options parse(int argc, char** argv) {
    options o;
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    flags.number("--latency-reps", o.latency_reps).parse(argc, argv);
    examples::default_suites(o.suites, o.quick);
    if (o.tasks == 0) o.tasks = 1;
    if (o.demos == 0) o.demos = o.quick ? 10 : 20;
    if (o.steps == 0) o.steps = o.quick ? 150 : 1000;
    if (o.batch == 0) o.batch = o.quick ? 8 : 16;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 2 : 8;
    if (o.latency_reps == 0) o.latency_reps = o.quick ? 10 : 50;
    if (o.quick && o.seeds == 3) o.seeds = 1;
    if (!examples::counts_in_range(o.seeds, o.tasks, o.demos, o.eval_inits) || o.threads < 1 || o.batch < 1 || o.steps < 1 ||
        o.latency_reps < 1)
        usage("an option is out of range (tasks 1..10, demos 1..50, inits 1..50, seeds/threads/batch/steps/reps >= 1)");
    return o;
}

struct variant {
    std::string key, label;
    recipes::diva_mode mode;
    bool dp;  // diffusion-policy head (else convolutional)
};
const std::vector<variant>& variants() {
    static const std::vector<variant> v = {
        {"plain-conv", "baseline: conv head, no action tokens", recipes::diva_mode::plain, false},
        {"plain-dp", "baseline: DP head, no action tokens", recipes::diva_mode::plain, true},
        {"tokens", "+ tokenizer (L_ce only, tokenizer decoding)", recipes::diva_mode::tokens, false},
        {"latent-conv", "+ latent-driven learning, conv head", recipes::diva_mode::latent, false},
        {"latent-dp", "+ latent-driven learning, DP head", recipes::diva_mode::latent, true},
    };
    return v;
}

struct decoder_spec {
    std::string key, label;
    heads::decode_options opt;
};
decoder_spec pd() { return {"PD", "PD (1 step)", {heads::unmask_strategy::parallel, 0, 4}}; }
decoder_spec stu(std::size_t steps) {
    return {"STU-" + std::to_string(steps), "STU (" + std::to_string(steps) + " steps)", {heads::unmask_strategy::token, steps, 4}};
}
decoder_spec sgu(std::size_t groups) {
    return {"SGU-" + std::to_string(groups), "SGU (G = " + std::to_string(groups) + ")", {heads::unmask_strategy::group, 0, groups}};
}

struct run_result {
    recipes::pooled_rate sr;                            // SGU (G = 4), or the head alone (plain)
    std::map<std::string, recipes::pooled_rate> by_decoder;  // latent models: PD, STU-8, SGU-4
    double ce = 0, recon = 0, reg = 0;                   // last 10% of steps, mean over seeds
    double train_seconds = 0, eval_seconds = 0;
};
struct latency_row {
    std::string decoder;
    std::size_t calls = 0;
    double conv_ms = 0, dp_ms = 0;
};

// Every normalized chunk of the demonstrations (N*C, 7).
template <class M>
std::vector<float> all_chunks(const sim::dataset& demos, const M& m) {
    const policies::demo_set<M> set(demos, m, {.shift = 0});
    typename M::batch b;
    b.resize(1);
    rng r(0);
    std::vector<float> x;
    x.reserve(set.size() * C * 7);
    for (std::size_t i = 0; i < set.size(); ++i) {
        set.fill(b, 0, i, r);
        x.insert(x.end(), b.actions.begin(), b.actions.end());
    }
    return x;
}

template <class M>
double median_ms(const M& m, const typename M::batch& b, const heads::decode_options& opt, int reps, std::size_t& calls) {
    workspace ws;
    rng r(1);
    std::vector<float> y(C * 7);
    std::vector<double> t;
    for (int i = 0; i < reps + 3; ++i) {
        ws.reset();
        const double t0 = now();
        calls = m.predict(b, {y.data(), C}, ws, r, 0.f, &opt);
        if (i >= 3) t.push_back(1e3 * (now() - t0));
    }
    std::sort(t.begin(), t.end());
    return t[t.size() / 2];
}

template <class M>
struct trained {
    std::unique_ptr<M> model;
    double ce = 0, recon = 0, reg = 0, seconds = 0;
};

template <class M>
trained<M> train_variant(const variant& v, const sim::dataset& demos, const tok_t& tok, std::uint64_t sd, const options& o) {
    trained<M> t;
    t.model = std::make_unique<M>(policies::world_tokenizer(), recipes::diva_config{.mode = v.mode});
    M& m = *t.model;
    rng init_rng(sd);
    m.init(init_rng);
    recipes::sincos_patch_positions(m);
    recipes::fit_normalizers(m, demos);
    m.action_tokenizer = tok;
    m.freeze_tokenizer_encoder();
    const policies::demo_set<M> data(demos, m, {.shift = 0});
    const std::string dir = o.out + "/" + v.key + "/seed" + std::to_string(sd);
    auto tc = recipes::recipe_trainer_config(o.steps, o.lr, sd, dir);
    kernels::set_default_threads(std::size_t(o.threads));
    train::trainer<M> tr(m, tc);
    workspace ws;
    typename M::batch b;
    std::uint64_t tail = 0;
    const std::uint64_t tail_from = o.steps - std::max<std::uint64_t>(1, o.steps / 10);
    const double t0 = now();
    tr.run(
        [&](M& mm, std::uint64_t step, rng& r) {
            data.sample(b, o.batch, r);
            ws.reset();
            const auto l = mm.loss_and_backward(b, ws, r);
            if (step >= tail_from) {
                t.ce += l.ce;
                t.recon += l.recon;
                t.reg += l.reg;
                ++tail;
            }
            return double(l.total);
        },
        nullptr, nullptr);
    t.seconds = now() - t0;
    const double n = double(std::max<std::uint64_t>(tail, 1));
    t.ce /= n;
    t.recon /= n;
    t.reg /= n;
    return t;
}

value rate_json(const recipes::pooled_rate& r) { return r.to_json(); }

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        const double t_start = now();
        std::filesystem::create_directories(o.out);
        sim::dataset demos;
        std::vector<std::pair<sim::suite, int>> tasks;
        for (auto s : o.suites) {
            sim::dataset d = recipes::task_demos(s, o.tasks, o.demos);
            for (auto& e : d.episodes) demos.episodes.push_back(std::move(e));
            for (int k = 0; k < o.tasks; ++k) tasks.push_back({s, k});
        }
        std::fprintf(stderr, "diva: %zu demonstrations (%zu steps) of %zu tasks in %.1f s\n", demos.episodes.size(), demos.steps(),
                     tasks.size(), now() - t_start);
        std::vector<sim::episode_spec> specs;
        for (auto [s, k] : tasks)
            for (int i = 0; i < o.eval_inits; ++i) specs.push_back({s, k, i, {}});
        const policies::execution_config ex{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};

        std::map<std::string, run_result> res;
        std::vector<recipes::tokenizer_report> stage1;
        std::vector<latency_row> latency;
        const std::vector<decoder_spec> compared = {pd(), stu(La), sgu(4)};
        for (int seed = 0; seed < o.seeds; ++seed) {
            const std::uint64_t sd = std::uint64_t(seed + 1);
            // Stage 1 on the normalized chunks (normalizers from the same demonstrations).
            tok_t tok;
            {
                conv_model ref(policies::world_tokenizer());
                recipes::fit_normalizers(ref, demos);
                const auto x = all_chunks(demos, ref);
                rng r(sd * 7919);
                tok.init(r);
                recipes::tokenizer_training to;
                to.batch = 32;
                to.warmup = o.quick ? 100 : 200;
                to.min_steps = o.quick ? 200 : 600;
                to.max_steps = o.quick ? 600 : 3000;
                const double t0 = now();
                stage1.push_back(recipes::train_action_tokenizer(tok, matrix_view<const float, 7>(x.data(), x.size() / 7), to, r));
                std::fprintf(stderr, "diva: seed %llu tokenizer: %zu steps, MSE %.5f (256 bins %.2e) in %.1f s\n",
                             (unsigned long long)sd, stage1.back().steps, stage1.back().mse, stage1.back().bins_mse, now() - t0);
            }
            std::unique_ptr<conv_model> keep_conv;
            std::unique_ptr<dp_model> keep_dp;
            for (const auto& v : variants()) {
                run_result& rr = res[v.key];
                auto finish = [&](auto& t) {
                    rr.ce += t.ce / o.seeds;
                    rr.recon += t.recon / o.seeds;
                    rr.reg += t.reg / o.seeds;
                    rr.train_seconds += t.seconds;
                    const double t2 = now();
                    auto& m = *t.model;
                    if (v.mode == recipes::diva_mode::latent) {
                        for (const auto& dspec : compared) {
                            m.cfg.decoding = dspec.opt;
                            const auto r = recipes::success_of(recipes::evaluate(m, specs, ex, sd, o.threads));
                            rr.by_decoder[dspec.key].add(r);
                            if (dspec.key == "SGU-4") rr.sr.add(r);
                        }
                        m.cfg.decoding = sgu(4).opt;
                    } else {
                        rr.sr.add(recipes::success_of(recipes::evaluate(m, specs, ex, sd, o.threads)));
                    }
                    rr.eval_seconds += now() - t2;
                    std::fprintf(stderr, "diva: %s seed %llu: %s, train %.0f s, eval %.0f s\n", v.key.c_str(), (unsigned long long)sd,
                                 sim::format_rate(rr.sr.as_rate()).c_str(), t.seconds, now() - t2);
                };
                if (v.dp) {
                    auto t = train_variant<dp_model>(v, demos, tok, sd, o);
                    finish(t);
                    if (seed == 0 && v.mode == recipes::diva_mode::latent) keep_dp = std::move(t.model);
                } else {
                    auto t = train_variant<conv_model>(v, demos, tok, sd, o);
                    finish(t);
                    if (seed == 0 && v.mode == recipes::diva_mode::latent) keep_conv = std::move(t.model);
                }
            }
            if (seed == 0 && keep_conv && keep_dp) {
                kernels::set_default_threads(1);
                conv_model::batch b;
                const policies::demo_set<conv_model> set(demos, *keep_conv, {.shift = 0});
                rng r(3);
                b.resize(1);
                set.fill(b, 0, set.size() / 2, r);
                dp_model::batch bd;
                bd.resize(1);
                bd.image = b.image;
                bd.wrist = b.wrist;
                bd.proprio = b.proprio;
                bd.text = b.text;
                bd.text_valid = b.text_valid;
                for (const auto& dspec : {pd(), stu(2), stu(4), stu(8), sgu(2), sgu(4)}) {
                    latency_row row;
                    row.decoder = dspec.label;
                    std::size_t calls_dp = 0;
                    row.conv_ms = median_ms(*keep_conv, b, dspec.opt, o.latency_reps, row.calls);
                    row.dp_ms = median_ms(*keep_dp, bd, dspec.opt, o.latency_reps, calls_dp);
                    latency.push_back(row);
                }
                kernels::set_default_threads(std::size_t(o.threads));
            }
        }

        // ---- tables ---------------------------------------------------------------------------
        std::string suites;
        for (auto s : o.suites) suites += (suites.empty() ? "" : " + ") + std::string(sim::suite_name(s));
        std::printf("## DIVA in miniature (%s, %d task(s) each, %d demos/task, %llu steps x batch %zu, seeds 1..%d, %d inits/task)\n\n",
                    suites.c_str(), o.tasks, o.demos, (unsigned long long)o.steps, o.batch, o.seeds, o.eval_inits);
        std::printf("### Stage 1: action tokenizer vs 256-bin quantization (normalized chunks, MSE per value)\n\n");
        {
            std::vector<std::vector<std::string>> rows;
            for (std::size_t s = 0; s < stage1.size(); ++s) {
                const auto& r = stage1[s];
                rows.push_back({std::to_string(s + 1), "tokenizer: " + std::to_string(La) + " tokens / chunk, K = " + std::to_string(K),
                                recipes::fixed(r.mse, 5), std::to_string(r.steps) + (r.converged ? " (converged)" : " (max)"),
                                recipes::fixed(100 * r.used_fraction, 0) + "%"});
                rows.push_back({std::to_string(s + 1), "256 bins: " + std::to_string(C * 7) + " tokens / chunk",
                                recipes::fixed(r.bins_mse, 7), "-", "-"});
            }
            std::printf("%s\n", recipes::markdown_table({"seed", "codec", "reconstruction MSE", "training steps", "codes used"}, rows).c_str());
        }
        std::printf("### Ablation (Table 2): success rate [Wilson 95%%], SGU G = 4 for token models\n\n");
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& v : variants()) {
                const auto& r = res[v.key];
                const bool tok = v.mode != recipes::diva_mode::plain, ldpl = v.mode == recipes::diva_mode::latent;
                rows.push_back({v.label, tok ? "yes" : "no", ldpl ? "yes" : "no",
                                v.mode == recipes::diva_mode::tokens ? "- (tokenizer)" : (v.dp ? "DP" : "conv"), r.sr.cell(),
                                r.sr.seeds_cell(), tok ? recipes::fixed(r.ce, 3) : "-", ldpl ? recipes::fixed(r.recon, 3) : "-",
                                v.mode != recipes::diva_mode::tokens ? recipes::fixed(r.reg, 4) : "-"});
            }
            std::printf("%s\n", recipes::markdown_table({"model", "tokens", "latent-driven", "head", "SR [95% CI]", "per seed %",
                                                          "L_ce", "L_recon", "L_reg"},
                                                         rows)
                                    .c_str());
        }
        std::printf("### Decoding (Table 3): success rate [Wilson 95%%] of the latent-driven models\n\n");
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& d : compared)
                rows.push_back({d.label, res["latent-conv"].by_decoder[d.key].cell(), res["latent-conv"].by_decoder[d.key].seeds_cell(),
                                res["latent-dp"].by_decoder[d.key].cell(), res["latent-dp"].by_decoder[d.key].seeds_cell()});
            std::printf("%s\n", recipes::markdown_table({"decoder", "conv head", "per seed %", "DP head", "per seed %"}, rows).c_str());
        }
        std::printf("### Latency per chunk (batch 1, one thread, median of %d after 3 warm-ups; seed 1)\n\n", o.latency_reps);
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& l : latency)
                rows.push_back({l.decoder, std::to_string(l.calls), recipes::fixed(l.conv_ms, 2), recipes::fixed(l.dp_ms, 2)});
            std::printf("%s\n", recipes::markdown_table({"decoder", "backbone calls (steps + final)", "conv head ms", "DP head ms"}, rows)
                                    .c_str());
        }
        double train_s = 0, eval_s = 0;
        for (auto& [k, r] : res) {
            train_s += r.train_seconds;
            eval_s += r.eval_seconds;
        }
        std::printf("training %.0f s, evaluation %.0f s, wall %.0f s in all\n", train_s, eval_s, now() - t_start);

        if (!o.json.empty()) {
            value root = value::make_object();
            value cfg = value::make_object();
            cfg.set("steps", value::make_number(o.steps));
            cfg.set("batch", value::make_number(std::uint64_t(o.batch)));
            cfg.set("lr", value::make_number(o.lr));
            cfg.set("tasks_per_suite", value::make_number(std::uint64_t(o.tasks)));
            cfg.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
            cfg.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
            cfg.set("seeds", value::make_number(std::uint64_t(o.seeds)));
            cfg.set("action_tokens", value::make_number(std::uint64_t(La)));
            cfg.set("codes", value::make_number(std::uint64_t(K)));
            value sl = value::make_array();
            for (auto s : o.suites) sl.push_back(value::make_string(std::string(sim::suite_name(s))));
            cfg.set("suites", std::move(sl));
            root.set("config", std::move(cfg));
            value st = value::make_array();
            for (const auto& r : stage1) {
                value x = value::make_object();
                x.set("tokenizer_mse", value::make_number(r.mse));
                x.set("bins_mse", value::make_number(r.bins_mse));
                x.set("bins_mean_abs", value::make_number(r.bins_mean_abs));
                x.set("steps", value::make_number(std::uint64_t(r.steps)));
                x.set("converged", value::make_bool(r.converged));
                x.set("codes_used", value::make_number(r.used_fraction));
                st.push_back(std::move(x));
            }
            root.set("stage1", std::move(st));
            value vs = value::make_object();
            for (const auto& v : variants()) {
                const auto& r = res[v.key];
                value x = value::make_object();
                x.set("label", value::make_string(v.label));
                x.set("mode", value::make_string(recipes::diva_mode_name(v.mode)));
                x.set("head", value::make_string(v.dp ? "dp" : "conv"));
                x.set("success", rate_json(r.sr));
                value bd = value::make_object();
                for (const auto& [k, pr] : r.by_decoder) bd.set(k, rate_json(pr));
                x.set("by_decoder", std::move(bd));
                x.set("ce", value::make_number(r.ce));
                x.set("recon", value::make_number(r.recon));
                x.set("reg", value::make_number(r.reg));
                x.set("train_seconds", value::make_number(r.train_seconds));
                x.set("eval_seconds", value::make_number(r.eval_seconds));
                vs.set(v.key, std::move(x));
            }
            root.set("variants", std::move(vs));
            value lt = value::make_array();
            for (const auto& l : latency) {
                value x = value::make_object();
                x.set("decoder", value::make_string(l.decoder));
                x.set("backbone_calls", value::make_number(std::uint64_t(l.calls)));
                x.set("conv_ms", value::make_number(l.conv_ms));
                x.set("dp_ms", value::make_number(l.dp_ms));
                lt.push_back(std::move(x));
            }
            root.set("latency", std::move(lt));
            root.set("wall_seconds", value::make_number(now() - t_start));
            const std::string text = root.dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "diva: %s\n", e.what());
        return 1;
    }
}
