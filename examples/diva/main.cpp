// diva -- DIVA in miniature: the learned action tokenizer against 256 bins, the ablation of
// discrete tokens and latent-driven policy learning for a convolutional and a diffusion-policy
// head, PD / STU / SGU decoding, and the latency per chunk against the decoding steps.
//
//   diva [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]
//        [--steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--flow-steps N]
//        [--threads N] [--jobs N] [--latency-reps N] [--only KEY[,KEY...]] [--out DIR] [--fresh]
//        [--json FILE] [--min-success P] [--mask uniform|fixed] [--mask-ratio ALPHA] [--cache DIR]
//
// Training set: the first --tasks tasks of each --suite (task 0 of libero_spatial and of
// libero_object by default; --quick: task 0 of libero_spatial), --demos expert demonstrations per
// task (50; --quick 10), chunks of 16 normalized actions. Per seed (1..N; --quick: 1):
//   stage 1   the action tokenizer (8 tokens over 64 codes per chunk) trained on every chunk
//             until its reconstruction converges, reported beside 256-bin quantization
//   stage 2   eleven models, the same steps and batches; the first eight from the same initial
//             backbone weights (2 blocks, trained from their initialisation):
//             plain-conv / plain-dp   the policy head on MASK-only action positions (L_reg)
//             tokens                  discrete tokens, L_ce only, decoded by the tokenizer
//             tokens-reg-conv / -dp   discrete tokens and the policy head, L_ce + L_reg
//             tokens-recon            L_ce + L_recon, the chunk D_lat(H'_A) (no head loss)
//             latent-conv / latent-dp L_ce + L_recon + L_reg, decoded by the policy head
//             and two whose backbone starts from the pretrained mini-VLM (3 blocks; read from
//             --cache DIR, default $VLAT_CACHE_DIR, else <build>/vlat_cache, or pretrained into
//             it on first use; --quick: the quick recipe): pre-plain-conv, pre-latent-conv, and
//             pre-words-latent-conv, whose codes are 64 word rows (the words least used in the
//             instructions) and whose tokenizer quantizes against their frozen embeddings.
//             tokens-recon and pre-words-latent-conv are extras: they run with --only (or
//             --quick, which runs all), to keep the default near 90 minutes on 2 cores (it
//             depends on the machine: docs/recipes/diva.md, "The 90-minute budget").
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
// recomputes all. --min-success P exits with 3 when a baseline (plain-conv, plain-dp,
// pre-plain-conv) run pooled over the seeds succeeds less often than P.
// Under mpiexec (a build with MPI, examples/common/comm.hpp) the missing runs are spread over the
// ranks (recipes/runs.hpp); rank 0 prints the tables and writes the files.
// Files in DIR (default diva_out): runs/<variant>_seed<k>.json,
// <variant>/seed<k>/{loss.csv,loss.svg,checkpoint.safetensors}; --json FILE: every number of the tables.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "../common/args.hpp"
#include "../common/cache.hpp"
#include "../common/comm.hpp"
#include "../common/results.hpp"
#include "diva.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/recipes/runs.hpp"
#include "vlat/sim.hpp"

namespace {
using namespace vlat;
using namespace vlat::diva_example;
using io::json::value;

constexpr std::uint64_t default_steps = 12000;  // x batch 16 (the CNN head's budget; docs/recipes/diva.md)

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("diva", why,
                        "usage: diva [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]\n"
                        "  [--steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--flow-steps N] [--threads N]\n"
                        "  [--jobs N] [--latency-reps N] [--only KEY[,KEY...]] [--out DIR] [--fresh] [--json FILE] [--min-success P]\n"
                        "  [--mask uniform|fixed] [--mask-ratio ALPHA] [--cache DIR]\n"
                        "  variant keys: plain-conv, plain-dp, tokens, tokens-reg-conv, tokens-reg-dp, latent-conv, latent-dp,\n"
                        "  pre-plain-conv, pre-latent-conv; extras (--only, or --quick): tokens-recon, pre-words-latent-conv\n"
                        "  flags: docs/recipes/diva.md\n");
}

options parse(int argc, char** argv) {
    options o;
    o.cache = examples::default_cache_dir();
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    flags.toggle("--fresh", o.fresh);
    flags.text("--cache", o.cache);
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

const std::vector<variant>& all_variants() {
    static const std::vector<variant> v = {
        {"plain-conv", "baseline: conv head, no action tokens", recipes::diva_mode::plain, false, false},
        {"plain-dp", "baseline: DP head, no action tokens", recipes::diva_mode::plain, true, false},
        {"tokens", "+ tokenizer (L_ce only, tokenizer decoding)", recipes::diva_mode::tokens, false, false},
        {"tokens-reg-conv", "+ tokenizer, conv head, no latent-driven learning (L_ce + L_reg)", recipes::diva_mode::tokens_reg, false, false},
        {"tokens-reg-dp", "+ tokenizer, DP head, no latent-driven learning (L_ce + L_reg)", recipes::diva_mode::tokens_reg, true, false},
        {"tokens-recon", "+ tokenizer + L_recon, no head loss (L_ce + L_recon, chunk D_lat(H'_A))", recipes::diva_mode::tokens_recon, false, false,
         false, true},
        {"latent-conv", "+ latent-driven learning, conv head (full DIVA)", recipes::diva_mode::latent, false, false},
        {"latent-dp", "+ latent-driven learning, DP head (full DIVA)", recipes::diva_mode::latent, true, false},
        {"pre-plain-conv", "mini-VLM backbone: baseline, conv head", recipes::diva_mode::plain, false, true},
        {"pre-latent-conv", "mini-VLM backbone: full DIVA, conv head", recipes::diva_mode::latent, false, true},
        {"pre-words-latent-conv", "mini-VLM backbone: full DIVA, conv head, codes = 64 word rows (frozen codebook)",
         recipes::diva_mode::latent, false, true, true, true},
    };
    return v;
}
// --only's keys; without --only the default set (every variant but the extras), or with --quick
// all of them (CI covers every path).
std::vector<variant> variants(const std::vector<std::string>& only, bool quick) {
    if (only.empty()) {
        std::vector<variant> picked;
        for (const auto& v : all_variants())
            if (quick || !v.extra) picked.push_back(v);
        return picked;
    }
    std::vector<variant> picked;
    for (const auto& k : only) {
        const auto& v = all_variants();
        const auto it = std::find_if(v.begin(), v.end(), [&](const variant& x) { return x.key == k; });
        if (it == v.end()) usage("--only: unknown variant '" + k + "' (the keys are listed by --help)");
        picked.push_back(*it);
    }
    return picked;
}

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
    if (r.stage1_words.steps > 0) {
        value sw = value::make_object();
        sw.set("tokenizer_mse", value::make_number(r.stage1_words.mse));
        sw.set("steps", value::make_number(std::uint64_t(r.stage1_words.steps)));
        sw.set("converged", value::make_bool(r.stage1_words.converged));
        sw.set("codes_used", value::make_number(r.stage1_words.used_fraction));
        o.set("stage1_words", std::move(sw));
    }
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
    if (const value* swp = v.find("stage1_words")) {
        const value& sw = *swp;
        r.stage1_words.mse = sw.at("tokenizer_mse").as_double();
        r.stage1_words.steps = std::size_t(sw.at("steps").as_u64());
        r.stage1_words.converged = sw.at("converged").as_bool();
        r.stage1_words.used_fraction = sw.at("codes_used").as_double();
    }
    const auto& lt = v.at("latency").as_array();
    VLAT_CHECK(lt.empty() || lt.size() == latency_decoders().size(),
               "diva: stored run has " << lt.size() << " latency rows, expected 0 or " << latency_decoders().size());
    for (const auto& x : lt) r.latency.push_back({std::size_t(x.at("calls").as_u64()), x.at("ms").as_double()});
    return r;
}

// Everything that shapes a (variant, seed) run's result except its key (--seeds, --only,
// --threads, --jobs, --cache and --json do not: kernels give the same bits at any thread count,
// and only the latency timings depend on them; the pretrained backbone enters as the mini-VLM's
// cache key). Bump "format" when a run computes something else or is stored differently.
value run_fingerprint(const options& o, const recipes::mini_vlm_recipe& rec) {
    value c = examples::recipe_fingerprint("diva", 2, o);
    c.set("mini_vlm", value::make_string(recipes::mini_vlm_key(rec, policies::world_tokenizer())));
    c.set("flow_steps", value::make_number(std::uint64_t(o.flow_steps)));
    c.set("latency_reps", value::make_number(std::uint64_t(o.latency_reps)));
    c.set("mask_schedule", value::make_string(std::string(recipes::mask_schedule_name(o.mask))));
    if (o.mask == recipes::mask_schedule::fixed) c.set("mask_ratio", value::make_number(o.mask_ratio));
    return c;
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
        run_context ctx;
        ctx.o = &o;
        ctx.demos = &demos;
        for (auto [s, k] : tasks)
            for (int i = o.eval_first; i < o.eval_first + o.eval_inits; ++i) ctx.specs.push_back({s, k, i, {}});
        ctx.ex = policies::execution_config{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};
        ctx.compared = {pd(), stu(La), sgu(4)};

        // One (variant, seed) run per job, stored as it finishes; pooled below in (variant, seed)
        // order, so the tables depend neither on --jobs nor on which runs were resumed.
        const auto vars = variants(o.only, o.quick);
        ctx.kernel_threads = o.jobs > 1 ? 1 : std::size_t(o.threads);
        ctx.eval_threads = o.jobs > 1 ? 1 : o.threads;
        const std::size_t n_runs = vars.size() * std::size_t(o.seeds);
        auto run_key = [&](std::size_t job) {
            return vars[job / std::size_t(o.seeds)].key + "_seed" + std::to_string(job % std::size_t(o.seeds) + 1);
        };
        // The pretrained mini-VLM (recipes/pretrained.hpp), read from the cache or pretrained into
        // it once, when a selected variant starts from it.
        const recipes::mini_vlm_recipe rec = o.quick ? recipes::mini_vlm_recipe::quick() : recipes::mini_vlm_recipe{};
        std::unique_ptr<recipes::mini_vlm<>> vlm;
        if (std::any_of(vars.begin(), vars.end(), [](const variant& v) { return v.pretrained; })) {
            vlm = load_mini_vlm(comm, o.cache, rec);
            ctx.mini_vlm = &vlm->pre.model;
        }
        auto run_one = [&](std::size_t job) {
            const auto& v = vars[job / std::size_t(o.seeds)];
            const std::uint64_t sd = std::uint64_t(job % std::size_t(o.seeds) + 1);
            seed_result sr;
            tok_t tok;
            sr.stage1 = train_stage1(tok, demos, sd, o.quick);
            sr.stage1.curve.clear();
            if (v.pretrained)
                run_pretrained(v, ctx, tok, sd, sr);
            else
                run_scratch(v, ctx, tok, sd, sr);
            return to_json(sr);
        };
        kernels::set_default_threads(ctx.kernel_threads);
        const recipes::run_store store(o.out, run_fingerprint(o, rec));
        const auto stored = recipes::run_jobs_resumable(n_runs, std::size_t(o.jobs), run_key, store, run_one,
                                                        {.fresh = o.fresh, .progress = true, .label = "diva",
                                                         .validate = [](const value& v) { (void)seed_result_from_json(v); }, .comm = &comm});
        if (!comm.is_root()) return examples::exit_ok;  // rank 0 reports
        std::map<std::string, run_result> res;
        std::vector<recipes::tokenizer_report> stage1(std::size_t(o.seeds));  // from each seed's first run
        std::vector<recipes::tokenizer_report> stage1_words(std::size_t(o.seeds));  // the word-codebook tokenizer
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
                if (vars[vi].word_codes) stage1_words[std::size_t(seed)] = sr.stage1_words;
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
                if (const auto& w = stage1_words[s]; w.steps > 0)
                    rows.push_back({std::to_string(s + 1),
                                    "tokenizer, codebook = " + std::to_string(K) + " word rows of the mini-VLM (frozen, latent " +
                                        std::to_string(D) + ")",
                                    recipes::fixed(w.mse, 5), std::to_string(w.steps) + (w.converged ? " (converged)" : " (max)"),
                                    recipes::fixed(100 * w.used_fraction, 0) + "%"});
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
                const bool tok = recipes::diva_uses_tokens(v.mode), recon = recipes::diva_uses_recon(v.mode),
                           reg = recipes::diva_uses_reg(v.mode);
                std::string terms;
                for (const auto& [on, name] : {std::pair{tok, "L_ce"}, std::pair{recon, "L_recon"}, std::pair{reg, "L_reg"}})
                    if (on) terms += (terms.empty() ? "" : " + ") + std::string(name);
                const std::string chunk = v.mode == recipes::diva_mode::tokens       ? "tokenizer decoder"
                                          : v.mode == recipes::diva_mode::tokens_recon ? "D_lat(H'_A)"
                                          : v.dp                                        ? "DP head"
                                                                                        : "conv head";
                rows.push_back({v.label, v.pretrained ? "mini-VLM (3 blocks)" : "scratch (2 blocks)", terms, chunk, r.sr.cell(),
                                r.sr.seed_cell(), r.sr.seeds_cell(), tok ? recipes::fixed(r.ce, 3) : "-",
                                recon ? recipes::fixed(r.recon, 3) : "-", reg ? recipes::fixed(r.reg, 4) : "-"});
            }
            std::printf("%s\n", recipes::markdown_table({"model", "backbone", "losses", "chunk from", "SR [Wilson 95%]", "seed mean [t95]",
                                                          "per seed %", "L_ce", "L_recon", "L_reg"},
                                                         rows)
                                    .c_str());
            // What one change adds, paired by seed (same seed: same tokenizer, initial weights and
            // batches): success points of the second minus the first.
            struct step {
                const char* from;
                const char* to;
                const char* what;
            };
            const std::vector<step> steps = {
                {"plain-conv", "tokens-reg-conv", "action tokens (DAT), conv head"},
                {"plain-dp", "tokens-reg-dp", "action tokens (DAT), DP head"},
                {"tokens-reg-conv", "latent-conv", "L_recon (LDPL), conv head"},
                {"tokens-reg-dp", "latent-dp", "L_recon (LDPL), DP head"},
                {"tokens", "tokens-recon", "L_recon without a head"},
                {"plain-conv", "latent-conv", "full DIVA over the baseline, conv head"},
                {"plain-dp", "latent-dp", "full DIVA over the baseline, DP head"},
                {"plain-conv", "pre-plain-conv", "the pretrained backbone, baseline"},
                {"latent-conv", "pre-latent-conv", "the pretrained backbone, full DIVA"},
                {"pre-plain-conv", "pre-latent-conv", "full DIVA over the baseline, mini-VLM backbone"},
                {"pre-latent-conv", "pre-words-latent-conv", "codes = word rows instead of a separate codebook"},
            };
            std::vector<std::vector<std::string>> diffs;
            for (const auto& st : steps) {
                if (!has(st.from) || !has(st.to)) continue;
                const auto& a = res[st.from].sr.per_seed;
                const auto& b = res[st.to].sr.per_seed;
                std::vector<double> d;
                std::string cells;
                for (std::size_t k = 0; k < a.size() && k < b.size(); ++k) {
                    d.push_back(100 * (b[k] - a[k]));
                    cells += (cells.empty() ? "" : " / ") + recipes::fixed(d.back(), 0);
                }
                double mean = 0;
                for (double x : d) mean += x / double(d.size());
                std::string interval = "n/a (1 seed)", verdict = "1 seed: no interval";
                if (d.size() >= 2) {
                    const auto [lo, hi] = recipes::mean_t95(d);
                    interval = recipes::fixed(mean, 1) + " [" + recipes::fixed(lo, 1) + ", " + recipes::fixed(hi, 1) + "]";
                    verdict = lo > 0 ? "adds (interval above 0)" : hi < 0 ? "costs (interval below 0)" : "cannot tell (interval holds 0)";
                }
                diffs.push_back({st.what, std::string(st.to) + " - " + st.from, cells, interval, verdict});
            }
            if (!diffs.empty())
                std::printf("%s\n", recipes::markdown_table({"change", "variants", "per seed (points)", "mean [t95]", "verdict"}, diffs).c_str());
        }
        std::vector<std::string> latent_keys;
        for (const auto& v : vars)
            if (v.mode == recipes::diva_mode::latent) latent_keys.push_back(v.key);
        if (!latent_keys.empty()) {
            std::printf("### Decoding (Table 3): success rate [Wilson 95%%] of the latent-driven models\n\n");
            std::vector<std::vector<std::string>> rows;
            std::vector<std::string> header{"decoder"};
            for (const auto& k : latent_keys) header.insert(header.end(), {k, "seed mean [t95]"});
            for (const auto& d : ctx.compared) {
                std::vector<std::string> row{d.label};
                for (const auto& k : latent_keys) {
                    auto& r = res[k].by_decoder[d.key];
                    row.push_back(r.cell());
                    row.push_back(r.seed_cell());
                }
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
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
            cfg.set("mini_vlm", value::make_string(recipes::mini_vlm_key(rec, policies::world_tokenizer())));
            if (vlm) cfg.set("mini_vlm_heldout_vqa", value::make_number(vlm->scores.heldout_all));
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
                x.set("backbone", value::make_string(v.pretrained ? "mini_vlm" : "scratch"));
                x.set("codebook", value::make_string(v.word_codes ? "word_rows" : "separate"));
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
            for (const char* key : {"plain-conv", "plain-dp", "pre-plain-conv"})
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
