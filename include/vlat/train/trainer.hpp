// vlat/train/trainer.hpp -- the training loop every recipe reuses: AdamW with warmup + cosine,
// gradient clipping, weight EMA, a NaN/Inf guard, CSV log, loss plot, progress bar and
// resumable checkpoints that continue bit for bit.
//
// One step s (0-based, s = start .. steps-1):
//   zero_grad -> loss = step_fn(model, s, rng) (ACCUMULATES gradients for one minibatch)
//   -> guard: a non-finite loss or gradient throws vlat::error naming s and the first offending
//      parameter, before anything is updated or written (a checkpoint is also refused when an
//      update made a weight non-finite) -> clip_grad_norm(clip_norm)
//   -> lr = warmup_cosine(s) -> AdamW step -> EMA update -> log / eval / checkpoint.
// After step s, step() == s + 1 ("completed steps"); logs, checkpoints and eval_fn use that count.
//
// Callbacks (the model is anything with visit_params):
//   float step_fn(Model&, std::uint64_t step, vlat::rng& r)   r: the trainer's generator (data
//         sampling, noise); its state is saved with every checkpoint
//   std::map<std::string, double> eval_fn(const Model&, std::uint64_t completed_steps)
//         (or eval_fn(const Model&)); called every eval_every steps and after the last step, with
//         the EMA weights swapped in when EMA is on (swapped back afterwards); the names must be
//         declared in trainer_config::metrics (they are CSV columns)
//   io::checkpoint_meta meta_fn()   (or meta_fn(const Model&)): model config, normalization
//         statistics, extra metadata stored with each checkpoint
// Pass nullptr (or an empty std::function) for an unused callback.
//
// Files in out_dir (none when out_dir is empty):
//   loss.csv                 step,loss,lr,grad_norm,<metrics...>: loss is the mean over the steps
//                            since the previous row, grad_norm the last step's norm before
//                            clipping; a row every log_every steps, at every eval and checkpoint
//                            and after the last step
//   loss.svg                 the loss curve, rewritten with every checkpoint
//   eval.svg                 the eval metrics over steps (when metrics are declared), likewise
//   checkpoint.safetensors   rewritten atomically every checkpoint_every steps and at the end
//   checkpoint.safetensors.prev   the checkpoint it replaced (a hard link made before each save)
//   run.lock                 an exclusive flock held for the whole run() (io/lock.hpp): a second
//                            run on the same out_dir is refused, naming the holder's pid
// Checkpoint layout (io/checkpoint.hpp's, plus the trainer's state):
//   tensors   "<param>"                          live weights, F32
//             "optimizer.exp_avg.<param>", "optimizer.exp_avg_sq.<param>"   AdamW moments
//             "ema.<param>"                      EMA shadow (when ema_decay > 0)
//   metadata  "vlat.checkpoint", "vlat.config", "vlat.normalization", "vlat.optimizer.steps"
//             (as io::save_checkpoint), the meta_fn's extra pairs, and
//             "vlat.trainer": {"step": completed steps, "rng": [4 xoshiro256** words],
//                              "steps": configured steps, "seed": s, "ema_decay": d,
//                              "best": {metric: value}, "config": config_json(cfg)}
// io::load_checkpoint(path, m, {.ignore_prefixes = {"ema."}}) reads the live weights;
// load_trained_weights(path, m) below reads the EMA weights when present.
// Resume (resume = true and the checkpoint exists): the file is validated completely before
// anything changes (NaN / Inf in any weight, moment or shadow tensor is an error naming the file,
// tensor and element), and the saved training config must equal the current one key by key
// (config_json; display-only fields and out_dir excluded), else the resume is refused listing
// every differing key as "key: saved vs now" -- unless resume_accept_config is set, which resumes
// with the new values and lists the changes in trainer_summary::config_changes. Then weights,
// moments, per-parameter AdamW steps, EMA shadow, generator and step are restored; loss.csv keeps
// its rows up to that step and continues. A resumed run is bitwise identical to an uninterrupted one.
// A latest checkpoint that does not parse (truncated or damaged on disk) falls back to
// checkpoint.safetensors.prev, with a line on stderr and trainer_summary::resumed_from naming it. (The generator's cached second normal is dropped after every
// step, in every run, so its four state words describe it completely at each checkpoint.)
// After run() the model holds the EMA weights when EMA is on and ema_into_model is set (the live
// weights stay in the final checkpoint); otherwise the live weights.
//
// Data-parallel training (train/comm.hpp; trainer(model, cfg, comm)): with a communicator of
// size P > 1, run() first copies rank 0's state to every rank (weights, AdamW moments and steps,
// EMA shadow, generator, step; so only rank 0 needs to resume from a checkpoint). Every rank's
// generator is then the same: step_fn draws the whole minibatch and computes only its rows
// (batch_shard(global, comm)), with the loss a mean over them. After step_fn the gradients of the
// trainable parameters and the loss are averaged over the ranks in one allreduce, before the
// guard, clipping and AdamW, so every rank takes the same step. Only rank 0 evaluates and writes
// (loss.csv, plots, checkpoints, progress bar); the guard runs on every rank, which therefore
// all stop at the same step. run() ends with a barrier. With the default local_comm (P = 1)
// none of this runs: results are bitwise those of a trainer without a communicator.
#pragma once

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <system_error>
#include <type_traits>
#include <utility>
#include <vector>

#include <unistd.h>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/lock.hpp"
#include "vlat/io/params.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/train/comm.hpp"
#include "vlat/train/ema.hpp"
#include "vlat/train/log_plot.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/progress.hpp"
#include "vlat/train/schedule.hpp"

namespace vlat::train {

struct trainer_config {
    std::uint64_t steps = 1000;
    double lr = 1e-3;                            // peak learning rate
    double warmup_frac = 0.05;                   // warmup = round(warmup_frac * steps) ...
    std::optional<std::uint64_t> warmup_steps;   // ... unless given here
    double final_lr_frac = 0.1;                  // cosine floor = lr * final_lr_frac
    // AdamW; defaults are openpi's (b1 0.9, b2 0.95, eps 1e-8, wd 1e-10, clip 1.0).
    double beta1 = 0.9, beta2 = 0.95, eps = 1e-8, weight_decay = 1e-10;
    double clip_norm = 1.0;                      // global L2 norm; 0 = off
    double ema_decay = 0;                        // 0 = off (openpi: 0.99)
    std::uint64_t log_every = 100;               // CSV row period; 0 = only at evals, checkpoints, end
    std::uint64_t eval_every = 0;                // 0 = no periodic eval (eval_fn still runs at the end)
    std::uint64_t checkpoint_every = 0;          // 0 = only at the end
    std::string out_dir;                         // loss.csv, loss.svg, checkpoint.safetensors; "" = none
    bool resume = false;                         // continue from out_dir/checkpoint.safetensors if present
    bool resume_accept_config = false;           // resume even when the saved config differs (see the file comment)
    bool progress = true;                        // progress bar on progress_style.stream
    std::uint64_t seed = 0;                      // of the generator handed to step_fn
    std::vector<std::string> metrics;            // eval metric names, in CSV column order
    std::vector<std::string> maximize;           // metrics where higher is better (others: lower)
    bool ema_into_model = true;                  // after run(), the model holds the EMA weights
    progress_options progress_style;
};

struct trainer_summary {
    std::uint64_t start_step = 0;  // 0, or the step a resumed run continued from
    std::uint64_t steps = 0;       // completed steps at the end
    double final_loss = NAN;       // loss of the last step
    double last_logged_loss = NAN; // the last CSV row's loss (mean over its window)
    double seconds = 0;            // wall time of this run() call
    double steps_per_s = 0;        // steps of this call / seconds
    bool resumed = false;
    std::map<std::string, double> last_metrics;  // of the last eval
    std::map<std::string, double> best_metrics;  // best over all evals (also across a resume)
    std::string checkpoint;                      // last checkpoint written ("" = none)
    std::vector<std::string> config_changes;     // "key: saved vs now", of a resume with resume_accept_config
    std::string resumed_from;                    // the checkpoint a resumed run loaded ("" = none)
};

// The training config as stored in a checkpoint: every field that shapes the run. out_dir,
// resume, resume_accept_config, progress and progress_style are not stored (where and how a run
// is shown does not change it).
inline io::json::value config_json(const trainer_config& c) {
    using io::json::value;
    value v = value::make_object();
    auto u = [](std::uint64_t x) { return value::make_number(x); };
    auto d = [](double x) { return value::make_number(x); };
    auto names = [](const std::vector<std::string>& xs) {
        value a = value::make_array();
        for (const auto& x : xs) a.push_back(value::make_string(x));
        return a;
    };
    v.set("steps", u(c.steps));
    v.set("lr", d(c.lr));
    v.set("warmup_frac", d(c.warmup_frac));
    v.set("warmup_steps", c.warmup_steps ? u(*c.warmup_steps) : value::make_null());
    v.set("final_lr_frac", d(c.final_lr_frac));
    v.set("beta1", d(c.beta1));
    v.set("beta2", d(c.beta2));
    v.set("eps", d(c.eps));
    v.set("weight_decay", d(c.weight_decay));
    v.set("clip_norm", d(c.clip_norm));
    v.set("ema_decay", d(c.ema_decay));
    v.set("log_every", u(c.log_every));
    v.set("eval_every", u(c.eval_every));
    v.set("checkpoint_every", u(c.checkpoint_every));
    v.set("seed", u(c.seed));
    v.set("metrics", names(c.metrics));
    v.set("maximize", names(c.maximize));
    v.set("ema_into_model", value::make_bool(c.ema_into_model));
    return v;
}

namespace detail {
template <class F>
bool callback_present(const F& f) {
    if constexpr (std::is_same_v<std::remove_cvref_t<F>, std::nullptr_t>) {
        return false;
    } else if constexpr (requires { static_cast<bool>(f); }) {
        return static_cast<bool>(f);
    } else {
        return true;
    }
}
// Drops the generator's cached second normal deviate, if any (see the file comment).
inline void drop_spare_normal(rng& r) {
    rng probe = r;
    (void)probe.normal_d();
    if (probe.state() == r.state()) (void)r.normal_d();  // no engine step: the value was cached
}
}  // namespace detail

template <class Model>
class trainer {
public:
    static_assert(parameterized<Model>, "trainer: Model needs visit_params(f)");

    trainer(Model& m, trainer_config cfg, communicator& comm = default_comm())
        : m_(m),
          comm_(&comm),
          cfg_(std::move(cfg)),
          schedule_(make_schedule(cfg_)),
          opt_(m, adamw_config{.lr = cfg_.lr, .beta1 = cfg_.beta1, .beta2 = cfg_.beta2, .eps = cfg_.eps, .weight_decay = cfg_.weight_decay}),
          rng_(cfg_.seed) {
        VLAT_CHECK(!cfg_.resume || !cfg_.out_dir.empty(), "trainer: resume needs out_dir (where checkpoint.safetensors lives)");
        VLAT_CHECK(cfg_.clip_norm >= 0, "trainer: clip_norm must be >= 0 (0 = off), got " << cfg_.clip_norm);
        VLAT_CHECK(cfg_.ema_decay >= 0 && cfg_.ema_decay < 1, "trainer: ema_decay " << cfg_.ema_decay << " outside [0, 1) (0 = off)");
        for (const auto& name : cfg_.maximize)
            VLAT_CHECK(std::find(cfg_.metrics.begin(), cfg_.metrics.end(), name) != cfg_.metrics.end(),
                       "trainer: maximize names '" << name << "', which is not in metrics");
        if (cfg_.ema_decay > 0) ema_.emplace(m, cfg_.ema_decay);
        m.visit_params([&](std::string_view name, auto& p) {
            names_.emplace_back(name);
            const auto sh = p.shape();
            shapes_.emplace_back(sh.begin(), sh.end());
        });
    }
    trainer(const trainer&) = delete;
    trainer& operator=(const trainer&) = delete;

    // Trains from step() to config().steps; see the file comment for the callbacks.
    template <class StepFn, class EvalFn = std::nullptr_t, class MetaFn = std::nullptr_t>
    trainer_summary run(StepFn&& step_fn, EvalFn&& eval_fn = nullptr, MetaFn&& meta_fn = nullptr) {
        static_assert(std::is_invocable_r_v<double, StepFn&, Model&, std::uint64_t, rng&>,
                      "trainer::run: step_fn must be callable as float(Model&, std::uint64_t step, vlat::rng&)");
        const auto t0 = std::chrono::steady_clock::now();
        trainer_summary sum;
        const bool has_out = !cfg_.out_dir.empty();
        const bool root = comm_->is_root();
        const bool writes = has_out && root;  // only rank 0 writes files
        io::dir_lock lock;                      // held until run() returns
        if (writes) {
            std::error_code ec;
            std::filesystem::create_directories(cfg_.out_dir, ec);
            VLAT_CHECK(!ec, "trainer: cannot create out_dir " << cfg_.out_dir << ": " << ec.message());
            lock = io::dir_lock(cfg_.out_dir, "trainer: out_dir");
            if (cfg_.resume && detail::file_exists(checkpoint_path())) {
                sum.resumed_from = resume_from_latest_or_previous();
                sum.resumed = true;
                sum.config_changes = config_changes_;
            }
        }
        if (comm_->distributed()) sync_from_root(sum.resumed);
        sum.start_step = step_;
        const bool has_eval = detail::callback_present(eval_fn) && root;
        const bool has_meta = detail::callback_present(meta_fn);

        std::vector<std::string> columns{"loss", "lr", "grad_norm"};
        for (const auto& name : cfg_.metrics) {
            VLAT_CHECK(name != "step" && std::find(columns.begin(), columns.end(), name) == columns.end(),
                       "trainer: metric name '" << name << "' clashes with a built-in CSV column");
            columns.push_back(name);
        }
        csv_log log;
        if (writes)
            log = csv_log(csv_path(), columns, step_ > 0 || cfg_.resume ? std::optional<std::uint64_t>(step_) : std::nullopt);
        std::optional<progress_bar> bar;
        if (cfg_.progress && root) bar.emplace(cfg_.steps, cfg_.progress_style, step_);

        double window = 0, norm = NAN;
        std::uint64_t window_n = 0;
        for (std::uint64_t s = step_; s < cfg_.steps; ++s) {
            train::zero_grad(m_);
            double loss = static_cast<double>(step_fn(m_, s, rng_));
            detail::drop_spare_normal(rng_);
            if (comm_->distributed()) loss = allreduce_gradients_and_loss(loss);
            VLAT_CHECK(std::isfinite(loss), "trainer: step " << s << ": non-finite loss " << loss << "; stopped before the update"
                                                             << last_checkpoint_note());
            norm = train::grad_norm(m_);
            if (!std::isfinite(norm)) throw_bad_gradient(s);
            if (cfg_.clip_norm > 0) (void)train::clip_grad_norm(m_, cfg_.clip_norm);
            const double lr = schedule_(s);
            opt_.set_lr(lr);
            opt_.step(m_);
            if (ema_) ema_->update(m_);
            step_ = s + 1;
            window += loss;
            ++window_n;
            sum.final_loss = loss;

            const bool last = step_ == cfg_.steps;
            const bool do_eval = has_eval && (last || (cfg_.eval_every && step_ % cfg_.eval_every == 0));
            const bool do_ckpt = has_out && (last || (cfg_.checkpoint_every && step_ % cfg_.checkpoint_every == 0));
            const bool do_log = last || do_eval || do_ckpt || (cfg_.log_every && step_ % cfg_.log_every == 0);
            std::map<std::string, double> metrics;
            if constexpr (!std::is_null_pointer_v<std::remove_cvref_t<EvalFn>>) {
                if (do_eval) metrics = evaluate(eval_fn);
            }
            if (do_eval) {
                sum.last_metrics = metrics;
                if (bar)
                    for (const auto& [k, v] : metrics) bar->set_field(k, v);
            }
            if (bar) bar->update(step_, loss, lr);
            if (do_log) {
                std::map<std::string, double> row = metrics;
                row["loss"] = window / double(window_n);
                row["lr"] = lr;
                row["grad_norm"] = norm;
                sum.last_logged_loss = row["loss"];
                log.log(step_, row);
                window = 0;
                window_n = 0;
            }
            if (do_ckpt) {
                check_finite_weights(s);  // every rank: the replicas stop together
                if (writes) {
                    io::checkpoint_meta meta;
                    if constexpr (!std::is_null_pointer_v<std::remove_cvref_t<MetaFn>>) {
                        if (has_meta) meta = call_meta(meta_fn);
                    }
                    log.sync();  // the rows the checkpoint's step covers survive a power loss too
                    save(checkpoint_path(), meta);
                    sum.checkpoint = checkpoint_path();
                    write_plots(log);
                }
                last_ckpt_step_ = step_;
            }
        }
        if (comm_->distributed()) comm_->barrier();  // the final checkpoint exists when run() returns
        if (bar) bar->finish();
        if (ema_ && cfg_.ema_into_model) ema_->copy_to(m_);
        sum.steps = step_;
        sum.best_metrics = best_;
        sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        sum.steps_per_s = sum.seconds > 0 ? double(step_ - sum.start_step) / sum.seconds : 0.0;
        return sum;
    }

    // Writes the complete training state to `path` (atomic; layout in the file comment).
    // The file it replaces stays beside it as "<path>.prev".
    void save(const std::string& path, const io::checkpoint_meta& meta = {}) {
        io::safetensors_writer w;
        io::detail::add_params(w, m_);
        io::detail::fill_checkpoint_writer(w, meta);
        opt_.visit_state([&](std::string_view name, std::span<const std::size_t> shape, std::span<float> data) {
            w.add(std::string(io::optimizer_prefix) + std::string(name), std::vector<std::size_t>(shape.begin(), shape.end()), data.data());
        });
        io::json::value steps = io::json::value::make_object();
        for (const auto& s : opt_.slots()) steps.set(s.name, io::json::value::make_number(std::uint64_t(s.step)));
        w.set_metadata("vlat.optimizer.steps", steps.dump());
        if (ema_)
            for (std::size_t i = 0; i < names_.size(); ++i) w.add(std::string(ema_prefix) + names_[i], shapes_[i], ema_->shadow(i).data());
        w.set_metadata("vlat.trainer", trainer_state_json().dump());
        const std::vector<std::byte> bytes = w.serialize();
        keep_previous(path);
        io::atomic_write_file(path, bytes);
    }

    // Restores a state written by save(): validates the whole file (weights, moments, steps, EMA
    // shadow, trainer state) first, then changes the model and the trainer. Returns its meta.
    io::checkpoint_meta load(const std::string& path) { return load(io::safetensors_view::load(path), path); }
    // The same from an already parsed file; `path` names it in errors.
    io::checkpoint_meta load(const io::safetensors_view& f, const std::string& path) {
        try {
            io::checkpoint_meta meta = io::detail::read_meta(f);
            const io::json::value ts = io::detail::parse_meta_json(f, "vlat.trainer", true);
            VLAT_CHECK(ts.is_object(), "checkpoint: 'vlat.trainer' must be a JSON object");
            const io::json::value* st = ts.find("step");
            VLAT_CHECK(st && st->is_u64(), "checkpoint: 'vlat.trainer' has no integer \"step\"");
            const std::uint64_t step = st->as_u64();
            VLAT_CHECK(step <= cfg_.steps, "checkpoint: saved at step " << step << ", past the configured " << cfg_.steps << " steps");
            const io::json::value* rs = ts.find("rng");
            VLAT_CHECK(rs && rs->is_array() && rs->as_array().size() == 4, "checkpoint: 'vlat.trainer' needs \"rng\": 4 integers");
            std::array<std::uint64_t, 4> rng_state{};
            for (std::size_t k = 0; k < 4; ++k) {
                VLAT_CHECK(rs->as_array()[k].is_u64(), "checkpoint: 'vlat.trainer' rng word " << k << " is not a 64-bit unsigned integer");
                rng_state[k] = rs->as_array()[k].as_u64();
            }
            VLAT_CHECK((rng_state != std::array<std::uint64_t, 4>{}), "checkpoint: rng state is all zero (not a xoshiro256** state)");
            std::map<std::string, double> best;
            if (const io::json::value* b = ts.find("best")) {
                VLAT_CHECK(b->is_object(), "checkpoint: 'vlat.trainer' \"best\" must be an object");
                for (const auto& [k, v] : b->as_object()) {
                    VLAT_CHECK(v.is_number(), "checkpoint: best metric '" << k << "' is not a number");
                    best[k] = v.as_double();
                }
            }
            const io::json::value steps = io::detail::parse_meta_json(f, "vlat.optimizer.steps", true);
            VLAT_CHECK(steps.is_object(), "checkpoint: 'vlat.optimizer.steps' must be a JSON object");
            std::vector<std::uint64_t> step_values;
            for (const auto& s : opt_.slots()) {
                const io::json::value* v = steps.find(s.name);
                VLAT_CHECK(v && v->is_u64(), "checkpoint: optimizer step for '" << s.name << "' missing or not a non-negative integer");
                step_values.push_back(v->as_u64());
            }

            io::load_options wopt;
            wopt.ignore_prefixes = {std::string(io::optimizer_prefix), std::string(ema_prefix)};
            const auto wslots = io::detail::model_slots(m_, "");
            const io::detail::staged_load wst = io::detail::stage(f, wslots, wopt, "checkpoint");

            std::vector<io::detail::load_slot> sslots;
            opt_.visit_state([&](std::string_view name, std::span<const std::size_t> shape, std::span<float> data) {
                io::detail::load_slot s;
                s.file_name = std::string(io::optimizer_prefix) + std::string(name);
                s.shape.assign(shape.begin(), shape.end());
                s.store = [data](std::span<const float> c, std::size_t at) { std::copy(c.begin(), c.end(), data.begin() + std::ptrdiff_t(at)); };
                sslots.push_back(std::move(s));
            });
            io::load_options sopt;
            sopt.prefix = std::string(io::optimizer_prefix);
            const io::detail::staged_load sst = io::detail::stage(f, sslots, sopt, "checkpoint optimizer state");

            std::optional<io::detail::staged_load> est;
            std::vector<io::detail::load_slot> eslots;
            if (ema_) {
                eslots = io::detail::model_slots(m_, std::string(ema_prefix));
                io::load_options eopt;
                eopt.prefix = std::string(ema_prefix);
                est = io::detail::stage(f, eslots, eopt, "checkpoint EMA shadow");
            }

            // The saved training config against this one (old checkpoints stored only steps,
            // seed and ema_decay, at the top level of "vlat.trainer").
            std::vector<std::string> changes;
            {
                const io::json::value now = config_json(cfg_);
                const io::json::value* saved = ts.find("config");
                VLAT_CHECK(!saved || saved->is_object(), "checkpoint: 'vlat.trainer' \"config\" must be an object");
                for (const auto& [key, v] : now.as_object()) {
                    const io::json::value* got = saved ? saved->find(key) : ts.find(key);
                    if (!got) {
                        if (saved) changes.push_back(key + ": missing vs " + v.dump());
                        continue;
                    }
                    if (got->dump() != v.dump()) changes.push_back(key + ": " + got->dump() + " vs " + v.dump());
                }
            }
            if (!changes.empty() && !cfg_.resume_accept_config) {
                std::ostringstream os;
                os << "checkpoint: the training config differs from the saved one (key: saved vs now):";
                for (const auto& c : changes) os << "\n  " << c;
                os << "\nset trainer_config::resume_accept_config to resume with the new values";
                throw vlat::error(os.str());
            }

            // Everything validated: commit. The shadow goes in through the model (ema copies it).
            if (ema_) {
                io::detail::commit(eslots, *est);
                ema_.emplace(m_, cfg_.ema_decay);
            }
            io::detail::commit(wslots, wst);
            io::detail::commit(sslots, sst);
            std::size_t i = 0;
            for (auto& s : opt_.slots()) s.step = step_values[i++];
            rng_.reseed(0);  // clears the cached normal
            const_cast<std::array<std::uint64_t, 4>&>(rng_.state()) = rng_state;  // rng_ is not const: well-defined
            step_ = step;
            last_ckpt_step_ = step;
            best_ = std::move(best);
            config_changes_ = std::move(changes);
            return meta;
        } catch (const vlat::error& e) {
            throw vlat::error(path + ": " + e.what());
        }
    }

    std::uint64_t step() const noexcept { return step_; }  // completed steps
    const trainer_config& config() const noexcept { return cfg_; }
    const warmup_cosine_schedule& schedule() const noexcept { return schedule_; }
    adamw& optimizer() noexcept { return opt_; }
    const ema* averager() const noexcept { return ema_ ? &*ema_ : nullptr; }
    rng& generator() noexcept { return rng_; }
    communicator& comm() const noexcept { return *comm_; }
    const std::map<std::string, double>& best_metrics() const noexcept { return best_; }
    std::string checkpoint_path() const { return cfg_.out_dir + "/checkpoint.safetensors"; }
    std::string previous_checkpoint_path() const { return checkpoint_path() + ".prev"; }
    std::string csv_path() const { return cfg_.out_dir + "/loss.csv"; }
    std::string plot_path() const { return cfg_.out_dir + "/loss.svg"; }
    std::string eval_plot_path() const { return cfg_.out_dir + "/eval.svg"; }

    static constexpr std::string_view ema_prefix = "ema.";

private:
    static warmup_cosine_schedule make_schedule(const trainer_config& c) {
        VLAT_CHECK(c.steps > 0, "trainer: steps must be > 0");
        VLAT_CHECK(c.lr >= 0 && c.final_lr_frac >= 0, "trainer: lr and final_lr_frac must be >= 0");
        VLAT_CHECK(c.warmup_frac >= 0 && c.warmup_frac < 1, "trainer: warmup_frac " << c.warmup_frac << " outside [0, 1)");
        const std::uint64_t warmup = c.warmup_steps ? *c.warmup_steps : static_cast<std::uint64_t>(std::llround(c.warmup_frac * double(c.steps)));
        VLAT_CHECK(warmup < c.steps, "trainer: warmup_steps (" << warmup << ") must be below steps (" << c.steps << ")");
        return warmup_cosine_schedule(c.lr, warmup, c.steps, c.lr * c.final_lr_frac);
    }

    // "<path>.prev" := the current "<path>", through a hard link renamed into place, so that at
    // every moment both names hold complete files. Best effort: without a previous file (or on a
    // file system without hard links) there is simply no fallback.
    static void keep_previous(const std::string& path) {
        const std::string prev = path + ".prev", tmp = prev + ".tmp." + std::to_string(::getpid()) + ".0";
        io::detail::remove_stale_temporaries(prev);
        (void)::unlink(tmp.c_str());
        if (::link(path.c_str(), tmp.c_str()) != 0) return;
        if (::rename(tmp.c_str(), prev.c_str()) != 0) (void)::unlink(tmp.c_str());
    }

    // Resume: the latest checkpoint, or the previous one when the latest does not parse.
    // Returns the path loaded.
    std::string resume_from_latest_or_previous() {
        const std::string latest = checkpoint_path(), prev = previous_checkpoint_path();
        std::optional<io::safetensors_view> f;
        try {
            f.emplace(io::safetensors_view::load(latest));
        } catch (const vlat::error& e) {
            if (!detail::file_exists(prev)) throw;
            std::optional<io::safetensors_view> p;
            try {
                p.emplace(io::safetensors_view::load(prev));
            } catch (const vlat::error& e2) {
                throw vlat::error(std::string(e.what()) + "; the previous checkpoint is unreadable too: " + e2.what());
            }
            std::fprintf(stderr, "trainer: %s\ntrainer: resuming from the previous checkpoint %s\n", e.what(), prev.c_str());
            load(*p, prev);
            return prev;
        }
        load(*f, latest);
        return latest;
    }

    std::string last_checkpoint_note() const {
        if (cfg_.out_dir.empty()) return "";
        if (last_ckpt_step_ == 0) return "; no checkpoint was written";
        return "; the last checkpoint (step " + std::to_string(last_ckpt_step_) + ", " + checkpoint_path() + ") is unchanged";
    }

    [[noreturn]] void throw_bad_gradient(std::uint64_t s) {
        std::string who;
        std::size_t at = 0;
        double value = 0;
        m_.visit_params([&](std::string_view name, auto& p) {
            if (!who.empty() || p.frozen) return;
            for (std::size_t k = 0; k < p.size(); ++k)
                if (!std::isfinite(double(p.grad[k]))) {
                    who = std::string(name);
                    at = k;
                    value = double(p.grad[k]);
                    return;
                }
        });
        std::ostringstream os;
        os << "trainer: step " << s << ": non-finite gradient in '" << who << "' (element " << at << " = " << value
           << "); stopped before the update" << last_checkpoint_note();
        throw vlat::error(os.str());
    }

    // Before a checkpoint: an update that overflowed must not replace the last good file.
    void check_finite_weights(std::uint64_t s) {
        std::string who;
        std::size_t at = 0;
        m_.visit_params([&](std::string_view name, auto& p) {
            if (!who.empty()) return;
            for (std::size_t k = 0; k < p.size(); ++k)
                if (!std::isfinite(double(p.value[k]))) {
                    who = std::string(name);
                    at = k;
                    return;
                }
        });
        VLAT_CHECK(who.empty(), "trainer: step " << s << ": weight '" << who << "' (element " << at
                                                 << ") is non-finite after the update; checkpoint not written" << last_checkpoint_note());
    }

    template <class EvalFn>
    std::map<std::string, double> evaluate(EvalFn& eval_fn) {
        if (ema_) ema_->swap(m_);
        std::map<std::string, double> out;
        try {
            const Model& cm = m_;
            if constexpr (std::is_invocable_v<EvalFn&, const Model&, std::uint64_t>)
                out = eval_fn(cm, step_);
            else if constexpr (std::is_invocable_v<EvalFn&, const Model&>)
                out = eval_fn(cm);
            else
                static_assert(std::is_invocable_v<EvalFn&, const Model&, std::uint64_t>,
                              "trainer::run: eval_fn must be callable as map<string, double>(const Model&, std::uint64_t)");
        } catch (...) {
            if (ema_) ema_->swap(m_);
            throw;
        }
        if (ema_) ema_->swap(m_);
        for (const auto& [k, v] : out) {
            VLAT_CHECK(std::find(cfg_.metrics.begin(), cfg_.metrics.end(), k) != cfg_.metrics.end(),
                       "trainer: eval_fn returned metric '" << k << "', which is not declared in trainer_config::metrics");
            const bool hi = std::find(cfg_.maximize.begin(), cfg_.maximize.end(), k) != cfg_.maximize.end();
            const auto it = best_.find(k);
            if (std::isfinite(v) && (it == best_.end() || (hi ? v > it->second : v < it->second))) best_[k] = v;
        }
        return out;
    }

    template <class MetaFn>
    io::checkpoint_meta call_meta(MetaFn& meta_fn) {
        if constexpr (std::is_invocable_v<MetaFn&, const Model&>) {
            return meta_fn(static_cast<const Model&>(m_));
        } else {
            static_assert(std::is_invocable_r_v<io::checkpoint_meta, MetaFn&>,
                          "trainer::run: meta_fn must be callable as io::checkpoint_meta() or io::checkpoint_meta(const Model&)");
            return meta_fn();
        }
    }

    // Data parallel: the gradients of the trainable parameters and the loss, averaged over the
    // ranks in one allreduce (one contiguous buffer, reused across steps). Returns the mean loss.
    double allreduce_gradients_and_loss(double loss) {
        std::size_t n = 0;
        m_.visit_params([&](std::string_view, auto& p) {
            if (!p.frozen) n += p.size();
        });
        flat_.resize(n + 1);
        // A double beyond float's range has no float value (the cast would be undefined): it
        // travels as +-inf, NaN as NaN, so the guard after the allreduce still sees it.
        const auto to_float = [](double v) {
            constexpr float inf = std::numeric_limits<float>::infinity();
            if (v != v) return std::numeric_limits<float>::quiet_NaN();
            if (std::fabs(v) > double(std::numeric_limits<float>::max())) return v > 0 ? inf : -inf;
            return static_cast<float>(v);
        };
        std::size_t at = 0;
        m_.visit_params([&](std::string_view, auto& p) {
            if (p.frozen) return;
            for (std::size_t k = 0; k < p.size(); ++k) flat_[at++] = to_float(double(p.grad[k]));
        });
        flat_[n] = to_float(loss);
        comm_->allreduce_mean(flat_);
        at = 0;
        m_.visit_params([&](std::string_view, auto& p) {
            if (p.frozen) return;
            for (std::size_t k = 0; k < p.size(); ++k) p.grad[k] = static_cast<std::remove_cvref_t<decltype(p.grad[k])>>(flat_[at++]);
        });
        return static_cast<double>(flat_[n]);
    }

    // Data parallel: rank 0's complete training state to every rank.
    void sync_from_root(bool& resumed) {
        auto bcast_values = [&] {
            m_.visit_params([&](std::string_view, auto& p) { comm_->broadcast_values(std::span(p.value.data(), p.size()), 0); });
        };
        bcast_values();
        if (ema_) {  // the shadow travels through the model
            ema_->swap(m_);
            bcast_values();
            ema_->swap(m_);
        }
        opt_.visit_state([&](std::string_view, std::span<const std::size_t>, std::span<float> data) { comm_->broadcast_values(data, 0); });
        std::vector<std::uint64_t> words;
        for (const auto& slot : opt_.slots()) words.push_back(slot.step);
        for (std::uint64_t w : rng_.state()) words.push_back(w);
        words.push_back(step_);
        words.push_back(last_ckpt_step_);
        words.push_back(resumed ? 1 : 0);
        comm_->broadcast_values(std::span(words), 0);
        std::size_t i = 0;
        for (auto& slot : opt_.slots()) slot.step = words[i++];
        std::array<std::uint64_t, 4> rs{};
        for (auto& w : rs) w = words[i++];
        rng_.reseed(0);  // clears a cached normal
        const_cast<std::array<std::uint64_t, 4>&>(rng_.state()) = rs;  // rng_ is not const: well-defined
        step_ = words[i++];
        last_ckpt_step_ = words[i++];
        resumed = words[i++] != 0;
    }

    io::json::value trainer_state_json() const {
        using io::json::value;
        value v = value::make_object();
        v.set("step", value::make_number(std::uint64_t(step_)));
        value r = value::make_array();
        for (std::uint64_t w : rng_.state()) r.push_back(value::make_number(w));
        v.set("rng", std::move(r));
        v.set("steps", value::make_number(std::uint64_t(cfg_.steps)));
        v.set("seed", value::make_number(std::uint64_t(cfg_.seed)));
        v.set("ema_decay", value::make_number(cfg_.ema_decay));
        value b = value::make_object();
        for (const auto& [k, x] : best_) b.set(k, value::make_number(x));
        v.set("best", std::move(b));
        v.set("config", config_json(cfg_));
        return v;
    }

    void write_plots(const csv_log& log) const {
        if (!log.active() || log.steps().empty()) return;
        plot_series s;
        s.name = "train loss";
        for (std::uint64_t x : log.steps()) s.x.push_back(double(x));
        s.y = log.column("loss");
        double lo = INFINITY, hi = -INFINITY;
        for (double y : s.y) lo = std::min(lo, y), hi = std::max(hi, y);
        plot_options po;
        po.title = "training loss";
        po.y_label = "loss";
        po.log_y = lo > 0 && hi / lo > 10;
        po.smoothing = s.x.size() >= 30 ? 0.6 : 0.0;
        write_svg_plot(plot_path(), {s}, po);
        if (cfg_.metrics.empty()) return;
        std::vector<plot_series> ms;
        for (const auto& name : cfg_.metrics) {
            plot_series e;
            e.name = name;
            const std::vector<double> v = log.column(name);
            for (std::size_t i = 0; i < v.size(); ++i)
                if (!std::isnan(v[i])) {
                    e.x.push_back(double(log.steps()[i]));
                    e.y.push_back(v[i]);
                }
            ms.push_back(std::move(e));
        }
        plot_options eo;
        eo.title = "evaluation";
        eo.y_label = "metric";
        write_svg_plot(eval_plot_path(), ms, eo);
    }

    Model& m_;
    communicator* comm_;
    trainer_config cfg_;
    warmup_cosine_schedule schedule_;
    adamw opt_;
    std::optional<ema> ema_;
    rng rng_;
    std::vector<std::string> names_;
    std::vector<std::vector<std::size_t>> shapes_;
    std::uint64_t step_ = 0, last_ckpt_step_ = 0;
    std::map<std::string, double> best_;
    std::vector<std::string> config_changes_;  // of the last load()
    std::vector<float> flat_;  // data parallel: gradients + loss of one step
};

// Loads a trainer checkpoint's weights into m: the EMA shadow ("ema.<param>") when the file has
// one and prefer_ema is set, else the live weights. Optimizer and EMA tensors are otherwise
// ignored; strict about the model's own names. Returns the checkpoint's meta.
template <class Model>
io::checkpoint_meta load_trained_weights(const std::string& path, Model& m, bool prefer_ema = true) {
    const io::safetensors_view f = io::safetensors_view::load(path);
    try {
        io::checkpoint_meta meta = io::detail::read_meta(f);
        bool has_ema = false;
        for (const auto& e : f.entries()) has_ema = has_ema || e.name.rfind("ema.", 0) == 0;
        io::load_options opt;
        if (prefer_ema && has_ema) {
            opt.prefix = "ema.";
        } else {
            opt.ignore_prefixes = {std::string(io::optimizer_prefix), "ema."};
        }
        const auto slots = io::detail::model_slots(m, opt.prefix);
        const io::detail::staged_load st = io::detail::stage(f, slots, opt, "checkpoint");
        io::detail::commit(slots, st);
        return meta;
    } catch (const vlat::error& e) {
        throw vlat::error(path + ": " + e.what());
    }
}

}  // namespace vlat::train
