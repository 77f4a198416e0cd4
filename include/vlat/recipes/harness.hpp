// vlat/recipes/harness.hpp -- the pieces the recipe experiments share.
//
//   task_demos:          expert demonstrations of the first `tasks` tasks of a suite, init ids
//                        [50, 50 + demos) of the demo pool, rendered
//   task_specs:          closed-loop episodes: those tasks x init ids [begin, end), one perturbation
//   sincos_patch_positions: 2-D sine-cosine values (MAE) in the learned positions of the image
//                        and wrist patch tokens (the flagship's initialisation)
//   fit_normalizers:     action and proprio normalizers from a dataset's statistics
//   recipe_trainer_config: the flagship's trainer settings (AdamW, warmup 200, cosine to 5%,
//                        weight decay 1e-4, clip 1, EMA 0.999) for a step count
//   evaluate:            closed-loop episodes of a policy through policy_runner (kernels on one
//                        thread, episodes on `threads` harness threads)
//   pooled_rate:         successes pooled over seeds (Wilson 95% on the pooled count) with the
//                        per-seed rates kept for the spread
//   markdown_table:      a plain Markdown table from a header and rows of cells
//   run_jobs:            independent runs (one variant and seed each) spread over threads
// Rates pool episodes over seeds: n = seeds x tasks x inits, so the interval reflects episode
// noise at fixed seeds; the per-seed column shows the seed-to-seed spread separately.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/sim/dataset.hpp"
#include "vlat/sim/eval.hpp"
#include "vlat/sim/perturb.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/train/trainer.hpp"

namespace vlat::recipes {

using policies::execution_config;
using policies::norm_mode;
using policies::normalizer;
using policies::policy;
using policies::policy_runner;


inline sim::dataset task_demos(sim::suite s, int tasks, int demos, const sim::visual_settings& vs = {}) {
    VLAT_CHECK(tasks >= 1 && tasks <= sim::tasks_per_suite, "task_demos: tasks " << tasks << " outside 1.." << sim::tasks_per_suite);
    VLAT_CHECK(demos >= 1 && demos <= sim::demo_pool_end - sim::demo_pool_begin,
               "task_demos: demos " << demos << " outside 1.." << sim::demo_pool_end - sim::demo_pool_begin);
    sim::dataset all = sim::record_demos({s}, sim::demo_pool_begin, sim::demo_pool_begin + demos, true, vs);
    sim::dataset d;
    for (auto& e : all.episodes)
        if (e.task < tasks) d.episodes.push_back(std::move(e));
    return d;
}

inline std::vector<sim::episode_spec> task_specs(sim::suite s, int tasks, int init_begin, int init_end,
                                                 sim::perturbation p = {}) {
    VLAT_CHECK(tasks >= 1 && tasks <= sim::tasks_per_suite, "task_specs: tasks " << tasks << " outside 1.." << sim::tasks_per_suite);
    VLAT_CHECK(init_begin >= 0 && init_begin < init_end, "task_specs: bad init range [" << init_begin << ", " << init_end << ")");
    std::vector<sim::episode_spec> v;
    for (int k = 0; k < tasks; ++k)
        for (int i = init_begin; i < init_end; ++i) v.push_back({s, k, i, p});
    return v;
}

// Image and wrist patch positions <- [sin x w, cos x w, sin y w, cos y w], w_i = 10000^(-i / (D/4)),
// (x, y) the patch's column and row in the grid.
template <class Policy>
void sincos_patch_positions(Policy& p) {
    using bb = typename Policy::backbone_t;
    constexpr std::size_t D = bb::D;
    static_assert(D % 4 == 0, "sincos_patch_positions: the width must be a multiple of 4");
    constexpr auto lay = bb::layout();
    const std::size_t g = std::size_t(std::lround(std::sqrt(double(bb::n_patches))));
    VLAT_CHECK(g * g == bb::n_patches, "sincos_patch_positions: " << bb::n_patches << " patches do not form a square grid");
    constexpr std::size_t q = D / 4;
    for (auto range : {lay.image, lay.wrist})
        for (std::size_t t = 0; t < range.size(); ++t) {
            float* pe = p.backbone.pos_embed.value.data() + (range.begin + t) * D;
            const double y = double(t / g), x = double(t % g);
            for (std::size_t i = 0; i < q; ++i) {
                const double om = 1.0 / std::pow(10000.0, double(i) / double(q));
                pe[i] = float(std::sin(x * om));
                pe[q + i] = float(std::cos(x * om));
                pe[2 * q + i] = float(std::sin(y * om));
                pe[3 * q + i] = float(std::cos(y * om));
            }
        }
}

template <class Policy>
void fit_normalizers(Policy& p, const sim::dataset& d, norm_mode m = norm_mode::q01_q99) {
    p.action_norm = normalizer(sim::action_stats(d), m);
    p.proprio_norm = normalizer(sim::proprio_stats(d), m);
}

inline train::trainer_config recipe_trainer_config(std::uint64_t steps, double lr, std::uint64_t seed, std::string out_dir = {}) {
    train::trainer_config tc;
    tc.steps = steps;
    tc.lr = lr;
    tc.warmup_steps = std::min<std::uint64_t>(200, steps / 10);
    tc.final_lr_frac = 0.05;
    tc.weight_decay = 1e-4;
    tc.clip_norm = 1.0;
    tc.ema_decay = 0.999;
    tc.log_every = 50;
    tc.out_dir = std::move(out_dir);
    tc.seed = seed;
    return tc;
}

// Runs the episodes with kernels on one thread (the harness threads share the cores), then
// restores `restore_threads` as the kernels' default.
template <class Policy>
std::vector<sim::episode_result> evaluate(const Policy& p, const std::vector<sim::episode_spec>& specs,
                                          execution_config ex, std::uint64_t seed, int threads,
                                          std::size_t restore_threads = 0) {
    sim::eval_options eo;
    eo.threads = threads;
    eo.render = true;
    eo.replan_every = int(Policy::C);
    kernels::set_default_threads(1);
    policy_runner<Policy> runner(p, ex, seed);
    auto r = sim::run_episodes(specs, runner, eo);
    kernels::set_default_threads(restore_threads ? restore_threads : std::size_t(threads));
    return r;
}

inline std::vector<std::size_t> all_indices(std::size_t n) {
    std::vector<std::size_t> v(n);
    for (std::size_t i = 0; i < n; ++i) v[i] = i;
    return v;
}

inline sim::rate success_of(const std::vector<sim::episode_result>& r) { return sim::summarize(r, all_indices(r.size())); }

// Successes pooled over seeds.
struct pooled_rate {
    int successes = 0, n = 0;
    std::vector<double> per_seed;  // success rate of each added seed
    void add(const sim::rate& r) {
        successes += r.successes;
        n += r.n;
        per_seed.push_back(r.p());
    }
    double p() const { return n ? double(successes) / n : 0; }
    sim::rate as_rate() const { return {successes, n, 0}; }
    // "85.6% [82.3, 88.4] (n=500)"
    std::string cell() const { return sim::format_rate(as_rate()); }
    // "80 / 90 / 85"
    std::string seeds_cell() const {
        std::ostringstream os;
        os.setf(std::ios::fixed);
        os.precision(0);
        for (std::size_t i = 0; i < per_seed.size(); ++i) os << (i ? " / " : "") << 100 * per_seed[i];
        return os.str();
    }
    io::json::value to_json() const {
        using io::json::value;
        value o = value::make_object();
        o.set("success_rate", value::make_number(p()));
        const auto [lo, hi] = sim::wilson95(successes, n);
        value ci = value::make_array();
        ci.push_back(value::make_number(lo));
        ci.push_back(value::make_number(hi));
        o.set("wilson95", std::move(ci));
        o.set("successes", value::make_number(std::uint64_t(successes)));
        o.set("episodes", value::make_number(std::uint64_t(n)));
        value ps = value::make_array();
        for (double x : per_seed) ps.push_back(value::make_number(x));
        o.set("per_seed", std::move(ps));
        return o;
    }
};

inline std::string markdown_table(const std::vector<std::string>& header, const std::vector<std::vector<std::string>>& rows) {
    std::ostringstream os;
    os << "|";
    for (const auto& h : header) os << " " << h << " |";
    os << "\n|";
    for (std::size_t i = 0; i < header.size(); ++i) os << "---|";
    os << "\n";
    for (const auto& r : rows) {
        VLAT_CHECK(r.size() == header.size(), "markdown_table: a row has " << r.size() << " cells, the header " << header.size());
        os << "|";
        for (const auto& c : r) os << " " << c << " |";
        os << "\n";
    }
    return os.str();
}

// "%.<digits>f" of v.
inline std::string fixed(double v, int digits) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.*f", digits, v);
    return buf;
}

// Calls fn(i) once for every i in [0, n) on min(jobs, n) threads, the calling thread among them,
// and returns when all calls have finished. The calls must be independent: each builds its own
// model, optimizer, rng and workspaces and writes only its own result slot, so no result depends
// on which thread ran it or when. The first exception thrown by a call is rethrown here once the
// running calls have finished (no new call starts after it). Kernels are bitwise identical at
// any thread count, so jobs = 2 on one kernel thread gives the numbers jobs = 1 gives; with
// jobs > 1 the kernels' default pool must be at one thread (set_default_threads is not safe while
// another thread runs a kernel) and evaluate() must be given one harness thread.
template <class F>
void run_jobs(std::size_t n, std::size_t jobs, F&& fn) {
    VLAT_CHECK(jobs >= 1, "run_jobs: jobs must be >= 1, got " << jobs);
    VLAT_CHECK(jobs == 1 || kernels::default_thread_pool().size() == 1,
               "run_jobs: " << jobs << " jobs need the kernels' default pool at 1 thread, it has "
                            << kernels::default_thread_pool().size() << " (call kernels::set_default_threads(1) first)");
    std::atomic<std::size_t> next{0};
    std::exception_ptr err;
    std::mutex m;
    auto work = [&] {
        for (;;) {
            const std::size_t i = next.fetch_add(1);
            if (i >= n) return;
            try {
                fn(i);
            } catch (...) {
                std::lock_guard<std::mutex> lk(m);
                if (!err) err = std::current_exception();
                next.store(n);
            }
        }
    };
    std::vector<std::thread> ts;
    for (std::size_t j = 1; j < std::min(jobs, n); ++j) ts.emplace_back(work);
    work();
    for (auto& t : ts) t.join();
    if (err) std::rethrow_exception(err);
}

}  // namespace vlat::recipes
