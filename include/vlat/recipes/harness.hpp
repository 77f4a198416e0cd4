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
//   pooled_rate:         successes pooled over seeds (Wilson 95% on the pooled count) and the
//                        per-seed rates with their mean and Student-t 95% interval
//   t975, mean_t95:      Student-t quantiles (published table) and the t interval of a mean
//   markdown_table:      a plain Markdown table from a header and rows of cells
//   run_jobs, run_store, run_jobs_resumable: recipes/runs.hpp (included)
// Two intervals, two questions. The Wilson interval pools episodes over seeds (n = seeds x tasks
// x inits), so it reflects episode noise at fixed seeds only: episodes of one seed share its
// weights and are not independent trials. The seed-level interval treats each seed's rate as one
// observation, mean +- t_{0.975, S-1} sd / sqrt(S), and is the one to read when comparing
// training recipes; with one seed it is undefined ("n/a", null in JSON).
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <functional>
#include <limits>
#include <mutex>
#include <optional>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/recipes/runs.hpp"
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

// t_{0.975, df}, the two-sided 95% quantile of Student's t with df degrees of freedom. df 1..30:
// NIST/SEMATECH e-Handbook of Statistical Methods, section 1.3.6.7.2, "Critical values of the
// Student's t distribution", upper critical values, column 0.025 (published to 3 decimals); above
// 30 the normal limit 1.96 (2-4% narrower than t up to df 60, so an approximation there).
inline double t975(std::size_t df) {
    static constexpr double table[30] = {12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
                                         2.201,  2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
                                         2.080,  2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042};
    VLAT_CHECK(df >= 1, "t975: degrees of freedom must be >= 1");
    return df <= 30 ? table[df - 1] : 1.96;
}

// 95% Student-t interval of the mean of xs: mean +- t975(S - 1) sd / sqrt(S), sd the sample
// standard deviation (divisor S - 1). Not clipped to the range of the data. With fewer than two
// values the interval is undefined: both ends are NaN.
inline std::pair<double, double> mean_t95(std::span<const double> xs) {
    constexpr double nan = std::numeric_limits<double>::quiet_NaN();
    const std::size_t S = xs.size();
    if (S < 2) return {nan, nan};
    double mean = 0;
    for (double x : xs) mean += x / double(S);
    double ss = 0;
    for (double x : xs) ss += (x - mean) * (x - mean);
    const double half = t975(S - 1) * std::sqrt(ss / double(S - 1)) / std::sqrt(double(S));
    return {mean - half, mean + half};
}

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
    // Mean of the per-seed rates (each seed weighs the same); NaN with no seeds.
    double seed_mean() const {
        if (per_seed.empty()) return std::numeric_limits<double>::quiet_NaN();
        double m = 0;
        for (double x : per_seed) m += x / double(per_seed.size());
        return m;
    }
    // Student-t 95% interval of seed_mean() over the seeds; NaN ends with fewer than two seeds.
    std::pair<double, double> seed_t95() const { return mean_t95(per_seed); }
    // "85.0% ± 6.1 (t95, 3 seeds)"; "85.0% ± n/a (1 seed)".
    std::string seed_cell() const {
        if (per_seed.empty()) return "n/a";
        std::ostringstream os;
        os.setf(std::ios::fixed);
        os.precision(1);
        os << 100 * seed_mean() << "% \u00b1 ";
        if (per_seed.size() < 2) {
            os << "n/a (1 seed)";
        } else {
            const auto [lo, hi] = seed_t95();
            os << 50 * (hi - lo) << " (t95, " << per_seed.size() << " seeds)";
        }
        return os.str();
    }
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
        // null where undefined (no seeds; one seed for the interval): JSON has no NaN.
        const double m = seed_mean();
        o.set("seed_mean", std::isnan(m) ? value::make_null() : value::make_number(m));
        const auto [tlo, thi] = seed_t95();
        if (std::isnan(tlo)) {
            o.set("seed_t95", value::make_null());
        } else {
            value t = value::make_array();
            t.push_back(value::make_number(tlo));
            t.push_back(value::make_number(thi));
            o.set("seed_t95", std::move(t));
        }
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

}  // namespace vlat::recipes
