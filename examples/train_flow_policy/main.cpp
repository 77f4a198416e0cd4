// train_flow_policy -- the flagship: generate demonstrations in the bundled tabletop world, train a
// flow-matching policy from scratch on the CPU, and evaluate it in closed loop.
//
//   train_flow_policy [--quick] [--suite spatial|object|goal|10]... [--full] [--seed N]
//                     [--out DIR] [--json FILE] [--steps N] [--batch N] [--lr X] [--demos N]
//                     [--eval-inits N] [--open-loop K] [--noise-scale S] [--ensemble-decay M]
//                     [--flow-steps N] [--threads N] [--resume] [--resume-accept-config]
//                     [--load POLICY] [--min-success P]
//   mpiexec -n P train_flow_policy [flags]     data-parallel training over P ranks
//
// Per suite (spatial by default; --suite adds one, --full takes all four): expert demonstrations
// on the train pool (init ids 50 .. 50+demos), normalization statistics (q01/q99), a policy trained
// with the library's trainer (AdamW, warmup + cosine, clipping, EMA, progress bar, CSV log, SVG
// loss curve, resumable checkpoint), then closed-loop evaluation on init ids 0 .. eval-inits-1 of
// every task beside the random policy, a success table with Wilson 95% intervals, an episode strip
// PNG and the trained policy. --quick is a CI-sized run (2 tasks, few demos and steps).
// Execution: ACT temporal ensembling by default (a 16-action chunk every step, weights
// exp(-m i), m = --ensemble-decay, 0.1); --open-loop K executes the first K actions of each chunk
// instead. The Euler integration starts from noise_scale * N(0, I), noise_scale 0 by default
// (--noise-scale 1 samples), in --flow-steps steps (40; training does not depend on it).
// --load POLICY skips training and evaluates a saved policy.
// --min-success P exits with status 3 when a suite's success rate is below P (tests use it);
// 2 is a usage error, 1 an error while running.
// Under mpiexec (a build with MPI, examples/common/comm.hpp): every rank records the same
// demonstrations and draws the same minibatch; rank r computes rows [r B / P, (r + 1) B / P) of
// it, the flow head's noise drawn for the whole minibatch, and the trainer averages the
// gradients over the ranks, so the run equals one process on the whole minibatch up to float
// rounding (the batch must divide by P). Rank 0 alone writes files, evaluates and prints; give
// each rank --threads cores / P.
// Files in DIR (default train_flow_policy_out): <suite>/loss.csv, <suite>/loss.svg,
// <suite>/checkpoint.safetensors (trainer state), <suite>/policy.safetensors (EMA weights,
// normalizers, vocabulary), <suite>/episode_strip.png; --json FILE: results for scripts.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "../common/args.hpp"
#include "../common/comm.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/comm.hpp"
#include "vlat/train/trainer.hpp"

namespace {
using namespace vlat;

// The policy: 64x64 agentview + wrist frames in 16x16 patches (16 tokens each), proprio, a 20-word
// instruction slot and one CLS token (54 tokens), D = 128, 4 heads, MLP 512, 3 pre-LN blocks;
// flow head of width 128, 2 blocks over a chunk of 16 actions cross-attending to the 54 tokens.
constexpr std::size_t D = 128, C = 16, patch = 16;
using bb_cfg = policies::backbone_config<D, 4, 4 * D, 3, 20, 1, 1, true, false, gelu_erf, 64, patch, 8>;
using head_t = heads::flow_matching_head<D, C, 7, D, 4, 4 * D, 2>;
using policy_t = policies::policy<policies::backbone<bb_cfg>, head_t>;

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct options {
    bool quick = false, full = false, resume = false;
    bool resume_accept_config = false;  // resume even when the checkpoint's training config differs
    std::vector<sim::suite> suites;
    std::uint64_t seed = 7;
    std::string out = "train_flow_policy_out", json;
    std::uint64_t steps = 0;   // 0 = the mode's default
    std::size_t batch = 0;     // 0 = the mode's default
    double lr = 1e-3;
    int demos = 0, eval_inits = 0, tasks = 0, threads = 2;
    std::size_t replan = 8;
    double min_success = -1;
    std::string load;          // evaluate this saved policy instead of training
    float noise_scale = 0.f;   // Euler from the noise mean (see docs/policies.md for 1)
    bool ensemble = true;      // ACT temporal ensembling; --open-loop K executes K actions per chunk
    float ensemble_decay = 0.1f;  // m in the ensembling weights exp(-m i), i = 0 the oldest chunk
    std::size_t flow_steps = 40;  // Euler steps per chunk at inference (see docs/policies.md)
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("train_flow_policy", why,
                        "usage: train_flow_policy [--quick] [--suite spatial|object|goal|10]... [--full] [--seed N]\n"
                        "  [--out DIR] [--json FILE] [--steps N] [--batch N] [--lr X] [--demos N] [--eval-inits N] [--open-loop K]\n"
                        "  [--noise-scale S] [--ensemble-decay M] [--flow-steps N] [--threads N] [--resume] [--resume-accept-config]\n"
                        "  [--load POLICY] [--min-success P]\n"
                        "  flags: docs/policies.md\n");
}

options parse(int argc, char** argv) {
    options o;
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    flags.toggle("--full", o.full)
        .toggle("--resume", o.resume)
        .toggle("--resume-accept-config", o.resume_accept_config)
        .number("--seed", o.seed)
        .text("--load", o.load)
        .number("--noise-scale", o.noise_scale)
        .toggle("--ensemble", o.ensemble)
        .number("--ensemble-decay", o.ensemble_decay)
        .number("--flow-steps", o.flow_steps)
        .with_value("--open-loop",
                    [&o](const std::string& flag, const std::string& v) {
                        o.ensemble = false;
                        o.replan = examples::flag_integer<std::size_t>(flag, v, usage);
                    })
        .parse(argc, argv);
    if (o.full) o.suites.assign(sim::all_suites.begin(), sim::all_suites.end());
    if (o.suites.empty()) o.suites.push_back(sim::suite::spatial);
    // Mode defaults (explicit flags win).
    if (o.steps == 0) o.steps = o.quick ? 3000 : 7000;
    if (o.batch == 0) o.batch = o.quick ? 16 : 32;
    if (o.demos == 0) o.demos = o.quick ? 20 : 50;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 10 : 50;
    if (o.tasks == 0) o.tasks = o.quick ? 2 : sim::tasks_per_suite;
    if (o.demos < 1 || o.demos > sim::demo_pool_end - sim::demo_pool_begin || o.eval_inits < 1 ||
        o.eval_inits > sim::demo_pool_begin || o.tasks < 1 || o.tasks > sim::tasks_per_suite || o.threads < 1 ||
        o.replan < 1 || o.replan > C || !(o.ensemble_decay >= 0) || o.flow_steps < 1 || o.flow_steps > 1000)
        usage("an option is out of range (demos 1..50, eval-inits 1..50, tasks 1..10, open-loop 1..16, ensemble-decay >= 0, "
              "flow-steps 1..1000)");
    return o;
}

// "spatial", "object", "goal", "10" (the JSON keys).
std::string short_name(sim::suite s) {
    std::string n(sim::suite_name(s));
    return n.substr(n.find('_') + 1);
}


struct suite_result {
    sim::suite s;
    std::vector<sim::episode_spec> specs;
    std::vector<sim::episode_result> policy, random;
    train::trainer_summary summary;
    std::size_t demo_episodes = 0, demo_steps = 0;
    double train_seconds = 0, eval_seconds = 0;
};


io::json::value config_json(const options& o) {
    using io::json::value;
    value c = value::make_object();
    c.set("steps", value::make_number(o.steps));
    c.set("batch", value::make_number(std::uint64_t(o.batch)));
    c.set("lr", value::make_number(o.lr));
    c.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
    c.set("tasks", value::make_number(std::uint64_t(o.tasks)));
    c.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
    c.set("replan_every", value::make_number(std::uint64_t(o.replan)));
    c.set("noise_scale", value::make_number(double(o.noise_scale)));
    c.set("temporal_ensemble", value::make_bool(o.ensemble));
    c.set("seed", value::make_number(o.seed));
    c.set("chunk", value::make_number(std::uint64_t(C)));
    c.set("width", value::make_number(std::uint64_t(D)));
    c.set("backbone_blocks", value::make_number(std::uint64_t(bb_cfg::n_blocks)));
    c.set("head_blocks", value::make_number(std::uint64_t(head_t::num_blocks)));
    c.set("patch", value::make_number(std::uint64_t(patch)));
    c.set("ensemble_decay", value::make_number(double(o.ensemble_decay)));
    c.set("flow_steps", value::make_number(std::uint64_t(o.flow_steps)));
    c.set("quick", value::make_bool(o.quick));
    return c;
}

suite_result run_suite(sim::suite s, const options& o, train::communicator& comm) {
    suite_result res;
    res.s = s;
    const std::string name(sim::suite_name(s));
    const std::string dir = o.out + "/" + name;
    const bool root = comm.is_root();
    if (root) std::filesystem::create_directories(dir);

    auto pol = std::make_unique<policy_t>(policies::world_tokenizer());
    sim::eval_options eo;
    eo.threads = o.threads;
    eo.render = true;
    eo.replan_every = int(C);
    const policies::execution_config ex{
        .replan_every = o.replan, .temporal_ensemble = o.ensemble, .ensemble_decay = o.ensemble_decay, .noise_scale = o.noise_scale};
    pol->head.cfg.num_steps = o.flow_steps;
    if (!o.load.empty()) {
        policies::load_policy(o.load, *pol);
    } else {
    const double t0 = now();
    const sim::dataset demos = recipes::task_demos(s, o.tasks, o.demos);
    res.demo_episodes = demos.episodes.size();
    res.demo_steps = demos.steps();
    if (root)
        std::fprintf(stderr, "[%s] %zu demonstrations (%zu steps) in %.1f s\n", name.c_str(), res.demo_episodes, res.demo_steps,
                     now() - t0);

    rng init_rng(o.seed);
    pol->init(init_rng);
    recipes::sincos_patch_positions(*pol);
    pol->action_norm = policies::normalizer(sim::action_stats(demos), policies::norm_mode::q01_q99);
    pol->proprio_norm = policies::normalizer(sim::proprio_stats(demos), policies::norm_mode::q01_q99);
    const policies::demo_set<policy_t> data(demos, *pol, {.shift = 0});

    // Periodic closed-loop check on init 0 of every task (the full evaluation runs after training).
    const auto quick_specs = recipes::task_specs(s, o.tasks, 0, 1);

    train::trainer_config tc;
    tc.steps = o.steps;
    tc.lr = o.lr;
    tc.warmup_steps = std::min<std::uint64_t>(200, o.steps / 10);
    tc.final_lr_frac = 0.05;
    tc.weight_decay = 1e-4;
    tc.clip_norm = 1.0;
    tc.ema_decay = 0.999;
    tc.log_every = 50;
    tc.eval_every = o.steps / 4;
    tc.out_dir = dir;
    tc.resume = o.resume;
    tc.resume_accept_config = o.resume_accept_config;
    tc.seed = o.seed;
    tc.metrics = {"success_init0"};
    tc.maximize = {"success_init0"};
    const auto cfg_json = config_json(o);

    kernels::set_default_threads(std::size_t(o.threads));
    train::trainer<policy_t> tr(*pol, tc, comm);
    workspace ws;
    policy_t::batch b, whole;
    const auto shard = train::batch_shard(o.batch, comm);
    if (root && comm.distributed())
        std::fprintf(stderr, "[%s] data-parallel over %d ranks: rows %zu per rank of each %zu-row minibatch\n", name.c_str(),
                     comm.size(), shard.size(), o.batch);
    const double t1 = now();
    res.summary = tr.run(
        [&](policy_t& p, std::uint64_t, rng& r) {
            ws.reset();
            if (!comm.distributed()) {
                data.sample(b, o.batch, r);
                return double(p.loss_and_backward(b, ws, r));
            }
            data.sample(whole, o.batch, r);  // the same minibatch on every rank
            b.assign_rows(whole, shard.begin, shard.end);
            return double(p.loss_and_backward(b, ws, r, batch_slice{o.batch, shard.begin}));
        },
        [&](const policy_t& p, std::uint64_t) {
            kernels::set_default_threads(1);  // episodes run on o.threads harness threads
            policies::policy_runner<policy_t> runner(p, ex, o.seed);
            const auto r = sim::run_episodes(quick_specs, runner, eo);
            kernels::set_default_threads(std::size_t(o.threads));
            const auto rate = sim::summarize(r, recipes::all_indices(r.size()));
            return std::map<std::string, double>{{"success_init0", rate.p()}};
        },
        [&](const policy_t& p) { return policies::policy_meta(p, cfg_json); });
    res.train_seconds = now() - t1;
    for (const auto& c : res.summary.config_changes) std::fprintf(stderr, "train_flow_policy: resumed with a changed config: %s\n", c.c_str());
    kernels::set_default_threads(1);
    if (!root) return res;  // rank 0 saves and evaluates
    policies::save_policy(dir + "/policy.safetensors", *pol, cfg_json);
    }
    if (!root) return res;

    // Closed-loop evaluation: the trained policy (EMA weights) and the random policy.
    const double t2 = now();
    res.specs = recipes::task_specs(s, o.tasks, 0, o.eval_inits);
    policies::policy_runner<policy_t> runner(*pol, ex, o.seed);
    res.policy = sim::run_episodes(res.specs, runner, eo);
    sim::eval_options ro = eo;
    ro.render = false;
    res.random = sim::run_episodes(res.specs, sim::random_policy_factory{o.seed}, ro);
    res.eval_seconds = now() - t2;

    // Episode strip: every 8th agentview frame of the policy on task 0, init 0.
    {
        sim::world w;
        sim::observer ob;
        std::vector<sim::rgb_image> frames;
        policies::policy_runner<policy_t> one(*pol, ex, o.seed);
        const auto r = sim::run_episode(res.specs.front(), one, eo, w, &ob, &frames);
        std::vector<sim::rgb_image> picked;
        for (std::size_t i = 0; i < frames.size(); i += 8) picked.push_back(sim::upscale_nearest(frames[i], 2));
        if (!picked.empty()) sim::write_png(dir + "/episode_strip.png", sim::hstack(picked));
        std::fprintf(stderr, "[%s] strip: task 0 init 0 %s in %d steps -> %s/episode_strip.png\n", name.c_str(),
                     r.success ? "success" : "failure", r.steps, dir.c_str());
    }
    return res;
}

io::json::value results_json(const std::vector<suite_result>& all, const options& o, int ranks) {
    using io::json::value;
    value root = value::make_object();
    value suites = value::make_object();
    for (const auto& r : all) {
        const auto rate = sim::summarize(r.policy, recipes::all_indices(r.policy.size()));
        const auto rnd = sim::summarize(r.random, recipes::all_indices(r.random.size()));
        value s = value::make_object();
        s.set("success_rate", value::make_number(rate.p()));
        const auto [lo, hi] = sim::wilson95(rate.successes, rate.n);
        value ci = value::make_array();
        ci.push_back(value::make_number(lo));
        ci.push_back(value::make_number(hi));
        s.set("wilson95", std::move(ci));
        s.set("episodes", value::make_number(std::uint64_t(rate.n)));
        s.set("random_success_rate", value::make_number(rnd.p()));
        value per = value::make_object();
        for (int k = 0; k < o.tasks; ++k) {
            std::vector<std::size_t> idx;
            for (std::size_t i = 0; i < r.specs.size(); ++i)
                if (r.specs[i].task == k) idx.push_back(i);
            const auto t = sim::summarize(r.policy, idx);
            value pt = value::make_object();
            pt.set("success_rate", value::make_number(t.p()));
            pt.set("episodes", value::make_number(std::uint64_t(t.n)));
            pt.set("language", value::make_string(sim::get_task(r.s, k).language));
            per.set(std::to_string(k), std::move(pt));
        }
        s.set("per_task", std::move(per));
        s.set("train_seconds", value::make_number(r.train_seconds));
        s.set("eval_seconds", value::make_number(r.eval_seconds));
        // null when nothing was trained (--load): the summary holds no loss then.
        const double loss = r.summary.last_logged_loss;
        s.set("final_loss", std::isfinite(loss) ? value::make_number(loss) : value::make_null());
        s.set("demo_episodes", value::make_number(std::uint64_t(r.demo_episodes)));
        suites.set(short_name(r.s), std::move(s));
    }
    root.set("suites", std::move(suites));
    root.set("seed", value::make_number(o.seed));
    root.set("ranks", value::make_number(std::uint64_t(ranks)));
    root.set("config", config_json(o));
    return root;
}

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        examples::launch run(argc, argv);
        train::communicator& comm = run.comm();
        std::vector<suite_result> all;
        for (auto s : o.suites) all.push_back(run_suite(s, o, comm));
        if (!comm.is_root()) return examples::exit_ok;
        std::printf("## train_flow_policy (seed %llu, %llu steps x batch %zu, %d demos/task)\n\n",
                    (unsigned long long)o.seed, (unsigned long long)o.steps, o.batch, o.demos);
        for (const auto& r : all) {
            std::printf("%s\n", sim::markdown_table(r.specs, {"flow policy", "random"}, {r.policy, r.random}, true).c_str());
            if (o.load.empty())
                std::printf("[%s] train %.0f s (%.1f steps/s, final loss %.4f), evaluation %.0f s\n\n", std::string(sim::suite_name(r.s)).c_str(),
                            r.train_seconds, r.summary.steps_per_s, r.summary.last_logged_loss, r.eval_seconds);
            else
                std::printf("[%s] %s evaluated in %.0f s\n\n", std::string(sim::suite_name(r.s)).c_str(), o.load.c_str(), r.eval_seconds);
        }
        if (!o.json.empty()) {
            const std::string text = results_json(all, o, comm.size()).dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        bool ok = true;
        for (const auto& r : all) {
            const auto rate = sim::summarize(r.policy, recipes::all_indices(r.policy.size()));
            if (o.min_success >= 0 && rate.p() < o.min_success) {
                std::fprintf(stderr, "train_flow_policy: %s success %.3f is below --min-success %.3f\n", std::string(sim::suite_name(r.s)).c_str(),
                             rate.p(), o.min_success);
                ok = false;
            }
        }
        return ok ? examples::exit_ok : examples::exit_below_min_success;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "train_flow_policy: %s\n", e.what());
        return 1;
    }
}
