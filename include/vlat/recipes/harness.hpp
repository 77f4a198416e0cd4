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
//   run_jobs:            independent runs (one variant and seed each) spread over threads
//   run_store:           one JSON file per finished run under DIR/runs/, valid only for the
//                        configuration it was computed under
//   run_jobs_resumable:  run_jobs over a run_store: loads the stored runs, computes and saves the
//                        missing ones as each finishes, one progress line (with ETA) per run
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

// Structural equality of two JSON values: objects compare as sets of members (order aside; keys
// are unique), arrays element by element, numbers by value (same lexeme, or both integers equal,
// or equal as doubles, so 1 == 1.0 and 0.1 from to_chars equals its re-parse).
inline bool json_equal(const io::json::value& a, const io::json::value& b) {
    using io::json::kind;
    if (a.type() != b.type()) return false;
    switch (a.type()) {
        case kind::null: return true;
        case kind::boolean: return a.as_bool() == b.as_bool();
        case kind::string: return a.as_string() == b.as_string();
        case kind::number:
            if (a.lexeme() == b.lexeme()) return true;
            if (a.is_u64() && b.is_u64()) return a.as_u64() == b.as_u64();
            return a.as_double() == b.as_double();
        case kind::array: {
            const auto &x = a.as_array(), &y = b.as_array();
            if (x.size() != y.size()) return false;
            for (std::size_t i = 0; i < x.size(); ++i)
                if (!json_equal(x[i], y[i])) return false;
            return true;
        }
        case kind::object: {
            if (a.size() != b.size()) return false;
            for (const auto& [k, v] : a.as_object()) {
                const io::json::value* w = b.find(k);
                if (!w || !json_equal(v, *w)) return false;
            }
            return true;
        }
    }
    return false;
}

// "41 s", "2 min 3 s", "1 h 5 min".
inline std::string format_duration(double seconds) {
    const long s = std::lround(std::max(0.0, seconds));
    std::ostringstream os;
    if (s < 60) os << s << " s";
    else if (s < 3600) os << s / 60 << " min " << s % 60 << " s";
    else os << s / 3600 << " h " << (s % 3600) / 60 << " min";
    return os.str();
}

// Finished runs as files: DIR/runs/<key>.json holds {"config": ..., "key": ..., "result": ...}.
// `config` is the fingerprint of everything that determines a run's result except its key (step
// counts, learning rates, data and evaluation settings, a format version); a stored run counts
// only under a config json_equal to it. The code itself is not fingerprinted: after changing what
// a run computes, bump a version member of the config or start fresh.
//   load(key): the stored result, or nullopt when the file is absent, unreadable (truncated,
//              garbage, wrong shape) or stored under another config; the last two are reported
//              once per file through `note` (stderr by default), naming the file, and the run is
//              simply computed again and its file overwritten.
//   save(key, result): writes the file with io::atomic_write_file (temporary + fsync + rename),
//              so a process killed mid-write leaves the old file or the new one, never half.
// Keys become file names: empty keys, '/', ".." and control characters are refused. load and
// save may be called from several threads (distinct keys).
class run_store {
public:
    using note_fn = std::function<void(const std::string&)>;

    run_store(const std::string& dir, io::json::value config, note_fn note = {})
        : runs_dir_(dir + "/runs"), config_(std::move(config)), note_(std::move(note)) {
        VLAT_CHECK(!dir.empty(), "run_store: empty output directory");
        std::error_code ec;
        std::filesystem::create_directories(runs_dir_, ec);
        VLAT_CHECK(!ec, "run_store: cannot create " << runs_dir_ << ": " << ec.message());
    }

    const std::string& runs_dir() const noexcept { return runs_dir_; }
    const io::json::value& config() const noexcept { return config_; }

    static void check_key(const std::string& key) {
        VLAT_CHECK(!key.empty(), "run_store: empty run key");
        VLAT_CHECK(key.find('/') == std::string::npos, "run_store: run key '" << key << "' contains '/'");
        VLAT_CHECK(key.find("..") == std::string::npos, "run_store: run key '" << key << "' contains '..'");
        VLAT_CHECK(std::none_of(key.begin(), key.end(), [](char c) { return (unsigned char)c < 0x20 || c == 0x7f; }),
                   "run_store: run key '" << key << "' contains a control character");
    }
    std::string path_of(const std::string& key) const {
        check_key(key);
        return runs_dir_ + "/" + key + ".json";
    }

    std::optional<io::json::value> load(const std::string& key) const {
        const std::string path = path_of(key);
        std::error_code ec;
        if (!std::filesystem::exists(path, ec)) return std::nullopt;
        io::json::value doc;
        try {
            const auto bytes = io::read_file(path);
            doc = io::json::parse(std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
            VLAT_CHECK(doc.is_object(), "not a JSON object");
            VLAT_CHECK(doc.find("config") && doc.find("key") && doc.find("result"), "not a stored run (config, key, result)");
            VLAT_CHECK(doc.at("key").is_string() && doc.at("key").as_string() == key,
                       "stored under key " << doc.at("key").dump() << ", not '" << key << "'");
        } catch (const std::exception& e) {
            report(path, path + ": unreadable stored run (" + std::string(e.what()) + "); it will be run again");
            return std::nullopt;
        }
        const io::json::value& stored = doc.at("config");
        if (!json_equal(stored, config_)) {
            report(path, path + ": stored under another configuration (differs in " + differing_keys(stored, config_) +
                             "); it will be run again");
            return std::nullopt;
        }
        return doc.at("result");
    }

    void save(const std::string& key, const io::json::value& result) const {
        const std::string path = path_of(key);
        io::json::value doc = io::json::value::make_object();
        doc.set("config", config_);
        doc.set("key", io::json::value::make_string(key));
        doc.set("result", result);
        const std::string text = doc.dump() + "\n";
        io::atomic_write_file(path, std::as_bytes(std::span(text)));
    }

private:
    // The top-level members of two configs that differ: "lr, steps"; "the whole value" when
    // either is not an object.
    static std::string differing_keys(const io::json::value& a, const io::json::value& b) {
        if (!a.is_object() || !b.is_object()) return "the whole value";
        std::set<std::string> keys;
        for (const auto& [k, v] : a.as_object()) {
            const io::json::value* w = b.find(k);
            if (!w || !json_equal(v, *w)) keys.insert(k);
        }
        for (const auto& [k, v] : b.as_object())
            if (!a.find(k)) keys.insert(k);
        std::string out;
        for (const auto& k : keys) out += (out.empty() ? "" : ", ") + k;
        return out;
    }
    void report(const std::string& path, const std::string& message) const {
        {
            std::lock_guard<std::mutex> lk(m_);
            if (!reported_.insert(path).second) return;
        }
        if (note_) note_(message);
        else std::fprintf(stderr, "[harness] %s\n", message.c_str());
    }

    std::string runs_dir_;
    io::json::value config_;
    note_fn note_;
    mutable std::mutex m_;
    mutable std::set<std::string> reported_;
};

struct resume_options {
    bool fresh = false;     // ignore stored runs: compute every index (and overwrite its file)
    bool progress = true;   // one stderr line per finished run
    std::string label = "harness";  // the progress lines' prefix, "[label] ..."
    // Called on every stored result before it is used (e.g. the caller's from-JSON conversion);
    // a throw reports the file and its error on stderr and the run is computed again.
    std::function<void(const io::json::value&)> validate = {};
};

// results[i] for every i in [0, n): the stored run of key_of(i) when store.load finds one, else
// compute(i) -> io::json::value, run through run_jobs on `jobs` threads (its rules apply) and
// saved to the store as soon as it returns, so an interrupted call keeps every finished run and
// the next call with the same store computes only the rest. Keys must be distinct. compute must
// be deterministic in i for a resumed table to equal an uninterrupted one. Progress, per run:
//   [harness] 3/12 runs done (2 resumed), 41 s elapsed, ETA 2 min 3 s
// where the ETA is the work left at the mean time m of the runs computed in this call (m for each
// run not started, m minus its time so far for each run under way) / min(jobs, runs left).
template <class KeyOf, class Compute>
std::vector<io::json::value> run_jobs_resumable(std::size_t n, std::size_t jobs, KeyOf&& key_of, const run_store& store,
                                                Compute&& compute, const resume_options& opt = {}) {
    using clock = std::chrono::steady_clock;
    const auto t0 = clock::now();
    std::vector<std::string> keys(n);
    std::set<std::string> seen;
    for (std::size_t i = 0; i < n; ++i) {
        keys[i] = std::string(key_of(i));
        run_store::check_key(keys[i]);
        VLAT_CHECK(seen.insert(keys[i]).second, "run_jobs_resumable: run key '" << keys[i] << "' given to two indices");
    }
    std::vector<io::json::value> results(n);
    std::vector<std::size_t> missing;
    for (std::size_t i = 0; i < n; ++i) {
        std::optional<io::json::value> r;
        if (!opt.fresh) r = store.load(keys[i]);
        if (r && opt.validate) {
            try {
                opt.validate(*r);
            } catch (const std::exception& e) {
                std::fprintf(stderr, "[%s] %s: unusable stored result (%s); it will be run again\n", opt.label.c_str(),
                             store.path_of(keys[i]).c_str(), e.what());
                r.reset();
            }
        }
        if (r) results[i] = std::move(*r);
        else missing.push_back(i);
    }
    const std::size_t resumed = n - missing.size();
    if (opt.progress && resumed)
        std::fprintf(stderr, "[%s] %zu/%zu runs resumed from %s\n", opt.label.c_str(), resumed, n, store.runs_dir().c_str());
    std::mutex m;
    std::size_t done = 0;
    double computed_seconds = 0;
    std::vector<std::optional<clock::time_point>> running(missing.size());  // start of each call under way
    run_jobs(missing.size(), jobs, [&](std::size_t j) {
        const std::size_t i = missing[j];
        const auto t1 = clock::now();
        {
            std::lock_guard<std::mutex> lk(m);
            running[j] = t1;
        }
        io::json::value r = compute(i);
        const auto t2 = clock::now();
        store.save(keys[i], r);
        std::lock_guard<std::mutex> lk(m);
        running[j].reset();
        results[i] = std::move(r);
        ++done;
        computed_seconds += std::chrono::duration<double>(t2 - t1).count();
        if (opt.progress) {
            const std::size_t remaining = missing.size() - done;
            const double mean = computed_seconds / double(done);
            double work = double(remaining) * mean;
            for (const auto& start : running)
                if (start) work -= std::min(mean, std::chrono::duration<double>(t2 - *start).count());
            const double eta = remaining ? work / double(std::min(jobs, remaining)) : 0;
            const double elapsed = std::chrono::duration<double>(clock::now() - t0).count();
            std::fprintf(stderr, "[%s] %zu/%zu runs done (%zu resumed), %s elapsed, ETA %s\n", opt.label.c_str(), resumed + done, n,
                         resumed, format_duration(elapsed).c_str(), format_duration(eta).c_str());
        }
    });
    return results;
}

}  // namespace vlat::recipes
