// vlat/sim/eval.hpp -- closed-loop evaluation: episodes, a 2-thread harness, baselines, reports.
//
// A policy is any callable  void(const observation&, std::vector<action>& chunk)  that fills an
// action chunk (one or more actions). The harness executes the first min(replan_every, chunk size)
// actions, then asks again (tabletop-world.md §10.11). A policy factory  P(const episode&)  makes
// one policy per episode, so policies may keep per-episode state. Episodes are independent and
// results are stored by episode index, so any thread count gives bit-identical results.
// Success = the goal conjunction holds at some step within the suite's limit (first step counts).
// Success rates carry Wilson 95% intervals:
//   centre = (p + z^2/2n)/(1 + z^2/n),  half = z sqrt(p(1-p)/n + z^2/4n^2)/(1 + z^2/n),  z = 1.96.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/dataset.hpp"
#include "vlat/sim/expert.hpp"
#include "vlat/sim/observation.hpp"
#include "vlat/sim/observe.hpp"
#include "vlat/sim/perturb.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

struct eval_options {
    int threads = 2;
    int replan_every = 1;                  // execute at most this many actions of each chunk
    bool render = false;                   // fill observation images (two cameras)
    int num_steps_wait = 0;                // LIBERO's settle no-ops, not counted in the limit
    int max_steps_override = 0;            // > 0 replaces the suite limit
    world_config world{};
};

struct episode_spec {
    suite s = suite::spatial;
    int task = 0;
    int init_id = 0;
    perturbation pert{};
};

struct episode_result {
    bool success = false;
    bool applicable = true;
    int steps = 0;                          // steps to success, or the limit
    double final_progress = 0;
    double progress_auc = 0;                // mean progress over the episode's steps
    std::uint64_t state_hash = 0;           // hash of the final state (determinism checks)
};

inline std::uint64_t hash_world(const world& w) {
    std::uint64_t h = 1469598103934665603ull;
    auto mix = [&](double v) {
        std::uint64_t b;
        std::memcpy(&b, &v, 8);
        h = (h ^ b) * 1099511628211ull;
    };
    for (const body& b : w.bodies()) { mix(b.pos.x()); mix(b.pos.y()); mix(b.pos.z()); mix(b.yaw); mix(b.q); }
    for (int i = 0; i < 7; ++i) mix(w.arm().q[i]);
    mix(w.gripper_width());
    return h;
}

// Runs one episode. `obs_out`, when given, receives every observation's agentview frame (for strips).
template <class Policy>
episode_result run_episode(const episode_spec& spec, Policy& make_policy, const eval_options& opt, world& w, observer* obs_renderer,
                           std::vector<rgb_image>* frames = nullptr) {
    const task_def& t = get_task(spec.s, spec.task);
    w = world(opt.world);
    episode ep = make_episode(w, t, spec.init_id, spec.pert);
    episode_result res;
    res.applicable = ep.applicable;
    if (!ep.applicable) return res;
    auto policy = make_policy(ep);
    observation obs;
    obs.language = ep.task.language;
    obs.state = &w;
    obs.ep = &ep;
    const int limit = opt.max_steps_override > 0 ? opt.max_steps_override : suite_max_steps(spec.s);
    std::vector<action> chunk;
    chunk.reserve(64);
    for (int k = 0; k < opt.num_steps_wait; ++k) w.step({0, 0, 0, 0, 0, 0, -1});
    double auc = 0;
    int k = 0;
    while (k < limit && !res.success) {
        obs.proprio = w.proprio();
        obs.step = k;
        if (opt.render && obs_renderer) obs_renderer->render(w, ep.visual, obs.agentview, obs.wrist);
        if (frames && opt.render) frames->push_back(obs.agentview);
        chunk.clear();
        policy(obs, chunk);
        VLAT_CHECK(!chunk.empty(), "run_episode: the policy returned an empty action chunk at step " << k);
        const int n = std::min<int>(static_cast<int>(chunk.size()), std::max(1, opt.replan_every));
        for (int j = 0; j < n && k < limit; ++j) {
            const step_info info = w.step(chunk[static_cast<std::size_t>(j)]);
            ++k;
            auc += info.progress;
            res.final_progress = info.progress;
            if (info.success) {
                res.success = true;
                break;
            }
        }
    }
    res.steps = k;
    res.progress_auc = k > 0 ? auc / k : 0;
    res.state_hash = hash_world(w);
    return res;
}

// Runs all episodes on `opt.threads` threads (one world, observer and policy per episode/thread).
template <class Factory>
std::vector<episode_result> run_episodes(const std::vector<episode_spec>& specs, const Factory& factory, const eval_options& opt = {}) {
    VLAT_CHECK(opt.threads >= 1 && opt.threads <= 64, "run_episodes: threads " << opt.threads << " outside [1, 64]");
    std::vector<episode_result> out(specs.size());
    std::atomic<std::size_t> next{0};
    auto worker = [&]() {
        world w(opt.world);
        observer ob;
        Factory f = factory;
        for (;;) {
            const std::size_t i = next.fetch_add(1);
            if (i >= specs.size()) return;
            out[i] = run_episode(specs[i], f, opt, w, &ob);
        }
    };
    if (opt.threads == 1) {
        worker();
    } else {
        std::vector<std::thread> pool;
        for (int k = 0; k < opt.threads; ++k) pool.emplace_back(worker);
        for (auto& th : pool) th.join();
    }
    return out;
}

// ---------------------------------------------------------------------------------------------
// Statistics and reports

struct rate {
    int successes = 0, n = 0;
    double mean_steps = 0;  // over successes
    double p() const { return n ? double(successes) / n : 0; }
};
inline std::pair<double, double> wilson95(int k, int n) {
    if (n == 0) return {0, 1};
    const double z = 1.96, p = double(k) / n, z2 = z * z;
    const double den = 1 + z2 / n;
    const double c = (p + z2 / (2 * n)) / den;
    const double h = z * std::sqrt(p * (1 - p) / n + z2 / (4.0 * n * n)) / den;
    return {std::max(0.0, c - h), std::min(1.0, c + h)};
}
inline rate summarize(const std::vector<episode_result>& r, const std::vector<std::size_t>& idx) {
    rate s;
    double steps = 0;
    for (std::size_t i : idx) {
        if (!r[i].applicable) continue;
        ++s.n;
        if (r[i].success) { ++s.successes; steps += r[i].steps; }
    }
    s.mean_steps = s.successes ? steps / s.successes : 0;
    return s;
}
inline std::string format_rate(const rate& s) {
    const auto [lo, hi] = wilson95(s.successes, s.n);
    std::ostringstream os;
    os.setf(std::ios::fixed);
    os.precision(1);
    os << 100 * s.p() << "% [" << 100 * lo << ", " << 100 * hi << "] (n=" << s.n << ")";
    return os.str();
}

// Markdown table: one row per (suite, task) and per suite, columns = the given policies.
inline std::string markdown_table(const std::vector<episode_spec>& specs, const std::vector<std::string>& names,
                                  const std::vector<std::vector<episode_result>>& results, bool per_task) {
    std::ostringstream os;
    os << "| suite | task |";
    for (const auto& n : names) os << " " << n << " SR [95% CI] | steps |";
    os << "\n|---|---|";
    for (std::size_t k = 0; k < names.size(); ++k) os << "---|---|";
    os << "\n";
    std::map<std::pair<int, int>, std::vector<std::size_t>> groups;
    std::map<int, std::vector<std::size_t>> suites;
    for (std::size_t i = 0; i < specs.size(); ++i) {
        groups[{int(specs[i].s), specs[i].task}].push_back(i);
        suites[int(specs[i].s)].push_back(i);
    }
    auto row = [&](const std::string& a, const std::string& b, const std::vector<std::size_t>& idx) {
        os << "| " << a << " | " << b << " |";
        for (const auto& r : results) {
            const rate s = summarize(r, idx);
            std::ostringstream st;
            st.setf(std::ios::fixed);
            st.precision(1);
            st << s.mean_steps;
            os << " " << format_rate(s) << " | " << st.str() << " |";
        }
        os << "\n";
    };
    if (per_task)
        for (const auto& [key, idx] : groups) row(std::string(suite_name(suite(key.first))), std::to_string(key.second), idx);
    for (const auto& [s, idx] : suites) row(std::string(suite_name(suite(s))), "all", idx);
    return os.str();
}

// Episode specs: tasks x init ids, one perturbation.
inline std::vector<episode_spec> make_specs(const std::vector<suite>& suites, int init_begin, int init_end, perturbation p = {}) {
    std::vector<episode_spec> v;
    for (suite s : suites)
        for (int k = 0; k < tasks_per_suite; ++k)
            for (int id = init_begin; id < init_end; ++id) v.push_back({s, k, id, p});
    return v;
}

// ---------------------------------------------------------------------------------------------
// Baselines

// The scripted expert on the (possibly perturbed) task, from the privileged state.
struct expert_policy_factory {
    expert_options options{};
    auto operator()(const episode& ep) const {
        struct policy {
            std::optional<scripted_expert> ex;
            const episode* ep;
            expert_options o;
            void operator()(const observation& obs, std::vector<action>& chunk) {
                if (!ex) ex.emplace(ep->task, *obs.state, o);
                chunk.push_back(ex->act(*obs.state));
            }
        };
        return policy{std::nullopt, &ep, options};
    }
};

// Uniform random actions in [-1, 1]^7, seeded per episode.
struct random_policy_factory {
    std::uint64_t seed = 0;
    auto operator()(const episode& ep) const {
        struct policy {
            vlat::rng r;
            void operator()(const observation&, std::vector<action>& chunk) {
                action a;
                for (float& x : a) x = r.uniform(-1.f, 1.f);
                chunk.push_back(a);
            }
        };
        return policy{vlat::rng(seed ^ init_seed(ep.task.s, ep.task.index, ep.init_id, 0xAB))};
    }
};

// Nearest-demonstration replay: picks the demo of the same instruction (or the most word-similar
// one) whose initial object-of-interest positions are nearest to the current ones, and replays its
// actions open loop. It memorizes trajectories, so moving the objects defeats it.
class replay_memorizer {
public:
    explicit replay_memorizer(const dataset& demos) {
        for (const auto& e : demos.episodes) {
            if (!e.success) continue;
            entry en;
            en.language = e.language;
            en.actions = e.actions;
            world w;
            const task_def& t = get_task(suite(e.suite), e.task);
            make_init_state(w, t, e.init_id);
            for (const auto& n : t.of_interest) en.key.push_back(w[w.require(n)].xy());
            en.names = t.of_interest;
            entries_.push_back(std::move(en));
        }
    }
    auto operator()(const episode&) const {
        struct policy {
            const replay_memorizer* m;
            int chosen = -1;
            void operator()(const observation& obs, std::vector<action>& chunk) {
                if (chosen < 0) chosen = m->nearest(obs);
                const auto& acts = m->entries_[static_cast<std::size_t>(chosen)].actions;
                const std::size_t t = static_cast<std::size_t>(obs.step);
                chunk.push_back(t < acts.size() ? acts[t] : action{0, 0, 0, 0, 0, 0, -1});
            }
        };
        VLAT_CHECK(!entries_.empty(), "replay_memorizer: no successful demonstrations");
        return policy{this, -1};
    }

private:
    struct entry {
        std::string language;
        std::vector<std::string> names;
        std::vector<vec2> key;
        std::vector<action> actions;
    };
    static int word_overlap(const std::string& a, const std::string& b) {
        std::istringstream sa(a), sb(b);
        std::vector<std::string> wa, wb;
        for (std::string x; sa >> x;) wa.push_back(x);
        for (std::string x; sb >> x;) wb.push_back(x);
        int c = 0;
        for (const auto& x : wa) c += std::count(wb.begin(), wb.end(), x) > 0;
        return c;
    }
    int nearest(const observation& obs) const {
        int best_overlap = -1;
        for (const auto& e : entries_) best_overlap = std::max(best_overlap, e.language == obs.language ? 1 << 20 : word_overlap(e.language, obs.language));
        double best = 1e18;
        int pick = 0;
        for (std::size_t i = 0; i < entries_.size(); ++i) {
            const auto& e = entries_[i];
            const int ov = e.language == obs.language ? 1 << 20 : word_overlap(e.language, obs.language);
            if (ov != best_overlap) continue;
            double d = 0;
            for (std::size_t k = 0; k < e.names.size(); ++k) {
                const int j = obs.state->find(e.names[k]);
                d += j >= 0 ? (obs.state->operator[](j).xy() - e.key[k]).squaredNorm() : 1.0;
            }
            if (d < best) { best = d; pick = static_cast<int>(i); }
        }
        return pick;
    }
    std::vector<entry> entries_;
};

// Demonstrations from the scripted expert with diversity, on init ids [begin, end) of the demo pool;
// no-op steps are dropped (OpenVLA's filter). Images are rendered when `render` is set.
inline dataset record_demos(const std::vector<suite>& suites, int begin, int end, bool render, const visual_settings& vs = {},
                            const world_config& wc = {}) {
    VLAT_CHECK(begin >= 0 && begin <= end, "record_demos: bad init id range [" << begin << ", " << end << ")");
    dataset d;
    observer ob;
    for (suite s : suites)
        for (int k = 0; k < tasks_per_suite; ++k)
            for (int id = begin; id < end; ++id) {
                const task_def& t = get_task(s, k);
                world w(wc);
                make_init_state(w, t, id);
                scripted_expert ex(t, w, expert_options::demo(init_seed(s, k, id, 0xD3)));
                episode_record ep;
                ep.suite = int(s);
                ep.task = k;
                ep.init_id = id;
                ep.language = t.language;
                action prev{};
                bool has_prev = false;
                for (int step = 0; step < suite_max_steps(s); ++step) {
                    const action a = ex.act(w);
                    if (is_noop(a, has_prev ? &prev : nullptr)) continue;
                    ep.proprio.push_back(w.proprio());
                    if (render) {
                        rgb_image ag, wr;
                        ob.render(w, vs, ag, wr);
                        ep.agentview.push_back(std::move(ag));
                        ep.wrist.push_back(std::move(wr));
                    }
                    ep.actions.push_back(a);
                    prev = a;
                    has_prev = true;
                    if (w.step(a).success) { ep.success = true; break; }
                }
                d.episodes.push_back(std::move(ep));
            }
    return d;
}

}  // namespace vlat::sim
