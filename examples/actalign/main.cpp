// actalign -- ActAlign against the plain flow policy in miniature: the ablation of alignment and
// decoder sharing, success under LIBERO-Plus-style perturbations, the lambda sweep, and a 2-D
// projection of the CLS states.
//
//   actalign [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]
//            [--steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--axis-inits N] [--level L]
//            [--flow-steps N] [--threads N] [--jobs N] [--only KEY[,KEY...]] [--out DIR] [--fresh] [--json FILE] [--min-success P]
//            [--sweep-levels SPEC] [--sweep-first N] [--fresh-sweep] [--from-scratch] [--cache DIR]
//
// Training set: the first --tasks tasks of each --suite (task 0 of libero_spatial and of
// libero_object by default), --demos expert demonstrations per task. Every variant trains the same
// policy (the backbone's single CLS query repeated to the chunk length, a flow head whose decoder
// is the two-layer MLP), from the same initial weights per seed, for the same steps and batches.
// The backbone (D = 128, 4 heads, MLP 512, 2 blocks) starts from the shared pretrained mini-VLM
// (recipes/pretrained.hpp, policies::tiny_vlm with 3 blocks: read from --cache, default the
// build's vlat_cache, or pretrained into it on first use; --quick uses the quick mini-VLM): its
// embeddings, its first 2 blocks and its final norm, the CLS query's pretrained position added to
// each of the C copies' own initial positions (policies::copy_backbone_weights); --from-scratch
// initialises it at random instead (the runs of the earlier default, bit for bit).
//   flow       the plain flow policy (L_flow)
//   separate   L_flow + 0.1 L_align, the alignment branch with its own decoder
//   actalign   L_flow + 0.1 L_align through the flow head's decoder (ActAlign)
//   lambda0.3 / lambda0.5  ActAlign with a larger weight
// (--only runs a subset of these keys.)
// Evaluation (EMA weights, temporal ensembling, noise-free Euler in --flow-steps steps, default 40
// as the flagship's): in-domain episodes on init ids
// eval-first .. eval-first + eval-inits - 1 of every training task (default 10..19; ids 0..9 are
// for choosing defaults, --eval-first 0), and each of the eight LIBERO-Plus axes at level
// --level on init ids 0 .. axis-inits-1. Rates are pooled over seeds with Wilson 95% intervals
// (episode noise) beside the mean over seeds with a Student-t 95% interval (seed-to-seed noise;
// n/a with one seed).
// --jobs N (default 2) trains N (variant, seed) runs at once, each on one kernel thread and one
// evaluation thread; --jobs 1 runs them one after another on --threads threads (default 2).
// Kernels give the same bits at any thread count, so only the times depend on --jobs/--threads.
// The CLS states (mean of the C CLS tokens) of demonstration samples are projected on their two
// principal components and plotted coloured by target object and by action pattern (the dominant
// direction of the chunk's mean translation); the table reports, for each coloring, how often
// the 5 nearest neighbours (in the full D-dim space) share a sample's label.
// Each finished (variant, seed) run is stored as DIR/runs/<variant>_seed<k>.json (recipes::run_store)
// under a fingerprint of the settings that shape it, so running the same command again resumes:
// only the runs that are missing, or were stored under other settings, are trained and evaluated
// (an interrupted run restarts from step 0). --fresh ignores the stored runs and recomputes all.
// Under mpiexec (a build with MPI, examples/common/comm.hpp) the missing runs are spread over the
// ranks (recipes/runs.hpp); rank 0 prints the tables and writes the files.
// Files in DIR (default actalign_out): runs/<variant>_seed<k>.json,
// <variant>/seed<k>/{loss.csv,loss.svg,checkpoint.safetensors}, pca_<variant>_{object,action}.svg
// (written by the runs computed, not by resumed ones); --json FILE: every number of the tables.
// --sweep-levels SPEC ("1,3,4": every axis at those levels; "camera=4,light=5": single points)
// evaluates the stored checkpoints of the ablation variants (flow, separate, actalign) at those
// (axis, level) points on init ids --sweep-first .. + axis-inits - 1 (default 0), without
// retraining; stored under DIR/sweep/runs/ (resumable; --fresh-sweep, or --fresh, recomputes
// them). Every table also gives each axis's rate
// relative to the variant's own in-domain rate.
#include <algorithm>
#include <array>
#include <cmath>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "../common/args.hpp"
#include "../common/cache.hpp"
#include "../common/comm.hpp"
#include "../common/results.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/actalign.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/log_plot.hpp"
#include "vlat/train/trainer.hpp"

namespace {
using namespace vlat;
using io::json::value;

// The flagship's observation path (64x64 agentview + wrist in 16x16 patches, proprio, 20-word
// slot), D = 128, the mini-VLM's first 2 blocks, its one CLS query repeated C = 16 times (70
// tokens); flow head of width 128, 2 blocks, decoder final_norm -> 128 -> ReLU -> 7.
constexpr std::size_t D = 128, C = 16, patch = 16;
using pre_cfg = policies::tiny_vlm_config;  // the shared pretrained mini-VLM
using bb_cfg = policies::backbone_config<D, 4, 4 * D, 2, 20, 1, C, true, false, gelu_erf, 64, patch, 8>;
static_assert(policies::backbone_carries_over<bb_cfg, pre_cfg>(), "actalign: the backbone must take the mini-VLM's weights");
using head_t = heads::flow_matching_head<D, C, 7, D, 4, 4 * D, 2, heads::time_fusion::mlp, heads::flow_mlp_decoder<D, D, 7>>;
using policy_t = policies::policy<policies::backbone<bb_cfg>, head_t>;
using model_t = recipes::actalign<policy_t>;

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct options {
    bool quick = false;
    int seeds = 3;
    std::vector<sim::suite> suites;
    int tasks = 0, demos = 0, eval_inits = 0, eval_first = 10, axis_inits = 0, level = 2, threads = 2, jobs = 2;
    std::uint64_t steps = 0;
    std::size_t batch = 16;
    std::size_t flow_steps = 40;  // Euler steps per chunk at inference (the flagship's default)
    double lr = 1e-3, min_success = -1;
    std::string out = "actalign_out", json;
    std::vector<std::string> only;  // variant keys; empty = all
    bool fresh = false;             // ignore the runs stored in out/runs/
    bool from_scratch = false;      // random backbone instead of the pretrained mini-VLM
    std::string cache = examples::default_cache_dir();
    // --sweep-levels: (axis, level) points evaluated from the stored checkpoints of the ablation
    // variants on init ids sweep_first .. sweep_first + axis_inits - 1 of every task.
    std::vector<std::pair<sim::axis, int>> sweep;
    int sweep_first = 0;
    bool fresh_sweep = false;  // ignore the sweep results stored in out/sweep/runs/
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("actalign", why,
                        "usage: actalign [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]\n"
                        "  [--steps N] [--batch N] [--lr X] [--eval-inits N] [--eval-first N] [--axis-inits N] [--level 1..5]\n"
                        "  [--flow-steps N] [--threads N] [--jobs N]"
                        "  [--only KEY[,KEY...]] [--out DIR] [--fresh] [--json FILE] [--min-success P]\n"
                        "  [--sweep-levels SPEC] [--sweep-first N] [--fresh-sweep] [--from-scratch] [--cache DIR]\n"
                        "  variant keys: flow, separate, actalign, lambda0.3, lambda0.5\n"
                        "  SPEC: comma-separated levels (every axis) or AXIS=LEVEL items, e.g. 1,3,4 or camera=4,light=5\n"
                        "  flags: docs/recipes/actalign.md\n");
}

// --sweep-levels SPEC: "L" adds every LIBERO-Plus axis at level L, "AXIS=L" one axis (names as
// sim::axis_name); duplicates are dropped, the order is axis then level, and the clean episodes
// of the same ids come first ("clean@0").
std::vector<std::pair<sim::axis, int>> parse_sweep(const std::string& spec) {
    std::set<std::pair<sim::axis, int>> pts;
    for (const auto& item : examples::split_list(spec)) {
        const auto eq = item.find('=');
        const std::string lv = eq == std::string::npos ? item : item.substr(eq + 1);
        if (lv.size() != 1 || lv[0] < '1' || lv[0] > '5') usage("--sweep-levels: '" + item + "' needs a level 1..5");
        const int level = lv[0] - '0';
        if (eq == std::string::npos) {
            for (sim::axis ax : sim::plus_axes) pts.insert({ax, level});
            continue;
        }
        const std::string name = item.substr(0, eq);
        const auto it = std::find_if(sim::plus_axes.begin(), sim::plus_axes.end(), [&](sim::axis a) { return sim::axis_name(a) == name; });
        if (it == sim::plus_axes.end()) usage("--sweep-levels: unknown axis '" + name + "' (camera, robot_init, language, light, background, sensor_noise, distractors, displacement)");
        pts.insert({*it, level});
    }
    if (pts.empty()) usage("--sweep-levels: no points in '" + spec + "'");
    pts.insert({sim::axis::none, 0});  // the clean episodes of the same ids: the sweep's own reference
    return {pts.begin(), pts.end()};
}

options parse(int argc, char** argv) {
    options o;
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    flags.toggle("--fresh", o.fresh);
    flags.number("--eval-first", o.eval_first);
    flags.number("--flow-steps", o.flow_steps);
    flags.with_value("--sweep-levels", [&](const std::string&, const std::string& v) { o.sweep = parse_sweep(v); });
    flags.number("--sweep-first", o.sweep_first);
    flags.toggle("--fresh-sweep", o.fresh_sweep);
    flags.toggle("--from-scratch", o.from_scratch);
    flags.text("--cache", o.cache);
    flags.parse(argc, argv);
    examples::default_suites(o.suites, o.quick);
    if (o.tasks == 0) o.tasks = 1;
    if (o.demos == 0) o.demos = o.quick ? 10 : 50;
    if (o.steps == 0) o.steps = o.quick ? 300 : 6000;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 2 : 10;
    if (o.axis_inits == 0) o.axis_inits = o.quick ? 1 : 3;
    if (o.quick && o.seeds == 3) o.seeds = 1;
    if (!examples::counts_in_range(o.seeds, o.tasks, o.demos, o.eval_inits) || o.axis_inits < 1 || o.axis_inits > sim::demo_pool_begin || o.level < 1 || o.level > 5 || o.threads < 1 || o.jobs < 1 ||
        o.batch < 1 || o.steps < 1)
        usage("an option is out of range (tasks 1..10, demos 1..50, inits 1..50, level 1..5, seeds/threads/jobs/batch/steps >= 1)");
    if (o.flow_steps < 1 || o.flow_steps > 1000) usage("--flow-steps " + std::to_string(o.flow_steps) + " is out of range 1..1000");
    examples::check_eval_window(o.eval_first, o.eval_inits, usage);
    if (o.sweep_first < 0 || o.sweep_first + o.axis_inits > sim::demo_pool_begin)
        usage("--sweep-first " + std::to_string(o.sweep_first) + " with --axis-inits " + std::to_string(o.axis_inits) +
              " leaves the evaluation ids 0.." + std::to_string(sim::demo_pool_begin - 1));
    return o;
}

struct variant {
    std::string key, label;
    recipes::actalign_config cfg;
    bool in_ablation;  // part of the alignment/sharing ablation and the per-axis table
};

std::vector<variant> variants(bool quick, const std::vector<std::string>& only) {
    std::vector<variant> v = {
        {"flow", "flow policy", {.align = false, .share_decoder = true, .lambda = 0.1f}, true},
        {"separate", "+ L_align, separate decoder", {.align = true, .share_decoder = false, .lambda = 0.1f}, true},
        {"actalign", "ActAlign (shared decoder)", {.align = true, .share_decoder = true, .lambda = 0.1f}, true},
    };
    if (!quick) {
        v.push_back({"lambda0.3", "ActAlign, lambda 0.3", {.align = true, .share_decoder = true, .lambda = 0.3f}, false});
        v.push_back({"lambda0.5", "ActAlign, lambda 0.5", {.align = true, .share_decoder = true, .lambda = 0.5f}, false});
    }
    if (only.empty()) return v;
    std::vector<variant> picked;
    for (const auto& k : only) {
        const auto it = std::find_if(v.begin(), v.end(), [&](const variant& x) { return x.key == k; });
        if (it == v.end()) usage("--only: unknown variant '" + k + "' (flow, separate, actalign, lambda0.3, lambda0.5; not lambda* with --quick)");
        picked.push_back(*it);
    }
    return picked;
}

// One (variant, seed) run's numbers, pooled into run_result in (variant, seed) order.
struct seed_result {
    sim::rate in_domain, ood;
    bool has_ood = false;
    std::map<sim::axis, sim::rate> per_axis;
    double flow_loss = 0, align_loss = 0;  // mean of the last 10% of steps
    double train_seconds = 0, eval_seconds = 0;
    double knn_object = 0, knn_action = 0;  // seed 0 only
};

// A run as stored in DIR/runs/ (doubles round-trip exactly through the shortest decimal text).
value to_json(const seed_result& sr) {
    value o = value::make_object();
    o.set("in_domain", examples::rate_to_json(sr.in_domain));
    o.set("ood", sr.has_ood ? examples::rate_to_json(sr.ood) : value::make_null());
    value pa = value::make_object();
    for (const auto& [ax, r] : sr.per_axis) pa.set(std::string(sim::axis_name(ax)), examples::rate_to_json(r));
    o.set("per_axis", std::move(pa));
    o.set("flow_loss", value::make_number(sr.flow_loss));
    o.set("align_loss", value::make_number(sr.align_loss));
    o.set("train_seconds", value::make_number(sr.train_seconds));
    o.set("eval_seconds", value::make_number(sr.eval_seconds));
    o.set("knn_object", value::make_number(sr.knn_object));
    o.set("knn_action", value::make_number(sr.knn_action));
    return o;
}

seed_result seed_result_from_json(const value& v) {
    seed_result sr;
    sr.in_domain = examples::rate_from_json(v.at("in_domain"));
    sr.has_ood = !v.at("ood").is_null();
    if (sr.has_ood) sr.ood = examples::rate_from_json(v.at("ood"));
    for (const auto& [key, r] : v.at("per_axis").as_object()) {
        const std::string& name = key;  // clang 14 cannot capture a structured binding in a lambda
        const auto it = std::find_if(sim::plus_axes.begin(), sim::plus_axes.end(), [&](sim::axis a) { return sim::axis_name(a) == name; });
        VLAT_CHECK(it != sim::plus_axes.end(), "actalign: stored run names an unknown axis '" << name << "'");
        sr.per_axis[*it] = examples::rate_from_json(r);
    }
    sr.flow_loss = v.at("flow_loss").as_double();
    sr.align_loss = v.at("align_loss").as_double();
    sr.train_seconds = v.at("train_seconds").as_double();
    sr.eval_seconds = v.at("eval_seconds").as_double();
    sr.knn_object = v.at("knn_object").as_double();
    sr.knn_action = v.at("knn_action").as_double();
    return sr;
}

// Everything that shapes a (variant, seed) run's result except its key: the stored runs count
// only under an equal fingerprint. --seeds, --only, --threads, --jobs and --json do not change a
// run (kernels give the same bits at any thread count). Bump "format" when a run computes
// something else or is stored differently.
recipes::mini_vlm_recipe mini_vlm_recipe_of(const options& o) { return examples::mini_vlm_recipe_for(o.quick); }

value run_fingerprint(const options& o) {
    value c = examples::recipe_fingerprint("actalign", 2, o);
    // Runs from scratch keep the fingerprint they had before the pretrained start existed.
    if (!o.from_scratch) c.set("mini_vlm", value::make_string(recipes::mini_vlm_key(mini_vlm_recipe_of(o), policies::world_tokenizer())));
    c.set("flow_steps", value::make_number(std::uint64_t(o.flow_steps)));
    c.set("axis_inits", value::make_number(std::uint64_t(o.axis_inits)));
    c.set("level", value::make_number(std::uint64_t(o.level)));
    value vs = value::make_object();
    for (const auto& v : variants(o.quick, {})) {
        value x = value::make_object();
        x.set("align", value::make_bool(v.cfg.align));
        x.set("share_decoder", value::make_bool(v.cfg.share_decoder));
        x.set("lambda", value::make_number(double(v.cfg.lambda)));
        x.set("in_ablation", value::make_bool(v.in_ablation));
        vs.set(v.key, std::move(x));
    }
    c.set("variants", std::move(vs));
    return c;
}

struct run_result {
    recipes::pooled_rate in_domain, ood;
    std::map<sim::axis, recipes::pooled_rate> per_axis;
    double flow_loss = 0, align_loss = 0;  // mean of the last 10% of steps, averaged over seeds
    double train_seconds = 0, eval_seconds = 0;
    double knn_object = 0, knn_action = 0;  // seed 0 only
};

// The target object's noun of a task ("black bowl", "alphabet soup", ...).
std::string target_noun(const sim::task_def& t) {
    sim::world w;
    sim::make_init_state(w, t, 0);
    const int i = w.find(t.of_interest.front());
    return i >= 0 ? w[i].noun : t.of_interest.front();
}

// Dominant direction of the mean translation of a normalized-unit chunk; "hold" when none dominates.
std::string action_pattern(const std::vector<float>& chunk) {
    sim::vec3 m = sim::vec3::Zero();
    for (std::size_t c = 0; c < C; ++c)
        for (int k = 0; k < 3; ++k) m[k] += chunk[c * 7 + std::size_t(k)] / double(C);
    const auto w = sim::vocab::direction_word(m, false, 0.15, 1.2);
    return w.empty() ? std::string("hold") : std::string(w);
}

struct projection {
    std::vector<std::array<double, 2>> xy;
    std::vector<std::string> object, action;
    double knn_object = 0, knn_action = 0;
};

// Mean CLS state of demonstration samples (every 4th step) -> PCA 2-D, kNN label agreement.
projection project_cls(const model_t& m, const sim::dataset& demos, const std::vector<std::string>& nouns_by_episode) {
    policies::demo_set<policy_t> set(demos, m.policy, {.shift = 0});
    std::vector<std::size_t> picks;
    std::vector<std::size_t> ep_of;
    {
        std::size_t i = 0, e = 0;
        for (const auto& ep : demos.episodes) {
            for (std::size_t t = 0; t < ep.actions.size(); ++t, ++i)
                if (t % 4 == 0) {
                    picks.push_back(i);
                    ep_of.push_back(e);
                }
            ++e;
        }
    }
    const std::size_t N = picks.size(), B = 32;
    std::vector<double> X(N * D);  // (N, D) row-major
    projection pr;
    policy_t::batch b;
    workspace ws;
    rng r(0);
    for (std::size_t s = 0; s < N; s += B) {
        const std::size_t nb = std::min(B, N - s);
        b.resize(nb);
        for (std::size_t j = 0; j < nb; ++j) set.fill(b, j, picks[s + j], r);
        ws.reset();
        typename policy_t::backbone_t::cache c;
        m.policy.backbone.forward(m.policy.backbone_input(b), c, ws);
        auto h = ws.alloc_matrix<float, D>(nb * C);
        model_t::gather_cls(c.out, nb, h);
        for (std::size_t j = 0; j < nb; ++j) {
            for (std::size_t d = 0; d < D; ++d) {
                double acc = 0;
                for (std::size_t k = 0; k < C; ++k) acc += h(j * C + k, d);
                X[(s + j) * D + d] = acc / double(C);
            }
            std::vector<float> chunk(b.actions.begin() + std::ptrdiff_t(j * C * 7), b.actions.begin() + std::ptrdiff_t((j + 1) * C * 7));
            pr.action.push_back(action_pattern(chunk));
            pr.object.push_back(nouns_by_episode[ep_of[s + j]]);
        }
    }
    // PCA: covariance (D, D) of the centred rows, its top two eigenvectors by power iteration
    // with deflation (400 iterations from a fixed start; D = 128).
    std::vector<double> mean(D, 0.0), Xc(N * D), S(D * D, 0.0);
    for (std::size_t i = 0; i < N; ++i)
        for (std::size_t d = 0; d < D; ++d) mean[d] += X[i * D + d] / double(N);
    for (std::size_t i = 0; i < N; ++i)
        for (std::size_t d = 0; d < D; ++d) Xc[i * D + d] = X[i * D + d] - mean[d];
    for (std::size_t i = 0; i < N; ++i)
        for (std::size_t a = 0; a < D; ++a)
            for (std::size_t c2 = 0; c2 < D; ++c2) S[a * D + c2] += Xc[i * D + a] * Xc[i * D + c2];
    std::array<std::vector<double>, 2> pc;
    for (int k = 0; k < 2; ++k) {
        std::vector<double> v(D), w(D);
        for (std::size_t d = 0; d < D; ++d) v[d] = 1.0 + 0.01 * double(d);
        double lambda = 0;
        for (int it = 0; it < 400; ++it) {
            for (std::size_t a = 0; a < D; ++a) {
                double acc = 0;
                for (std::size_t c2 = 0; c2 < D; ++c2) acc += S[a * D + c2] * v[c2];
                w[a] = acc;
            }
            double nrm = 0;
            for (double x : w) nrm += x * x;
            nrm = std::sqrt(nrm);
            if (nrm == 0) break;
            lambda = nrm;
            for (std::size_t d = 0; d < D; ++d) v[d] = w[d] / nrm;
        }
        for (std::size_t a = 0; a < D; ++a)
            for (std::size_t c2 = 0; c2 < D; ++c2) S[a * D + c2] -= lambda * v[a] * v[c2];
        pc[std::size_t(k)] = v;
    }
    for (std::size_t i = 0; i < N; ++i) {
        double p0 = 0, p1 = 0;
        for (std::size_t d = 0; d < D; ++d) {
            p0 += Xc[i * D + d] * pc[0][d];
            p1 += Xc[i * D + d] * pc[1][d];
        }
        pr.xy.push_back({p0, p1});
    }
    // 5-NN label agreement in the full space.
    const std::size_t k = std::min<std::size_t>(5, N - 1);
    std::size_t agree_o = 0, agree_a = 0;
    std::vector<std::pair<double, std::size_t>> dist(N);
    for (std::size_t i = 0; i < N; ++i) {
        for (std::size_t j = 0; j < N; ++j) {
            double d2 = 0;
            for (std::size_t d = 0; d < D; ++d) {
                const double e = X[i * D + d] - X[j * D + d];
                d2 += e * e;
            }
            dist[j] = {j == i ? 1e300 : d2, j};
        }
        std::partial_sort(dist.begin(), dist.begin() + std::ptrdiff_t(k), dist.end());
        for (std::size_t q = 0; q < k; ++q) {
            agree_o += pr.object[dist[q].second] == pr.object[i];
            agree_a += pr.action[dist[q].second] == pr.action[i];
        }
    }
    pr.knn_object = double(agree_o) / double(N * k);
    pr.knn_action = double(agree_a) / double(N * k);
    return pr;
}

void write_projection(const projection& pr, const std::string& path, const std::vector<std::string>& labels, const std::string& title) {
    std::map<std::string, train::plot_series> by;
    for (std::size_t i = 0; i < pr.xy.size(); ++i) {
        auto& s = by[labels[i]];
        s.name = labels[i];
        s.scatter = true;
        s.x.push_back(pr.xy[i][0]);
        s.y.push_back(pr.xy[i][1]);
    }
    std::vector<train::plot_series> series;
    for (auto& [k, s] : by) series.push_back(std::move(s));
    train::plot_options po;
    po.title = title;
    po.x_label = "PC 1";
    po.y_label = "PC 2";
    train::write_svg_plot(path, series, po);
}

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        examples::launch run(argc, argv);
        train::communicator& comm = run.comm();
        std::filesystem::create_directories(o.out);
        // Demonstrations (the same for every variant and seed).
        const double t0 = now();
        sim::dataset demos;
        std::vector<std::pair<sim::suite, int>> tasks;
        for (auto s : o.suites) {
            sim::dataset d = recipes::task_demos(s, o.tasks, o.demos);
            for (auto& e : d.episodes) demos.episodes.push_back(std::move(e));
            for (int k = 0; k < o.tasks; ++k) tasks.push_back({s, k});
        }
        std::vector<std::string> nouns;
        for (const auto& e : demos.episodes) nouns.push_back(target_noun(sim::get_task(sim::suite(e.suite), e.task)));
        std::fprintf(stderr, "actalign: %zu demonstrations (%zu steps) of %zu tasks in %.1f s\n", demos.episodes.size(),
                     demos.steps(), tasks.size(), now() - t0);

        std::vector<sim::episode_spec> in_specs;
        for (auto [s, k] : tasks)
            for (int i = o.eval_first; i < o.eval_first + o.eval_inits; ++i) in_specs.push_back({s, k, i, {}});
        std::vector<std::pair<sim::axis, std::vector<sim::episode_spec>>> axis_specs;
        for (sim::axis ax : sim::plus_axes) {
            std::vector<sim::episode_spec> v;
            for (auto [s, k] : tasks)
                for (int i = 0; i < o.axis_inits; ++i) v.push_back({s, k, i, {ax, o.level, i}});
            axis_specs.push_back({ax, std::move(v)});
        }
        const policies::execution_config ex{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};
        std::optional<recipes::mini_vlm<pre_cfg>> vlm;  // absent with --from-scratch
        if (!o.from_scratch) {
            const auto log = [](const std::string& m) { std::fprintf(stderr, "actalign: %s\n", m.c_str()); };
            kernels::set_default_threads(std::size_t(o.threads));
            vlm = examples::root_first(comm, [&] { return recipes::pretrained_mini_vlm<pre_cfg>(o.cache, mini_vlm_recipe_of(o), log); });
            std::fprintf(stderr, "actalign: mini-VLM %s, held-out VQA accuracy %.1f %% (per-type majority %.1f %%)\n", vlm->key.c_str(),
                         100 * vlm->scores.heldout_all, 100 * vlm->scores.majority_all);
        }

        const auto vars = variants(o.quick, o.only);
        std::map<std::string, run_result> res;
        // One (variant, seed) run per job; run_jobs_resumable loads the runs stored under this
        // fingerprint, spreads the others over --jobs threads and stores each as it finishes; the
        // results are pooled below in (variant, seed) order, so the tables do not depend on --jobs
        // or on which runs were resumed.
        const std::size_t kernel_threads = o.jobs > 1 ? 1 : std::size_t(o.threads);
        const int eval_threads = o.jobs > 1 ? 1 : o.threads;
        const std::size_t n_runs = vars.size() * std::size_t(o.seeds);
        auto run_key = [&](std::size_t job) {
            return vars[job / std::size_t(o.seeds)].key + "_seed" + std::to_string(job % std::size_t(o.seeds) + 1);
        };
        // The model of (v, seed sd) before training: the same for a run and for its sweep.
        auto make_model = [&](const variant& v, std::uint64_t sd) {
            auto m = std::make_unique<model_t>(policies::world_tokenizer(), v.cfg);
            rng init_rng(sd);
            m->init(init_rng);
            m->policy.head.cfg.num_steps = o.flow_steps;
            recipes::sincos_patch_positions(m->policy);
            if (vlm) recipes::load_backbone_weights(m->policy, vlm->pre);
            recipes::fit_normalizers(m->policy, demos);
            return m;
        };
        auto run_dir = [&](const variant& v, std::uint64_t sd) { return o.out + "/" + v.key + "/seed" + std::to_string(sd); };
        auto run_one = [&](std::size_t job) {
            const auto& v = vars[job / std::size_t(o.seeds)];
            const int seed = int(job % std::size_t(o.seeds));
            seed_result sr;
            const std::uint64_t sd = std::uint64_t(seed + 1);
            auto m = make_model(v, sd);
            const policies::demo_set<policy_t> data(demos, m->policy, {.shift = 0});
            const std::string dir = run_dir(v, sd);
            auto tc = recipes::recipe_trainer_config(o.steps, o.lr, sd, dir);
            train::trainer<model_t> tr(*m, tc);
            workspace ws;
            policy_t::batch b;
            double fl = 0, al = 0;
            std::uint64_t tail = 0;
            const std::uint64_t tail_from = o.steps - std::max<std::uint64_t>(1, o.steps / 10);
            const double t1 = now();
            tr.run(
                [&](model_t& mm, std::uint64_t step, rng& r) {
                    data.sample(b, o.batch, r);
                    ws.reset();
                    const auto l = mm.loss_and_backward(b, ws, r);
                    if (step >= tail_from) {
                        fl += l.flow;
                        al += l.align;
                        ++tail;
                    }
                    return double(l.total);
                },
                nullptr, nullptr);
            sr.train_seconds = now() - t1;
            sr.flow_loss = fl / double(std::max<std::uint64_t>(tail, 1));
            sr.align_loss = al / double(std::max<std::uint64_t>(tail, 1));
            const double t2 = now();
            sr.in_domain = recipes::success_of(recipes::evaluate(m->policy, in_specs, ex, sd, eval_threads, kernel_threads));
            if (v.in_ablation || !o.quick) {
                recipes::pooled_rate ood_seed;
                for (const auto& [ax, specs] : axis_specs) {
                    const auto r = recipes::success_of(recipes::evaluate(m->policy, specs, ex, sd, eval_threads, kernel_threads));
                    sr.per_axis[ax] = r;
                    ood_seed.add(r);
                }
                sr.ood = ood_seed.as_rate();
                sr.has_ood = true;
            }
            sr.eval_seconds = now() - t2;
            if (seed == 0) {
                const auto pr = project_cls(*m, demos, nouns);
                sr.knn_object = pr.knn_object;
                sr.knn_action = pr.knn_action;
                write_projection(pr, o.out + "/pca_" + v.key + "_object.svg", pr.object, v.label + ": CLS states by object");
                write_projection(pr, o.out + "/pca_" + v.key + "_action.svg", pr.action, v.label + ": CLS states by action");
            }
            std::fprintf(stderr, "actalign: %s seed %llu: in-domain %s, train %.0f s\n", v.key.c_str(), (unsigned long long)sd,
                         sim::format_rate(sr.in_domain).c_str(), now() - t1);
            return to_json(sr);
        };
        kernels::set_default_threads(kernel_threads);
        const recipes::run_store store(o.out, run_fingerprint(o));
        const auto stored = recipes::run_jobs_resumable(n_runs, std::size_t(o.jobs), run_key, store, run_one,
                                                        {.fresh = o.fresh, .progress = true, .label = "actalign",
                                                         .validate = [](const value& v) { (void)seed_result_from_json(v); }, .comm = &comm});
        if (!comm.is_root()) return examples::exit_ok;  // rank 0 reports
        for (std::size_t vi = 0; vi < vars.size(); ++vi) {
            run_result& rr = res[vars[vi].key];
            for (int seed = 0; seed < o.seeds; ++seed) {
                const seed_result sr = seed_result_from_json(stored[vi * std::size_t(o.seeds) + std::size_t(seed)]);
                rr.in_domain.add(sr.in_domain);
                if (sr.has_ood) rr.ood.add(sr.ood);
                for (const auto& [ax, r] : sr.per_axis) rr.per_axis[ax].add(r);
                rr.flow_loss += sr.flow_loss / o.seeds;
                rr.align_loss += sr.align_loss / o.seeds;
                rr.train_seconds += sr.train_seconds;
                rr.eval_seconds += sr.eval_seconds;
                if (seed == 0) {
                    rr.knn_object = sr.knn_object;
                    rr.knn_action = sr.knn_action;
                }
            }
        }

        // ---- level sweep from the stored checkpoints ---------------------------------------------
        // Every ablation variant's (variant, seed) checkpoint (the EMA weights the run evaluated)
        // is loaded into the same model and evaluated at each --sweep-levels point; the results
        // are stored per run under DIR/sweep/runs/ with the run fingerprint plus the points and
        // ids, so a repeated command resumes. A point at --level on the main table's ids must
        // reproduce the stored run's number exactly, which checks that the checkpoint is that run's.
        std::vector<variant> swept;
        for (const auto& v : vars)
            if (v.in_ablation) swept.push_back(v);
        std::map<std::string, std::map<std::pair<sim::axis, int>, recipes::pooled_rate>> sweep_res;
        const auto point_key = [](const std::pair<sim::axis, int>& pt) { return std::string(sim::axis_name(pt.first)) + "@" + std::to_string(pt.second); };
        if (!o.sweep.empty() && !swept.empty()) {
            value fp = run_fingerprint(o);
            value pts = value::make_array();
            for (const auto& pt : o.sweep) pts.push_back(value::make_string(point_key(pt)));
            fp.set("sweep_points", std::move(pts));
            fp.set("sweep_first", value::make_number(std::uint64_t(o.sweep_first)));
            const recipes::run_store sweep_store(o.out + "/sweep", fp);
            const std::size_t n_sweep = swept.size() * std::size_t(o.seeds);
            auto sweep_key = [&](std::size_t job) {
                return swept[job / std::size_t(o.seeds)].key + "_seed" + std::to_string(job % std::size_t(o.seeds) + 1);
            };
            auto sweep_one = [&](std::size_t job) {
                const auto& v = swept[job / std::size_t(o.seeds)];
                const std::uint64_t sd = std::uint64_t(job % std::size_t(o.seeds) + 1);
                auto m = make_model(v, sd);
                const std::string ckpt = run_dir(v, sd) + "/checkpoint.safetensors";
                VLAT_CHECK(std::filesystem::exists(ckpt), "--sweep-levels: " << ckpt << " is missing (the run's checkpoint; rerun it with --fresh --only "
                                                                                << v.key << ")");
                train::load_trained_weights(ckpt, *m);
                const double t = now();
                value pv = value::make_object();
                for (const auto& [ax, level] : o.sweep) {
                    std::vector<sim::episode_spec> specs;
                    for (auto [s, k] : tasks)
                        for (int i = o.sweep_first; i < o.sweep_first + o.axis_inits; ++i) specs.push_back({s, k, i, {ax, level, i}});
                    pv.set(point_key({ax, level}),
                           examples::rate_to_json(recipes::success_of(recipes::evaluate(m->policy, specs, ex, sd, eval_threads, kernel_threads))));
                }
                std::fprintf(stderr, "actalign: sweep %s seed %llu: %zu points in %.0f s\n", v.key.c_str(), (unsigned long long)sd, o.sweep.size(),
                             now() - t);
                value out = value::make_object();
                out.set("points", std::move(pv));
                return out;
            };
            const auto sweep_stored = recipes::run_jobs_resumable(
                n_sweep, std::size_t(o.jobs), sweep_key, sweep_store, sweep_one,
                {.fresh = o.fresh || o.fresh_sweep, .progress = true, .label = "actalign sweep", .validate = [&](const value& x) {
                     for (const auto& pt : o.sweep) (void)examples::rate_from_json(x.at("points").at(point_key(pt)));
                 }, .comm = &comm});
            if (!comm.is_root()) return examples::exit_ok;
            for (std::size_t vi = 0; vi < swept.size(); ++vi)
                for (int seed = 0; seed < o.seeds; ++seed) {
                    const value& x = sweep_stored[vi * std::size_t(o.seeds) + std::size_t(seed)];
                    const seed_result sr = seed_result_from_json(stored[std::size_t(std::find_if(vars.begin(), vars.end(), [&](const variant& w) {
                                                                                          return w.key == swept[vi].key;
                                                                                      }) - vars.begin()) * std::size_t(o.seeds) + std::size_t(seed)]);
                    for (const auto& pt : o.sweep) {
                        const sim::rate r = examples::rate_from_json(x.at("points").at(point_key(pt)));
                        if (pt.second == o.level && o.sweep_first == 0 && sr.per_axis.count(pt.first)) {
                            const sim::rate& st = sr.per_axis.at(pt.first);
                            VLAT_CHECK(st.successes == r.successes && st.n == r.n,
                                       "--sweep-levels: " << swept[vi].key << " seed " << seed + 1 << " " << point_key(pt) << " gives "
                                                          << sim::format_rate(r) << " from its checkpoint, the stored run "
                                                          << sim::format_rate(st) << ": the checkpoint is not that run's");
                        }
                        sweep_res[swept[vi].key][pt].add(r);
                    }
                }
        }

        // ---- tables ---------------------------------------------------------------------------
        std::string suites;
        for (auto s : o.suites) suites += (suites.empty() ? "" : " + ") + std::string(sim::suite_name(s));
        std::printf("## ActAlign in miniature (%s, %d tasks each, %d demos/task, %llu steps x batch %zu, seeds 1..%d, backbone %s)\n\n",
                    suites.c_str(), o.tasks, o.demos, (unsigned long long)o.steps, o.batch, o.seeds,
                    vlm ? ("from the mini-VLM " + vlm->key).c_str() : "from scratch");
        std::printf("### Alignment and decoder sharing (in-domain: init ids %d..%d of each task; out-of-domain: 8 axes at level %d, "
                    "%d inits/task)\n\n",
                    o.eval_first, o.eval_first + o.eval_inits - 1, o.level, o.axis_inits);
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& v : vars) {
                if (!v.in_ablation) continue;
                const auto& r = res[v.key];
                rows.push_back({v.label, v.cfg.align ? "yes" : "no", v.cfg.align ? (v.cfg.share_decoder ? "yes" : "no") : "-",
                                r.in_domain.cell(), r.in_domain.seed_cell(), r.in_domain.seeds_cell(), r.ood.cell(), r.ood.seed_cell(),
                                r.ood.seeds_cell(), recipes::fixed(r.flow_loss, 4), v.cfg.align ? recipes::fixed(r.align_loss, 4) : "-"});
            }
            std::printf("%s\n", recipes::markdown_table({"variant", "L_align", "shared decoder", "in-domain SR [95% CI]",
                                                          "seed mean [t95]", "per seed %", "out-of-domain SR [95% CI]",
                                                          "seed mean [t95]", "per seed %", "L_flow", "L_align"},
                                                         rows)
                                    .c_str());
        }
        std::printf("### Success per perturbation axis (level %d)\n\n", o.level);
        {
            std::vector<std::string> header = {"axis"};
            for (const auto& v : vars)
                if (v.in_ablation) {
                    header.push_back(v.label);
                    header.push_back("seed mean [t95]");
                }
            std::vector<std::vector<std::string>> rows;
            for (const auto& [ax, specs] : axis_specs) {
                std::vector<std::string> row = {std::string(sim::axis_name(ax))};
                for (const auto& v : vars)
                    if (v.in_ablation) {
                        row.push_back(res[v.key].per_axis[ax].cell());
                        row.push_back(res[v.key].per_axis[ax].seed_cell());
                    }
                rows.push_back(std::move(row));
            }
            std::vector<std::string> clean = {"clean (in-domain)"};
            for (const auto& v : vars)
                if (v.in_ablation) {
                    clean.push_back(res[v.key].in_domain.cell());
                    clean.push_back(res[v.key].in_domain.seed_cell());
                }
            rows.push_back(std::move(clean));
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        // Out-of-domain success as a fraction of the variant's own in-domain success: what a
        // variant keeps under a perturbation, apart from how well it does without one.
        const auto ratio = [](const recipes::pooled_rate& ood, const recipes::pooled_rate& in) {
            return in.p() > 0 ? recipes::fixed(ood.p() / in.p(), 2) + "x" : std::string("-");
        };
        std::printf("### Out-of-domain success relative to in-domain success (level %d; pooled rate / the variant's pooled in-domain rate)\n\n",
                    o.level);
        {
            std::vector<std::string> header = {"axis"};
            for (const auto& v : swept) header.push_back(v.label);
            std::vector<std::vector<std::string>> rows;
            for (const auto& [ax, specs] : axis_specs) {
                std::vector<std::string> row = {std::string(sim::axis_name(ax))};
                for (const auto& v : swept) row.push_back(ratio(res[v.key].per_axis[ax], res[v.key].in_domain));
                rows.push_back(std::move(row));
            }
            std::vector<std::string> all = {"all 8 axes"};
            for (const auto& v : swept) all.push_back(ratio(res[v.key].ood, res[v.key].in_domain));
            rows.push_back(std::move(all));
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        if (!sweep_res.empty()) {
            std::printf("### Success per axis and level (from the stored checkpoints; init ids %d..%d of each task; rel = / in-domain; "
                        "rel clean = / the clean rate of the same ids; band = the flow policy's pooled rate in 20-70%%)\n\n",
                        o.sweep_first, o.sweep_first + o.axis_inits - 1);
            std::vector<std::string> header = {"axis", "level"};
            for (const auto& v : swept) {
                header.push_back(v.label);
                header.push_back("seed mean [t95]");
                header.push_back("rel");
                header.push_back("rel clean");
            }
            header.push_back("band");
            std::vector<std::vector<std::string>> rows;
            for (const auto& pt : o.sweep) {
                std::vector<std::string> row = {std::string(sim::axis_name(pt.first)), std::to_string(pt.second)};
                for (const auto& v : swept) {
                    auto& r = sweep_res[v.key][pt];
                    row.push_back(r.cell());
                    row.push_back(r.seed_cell());
                    row.push_back(ratio(r, res[v.key].in_domain));
                    row.push_back(ratio(r, sweep_res[v.key][{sim::axis::none, 0}]));
                }
                const auto it = sweep_res.find("flow");
                const double pf = it != sweep_res.end() ? it->second[pt].p() : -1;
                row.push_back(pf < 0 ? "-" : (pf >= 0.2 && pf <= 0.7 ? "yes" : "no"));
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        if (!o.quick) {
            std::printf("### Loss weight lambda\n\n");
            std::vector<std::vector<std::string>> rows;
            for (const auto& v : vars) {
                if (!v.cfg.align || !v.cfg.share_decoder) continue;
                const auto& r = res[v.key];
                rows.push_back({recipes::fixed(v.cfg.lambda, 1), r.in_domain.cell(), r.in_domain.seed_cell(), r.ood.cell(),
                                r.ood.seed_cell(), r.ood.seeds_cell(), recipes::fixed(r.align_loss, 4)});
            }
            std::printf("%s\n", recipes::markdown_table({"lambda", "in-domain SR [95% CI]", "seed mean [t95]", "out-of-domain SR [95% CI]",
                                                          "seed mean [t95]", "per seed %", "L_align"},
                                                         rows)
                                    .c_str());
        }
        std::printf("### CLS states: 5-nearest-neighbour label agreement (seed 1; projections in %s/pca_*.svg)\n\n", o.out.c_str());
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& v : vars)
                if (v.in_ablation)
                    rows.push_back({v.label, recipes::fixed(100 * res[v.key].knn_object, 1) + "%",
                                    recipes::fixed(100 * res[v.key].knn_action, 1) + "%"});
            std::printf("%s\n", recipes::markdown_table({"variant", "same object", "same action pattern"}, rows).c_str());
        }
        double train_s = 0, eval_s = 0;
        for (auto& [k, r] : res) {
            train_s += r.train_seconds;
            eval_s += r.eval_seconds;
        }
        std::printf("training %.0f s, evaluation %.0f s in all\n", train_s, eval_s);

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
            cfg.set("axis_inits", value::make_number(std::uint64_t(o.axis_inits)));
            cfg.set("level", value::make_number(std::uint64_t(o.level)));
            cfg.set("seeds", value::make_number(std::uint64_t(o.seeds)));
            cfg.set("backbone", value::make_string(vlm ? "mini_vlm-" + vlm->key : std::string("scratch")));
            if (!o.sweep.empty()) cfg.set("sweep_first_init", value::make_number(std::uint64_t(o.sweep_first)));
            value sl = value::make_array();
            for (auto s : o.suites) sl.push_back(value::make_string(std::string(sim::suite_name(s))));
            cfg.set("suites", std::move(sl));
            root.set("config", std::move(cfg));
            value vs = value::make_object();
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                value x = value::make_object();
                x.set("label", value::make_string(v.label));
                x.set("align", value::make_bool(v.cfg.align));
                x.set("share_decoder", value::make_bool(v.cfg.share_decoder));
                x.set("lambda", value::make_number(double(v.cfg.lambda)));
                x.set("in_domain", r.in_domain.to_json());
                if (r.ood.n) x.set("out_of_domain", r.ood.to_json());
                value pa = value::make_object();
                for (const auto& [ax, pr] : r.per_axis) pa.set(std::string(sim::axis_name(ax)), pr.to_json());
                x.set("per_axis", std::move(pa));
                x.set("flow_loss", value::make_number(r.flow_loss));
                x.set("align_loss", value::make_number(r.align_loss));
                x.set("knn_object", value::make_number(r.knn_object));
                x.set("knn_action", value::make_number(r.knn_action));
                x.set("train_seconds", value::make_number(r.train_seconds));
                x.set("eval_seconds", value::make_number(r.eval_seconds));
                if (const auto it = sweep_res.find(v.key); it != sweep_res.end()) {
                    value sw = value::make_object();
                    for (auto& [pt, pr] : it->second) sw.set(point_key(pt), pr.to_json());
                    x.set("sweep", std::move(sw));
                }
                vs.set(v.key, std::move(x));
            }
            root.set("variants", std::move(vs));
            const std::string text = root.dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        if (o.min_success >= 0)
            for (const auto& v : vars)
                if (v.cfg.align && v.cfg.share_decoder && res[v.key].in_domain.p() < o.min_success) {
                    std::fprintf(stderr, "actalign: %s in-domain success %.3f is below --min-success %.3f\n", v.key.c_str(),
                                 res[v.key].in_domain.p(), o.min_success);
                    return examples::exit_below_min_success;
                }
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "actalign: %s\n", e.what());
        return 1;
    }
}
