// diva -- DIVA in miniature: the learned action tokenizer against 256 bins, the ablation of
// discrete tokens and latent-driven policy learning for a convolutional and a diffusion-policy
// head, PD / STU / SGU decoding, and the latency per chunk against the decoding steps.
//
//   diva [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]
//        [--steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--flow-steps N]
//        [--threads N] [--jobs N] [--latency-reps N] [--only KEY[,KEY...]] [--out DIR] [--fresh]
//        [--json FILE] [--min-success P] [--mask uniform|fixed] [--mask-ratio ALPHA]
//
// Training set: the first --tasks tasks of each --suite (task 0 of libero_spatial and of
// libero_object by default; --quick: task 0 of libero_spatial), --demos expert demonstrations per
// task (50; --quick 10), chunks of 16 normalized actions. Per seed (1..N; --quick: 1):
//   stage 1   the action tokenizer (8 tokens over 64 codes per chunk) trained on every chunk
//             until its reconstruction converges, reported beside 256-bin quantization
//   stage 2   five models from the same initial backbone weights, same steps and batches:
//             plain-conv / plain-dp   the policy head on MASK-only action positions (L_reg)
//             tokens                  discrete tokens, L_ce only, decoded by the tokenizer
//             latent-conv / latent-dp L_ce + L_recon + L_reg, decoded by the policy head
// Evaluation (EMA weights, temporal ensembling, noise-free): init ids eval-first .. eval-first +
// eval-inits - 1 of every training task (default 10..19; ids 0..9 are for choosing defaults,
// --eval-first 0; --quick: 10..11), SGU (G = 4) unless stated; the latent models also with PD
// and STU (8 steps). The DP head integrates --flow-steps Euler steps per chunk (default 40).
// Masking in stage 2 (recipes::mask_schedule): --mask uniform (default; p = (1 - eps) t + eps,
// t ~ U(0, 1), LLaDA's forward process) or --mask fixed (p = --mask-ratio, default 0.5: the
// paper's appendix A).
// Rates are pooled over seeds with Wilson 95% intervals beside the mean over seeds with a
// Student-t 95% interval.
// Latency: batch 1, kernels on one thread, median over --latency-reps calls after 3 warm-ups,
// seed 1's latent models, for PD, STU with 2 / 4 / 8 steps and SGU with 2 / 4 groups (measured
// inside the run, so with --jobs 2 beside another training run).
// --jobs N (default 2) trains N (variant, seed) runs at once, each on one kernel thread and one
// evaluation thread; --jobs 1 runs them one after another on --threads threads (default 2).
// Each finished run is stored as DIR/runs/<variant>_seed<k>.json under a fingerprint of the
// settings that shape it; the same command again resumes (only missing runs train), --fresh
// recomputes all. --min-success P exits with 3 when a baseline (plain-conv, plain-dp) run pooled
// over the seeds succeeds less often than P.
// Under mpiexec (a build with MPI, examples/common/comm.hpp) the missing runs are spread over the
// ranks (recipes/runs.hpp); rank 0 prints the tables and writes the files.
// Files in DIR (default diva_out): runs/<variant>_seed<k>.json,
// <variant>/seed<k>/{loss.csv,loss.svg,checkpoint.safetensors}; --json FILE: every number of the tables.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "../common/args.hpp"
#include "../common/comm.hpp"
#include "../common/results.hpp"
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

constexpr std::uint64_t default_steps = 12000;  // x batch 16 (the CNN head's budget; docs/recipes/diva.md)

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct options {
    bool quick = false, fresh = false;
    int seeds = 3;
    std::vector<sim::suite> suites;
    int tasks = 0, demos = 0, eval_inits = 0, eval_first = 10, threads = 2, jobs = 2, latency_reps = 0;
    std::uint64_t steps = 0;
    std::size_t batch = 0;
    std::size_t flow_steps = 40;  // the DP head's Euler steps per chunk at inference
    recipes::mask_schedule mask = recipes::mask_schedule::uniform;  // --mask uniform|fixed
    double mask_ratio = 0.5;                                         // --mask-ratio: alpha of --mask fixed
    double lr = 1e-3, min_success = -1;
    std::string out = "diva_out", json;
    std::vector<std::string> only;  // variant keys; empty = all
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("diva", why,
                        "usage: diva [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]\n"
                        "  [--steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--flow-steps N] [--threads N]\n"
                        "  [--jobs N] [--latency-reps N] [--only KEY[,KEY...]] [--out DIR] [--fresh] [--json FILE] [--min-success P]\n"
                        "  [--mask uniform|fixed] [--mask-ratio ALPHA]\n"
                        "  variant keys: plain-conv, plain-dp, tokens, latent-conv, latent-dp\n"
                        "  flags: docs/recipes/diva.md\n");
}

options parse(int argc, char** argv) {
    options o;
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    flags.toggle("--fresh", o.fresh);
    flags.number("--eval-first", o.eval_first);
    flags.number("--flow-steps", o.flow_steps);
    flags.number("--latency-reps", o.latency_reps);
    flags.with_value("--mask", [&](const std::string&, const std::string& v) {
        if (v == "uniform") o.mask = recipes::mask_schedule::uniform;
        else if (v == "fixed") o.mask = recipes::mask_schedule::fixed;
        else usage("--mask: '" + v + "' is neither uniform nor fixed");
    });
    flags.number("--mask-ratio", o.mask_ratio).parse(argc, argv);
    examples::default_suites(o.suites, o.quick);
    if (o.tasks == 0) o.tasks = 1;
    if (o.demos == 0) o.demos = o.quick ? 10 : 50;
    if (o.steps == 0) o.steps = o.quick ? 150 : default_steps;
    if (o.batch == 0) o.batch = o.quick ? 8 : 16;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 2 : 10;
    if (o.latency_reps == 0) o.latency_reps = o.quick ? 10 : 50;
    if (o.quick && o.seeds == 3) o.seeds = 1;
    if (!examples::counts_in_range(o.seeds, o.tasks, o.demos, o.eval_inits) || o.threads < 1 || o.jobs < 1 || o.batch < 1 ||
        o.steps < 1 || o.latency_reps < 1)
        usage("an option is out of range (tasks 1..10, demos 1..50, inits 1..50, seeds/threads/jobs/batch/steps/reps >= 1)");
    if (o.flow_steps < 1 || o.flow_steps > 1000) usage("--flow-steps " + std::to_string(o.flow_steps) + " is out of range 1..1000");
    if (!(o.mask_ratio > 0 && o.mask_ratio <= 1)) usage("--mask-ratio " + std::to_string(o.mask_ratio) + " is outside (0, 1]");
    examples::check_eval_window(o.eval_first, o.eval_inits, usage);
    return o;
}

struct variant {
    std::string key, label;
    recipes::diva_mode mode;
    bool dp;  // diffusion-policy head (else convolutional)
};
const std::vector<variant>& all_variants() {
    static const std::vector<variant> v = {
        {"plain-conv", "baseline: conv head, no action tokens", recipes::diva_mode::plain, false},
        {"plain-dp", "baseline: DP head, no action tokens", recipes::diva_mode::plain, true},
        {"tokens", "+ tokenizer (L_ce only, tokenizer decoding)", recipes::diva_mode::tokens, false},
        {"latent-conv", "+ latent-driven learning, conv head", recipes::diva_mode::latent, false},
        {"latent-dp", "+ latent-driven learning, DP head", recipes::diva_mode::latent, true},
    };
    return v;
}
std::vector<variant> variants(const std::vector<std::string>& only) {
    if (only.empty()) return all_variants();
    std::vector<variant> picked;
    for (const auto& k : only) {
        const auto& v = all_variants();
        const auto it = std::find_if(v.begin(), v.end(), [&](const variant& x) { return x.key == k; });
        if (it == v.end()) usage("--only: unknown variant '" + k + "' (plain-conv, plain-dp, tokens, latent-conv, latent-dp)");
        picked.push_back(*it);
    }
    return picked;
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
const std::vector<decoder_spec>& latency_decoders() {
    static const std::vector<decoder_spec> v = {pd(), stu(2), stu(4), stu(8), sgu(2), sgu(4)};
    return v;
}

// One (variant, seed) run, as stored in DIR/runs/.
struct seed_result {
    sim::rate sr;                                // SGU (G = 4), or the head alone (plain)
    std::map<std::string, sim::rate> by_decoder;  // latent models: PD, STU-8, SGU-4
    double ce = 0, recon = 0, reg = 0;           // mean of the last 10% of steps
    double train_seconds = 0, eval_seconds = 0;
    recipes::tokenizer_report stage1;            // this seed's tokenizer (curve not stored)
    std::vector<std::pair<std::size_t, double>> latency;  // seed 1's latent models: (calls, ms) per latency_decoders()
};

value to_json(const seed_result& r) {
    value o = value::make_object();
    o.set("success", examples::rate_to_json(r.sr));
    value bd = value::make_object();
    for (const auto& [k, x] : r.by_decoder) bd.set(k, examples::rate_to_json(x));
    o.set("by_decoder", std::move(bd));
    o.set("ce", value::make_number(r.ce));
    o.set("recon", value::make_number(r.recon));
    o.set("reg", value::make_number(r.reg));
    o.set("train_seconds", value::make_number(r.train_seconds));
    o.set("eval_seconds", value::make_number(r.eval_seconds));
    value st = value::make_object();
    st.set("tokenizer_mse", value::make_number(r.stage1.mse));
    st.set("bins_mse", value::make_number(r.stage1.bins_mse));
    st.set("bins_mean_abs", value::make_number(r.stage1.bins_mean_abs));
    st.set("steps", value::make_number(std::uint64_t(r.stage1.steps)));
    st.set("converged", value::make_bool(r.stage1.converged));
    st.set("codes_used", value::make_number(r.stage1.used_fraction));
    o.set("stage1", std::move(st));
    value lt = value::make_array();
    for (const auto& [calls, ms] : r.latency) {
        value x = value::make_object();
        x.set("calls", value::make_number(std::uint64_t(calls)));
        x.set("ms", value::make_number(ms));
        lt.push_back(std::move(x));
    }
    o.set("latency", std::move(lt));
    return o;
}

seed_result seed_result_from_json(const value& v) {
    seed_result r;
    r.sr = examples::rate_from_json(v.at("success"));
    for (const auto& [k, x] : v.at("by_decoder").as_object()) r.by_decoder[k] = examples::rate_from_json(x);
    r.ce = v.at("ce").as_double();
    r.recon = v.at("recon").as_double();
    r.reg = v.at("reg").as_double();
    r.train_seconds = v.at("train_seconds").as_double();
    r.eval_seconds = v.at("eval_seconds").as_double();
    const value& st = v.at("stage1");
    r.stage1.mse = st.at("tokenizer_mse").as_double();
    r.stage1.bins_mse = st.at("bins_mse").as_double();
    r.stage1.bins_mean_abs = st.at("bins_mean_abs").as_double();
    r.stage1.steps = std::size_t(st.at("steps").as_u64());
    r.stage1.converged = st.at("converged").as_bool();
    r.stage1.used_fraction = st.at("codes_used").as_double();
    const auto& lt = v.at("latency").as_array();
    VLAT_CHECK(lt.empty() || lt.size() == latency_decoders().size(),
               "diva: stored run has " << lt.size() << " latency rows, expected 0 or " << latency_decoders().size());
    for (const auto& x : lt) r.latency.push_back({std::size_t(x.at("calls").as_u64()), x.at("ms").as_double()});
    return r;
}

// Everything that shapes a (variant, seed) run's result except its key (--seeds, --only,
// --threads, --jobs and --json do not: kernels give the same bits at any thread count, and only
// the latency timings depend on them). Bump "format" when a run computes something else or is
// stored differently.
value run_fingerprint(const options& o) {
    value c = examples::recipe_fingerprint("diva", 1, o);
    c.set("flow_steps", value::make_number(std::uint64_t(o.flow_steps)));
    c.set("latency_reps", value::make_number(std::uint64_t(o.latency_reps)));
    c.set("mask_schedule", value::make_string(std::string(recipes::mask_schedule_name(o.mask))));
    if (o.mask == recipes::mask_schedule::fixed) c.set("mask_ratio", value::make_number(o.mask_ratio));
    return c;
}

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
    recipes::diva_config dc{.mode = v.mode};
    dc.schedule = o.mask;
    dc.mask_ratio = float(o.mask_ratio);
    t.model = std::make_unique<M>(policies::world_tokenizer(), dc);
    M& m = *t.model;
    rng init_rng(sd);
    m.init(init_rng);
    if constexpr (requires { m.head.flow.cfg.num_steps; }) m.head.flow.cfg.num_steps = o.flow_steps;
    recipes::sincos_patch_positions(m);
    recipes::fit_normalizers(m, demos);
    m.action_tokenizer = tok;
    m.freeze_tokenizer_encoder();
    const policies::demo_set<M> data(demos, m, {.shift = 0});
    const std::string dir = o.out + "/" + v.key + "/seed" + std::to_string(sd);
    auto tc = recipes::recipe_trainer_config(o.steps, o.lr, sd, dir);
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

// Stage 1 of seed sd: the tokenizer on every normalized chunk (normalizers from the same
// demonstrations); deterministic in sd, so every run of a seed trains the same tokenizer.
recipes::tokenizer_report train_stage1(tok_t& tok, const sim::dataset& demos, std::uint64_t sd, bool quick) {
    conv_model ref(policies::world_tokenizer());
    recipes::fit_normalizers(ref, demos);
    const auto x = all_chunks(demos, ref);
    rng r(sd * 7919);
    tok.init(r);
    recipes::tokenizer_training to;
    to.batch = 32;
    to.warmup = quick ? 100 : 200;
    to.min_steps = quick ? 200 : 600;
    to.max_steps = quick ? 600 : 3000;
    return recipes::train_action_tokenizer(tok, matrix_view<const float, 7>(x.data(), x.size() / 7), to, r);
}

// Pooled over the seeds of one variant.
struct run_result {
    recipes::pooled_rate sr;
    std::map<std::string, recipes::pooled_rate> by_decoder;
    double ce = 0, recon = 0, reg = 0;  // mean over seeds
    double train_seconds = 0, eval_seconds = 0;
};

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        examples::launch run(argc, argv);
        train::communicator& comm = run.comm();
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
            for (int i = o.eval_first; i < o.eval_first + o.eval_inits; ++i) specs.push_back({s, k, i, {}});
        const policies::execution_config ex{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};
        const std::vector<decoder_spec> compared = {pd(), stu(La), sgu(4)};

        // One (variant, seed) run per job, stored as it finishes; pooled below in (variant, seed)
        // order, so the tables depend neither on --jobs nor on which runs were resumed.
        const auto vars = variants(o.only);
        const std::size_t kernel_threads = o.jobs > 1 ? 1 : std::size_t(o.threads);
        const int eval_threads = o.jobs > 1 ? 1 : o.threads;
        const std::size_t n_runs = vars.size() * std::size_t(o.seeds);
        auto run_key = [&](std::size_t job) {
            return vars[job / std::size_t(o.seeds)].key + "_seed" + std::to_string(job % std::size_t(o.seeds) + 1);
        };
        auto run_one = [&](std::size_t job) {
            const auto& v = vars[job / std::size_t(o.seeds)];
            const int seed = int(job % std::size_t(o.seeds));
            const std::uint64_t sd = std::uint64_t(seed + 1);
            seed_result sr;
            tok_t tok;
            sr.stage1 = train_stage1(tok, demos, sd, o.quick);
            sr.stage1.curve.clear();
            auto finish = [&](auto& t) {
                sr.ce = t.ce;
                sr.recon = t.recon;
                sr.reg = t.reg;
                sr.train_seconds = t.seconds;
                const double t2 = now();
                auto& m = *t.model;
                if (v.mode == recipes::diva_mode::latent) {
                    for (const auto& dspec : compared) {
                        m.cfg.decoding = dspec.opt;
                        const auto r = recipes::success_of(recipes::evaluate(m, specs, ex, sd, eval_threads, kernel_threads));
                        sr.by_decoder[dspec.key] = r;
                        if (dspec.key == "SGU-4") sr.sr = r;
                    }
                    m.cfg.decoding = sgu(4).opt;
                } else {
                    sr.sr = recipes::success_of(recipes::evaluate(m, specs, ex, sd, eval_threads, kernel_threads));
                }
                sr.eval_seconds = now() - t2;
                if (seed == 0 && v.mode == recipes::diva_mode::latent) {
                    // Batch 1, kernels on one thread (with --jobs 1 the pool is set to 1 and back).
                    if (o.jobs == 1) kernels::set_default_threads(1);
                    using M = std::remove_reference_t<decltype(m)>;
                    typename M::batch b;
                    const policies::demo_set<M> set(demos, m, {.shift = 0});
                    rng r(3);
                    b.resize(1);
                    set.fill(b, 0, set.size() / 2, r);
                    for (const auto& dspec : latency_decoders()) {
                        std::size_t calls = 0;
                        const double ms = median_ms(m, b, dspec.opt, o.latency_reps, calls);
                        sr.latency.push_back({calls, ms});
                    }
                    if (o.jobs == 1) kernels::set_default_threads(kernel_threads);
                }
                std::fprintf(stderr, "diva: %s seed %llu: %s, train %.0f s, eval %.0f s\n", v.key.c_str(), (unsigned long long)sd,
                             sim::format_rate(sr.sr).c_str(), t.seconds, sr.eval_seconds);
            };
            if (v.dp) {
                auto t = train_variant<dp_model>(v, demos, tok, sd, o);
                finish(t);
            } else {
                auto t = train_variant<conv_model>(v, demos, tok, sd, o);
                finish(t);
            }
            return to_json(sr);
        };
        kernels::set_default_threads(kernel_threads);
        const recipes::run_store store(o.out, run_fingerprint(o));
        const auto stored = recipes::run_jobs_resumable(n_runs, std::size_t(o.jobs), run_key, store, run_one,
                                                        {.fresh = o.fresh, .progress = true, .label = "diva",
                                                         .validate = [](const value& v) { (void)seed_result_from_json(v); }, .comm = &comm});
        if (!comm.is_root()) return examples::exit_ok;  // rank 0 reports
        std::map<std::string, run_result> res;
        std::vector<recipes::tokenizer_report> stage1(std::size_t(o.seeds));  // from each seed's first run
        std::map<std::string, std::vector<std::pair<std::size_t, double>>> latency;  // latent-conv / latent-dp, seed 1
        for (std::size_t vi = 0; vi < vars.size(); ++vi) {
            run_result& rr = res[vars[vi].key];
            for (int seed = 0; seed < o.seeds; ++seed) {
                const seed_result sr = seed_result_from_json(stored[vi * std::size_t(o.seeds) + std::size_t(seed)]);
                rr.sr.add(sr.sr);
                for (const auto& [k, r] : sr.by_decoder) rr.by_decoder[k].add(r);
                rr.ce += sr.ce / o.seeds;
                rr.recon += sr.recon / o.seeds;
                rr.reg += sr.reg / o.seeds;
                rr.train_seconds += sr.train_seconds;
                rr.eval_seconds += sr.eval_seconds;
                if (vi == 0) stage1[std::size_t(seed)] = sr.stage1;
                if (seed == 0 && !sr.latency.empty()) latency[vars[vi].key] = sr.latency;
            }
        }
        auto has = [&](const std::string& key) { return res.count(key) > 0; };

        // ---- tables ---------------------------------------------------------------------------
        std::string suites;
        for (auto s : o.suites) suites += (suites.empty() ? "" : " + ") + std::string(sim::suite_name(s));
        std::printf("## DIVA in miniature (%s, %d task(s) each, %d demos/task, %llu steps x batch %zu, seeds 1..%d, init ids %d..%d)\n\n",
                    suites.c_str(), o.tasks, o.demos, (unsigned long long)o.steps, o.batch, o.seeds, o.eval_first,
                    o.eval_first + o.eval_inits - 1);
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
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                const bool tok = v.mode != recipes::diva_mode::plain, ldpl = v.mode == recipes::diva_mode::latent;
                rows.push_back({v.label, tok ? "yes" : "no", ldpl ? "yes" : "no",
                                v.mode == recipes::diva_mode::tokens ? "- (tokenizer)" : (v.dp ? "DP" : "conv"), r.sr.cell(),
                                r.sr.seed_cell(), r.sr.seeds_cell(), tok ? recipes::fixed(r.ce, 3) : "-",
                                ldpl ? recipes::fixed(r.recon, 3) : "-", v.mode != recipes::diva_mode::tokens ? recipes::fixed(r.reg, 4) : "-"});
            }
            std::printf("%s\n", recipes::markdown_table({"model", "tokens", "latent-driven", "head", "SR [Wilson 95%]", "seed mean [t95]",
                                                          "per seed %", "L_ce", "L_recon", "L_reg"},
                                                         rows)
                                    .c_str());
        }
        if (has("latent-conv") || has("latent-dp")) {
            std::printf("### Decoding (Table 3): success rate [Wilson 95%%] of the latent-driven models\n\n");
            std::vector<std::vector<std::string>> rows;
            auto cells = [&](const std::string& key, const std::string& d, std::vector<std::string>& row) {
                if (!has(key)) {
                    row.insert(row.end(), {"-", "-"});
                    return;
                }
                auto& r = res[key].by_decoder[d];
                row.push_back(r.cell());
                row.push_back(r.seed_cell());
            };
            for (const auto& d : compared) {
                std::vector<std::string> row{d.label};
                cells("latent-conv", d.key, row);
                cells("latent-dp", d.key, row);
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table({"decoder", "conv head", "seed mean [t95]", "DP head", "seed mean [t95]"}, rows).c_str());
        }
        if (!latency.empty()) {
            std::printf("### Latency per chunk (batch 1, one kernel thread, median of %d after 3 warm-ups; seed 1)\n\n", o.latency_reps);
            std::vector<std::vector<std::string>> rows;
            for (std::size_t i = 0; i < latency_decoders().size(); ++i) {
                std::vector<std::string> row{latency_decoders()[i].label};
                std::size_t calls = 0;
                for (const char* key : {"latent-conv", "latent-dp"})
                    if (latency.count(key)) calls = latency[key][i].first;
                row.push_back(std::to_string(calls));
                for (const char* key : {"latent-conv", "latent-dp"})
                    row.push_back(latency.count(key) ? recipes::fixed(latency[key][i].second, 2) : "-");
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table({"decoder", "backbone calls (steps + final)", "conv head ms", "DP head ms"}, rows)
                                    .c_str());
        }
        double train_s = 0, eval_s = 0;
        for (auto& [k, r] : res) {
            train_s += r.train_seconds;
            eval_s += r.eval_seconds;
        }
        std::printf("training %.0f s, evaluation %.0f s (summed over runs), wall %.0f s in all\n", train_s, eval_s, now() - t_start);

        if (!o.json.empty()) {
            value root = value::make_object();
            value cfg = value::make_object();
            cfg.set("steps", value::make_number(o.steps));
            cfg.set("batch", value::make_number(std::uint64_t(o.batch)));
            cfg.set("lr", value::make_number(o.lr));
            cfg.set("tasks_per_suite", value::make_number(std::uint64_t(o.tasks)));
            cfg.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
            cfg.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
            cfg.set("eval_first_init", value::make_number(std::uint64_t(o.eval_first)));
            cfg.set("flow_steps", value::make_number(std::uint64_t(o.flow_steps)));
            cfg.set("mask_schedule", value::make_string(std::string(recipes::mask_schedule_name(o.mask))));
            if (o.mask == recipes::mask_schedule::fixed) cfg.set("mask_ratio", value::make_number(o.mask_ratio));
            cfg.set("seeds", value::make_number(std::uint64_t(o.seeds)));
            cfg.set("jobs", value::make_number(std::uint64_t(o.jobs)));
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
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                value x = value::make_object();
                x.set("label", value::make_string(v.label));
                x.set("mode", value::make_string(recipes::diva_mode_name(v.mode)));
                x.set("head", value::make_string(v.dp ? "dp" : "conv"));
                x.set("success", r.sr.to_json());
                value bd = value::make_object();
                for (const auto& [k, pr] : r.by_decoder) bd.set(k, pr.to_json());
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
            for (std::size_t i = 0; i < latency_decoders().size() && !latency.empty(); ++i) {
                value x = value::make_object();
                x.set("decoder", value::make_string(latency_decoders()[i].label));
                for (const char* key : {"latent-conv", "latent-dp"}) {
                    if (!latency.count(key)) continue;
                    x.set("backbone_calls", value::make_number(std::uint64_t(latency[key][i].first)));
                    x.set(std::string(key) == "latent-conv" ? "conv_ms" : "dp_ms", value::make_number(latency[key][i].second));
                }
                lt.push_back(std::move(x));
            }
            root.set("latency", std::move(lt));
            root.set("wall_seconds", value::make_number(now() - t_start));
            const std::string text = root.dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        if (o.min_success >= 0)
            for (const char* key : {"plain-conv", "plain-dp"})
                if (has(key) && res[key].sr.p() < o.min_success) {
                    std::fprintf(stderr, "diva: %s success %.3f is below --min-success %.3f\n", key, res[key].sr.p(), o.min_success);
                    return examples::exit_below_min_success;
                }
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "diva: %s\n", e.what());
        return 1;
    }
}
