// action_heads -- the action-head study (paper 003): one backbone and one action trunk, nine
// output parameterizations swapped at compile time, equal compute, closed-loop success with Wilson intervals pooled over seeds, smoothness,
// reconstruction error and latency; ablations of the normalization, history conditioning, the
// trunk and the number of demonstrations.
//
//   action_heads [--quick] [--seeds N] [--steps N] [--batch N] [--lr X] [--tasks N] [--demos N]
//                [--eval-inits N] [--eval-first N] [--heldout N] [--heads LIST] [--ablation-heads LIST]
//                [--no-ablations] [--data-percents LIST] [--latency-repeats N] [--threads N] [--jobs N]
//                [--from-scratch] [--cache DIR] [--out DIR] [--json FILE] [--help]
//
// Setup (the flagship's, recipes/harness.hpp): libero_spatial, the first `tasks` tasks,
// `demos` expert demonstrations per task (init ids 50 ..), q01/q99 normalization, sine-cosine
// patch positions, the flagship's trainer settings (AdamW, warmup, cosine, clip 1, EMA 0.999),
// 64x64 agentview + wrist in 16x16 patches, chunk 16, ACT temporal ensembling, no noise.
// Backbone: policies::tiny_vlm (D = 128, 4 heads, MLP 512, 3 blocks: the flagship's), started
// from the shared pretrained mini-VLM (recipes/pretrained.hpp: VQA pretraining, read from the
// cache or produced into it on first use; --quick uses the quick mini-VLM) unless
// --from-scratch, which initialises it at random as the flagship does. Every head reads the backbone
// tokens through the same trunk (learned queries, 2 blocks of self-attention, cross-attention over
// all 54 tokens (61 for xVal) and MLP, width 128, 4 heads: the flagship flow head's network) and trains the same
// steps x batch (the flagship's --quick budget, 3000 x 16). Evaluation: init ids
// eval-first .. eval-first + eval-inits - 1 of each task (held out from training; default 10..19:
// ids 0..9 are the tuning ids on which the budget was chosen, the reported numbers use others); reconstruction errors on `heldout` further demonstrations per task
// (init ids after the training ones); latency of act() at batch 1 on one kernel thread.
// --jobs N (default 2) trains N (configuration, seed) runs at once, each on one kernel thread and
// one evaluation thread (latency is then timed while the other runs train on the other cores).
// Ablations (on --ablation-heads, default l1): mean/std instead of q01/q99
// normalization, the last K executed actions (K = 4) as extra conditioning tokens, and the
// mean-pooled trunk (heads::pooled_trunk) in place of the attention trunk, and training on the
// first 25% and 50% of each task's demonstrations (data efficiency; normalizers fit on them);
// with the pretrained backbone also the backbone's start: from scratch, and pretrained but frozen
// (only the head trains).
// Output: Markdown tables on stdout; DIR/trajectory_<head>.svg (end-effector x/y/z of the first
// seed on task 0, the first evaluation init, against the expert's demonstration of that init); --json FILE: all runs.
// --min-success P exits with 3 when a head of --heads pooled over the seeds succeeds less often than P.
// Under mpiexec (a build with MPI, examples/common/comm.hpp) the missing runs are spread over the
// ranks (recipes/runs.hpp); rank 0 prints the tables and writes the files.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <tuple>
#include <vector>

#include "../common/args.hpp"
#include "../common/cache.hpp"
#include "../common/comm.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/action_heads.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/log_plot.hpp"
#include "vlat/train/trainer.hpp"

namespace {
using namespace vlat;
using recipes::head_variant;
using policies::norm_mode;

// 64x64 agentview + wrist in 16x16 patches (16 tokens each), proprio, 20 words, 1 CLS: T = 54
// (61 for xVal, whose backbone reads the 8 proprio numbers as 8 [NUM] tokens: study::xval_policy),
// D = 128, 4 heads, MLP 512, 3 pre-LN blocks (the flagship's backbone). Heads: chunk 16 x 7, trunk
// width 128 (4 heads, MLP 512, 2 blocks), 32 anchors.
constexpr std::size_t D = 128, C = 16, patch = 16, width = 128, anchors = 32, history_k = 4;
using bb_cfg = policies::tiny_vlm_config;
static_assert(bb_cfg::dim == D && bb_cfg::patch == patch);
using study = recipes::head_study<bb_cfg, C, 7, width, anchors>;
// The trunk ablation: the same heads reading a mean-pooled summary of the tokens (pooled_trunk).
using pooled_study = recipes::head_study<bb_cfg, C, 7, width, anchors, heads::pooled_trunk>;
// Bump when a change of the code changes what a run computes: stored runs of another version are
// not resumed.
constexpr const char* study_version = "action_heads/3";

// Where a run's backbone starts: the pretrained mini-VLM (finetuned, or frozen with only the head
// training) or a random initialisation.
enum class bb_start { pretrained, scratch, frozen };
const char* bb_start_name(bb_start b) { return b == bb_start::pretrained ? "pretrained" : b == bb_start::scratch ? "scratch" : "frozen"; }

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct options {
    bool quick = false, ablations = true, fresh = false, from_scratch = false;
    int seeds = 0, tasks = 0, demos = 0, eval_inits = 0, eval_first = 10, heldout = 0, threads = 2, jobs = 2, latency_repeats = 0;
    std::uint64_t steps = 0;
    std::size_t batch = 0;
    double lr = 1e-3, min_success = -1;
    std::vector<head_variant> heads, ablation_heads;
    std::vector<int> data_percents;  // the data-efficiency ablation: percent of --demos per task
    std::string out = "action_heads_out", json, cache = examples::default_cache_dir();
};

const char* usage_text =
    "usage: action_heads [--quick] [--seeds N] [--steps N] [--batch N] [--lr X] [--tasks N] [--demos N]\n"
    "                    [--eval-inits N] [--heldout N] [--heads LIST] [--ablation-heads LIST] [--no-ablations]\n"
    "                    [--data-percents LIST] [--latency-repeats N] [--threads N] [--jobs N] [--from-scratch]\n"
    "                    [--cache DIR] [--out DIR] [--json FILE] [--min-success P] [--help]\n"
    "  --quick              CI-sized run: 1 task, 8 demos, 200 steps x batch 8, 1 seed, 3 eval inits,\n"
    "                       ablations on l1 only\n"
    "  --seeds N            seeds 1..N (default 3; quick 1)\n"
    "  --steps N, --batch N training steps and batch of every head (default 3000 x 16; quick 200 x 8)\n"
    "  --lr X               peak learning rate (default 1e-3)\n"
    "  --tasks N            first N libero_spatial tasks (default 2; quick 1)\n"
    "  --demos N            expert demonstrations per task, init ids 50.. (default 20; quick 8)\n"
    "  --eval-inits N       closed-loop episodes per task (default 10; quick 3)\n"
    "  --eval-first N       first closed-loop init id (default 10: ids 0..9 are for tuning)\n"
    "  --heldout N          held-out demonstrations per task for the chunk errors (default 3; quick 1)\n"
    "  --heads LIST         comma-separated heads (default all):\n"
    "                       flow,bins,mse,rmse,l1,huber,expectation,xval,fone\n"
    "  --ablation-heads L   heads of the ablations, among bins,mse,rmse,l1,huber (default l1)\n"
    "  --no-ablations       skip the normalization, history, trunk, data and backbone ablations\n"
    "  --data-percents L    the data-efficiency ablation: comma-separated percents of --demos per task\n"
    "                       (the first of each task's demonstrations; default 25,50; quick 50)\n"
    "  --latency-repeats N  act() calls timed per head (median; default 50; quick 20)\n"
    "  --threads N          kernel threads in training, harness threads in evaluation, with --jobs 1\n"
    "                       (default 2)\n"
    "  --jobs N             (configuration, seed) runs trained at once, each on one thread (default 2);\n"
    "                       the numbers do not depend on it, only the times\n"
    "  --from-scratch       a randomly initialised backbone instead of the pretrained mini-VLM\n"
    "                       (the backbone ablation, scratch and frozen, then runs no rows)\n"
    "  --cache DIR          the pretrained mini-VLM cache (default $VLAT_CACHE_DIR, else the\n"
    "                       build's vlat_cache/); built there on first use, a stale or corrupt file\n"
    "                       is reported and rebuilt\n"
    "  --out DIR            SVG trajectory plots and DIR/runs/<run>.json, one file per finished\n"
    "                       (configuration, seed) run (default action_heads_out); a re-run with the\n"
    "                       same settings resumes from them and trains only what is missing\n"
    "  --fresh              ignore stored runs (they are overwritten)\n"
    "  --json FILE          every run's numbers and the configuration\n"
    "  --min-success P      exit with status 3 when a head of --heads, pooled over the seeds, succeeds\n"
    "                       less often than P (0..1)\n";

[[noreturn]] void usage(const std::string& why, int code = 2) {
    if (!why.empty()) std::fprintf(stderr, "action_heads: %s\n", why.c_str());
    std::fputs(usage_text, code == 0 ? stdout : stderr);
    std::exit(code);
}

std::vector<head_variant> parse_heads(const std::string& flag, const std::string& list) {
    std::vector<head_variant> v;
    std::stringstream ss(list);
    std::string item;
    while (std::getline(ss, item, ',')) {
        head_variant h{};
        if (!recipes::parse_head_variant(item, h))
            usage(flag + ": unknown head '" + item + "' (flow, bins, mse, rmse, l1, huber, expectation, xval, fone)");
        if (std::find(v.begin(), v.end(), h) == v.end()) v.push_back(h);
    }
    if (v.empty()) usage(flag + " needs at least one head");
    return v;
}

// "25,50": whole percents in 1..99, each once (100 is the main table's row).
std::vector<int> parse_percents(const std::string& flag, const std::string& list) {
    std::vector<int> v;
    std::stringstream ss(list);
    std::string item;
    while (std::getline(ss, item, ',')) {
        int p = 0;
        if (const std::string why = examples::parse_integer(item, p); !why.empty()) usage(flag + ": " + why);
        if (p < 1 || p > 99) usage(flag + ": " + item + " is not a percent in 1..99");
        if (std::find(v.begin(), v.end(), p) == v.end()) v.push_back(p);
    }
    if (v.empty()) usage(flag + " needs at least one percent");
    return v;
}

options parse(int argc, char** argv) {
    options o;
    // Counts are whole numbers >= 1 in their type's range ("--steps: 'x' is not an integer",
    // "--steps must be >= 1, got 0").
    const examples::usage_fn bad = [](const std::string& why) { usage(why); };
    examples::flag_table flags(bad);
    auto count = [&](const char* flag, auto& dst) {
        flags.with_value(flag, [&dst, bad](const std::string& f, const std::string& v) {
            using T = std::remove_reference_t<decltype(dst)>;
            const T x = examples::flag_integer<T>(f, v, bad);
            if (x < 1) usage(f + " must be >= 1, got " + v);
            dst = x;
        });
    };
    count("--seeds", o.seeds);
    count("--steps", o.steps);
    count("--batch", o.batch);
    count("--tasks", o.tasks);
    count("--demos", o.demos);
    count("--eval-inits", o.eval_inits);
    flags.with_value("--eval-first", [&o, bad](const std::string& f, const std::string& v) {
        o.eval_first = examples::flag_integer<int>(f, v, bad);
        if (o.eval_first < 0) usage(f + ": '" + v + "' is not an integer >= 0");
    });
    count("--heldout", o.heldout);
    count("--latency-repeats", o.latency_repeats);
    count("--threads", o.threads);
    count("--jobs", o.jobs);
    flags.toggle("--quick", o.quick)
        .toggle("--no-ablations", o.ablations, false)
        .toggle("--fresh", o.fresh)
        .toggle("--from-scratch", o.from_scratch)
        .text("--cache", o.cache)
        .with_value("--lr",
                    [&o](const std::string&, const std::string& v) {
                        if (!examples::parse_real(v, o.lr).empty() || !(o.lr > 0)) usage("--lr: '" + v + "' is not a positive number");
                    })
        .with_value("--heads", [&o](const std::string& f, const std::string& v) { o.heads = parse_heads(f, v); })
        .with_value("--ablation-heads", [&o](const std::string& f, const std::string& v) { o.ablation_heads = parse_heads(f, v); })
        .with_value("--data-percents", [&o](const std::string& f, const std::string& v) { o.data_percents = parse_percents(f, v); })
        .text("--out", o.out)
        .text("--json", o.json)
        .with_value("--min-success",
                    [&o](const std::string&, const std::string& v) {
                        if (!examples::parse_real(v, o.min_success).empty() || !(o.min_success >= 0 && o.min_success <= 1))
                            usage("--min-success: '" + v + "' is not a number in [0, 1]");
                    })
        .help([] { usage("", 0); })
        .parse(argc, argv);
    if (o.seeds == 0) o.seeds = o.quick ? 1 : 3;
    if (o.steps == 0) o.steps = o.quick ? 200 : 3000;
    if (o.batch == 0) o.batch = o.quick ? 8 : 16;
    if (o.tasks == 0) o.tasks = o.quick ? 1 : 2;
    if (o.demos == 0) o.demos = o.quick ? 8 : 20;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 3 : 10;
    if (o.heldout == 0) o.heldout = o.quick ? 1 : 3;
    if (o.latency_repeats == 0) o.latency_repeats = o.quick ? 20 : 50;
    if (o.heads.empty()) o.heads.assign(recipes::all_head_variants.begin(), recipes::all_head_variants.end());
    if (o.ablation_heads.empty())
        o.ablation_heads = {head_variant::l1};
    if (o.data_percents.empty()) o.data_percents = o.quick ? std::vector<int>{50} : std::vector<int>{25, 50};
    const int pool = sim::demo_pool_end - sim::demo_pool_begin;
    if (o.tasks > sim::tasks_per_suite) usage("--tasks " + std::to_string(o.tasks) + " exceeds the suite's " + std::to_string(sim::tasks_per_suite) + " tasks");
    if (o.demos + o.heldout > pool)
        usage("--demos " + std::to_string(o.demos) + " + --heldout " + std::to_string(o.heldout) + " exceed the demonstration pool of " +
              std::to_string(pool) + " init ids");
    if (o.eval_first + o.eval_inits > sim::demo_pool_begin)
        usage("--eval-first " + std::to_string(o.eval_first) + " + --eval-inits " + std::to_string(o.eval_inits) + " exceed the " +
              std::to_string(sim::demo_pool_begin) + " evaluation init ids");
    for (auto h : o.ablation_heads)
        if (h != head_variant::bins && !recipes::is_regression_variant(h))
            usage(std::string("--ablation-heads: '") + recipes::head_variant_name(h) + "' is not one of bins, mse, rmse, l1, huber");
    return o;
}

recipes::mini_vlm_recipe mini_vlm_recipe_of(const options& o) { return examples::mini_vlm_recipe_for(o.quick); }
std::string mini_vlm_key_of(const options& o) { return recipes::mini_vlm_key(mini_vlm_recipe_of(o), policies::world_tokenizer()); }

// The data every run shares.
// Demonstrations per task at `percent` of `demos`, rounded, at least 1.
int demos_at(int demos, int percent) { return std::max(1, (demos * percent + 50) / 100); }

struct setup {
    std::optional<recipes::mini_vlm<>> vlm;  // absent with --from-scratch
    sim::dataset demos, heldout, plot_demo;
    std::map<int, sim::dataset> demo_subsets;  // percent -> the first demos_at(...) demonstrations of each task
    const sim::dataset& demos_for(int percent) const { return percent >= 100 ? demos : demo_subsets.at(percent); }
    std::vector<sim::episode_spec> specs;
    sim::observation latency_obs;
};

sim::dataset first_tasks(sim::dataset all, int tasks) {
    sim::dataset d;
    for (auto& e : all.episodes)
        if (e.task < tasks) d.episodes.push_back(std::move(e));
    return d;
}

setup make_setup(const options& o, train::communicator& comm) {
    setup s;
    if (!o.from_scratch) {
        const auto log = [](const std::string& m) { std::fprintf(stderr, "[setup] %s\n", m.c_str()); };
        kernels::set_default_threads(std::size_t(o.threads));
        s.vlm = examples::root_first(comm, [&] { return recipes::pretrained_mini_vlm(o.cache, mini_vlm_recipe_of(o), log); });
        std::fprintf(stderr, "[setup] mini-VLM held-out VQA accuracy %.1f %% (per-type majority %.1f %%)\n",
                     100 * s.vlm->scores.heldout_all, 100 * s.vlm->scores.majority_all);
    }
    const double t0 = now();
    s.demos = recipes::task_demos(sim::suite::spatial, o.tasks, o.demos);
    const int hb = sim::demo_pool_begin + o.demos;
    s.heldout = first_tasks(sim::record_demos({sim::suite::spatial}, hb, hb + o.heldout, true), o.tasks);
    s.plot_demo = first_tasks(sim::record_demos({sim::suite::spatial}, o.eval_first, o.eval_first + 1, false), 1);
    s.specs = recipes::task_specs(sim::suite::spatial, o.tasks, o.eval_first, o.eval_first + o.eval_inits);
    if (o.ablations)
        for (int pct : o.data_percents) {
            // The demonstrations of a task are in init id order, so the subset holds init ids 50.. too.
            sim::dataset sub;
            std::map<int, int> kept;
            for (const auto& e : s.demos.episodes)
                if (kept[e.task]++ < demos_at(o.demos, pct)) sub.episodes.push_back(e);
            s.demo_subsets.emplace(pct, std::move(sub));
        }
    const auto& e = s.heldout.episodes.front();
    s.latency_obs.agentview = e.agentview.front();
    s.latency_obs.wrist = e.wrist.front();
    s.latency_obs.proprio = e.proprio.front();
    s.latency_obs.language = e.language;
    std::fprintf(stderr, "[setup] %zu training demonstrations (%zu steps), %zu held-out (%zu steps) in %.1f s\n",
                 s.demos.episodes.size(), s.demos.steps(), s.heldout.episodes.size(), s.heldout.steps(), now() - t0);
    return s;
}

struct run_result {
    head_variant head{};
    norm_mode norm = norm_mode::q01_q99;
    std::size_t history = 0;
    bool pooled = false;  // the mean-pooled trunk (trunk ablation)
    int data_pct = 100;   // percent of the demonstrations trained on (data ablation)
    bb_start start = bb_start::pretrained;
    std::uint64_t seed = 0;
    sim::rate rate;
    recipes::executed_smoothness smooth;
    recipes::chunk_error err, bins;
    double latency_ms = 0, train_s = 0, eval_s = 0, final_loss = 0;
    recipes::executed_trajectory plot_traj;  // task 0, the first evaluation init
};

template <class P>
run_result run_one(const setup& su, const options& o, head_variant v, norm_mode m, bb_start start, std::uint64_t seed,
                   bool pooled = false, int data_pct = 100) {
    const sim::dataset& demos = su.demos_for(data_pct);
    run_result res;
    res.start = start;
    res.data_pct = data_pct;
    res.head = v;
    res.norm = m;
    res.seed = seed;
    res.pooled = pooled;
    if constexpr (recipes::is_history_policy<P>) res.history = P::history_len;
    auto p = std::make_unique<P>(policies::world_tokenizer());
    rng init_rng(seed);
    p->init(init_rng);
    auto& bp = recipes::base_policy(*p);
    recipes::set_head_variant(bp.head, v);
    if (start == bb_start::scratch) {
        recipes::sincos_patch_positions(bp);
    } else {
        recipes::load_backbone_weights(bp, su.vlm.value().pre);
        if (start == bb_start::frozen) bp.backbone.visit_params([](std::string_view, auto& prm) { prm.frozen = true; });
    }
    recipes::fit_normalizers(bp, demos, m);
    const recipes::study_data_t<P> data(demos, *p, {.shift = 0});

    auto tc = recipes::recipe_trainer_config(o.steps, o.lr, seed);
    tc.progress = false;
    kernels::set_default_threads(std::size_t(o.threads));
    workspace ws;
    typename P::batch b;
    const double t0 = now();
    {
        train::trainer<P> tr(*p, tc);
        const auto sum = tr.run([&](P& mdl, std::uint64_t, rng& r) {
            data.sample(b, o.batch, r);
            ws.reset();
            return double(mdl.loss_and_backward(b, ws, r));
        });
        res.final_loss = sum.last_logged_loss;
    }
    res.train_s = now() - t0;

    const double t1 = now();
    const policies::execution_config ex{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};
    auto [episodes, trajs] = recipes::evaluate_recorded(*p, su.specs, ex, seed, o.threads, std::size_t(o.threads));
    res.rate = recipes::success_of(episodes);
    res.smooth = recipes::executed_trajectory_smoothness(trajs);
    res.plot_traj = trajs.front();
    res.eval_s = now() - t1;

    const recipes::study_data_t<P> held(su.heldout, *p, {.shift = 0});
    std::tie(res.err, res.bins) = recipes::chunk_errors(*p, held, 1);
    res.latency_ms = recipes::chunk_latency_ms(*p, su.latency_obs, 5, o.latency_repeats, std::size_t(o.threads));
    std::fprintf(stderr, "[%s%s%s%s%s%s seed %llu] train %.1f s (loss %.4f), %d/%d successes, chunk MAE %.4f, %.2f ms/chunk, eval %.1f s\n",
                 recipes::head_variant_name(v), m == norm_mode::mean_std ? " mean/std" : "",
                 res.history ? " +history" : "", pooled ? " pooled" : "", start == bb_start::pretrained ? "" : start == bb_start::scratch ? " scratch" : " frozen",
                 data_pct < 100 ? (" " + std::to_string(data_pct) + "% demos").c_str() : "", (unsigned long long)seed, res.train_s, res.final_loss, res.rate.successes,
                 res.rate.n, res.err.mae_norm, res.latency_ms, res.eval_s);
    return res;
}

run_result run_variant(const setup& su, const options& o, head_variant v, norm_mode m, bool history, bool pooled,
                       int data_pct, bb_start start, std::uint64_t seed) {
    if (data_pct < 100) {
        if (v == head_variant::bins) return run_one<study::bin_policy>(su, o, v, m, start, seed, false, data_pct);
        return run_one<study::regression_policy>(su, o, v, m, start, seed, false, data_pct);
    }
    if (pooled) {
        if (v == head_variant::bins) return run_one<pooled_study::bin_policy>(su, o, v, m, start, seed, true);
        return run_one<pooled_study::regression_policy>(su, o, v, m, start, seed, true);
    }
    if (history) {
        if (v == head_variant::bins)
            return run_one<recipes::history_policy<study::bin_policy, history_k>>(su, o, v, m, start, seed);
        return run_one<recipes::history_policy<study::regression_policy, history_k>>(su, o, v, m, start, seed);
    }
    switch (v) {
        case head_variant::flow: return run_one<study::flow_policy>(su, o, v, m, start, seed);
        case head_variant::bins: return run_one<study::bin_policy>(su, o, v, m, start, seed);
        case head_variant::expectation: return run_one<study::expectation_policy>(su, o, v, m, start, seed);
        case head_variant::xval: return run_one<study::xval_policy>(su, o, v, m, start, seed);
        case head_variant::fone: return run_one<study::fone_policy>(su, o, v, m, start, seed);
        default: return run_one<study::regression_policy>(su, o, v, m, start, seed);
    }
}

// Runs of one configuration over all seeds, with the pooled and averaged numbers.
struct config_result {
    head_variant head{};
    norm_mode norm = norm_mode::q01_q99;
    std::size_t history = 0;
    bool pooled_trunk = false;
    int data_pct = 100;
    bb_start start = bb_start::pretrained;
    std::vector<run_result> runs;
    recipes::pooled_rate pooled;
    double mae_norm = 0, mae_action = 0, bins_mae_action = 0, delta_var = 0, jerk = 0, eef_jerk_mm = 0, latency_ms = 0,
           final_loss = 0, train_s = 0, bin_exact = 0, bin_near = 0;
    std::vector<double> dim_mae_norm, dim_bin_near;  // per action dim, averaged over seeds
    void finish() {
        const double inv = 1.0 / double(runs.size());
        for (const auto& r : runs) {
            bin_exact += inv * r.err.bin_exact;
            bin_near += inv * r.err.bin_near;
            dim_mae_norm.resize(r.err.dim_mae_norm.size(), 0.0);
            dim_bin_near.resize(r.err.dim_bin_near.size(), 0.0);
            for (std::size_t k = 0; k < r.err.dim_mae_norm.size(); ++k) {
                dim_mae_norm[k] += inv * r.err.dim_mae_norm[k];
                dim_bin_near[k] += inv * r.err.dim_bin_near[k];
            }
            pooled.add(r.rate);
            mae_norm += inv * r.err.mae_norm;
            mae_action += inv * r.err.mae_action;
            bins_mae_action += inv * r.bins.mae_action;
            delta_var += inv * r.smooth.action.delta_var;
            jerk += inv * r.smooth.action.rms_jerk;
            eef_jerk_mm += inv * 1000.0 * r.smooth.eef.rms_jerk;
            latency_ms += inv * r.latency_ms;
            final_loss += inv * r.final_loss;
            train_s += inv * r.train_s;
        }
    }
};

// One configuration (head, normalization, history) before its runs are known.
config_result make_config(bb_start start, head_variant v, norm_mode m, bool history, bool pooled = false, int data_pct = 100) {
    config_result c;
    c.start = start;
    c.data_pct = data_pct;
    c.head = v;
    c.norm = m;
    c.history = history ? history_k : 0;
    c.pooled_trunk = pooled;
    return c;
}

// ---- one run as JSON (the stored form of a finished run; doubles round-trip exactly) ----
// How the variant's backbone reads proprio: "xval" for the xVal head (study::xval_policy), else "linear".
std::string proprio_input_of(head_variant v) {
    return policies::proprio_input_name(v == head_variant::xval ? study::xval_policy::backbone_t::proprio_in
                                                                : study::regression_policy::backbone_t::proprio_in);
}
io::json::value error_json(const recipes::chunk_error& e);

std::vector<double> doubles_of(const io::json::value& a) {
    std::vector<double> v;
    for (const auto& x : a.as_array()) v.push_back(x.as_double());
    return v;
}

recipes::chunk_error error_from_json(const io::json::value& o) {
    recipes::chunk_error e;
    e.mae_norm = o.at("mae_normalized").as_double();
    e.mae_action = o.at("mae_action").as_double();
    e.max_action = o.at("max_action").as_double();
    e.values = std::size_t(o.at("values").as_u64());
    e.bin_exact = o.at("bin_exact").as_double();
    e.bin_near = o.at("bin_near").as_double();
    e.dim_mae_norm = doubles_of(o.at("dim_mae_normalized"));
    e.dim_bin_exact = doubles_of(o.at("dim_bin_exact"));
    e.dim_bin_near = doubles_of(o.at("dim_bin_near"));
    return e;
}

io::json::value run_json(const run_result& r) {
    using io::json::value;
    value x = value::make_object();
    x.set("head", value::make_string(recipes::head_variant_name(r.head)));
    x.set("normalization", value::make_string(policies::norm_mode_name(r.norm)));
    x.set("history", value::make_number(std::uint64_t(r.history)));
    x.set("trunk", value::make_string(r.pooled ? "pooled" : "attention"));
    x.set("demos_percent", value::make_number(std::uint64_t(r.data_pct)));
    x.set("backbone", value::make_string(bb_start_name(r.start)));
    x.set("proprio_input", value::make_string(proprio_input_of(r.head)));
    x.set("seed", value::make_number(r.seed));
    x.set("successes", value::make_number(std::uint64_t(r.rate.successes)));
    x.set("episodes", value::make_number(std::uint64_t(r.rate.n)));
    x.set("mean_steps", value::make_number(r.rate.mean_steps));
    x.set("chunk_error", error_json(r.err));
    x.set("bin_roundtrip_error", error_json(r.bins));
    x.set("action_delta_variance", value::make_number(r.smooth.action.delta_var));
    x.set("action_rms_jerk", value::make_number(r.smooth.action.rms_jerk));
    x.set("eef_delta_variance", value::make_number(r.smooth.eef.delta_var));
    x.set("eef_rms_jerk", value::make_number(r.smooth.eef.rms_jerk));
    x.set("smoothness_episodes", value::make_number(std::uint64_t(r.smooth.episodes)));
    x.set("latency_ms_per_chunk", value::make_number(r.latency_ms));
    x.set("final_loss", value::make_number(r.final_loss));
    x.set("train_seconds", value::make_number(r.train_s));
    x.set("eval_seconds", value::make_number(r.eval_s));
    value eef = value::make_array();
    for (const auto& p : r.plot_traj.eef)
        for (float c : p) eef.push_back(value::make_number(double(c)));
    x.set("plot_eef", std::move(eef));
    return x;
}

run_result run_from_json(const io::json::value& x) {
    run_result r;
    if (!recipes::parse_head_variant(x.at("head").as_string(), r.head))
        throw std::runtime_error("stored run: unknown head '" + x.at("head").as_string() + "'");
    r.norm = x.at("normalization").as_string() == policies::norm_mode_name(norm_mode::mean_std) ? norm_mode::mean_std
                                                                                                : norm_mode::q01_q99;
    r.history = std::size_t(x.at("history").as_u64());
    r.pooled = x.at("trunk").as_string() == "pooled";
    if (const auto* d = x.find("demos_percent")) r.data_pct = int(d->as_u64());  // absent: all demonstrations
    const std::string& b = x.at("backbone").as_string();
    if (b == "scratch") r.start = bb_start::scratch;
    else if (b == "frozen") r.start = bb_start::frozen;
    else if (b != "pretrained") throw std::runtime_error("stored run: unknown backbone '" + b + "'");
    // A run stored before the head's backbone read proprio this way (absent: linear) is not this run.
    const auto* pi = x.find("proprio_input");
    const std::string proprio = pi ? pi->as_string() : "linear";
    if (proprio != proprio_input_of(r.head))
        throw std::runtime_error("stored run: proprio input '" + proprio + "', this build's " + recipes::head_variant_name(r.head) +
                                 " head reads '" + proprio_input_of(r.head) + "'");
    r.seed = x.at("seed").as_u64();
    r.rate.successes = int(x.at("successes").as_u64());
    r.rate.n = int(x.at("episodes").as_u64());
    r.rate.mean_steps = x.at("mean_steps").as_double();
    r.err = error_from_json(x.at("chunk_error"));
    r.bins = error_from_json(x.at("bin_roundtrip_error"));
    r.smooth.action.delta_var = x.at("action_delta_variance").as_double();
    r.smooth.action.rms_jerk = x.at("action_rms_jerk").as_double();
    r.smooth.eef.delta_var = x.at("eef_delta_variance").as_double();
    r.smooth.eef.rms_jerk = x.at("eef_rms_jerk").as_double();
    r.smooth.episodes = std::size_t(x.at("smoothness_episodes").as_u64());
    r.latency_ms = x.at("latency_ms_per_chunk").as_double();
    r.final_loss = x.at("final_loss").as_double();
    r.train_s = x.at("train_seconds").as_double();
    r.eval_s = x.at("eval_seconds").as_double();
    const auto eef = doubles_of(x.at("plot_eef"));
    for (std::size_t i = 0; i + 2 < eef.size(); i += 3) r.plot_traj.eef.push_back({float(eef[i]), float(eef[i + 1]), float(eef[i + 2])});
    return r;
}

// Everything a run's result depends on besides its key (head, normalization, history, trunk,
// seed): a stored run made under another of these is not resumed.
io::json::value run_config_json(const options& o) {
    using io::json::value;
    value c = value::make_object();
    c.set("version", value::make_string(study_version));
    c.set("suite", value::make_string("libero_spatial"));
    c.set("tasks", value::make_number(std::uint64_t(o.tasks)));
    c.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
    c.set("heldout_per_task", value::make_number(std::uint64_t(o.heldout)));
    c.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
    c.set("eval_first_init", value::make_number(std::uint64_t(o.eval_first)));
    c.set("steps", value::make_number(o.steps));
    c.set("batch", value::make_number(std::uint64_t(o.batch)));
    c.set("lr", value::make_number(o.lr));
    c.set("latency_repeats", value::make_number(std::uint64_t(o.latency_repeats)));
    // The pretrained backbone the runs start from (its cache key names recipe, code and vocabulary).
    c.set("mini_vlm", value::make_string(o.from_scratch ? "none" : mini_vlm_key_of(o)));
    return c;
}

std::string run_key(const config_result& c, std::uint64_t seed) {
    std::string k = recipes::head_variant_name(c.head);
    if (c.norm == norm_mode::mean_std) k += "_meanstd";
    if (c.history) k += "_history" + std::to_string(c.history);
    if (c.pooled_trunk) k += "_pooled";
    if (c.data_pct < 100) k += "_demos" + std::to_string(c.data_pct);
    if (c.start == bb_start::scratch) k += "_scratch";
    if (c.start == bb_start::frozen) k += "_frozen";
    return k + "_seed" + std::to_string(seed);
}

// Every (configuration, seed) run, spread over o.jobs threads (each on one kernel thread and one
// evaluation thread when o.jobs > 1), each stored in DIR/runs/ as it finishes and resumed from
// there on a re-run (recipes::run_jobs_resumable), then pooled per configuration in seed order,
// so the numbers do not depend on o.jobs or on interruptions.
void run_configs(const setup& su, const options& o, std::vector<config_result*> configs, train::communicator& comm) {
    options oj = o;
    if (o.jobs > 1) oj.threads = 1;
    const std::size_t S = std::size_t(o.seeds);
    kernels::set_default_threads(std::size_t(oj.threads));
    const recipes::run_store store(o.out, run_config_json(o), [](const std::string& m) { std::fprintf(stderr, "%s\n", m.c_str()); });
    recipes::resume_options ro;
    ro.fresh = o.fresh;
    ro.label = "action_heads";
    ro.validate = [](const io::json::value& v) { (void)run_from_json(v); };
    ro.comm = &comm;
    const auto results = recipes::run_jobs_resumable(
        configs.size() * S, std::size_t(o.jobs), [&](std::size_t j) { return run_key(*configs[j / S], j % S + 1); }, store,
        [&](std::size_t j) {
            const config_result& c = *configs[j / S];
            return run_json(run_variant(su, oj, c.head, c.norm, c.history > 0, c.pooled_trunk, c.data_pct, c.start, std::uint64_t(j % S + 1)));
        },
        ro);
    for (std::size_t i = 0; i < configs.size(); ++i) {
        for (std::size_t k = 0; k < S; ++k) configs[i]->runs.push_back(run_from_json(results[i * S + k]));
        configs[i]->finish();
    }
}

using recipes::fixed;

std::string sci(double v) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.2e", v);
    return buf;
}

io::json::value error_json(const recipes::chunk_error& e) {
    using io::json::value;
    value o = value::make_object();
    o.set("mae_normalized", value::make_number(e.mae_norm));
    o.set("mae_action", value::make_number(e.mae_action));
    o.set("max_action", value::make_number(e.max_action));
    o.set("values", value::make_number(std::uint64_t(e.values)));
    o.set("bin_exact", value::make_number(e.bin_exact));
    o.set("bin_near", value::make_number(e.bin_near));
    auto arr = [](const std::vector<double>& v) {
        value a = value::make_array();
        for (double x : v) a.push_back(value::make_number(x));
        return a;
    };
    o.set("dim_mae_normalized", arr(e.dim_mae_norm));
    o.set("dim_bin_exact", arr(e.dim_bin_exact));
    o.set("dim_bin_near", arr(e.dim_bin_near));
    return o;
}

io::json::value config_result_json(const config_result& c) {
    using io::json::value;
    value o = value::make_object();
    o.set("head", value::make_string(recipes::head_variant_name(c.head)));
    o.set("normalization", value::make_string(policies::norm_mode_name(c.norm)));
    o.set("history", value::make_number(std::uint64_t(c.history)));
    o.set("trunk", value::make_string(c.pooled_trunk ? "pooled" : "attention"));
    o.set("demos_percent", value::make_number(std::uint64_t(c.data_pct)));
    o.set("backbone", value::make_string(bb_start_name(c.start)));
    o.set("proprio_input", value::make_string(proprio_input_of(c.head)));
    o.set("success", c.pooled.to_json());
    o.set("chunk_mae_normalized", value::make_number(c.mae_norm));
    o.set("chunk_mae_action", value::make_number(c.mae_action));
    o.set("bin_roundtrip_mae_action", value::make_number(c.bins_mae_action));
    o.set("action_delta_variance", value::make_number(c.delta_var));
    o.set("action_rms_jerk", value::make_number(c.jerk));
    o.set("eef_rms_jerk_mm", value::make_number(c.eef_jerk_mm));
    o.set("latency_ms_per_chunk", value::make_number(c.latency_ms));
    o.set("chunk_bin_exact", value::make_number(c.bin_exact));
    o.set("chunk_bin_near", value::make_number(c.bin_near));
    value dims = value::make_array();
    for (double x : c.dim_mae_norm) dims.push_back(value::make_number(x));
    o.set("chunk_dim_mae_normalized", std::move(dims));
    value runs = value::make_array();
    for (const auto& r : c.runs) {
        value x = value::make_object();
        x.set("seed", value::make_number(r.seed));
        x.set("successes", value::make_number(std::uint64_t(r.rate.successes)));
        x.set("episodes", value::make_number(std::uint64_t(r.rate.n)));
        x.set("chunk_error", error_json(r.err));
        x.set("bin_roundtrip_error", error_json(r.bins));
        x.set("action_delta_variance", value::make_number(r.smooth.action.delta_var));
        x.set("action_rms_jerk", value::make_number(r.smooth.action.rms_jerk));
        x.set("eef_delta_variance", value::make_number(r.smooth.eef.delta_var));
        x.set("eef_rms_jerk", value::make_number(r.smooth.eef.rms_jerk));
        x.set("latency_ms_per_chunk", value::make_number(r.latency_ms));
        x.set("final_loss", value::make_number(r.final_loss));
        x.set("train_seconds", value::make_number(r.train_s));
        x.set("eval_seconds", value::make_number(r.eval_s));
        runs.push_back(std::move(x));
    }
    o.set("runs", std::move(runs));
    return o;
}

// End-effector x/y/z of the policy (first seed, task 0, the first evaluation init) against the expert's demonstration.
void write_trajectory_plot(const options& o, const setup& su, const config_result& c) {
    const auto& t = c.runs.front().plot_traj;
    const auto& demo = su.plot_demo.episodes.front();
    std::vector<train::plot_series> series;
    const char* axis[3] = {"x", "y", "z"};
    const char* colors[3] = {"#1f77b4", "#2ca02c", "#d62728"};
    for (int k = 0; k < 3; ++k) {
        train::plot_series pol{std::string("policy ") + axis[k], {}, {}, colors[k], false};
        for (std::size_t i = 0; i < t.eef.size(); ++i) {
            pol.x.push_back(double(i));
            pol.y.push_back(double(t.eef[i][std::size_t(k)]));
        }
        train::plot_series dem{std::string("demo ") + axis[k], {}, {}, colors[k], true};
        for (std::size_t i = 0; i < demo.proprio.size(); i += 2) {
            dem.x.push_back(double(i));
            dem.y.push_back(double(demo.proprio[i][std::size_t(k)]));
        }
        if (!pol.x.empty()) series.push_back(std::move(pol));
        series.push_back(std::move(dem));
    }
    train::plot_options po;
    po.title = std::string(recipes::head_variant_label(c.head)) + ": end effector, task 0 init " + std::to_string(o.eval_first) +
               " (seed 1; demo = markers)";
    po.y_label = "position (m)";
    const std::string path = o.out + "/trajectory_" + recipes::head_variant_name(c.head) + ".svg";
    train::write_svg_plot(path, series, po);
}

std::string seeds_list(int n) {
    std::string s;
    for (int i = 1; i <= n; ++i) s += (i > 1 ? "," : "") + std::to_string(i);
    return s;
}

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        examples::launch run(argc, argv);
        train::communicator& comm = run.comm();
        const double t0 = now();
        std::filesystem::create_directories(o.out);
        const setup su = make_setup(o, comm);

        std::vector<config_result> main_runs, norm_runs, hist_runs, trunk_runs, data_runs, bb_runs;
        const bb_start st = o.from_scratch ? bb_start::scratch : bb_start::pretrained;
        for (auto v : o.heads) main_runs.push_back(make_config(st, v, norm_mode::q01_q99, false));
        if (o.ablations)
            for (auto v : o.ablation_heads) {
                norm_runs.push_back(make_config(st, v, norm_mode::mean_std, false));
                hist_runs.push_back(make_config(st, v, norm_mode::q01_q99, true));
                trunk_runs.push_back(make_config(st, v, norm_mode::q01_q99, false, true));
            }
        if (o.ablations)
            for (auto v : o.ablation_heads)
                for (int pct : o.data_percents) data_runs.push_back(make_config(st, v, norm_mode::q01_q99, false, false, pct));
        if (o.ablations && !o.from_scratch)
            for (auto v : o.ablation_heads)
                for (bb_start b : {bb_start::scratch, bb_start::frozen}) bb_runs.push_back(make_config(b, v, norm_mode::q01_q99, false));
        std::vector<config_result*> all;
        for (auto* list : {&main_runs, &norm_runs, &hist_runs, &trunk_runs, &data_runs, &bb_runs})
            for (auto& c : *list) all.push_back(&c);
        run_configs(su, o, all, comm);
        if (!comm.is_root()) return examples::exit_ok;  // rank 0 reports
        for (const auto& c : main_runs) write_trajectory_plot(o, su, c);
        auto base_of = [&](head_variant v) -> const config_result* {
            for (const auto& c : main_runs)
                if (c.head == v) return &c;
            return nullptr;
        };

        const int episodes = o.tasks * o.eval_inits;
        std::printf("## action_heads%s: libero_spatial tasks 0..%d, %d demos/task, %llu steps x batch %zu per head, seeds %s\n\n",
                    o.quick ? " --quick" : "", o.tasks - 1, o.demos, (unsigned long long)o.steps, o.batch, seeds_list(o.seeds).c_str());
        if (su.vlm)
            std::printf("Backbone: the pretrained mini-VLM %s (VQA held-out accuracy %.1f %%, per-type majority %.1f %%), "
                        "finetuned with the head.\n\n",
                        su.vlm->key.c_str(), 100 * su.vlm->scores.heldout_all, 100 * su.vlm->scores.majority_all);
        else
            std::printf("Backbone: random initialisation (--from-scratch).\n\n");
        std::printf("Backbone D=%zu, 3 blocks, 16x16 patches, wrist camera; chunk %zu; every head on the attention trunk "
                    "(learned queries, 2 blocks cross-attending over the 54 tokens; 61 for xVal, whose proprio is 8 "
                    "[NUM] tokens; width %zu); ACT temporal "
                    "ensembling; %d episodes per seed (init ids %d..%d of each task), pooled over %d seed(s). "
                    "Chunk errors on %zu held-out demonstration steps per run (all %zu x 7 values).\n\n",
                    D, C, width, episodes, o.eval_first, o.eval_first + o.eval_inits - 1, o.seeds, su.heldout.steps(), C);

        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& c : main_runs)
                rows.push_back({recipes::head_variant_label(c.head), c.pooled.cell(), c.pooled.seed_cell(), c.pooled.seeds_cell(),
                                fixed(c.mae_norm, 4),
                                fixed(c.mae_action, 4), sci(c.delta_var), sci(c.jerk), fixed(c.eef_jerk_mm, 3),
                                fixed(c.latency_ms, 2), fixed(c.final_loss, 4)});
            std::printf("### Heads (q01/q99 normalization)\n\n%s\n",
                        recipes::markdown_table({"head", "success (pooled, Wilson 95%)", "mean over seeds (t 95%)", "per seed %",
                                                  "chunk MAE (norm)",
                                                  "chunk MAE (action)", "action delta var", "action RMS jerk",
                                                  "eef RMS jerk (mm)", "latency (ms/chunk)", "final loss"},
                                                 rows)
                            .c_str());
        }
        {
            // Per action dim: where each head's chunk error sits (dims 0..2 translation, 3..5
            // rotation, 6 gripper), and how often its values land near the target's bin.
            std::vector<std::vector<std::string>> rows;
            for (const auto& c : main_runs) {
                std::vector<std::string> row{recipes::head_variant_label(c.head)};
                for (double x : c.dim_mae_norm) row.push_back(fixed(x, 3));
                row.push_back(fixed(100 * c.bin_exact, 1));
                row.push_back(fixed(100 * c.bin_near, 1));
                rows.push_back(std::move(row));
            }
            std::vector<std::string> header{"head"};
            const char* dims[7] = {"x", "y", "z", "roll", "pitch", "yaw", "gripper"};
            for (std::size_t k = 0; k < main_runs.front().dim_mae_norm.size() && k < 7; ++k)
                header.push_back(std::string("MAE ") + dims[k]);
            header.push_back("same bin %");
            header.push_back("within 4 bins %");
            std::printf("### Chunk error per action dim (normalized MAE, held-out demonstrations, mean over seeds)\n\n%s\n",
                        recipes::markdown_table(header, rows).c_str());
        }
        {
            // The bin quantization floor: encode-decode of the held-out demonstration chunks.
            const auto& r = main_runs.front().runs.front();
            std::printf("Bin round trip (256 bins) of the held-out demonstration chunks, q01/q99: MAE %.5f normalized, "
                        "%.5f action units, max %.5f action units.\n\n",
                        r.bins.mae_norm, r.bins.mae_action, r.bins.max_action);
        }
        if (o.ablations) {
            std::string heads_used;
            for (auto v : o.ablation_heads) heads_used += (heads_used.empty() ? "" : ", ") + std::string(recipes::head_variant_name(v));
            std::vector<std::vector<std::string>> rows;
            for (const auto& c : norm_runs) {
                for (const config_result* x : {base_of(c.head), &c}) {
                    if (!x) continue;
                    rows.push_back({recipes::head_variant_label(x->head), x->norm == norm_mode::q01_q99 ? "q01/q99" : "mean/std",
                                    x->pooled.cell(), x->pooled.seeds_cell(), fixed(x->mae_norm, 4), fixed(x->mae_action, 4),
                                    fixed(x->bins_mae_action, 5)});
                }
            }
            std::printf("### Ablation: normalization (heads %s only)\n\n%s\n", heads_used.c_str(),
                        recipes::markdown_table({"head", "normalization", "success (Wilson 95%)", "per seed %",
                                                  "chunk MAE (norm)", "chunk MAE (action)", "bin round trip MAE (action)"},
                                                 rows)
                            .c_str());
            rows.clear();
            for (const auto& c : hist_runs) {
                for (const config_result* x : {base_of(c.head), &c}) {
                    if (!x) continue;
                    rows.push_back({recipes::head_variant_label(x->head), x->history ? "k = " + std::to_string(x->history) : "none",
                                    x->pooled.cell(), x->pooled.seeds_cell(), fixed(x->mae_action, 4), sci(x->delta_var),
                                    sci(x->jerk), fixed(x->latency_ms, 2)});
                }
            }
            std::printf("### Ablation: history conditioning, last k executed actions as tokens (heads %s only)\n\n%s\n",
                        heads_used.c_str(),
                        recipes::markdown_table({"head", "history", "success (Wilson 95%)", "per seed %", "chunk MAE (action)",
                                                  "action delta var", "action RMS jerk", "latency (ms/chunk)"},
                                                 rows)
                            .c_str());
            rows.clear();
            for (const auto& c : trunk_runs) {
                for (const config_result* x : {base_of(c.head), &c}) {
                    if (!x) continue;
                    rows.push_back({recipes::head_variant_label(x->head),
                                    x->pooled_trunk ? "mean-pooled queries" : "attention (cross-attends over all tokens)",
                                    x->pooled.cell(), x->pooled.seed_cell(), x->pooled.seeds_cell(), fixed(x->mae_norm, 4),
                                    fixed(100 * x->bin_near, 1), fixed(x->latency_ms, 2)});
                }
            }
            std::printf("### Ablation: how the head reads the backbone (heads %s only)\n\n%s\n", heads_used.c_str(),
                        recipes::markdown_table({"head", "trunk", "success (pooled, Wilson 95%)", "mean over seeds (t 95%)",
                                                  "per seed %", "chunk MAE (norm)", "within 4 bins %", "latency (ms/chunk)"},
                                                 rows)
                            .c_str());
            rows.clear();
            for (auto v : o.ablation_heads) {
                std::vector<const config_result*> xs;
                for (const auto& c : data_runs)
                    if (c.head == v) xs.push_back(&c);
                std::sort(xs.begin(), xs.end(), [](auto* a, auto* b) { return a->data_pct < b->data_pct; });
                if (const auto* b = base_of(v)) xs.push_back(b);
                for (const config_result* x : xs)
                    rows.push_back({recipes::head_variant_label(x->head),
                                    std::to_string(demos_at(o.demos, x->data_pct)) + " (" + std::to_string(x->data_pct) + "%)",
                                    x->pooled.cell(), x->pooled.seed_cell(), x->pooled.seeds_cell(), fixed(x->mae_norm, 4),
                                    fixed(x->mae_action, 4), fixed(x->final_loss, 4)});
            }
            std::printf("### Ablation: demonstrations per task, the first n of each task's %d (heads %s only)\n\n%s\n", o.demos,
                        heads_used.c_str(),
                        recipes::markdown_table({"head", "demos per task", "success (pooled, Wilson 95%)", "mean over seeds (t 95%)",
                                                  "per seed %", "chunk MAE (norm)", "chunk MAE (action)", "final loss"},
                                                 rows)
                            .c_str());
        }
        if (!bb_runs.empty()) {
            std::vector<std::vector<std::string>> rows;
            std::string heads_used;
            for (auto v : o.ablation_heads) {
                heads_used += (heads_used.empty() ? "" : ", ") + std::string(recipes::head_variant_name(v));
                std::vector<const config_result*> xs;
                if (const auto* b = base_of(v)) xs.push_back(b);
                for (const auto& c : bb_runs)
                    if (c.head == v) xs.push_back(&c);
                for (const config_result* x : xs)
                    rows.push_back({recipes::head_variant_label(x->head),
                                    x->start == bb_start::pretrained ? "pretrained mini-VLM, finetuned"
                                    : x->start == bb_start::frozen   ? "pretrained mini-VLM, frozen (head only)"
                                                                     : "random initialisation",
                                    x->pooled.cell(), x->pooled.seed_cell(), x->pooled.seeds_cell(), fixed(x->mae_norm, 4),
                                    fixed(x->final_loss, 4), fixed(x->train_s, 0)});
            }
            std::printf("### Ablation: where the backbone starts (heads %s only)\n\n%s\n", heads_used.c_str(),
                        recipes::markdown_table({"head", "backbone", "success (pooled, Wilson 95%)", "mean over seeds (t 95%)",
                                                  "per seed %", "chunk MAE (norm)", "final loss", "train s"},
                                                 rows)
                            .c_str());
        }
        const double total = now() - t0;
        std::printf("Total %.0f s. Trajectory plots: %s/trajectory_<head>.svg\n", total, o.out.c_str());

        if (!o.json.empty()) {
            using io::json::value;
            value root = value::make_object();
            value cfg = value::make_object();
            cfg.set("quick", value::make_bool(o.quick));
            cfg.set("suite", value::make_string("libero_spatial"));
            cfg.set("tasks", value::make_number(std::uint64_t(o.tasks)));
            cfg.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
            cfg.set("heldout_per_task", value::make_number(std::uint64_t(o.heldout)));
            cfg.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
            cfg.set("eval_first_init", value::make_number(std::uint64_t(o.eval_first)));
            cfg.set("seeds", value::make_number(std::uint64_t(o.seeds)));
            cfg.set("steps", value::make_number(o.steps));
            cfg.set("batch", value::make_number(std::uint64_t(o.batch)));
            cfg.set("lr", value::make_number(o.lr));
            cfg.set("width", value::make_number(std::uint64_t(D)));
            cfg.set("backbone_blocks", value::make_number(std::uint64_t(bb_cfg::n_blocks)));
            cfg.set("chunk", value::make_number(std::uint64_t(C)));
            cfg.set("trunk_width", value::make_number(std::uint64_t(width)));
            cfg.set("trunk", value::make_string("attention: learned queries, 2 blocks, cross-attention over all backbone tokens"));
            cfg.set("expectation_anchors", value::make_number(std::uint64_t(anchors)));
            cfg.set("history_k", value::make_number(std::uint64_t(history_k)));
            cfg.set("temporal_ensemble", value::make_bool(true));
            cfg.set("backbone", value::make_string(o.from_scratch ? "scratch" : "pretrained"));
            if (su.vlm) {
                value m = value::make_object();
                m.set("key", value::make_string(su.vlm->key));
                m.set("recipe", mini_vlm_recipe_of(o).to_json());
                m.set("vqa_heldout_accuracy", value::make_number(su.vlm->scores.heldout_all));
                m.set("vqa_majority_share", value::make_number(su.vlm->scores.majority_all));
                value per = value::make_object();
                for (auto t : recipes::all_vqa_types)
                    per.set(std::string(recipes::vqa_type_name(t)), value::make_number(su.vlm->scores.heldout[std::size_t(t)]));
                m.set("vqa_heldout_per_type", std::move(per));
                cfg.set("mini_vlm", std::move(m));
            }
            root.set("config", std::move(cfg));
            auto arr = [&](const std::vector<config_result>& v) {
                value a = value::make_array();
                for (const auto& c : v) a.push_back(config_result_json(c));
                return a;
            };
            root.set("heads", arr(main_runs));
            root.set("ablation_normalization", arr(norm_runs));
            root.set("ablation_history", arr(hist_runs));
            root.set("ablation_trunk", arr(trunk_runs));
            root.set("ablation_data", arr(data_runs));
            root.set("ablation_backbone", arr(bb_runs));
            root.set("total_seconds", value::make_number(total));
            const std::string text = root.dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        bool floor_ok = true;
        if (o.min_success >= 0)
            for (const auto& c : main_runs)
                if (c.pooled.p() < o.min_success) {
                    std::fprintf(stderr, "action_heads: %s success %.3f is below --min-success %.3f\n", recipes::head_variant_label(c.head),
                                 c.pooled.p(), o.min_success);
                    floor_ok = false;
                }
        return floor_ok ? examples::exit_ok : examples::exit_below_min_success;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "action_heads: %s\n", e.what());
        return 1;
    }
}
