// anchor_align -- Anchor-and-Align against its baselines in miniature: LoRA finetuning of a
// VQA-pretrained backbone into an L1-regression chunk policy; success in distribution, under the
// LIBERO-PRO axes and the LIBERO-Plus axes; CKA per layer to the pretrained backbone; ridge-probe
// R^2 per layer; VQA accuracy over finetuning steps (the erosion curve); the ACL diagnostic.
//
//   anchor_align [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N] [--demos N]
//                [--steps N] [--batch N] [--lr X] [--norm q01_q99|mean_std] [--eval-inits N] [--eval-first N]
//                [--axis-inits N] [--level L] [--pretrained PATH] [--cache DIR] [--pretrain-steps N]
//                [--vqa-inits N] [--lambda-anchor X] [--lambda-align X] [--threads N] [--jobs N]
//                [--only KEY[,KEY...]] [--out DIR] [--fresh] [--json FILE] [--min-success P]
//
// Backbone: the shared pretrained mini-VLM (recipes/pretrained.hpp: policies::tiny_vlm, D = 128,
// 4 heads, MLP 512, 3 blocks, 64x64 agentview + wrist in 16x16 patches, proprio, a 20-word text
// slot, one CLS query: 54 tokens), read from the cache in --cache DIR (default $VLAT_CACHE_DIR,
// else <build>/vlat_cache) or pretrained into it on first use; --pretrain-steps and --vqa-inits
// change its recipe (another cache file), --pretrained PATH loads a checkpoint of this config
// (save_pretrained_backbone) instead. The policy: the same backbone with LoRA rank 16, alpha 32 on
// every block linear (the paper's rank 64 is for width 896; 16 keeps the same rank-to-width ratio
// order at D = 128), and an L1 regression head over a chunk of C = 16 actions on the action-head
// study's trunk (16 learned queries cross-attending over all 54 tokens through 2 blocks, width 128).
// Variants (keys): action_only, anchor, align, anchor_align, frozen, ki (knowledge insulation:
// stop-gradient from the action loss, VQA co-training on the adapters with batches of 8 questions).
// Finetuning: --steps x --batch (6000 x 16; 100 x 8 with --quick), AdamW lr 1e-3, no weight decay,
// warmup 5%, cosine to 5%, clip 1, EMA 0.999 (the deployed weights); actions and proprio
// normalized by --norm (mean_std by default). VQA accuracy on the mini-VLM's held-out questions is
// measured at 5 points (3 with --quick): on the live weights during finetuning, and on the
// deployed (EMA) weights at the last step.
// Training set: the first --tasks tasks of each --suite (task 0 of libero_spatial and
// libero_object by default; libero_spatial only with --quick), --demos demonstrations per task
// (init ids 50..). Held-out: the next 3 (1 with --quick) demonstration init ids, for the probes,
// CKA and the ACL diagnostic. Evaluation (temporal ensembling over chunks, replanning every step
// as the other recipes do): init ids eval-first .. eval-first + eval-inits - 1 clean (default
// 10..19; ids 0..9 are for choosing defaults, --eval-first 0); each PRO axis
// (rephrase, object_swap, position_swap) and each of the eight LIBERO-Plus axes at --level on
// init ids 0..axis-inits-1. Rates are pooled over seeds with Wilson 95% intervals.
// --jobs N (default 2) runs N (variant, seed) finetunings at once, each on one kernel thread and
// one evaluation thread; --jobs 1 runs them one after another on --threads threads (default 2;
// pretraining always uses --threads). Kernels give the same bits at any thread count, so the
// tables do not depend on --jobs or --threads; only the times do.
// Each finished (variant, seed) run is stored as DIR/runs/<variant>_seed<k>.json (recipes::run_store)
// under a fingerprint of the settings that shape it (the mini-VLM among them), so running the
// same command again resumes: only the runs that are missing, or were stored under other
// settings, are finetuned, evaluated and analysed (an interrupted run restarts from step 0).
// --fresh ignores the stored runs and recomputes all.
// Under mpiexec (a build with MPI, examples/common/comm.hpp) the missing runs are spread over the
// ranks (recipes/runs.hpp); rank 0 prints the tables and writes the files.
// Files in DIR (default anchor_align_out): runs/<variant>_seed<k>.json; vqa_over_steps.svg,
// cka.svg, probe.svg, success.svg (drawn from the pooled numbers on every call, resumed or not);
// --json FILE: every number of the tables. --min-success P exits with 3 when the action-only
// baseline's clean success is below P.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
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
#include "vlat/analysis/acl.hpp"
#include "vlat/analysis/cka.hpp"
#include "vlat/analysis/probe.hpp"
#include "vlat/heads/action_trunk.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/anchor_align.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/recipes/vqa.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/log_plot.hpp"
#include "vlat/train/ema.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/schedule.hpp"

namespace {
using namespace vlat;
using io::json::value;

constexpr std::size_t D = 128, C = 16, A = 7, L = 20, NB = 3, patch = 16, W = 128;
constexpr lora_config lora{.rank = 16, .alpha = 32};
using pre_cfg = policies::tiny_vlm_config;  // the shared pretrained mini-VLM
using bb_cfg = policies::backbone_config<D, 4, 4 * D, NB, L, 1, 1, true, false, gelu_erf, 64, patch, 8, lora>;
static_assert(std::is_same_v<pre_cfg, policies::backbone_config<D, 4, 4 * D, NB, L, 1, 1, true, false, gelu_erf, 64, patch, 8>>,
              "anchor_align: the LoRA backbone must be the mini-VLM's config plus adapters");
using pre_t = policies::backbone<pre_cfg>;
using bb_t = policies::backbone<bb_cfg>;
// The action-head study's L1 head: learned queries on the attention trunk, a two-layer GELU decoder.
using head_t = heads::regression_head<D, C, A, W, mlp<W, 2 * W, A, gelu_erf>, heads::attention_trunk_of<4, 4 * W, 2>>;
using policy_t = policies::policy<bb_t, head_t>;
using model_t = recipes::anchor_align<policy_t>;
using mode = recipes::anchor_align_mode;

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct options {
    bool quick = false;
    int seeds = 3;
    std::vector<sim::suite> suites;
    int tasks = 1, demos = 0, eval_inits = 0, eval_first = 10, axis_inits = 0, level = 2, threads = 2, vqa_inits = 0, jobs = 2;
    std::uint64_t steps = 0, pretrain_steps = 0;  // pretrain_steps, vqa_inits: 0 = the mini-VLM recipe's
    std::size_t batch = 0;
    double lr = 1e-3, lambda_anchor = 1.0, lambda_align = 0.1, min_success = -1;
    policies::norm_mode norm = policies::norm_mode::mean_std;
    std::string out = "anchor_align_out", json, pretrained, cache = examples::default_cache_dir();
    std::vector<std::string> only;
    bool fresh = false;  // ignore the runs stored in out/runs/
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    examples::usage_exit("anchor_align", why,
                        "usage: anchor_align [--quick] [--seeds N] [--suite spatial|object|goal|10]... [--tasks N]\n"
                        "  [--demos N] [--steps N] [--batch N] [--lr X] [--norm q01_q99|mean_std] [--eval-inits N] [--eval-first N]\n"
                        "  [--axis-inits N] [--level 1..5] [--pretrained PATH] [--cache DIR] [--pretrain-steps N] [--vqa-inits N]\n"
                        "  [--lambda-anchor X] [--lambda-align X] [--threads N] [--jobs N] [--only KEY[,KEY...]] [--out DIR]\n"
                        "  [--fresh] [--json FILE] [--min-success P]\n"
                        "  variant keys: action_only, anchor, align, anchor_align, frozen, ki\n"
                        "  flags: docs/recipes/anchor_align.md\n");
}

options parse(int argc, char** argv) {
    options o;
    examples::flag_table flags(usage);
    examples::recipe_flags(flags, o);
    std::string norm = "mean_std";
    flags.text("--pretrained", o.pretrained)
        .text("--cache", o.cache)
        .text("--norm", norm)
        .number("--eval-first", o.eval_first)
        .number("--vqa-inits", o.vqa_inits)
        .number("--lambda-anchor", o.lambda_anchor)
        .number("--lambda-align", o.lambda_align)
        .toggle("--fresh", o.fresh)
        .parse(argc, argv);
    examples::default_suites(o.suites, o.quick);
    if (norm == "mean_std")
        o.norm = policies::norm_mode::mean_std;
    else if (norm == "q01_q99")
        o.norm = policies::norm_mode::q01_q99;
    else
        usage("--norm: '" + norm + "' is neither q01_q99 nor mean_std");
    if (o.demos == 0) o.demos = o.quick ? 8 : 45;
    if (o.steps == 0) o.steps = o.quick ? 100 : 6000;
    if (o.batch == 0) o.batch = o.quick ? 8 : 16;
    if (o.eval_inits == 0) o.eval_inits = o.quick ? 2 : 10;
    if (o.axis_inits == 0) o.axis_inits = o.quick ? 1 : 2;
    if (o.quick && o.seeds == 3) o.seeds = 1;
    if (!examples::counts_in_range(o.seeds, o.tasks, o.demos, o.eval_inits, 45) || o.axis_inits < 1 || o.axis_inits > sim::demo_pool_begin || o.level < 1 ||
        o.level > 5 || o.threads < 1 || o.jobs < 1 || o.batch < 1 || o.steps < 20 || (o.pretrain_steps != 0 && o.pretrain_steps < 20) ||
        o.vqa_inits < 0 || o.vqa_inits > 50)
        usage("an option is out of range (tasks 1..10, demos 1..45, inits 1..50, level 1..5, steps >= 20, pretrain-steps >= 20, "
              "vqa-inits 1..50, seeds/threads/jobs/batch >= 1)");
    examples::check_eval_window(o.eval_first, o.eval_inits, usage);
    return o;
}

struct variant {
    std::string key, label;
    mode m;
};

std::vector<variant> variants(const std::vector<std::string>& only) {
    std::vector<variant> v = {{"action_only", "action-only (LoRA + head)", mode::action_only},
                              {"anchor", "anchor only", mode::anchor},
                              {"align", "align only", mode::align},
                              {"anchor_align", "Anchor-and-Align", mode::anchor_align},
                              {"frozen", "frozen backbone (head only)", mode::frozen},
                              {"ki", "knowledge insulation", mode::knowledge_insulation}};
    if (only.empty()) return v;
    std::vector<variant> picked;
    for (const auto& k : only) {
        const auto it = std::find_if(v.begin(), v.end(), [&](const variant& x) { return x.key == k; });
        if (it == v.end()) usage("--only: unknown variant '" + k + "'");
        picked.push_back(*it);
    }
    return picked;
}

// Expert demonstrations of one task on init ids [begin, end), rendered, no-op steps dropped
// (sim::record_demos' rules, for one task instead of a whole suite).
sim::dataset task_demos(sim::suite s, int task, int begin, int end) {
    sim::dataset d;
    sim::observer ob;
    const sim::visual_settings vs{};
    const sim::task_def& t = sim::get_task(s, task);
    for (int id = begin; id < end; ++id) {
        sim::world w;
        sim::make_init_state(w, t, id);
        sim::scripted_expert ex(t, w, sim::expert_options::demo(sim::init_seed(s, task, id, 0xD3)));
        sim::episode_record ep;
        ep.suite = int(s);
        ep.task = task;
        ep.init_id = id;
        ep.language = t.language;
        sim::action prev{};
        bool has_prev = false;
        for (int step = 0; step < sim::suite_max_steps(s); ++step) {
            const sim::action a = ex.act(w);
            if (sim::is_noop(a, has_prev ? &prev : nullptr)) continue;
            ep.proprio.push_back(w.proprio());
            sim::rgb_image ag, wr;
            ob.render(w, vs, ag, wr);
            ep.agentview.push_back(std::move(ag));
            ep.wrist.push_back(std::move(wr));
            ep.actions.push_back(a);
            prev = a;
            has_prev = true;
            if (w.step(a).success) {
                ep.success = true;
                break;
            }
        }
        d.episodes.push_back(std::move(ep));
    }
    return d;
}

// (episode, step) of every demo_set sample, in the set's order.
std::vector<std::pair<std::size_t, std::size_t>> sample_refs(const sim::dataset& d) {
    std::vector<std::pair<std::size_t, std::size_t>> v;
    for (std::size_t e = 0; e < d.episodes.size(); ++e)
        for (std::size_t t = 0; t < d.episodes[e].actions.size(); ++t) v.push_back({e, t});
    return v;
}

// Per-layer features of a fixed sample list: text-token rows (CKA) and mean-pooled vision + text
// rows (probes), h_0 .. h_N; the discretized action at t (7 values, 256 bins on [-1, 1] of the
// normalized action) as the probe target.
struct features {
    std::array<std::vector<float>, NB + 1> text;     // (n_text_rows, D)
    std::array<std::vector<double>, NB + 1> pooled;  // (n, D)
    std::vector<double> target;                      // (n, 7)
    std::size_t n = 0;
};

features extract(model_t& m, const sim::dataset& d, const std::vector<std::size_t>& picks, bool adapters) {
    const policies::demo_set<policy_t> set(d, m.policy, {.shift = 0});
    features f;
    f.n = picks.size();
    constexpr auto lay = bb_t::layout();
    policy_t::batch b;
    workspace ws;
    rng r(0);
    m.policy.backbone.set_adapters_enabled(adapters);
    const std::size_t Bm = 32;
    for (std::size_t s = 0; s < picks.size(); s += Bm) {
        const std::size_t nb = std::min(Bm, picks.size() - s);
        b.resize(nb);
        for (std::size_t j = 0; j < nb; ++j) set.fill(b, j, picks[s + j], r);
        ws.reset();
        bb_t::cache c;
        m.policy.backbone.forward(m.policy.backbone_input(b), c, ws);
        const auto mask = model_t::anchor_mask(b);
        for (std::size_t l = 0; l <= NB; ++l) {
            const auto h = bb_t::hidden(c, l);
            for (std::size_t j = 0; j < nb; ++j) {
                std::array<double, D> pool{};
                std::size_t cnt = 0;
                for (std::size_t t = 0; t < bb_t::T; ++t) {
                    const std::size_t row = bb_t::row(j, t);
                    if (!mask[row]) continue;
                    ++cnt;
                    for (std::size_t k = 0; k < D; ++k) pool[k] += h(row, k);
                    if (lay.text.contains(t)) f.text[l].insert(f.text[l].end(), h.row(row), h.row(row) + D);
                }
                for (std::size_t k = 0; k < D; ++k) f.pooled[l].push_back(pool[k] / double(cnt));
            }
        }
        for (std::size_t j = 0; j < nb; ++j)
            for (std::size_t k = 0; k < A; ++k) {
                const double a = std::clamp(double(b.actions[j * C * A + k]), -1.0, 1.0);
                f.target.push_back(std::min(255.0, std::floor((a + 1.0) / 2.0 * 256.0)));
            }
    }
    m.policy.backbone.set_adapters_enabled(true);
    return f;
}

// The ACL diagnostic's counts: `phase` asks every sample its phase's question (analysis/acl.hpp)
// in place of the instruction; `instruction` reads the direction word where L_align reads it (the
// pre-action token of the instruction), on the direction-phase samples.
struct acl_result {
    analysis::acl_counts phase, instruction;
};

// ACL diagnostic over every second step of the held-out demonstrations.
acl_result acl_diagnostic(model_t& m, const sim::dataset& d) {
    const policies::demo_set<policy_t> set(d, m.policy, {.shift = 0});
    const auto refs = sample_refs(d);
    // The completion question names the episode's goal as the VQA task_done question does.
    std::vector<std::string> goal(d.episodes.size());
    {
        sim::world w;
        for (std::size_t e = 0; e < d.episodes.size(); ++e) {
            const auto& ep = d.episodes[e];
            sim::make_init_state(w, sim::get_task(sim::suite(ep.suite), ep.task), ep.init_id);
            goal[e] = sim::vocab::goal_phrase(w);
        }
    }
    std::vector<std::size_t> picks;
    std::vector<int> phase;
    for (std::size_t i = 0; i < refs.size(); i += 2) {
        const auto [e, t] = refs[i];
        const auto& ep = d.episodes[e];
        std::array<float, C * A> chunk{};
        std::vector<float> grip;
        for (std::size_t c = 0; c < C; ++c) {
            const bool in = t + c < ep.actions.size();
            const auto& a = ep.actions[in ? t + c : ep.actions.size() - 1];
            for (std::size_t k = 0; k < A; ++k) chunk[c * A + k] = in || k + 1 == A ? a[k] : 0.f;
            if (in) grip.push_back(a[6]);
        }
        const int p = analysis::acl_phase_of(t, ep.actions.size(), chunk, grip, A, m.cfg.acl);
        if (p < 0) continue;
        picks.push_back(i);
        phase.push_back(p);
    }
    const auto dir_ids = m.direction_ids();
    const std::array<int, 2> yn_ids{int(m.policy.tokenizer.id("yes", true)), int(m.policy.tokenizer.id("no", true))};
    const auto candidates = [&](analysis::acl_phase ph) {
        return analysis::acl_words(ph).size() == dir_ids.size() ? std::span<const int>(dir_ids) : std::span<const int>(yn_ids);
    };
    acl_result out;
    policy_t::batch b, q;
    workspace ws;
    rng r(0);
    const std::size_t Bm = 32;
    std::vector<float> pred;
    std::vector<std::span<const int>> cand;
    for (std::size_t s = 0; s < picks.size(); s += Bm) {
        const std::size_t nb = std::min(Bm, picks.size() - s);
        b.resize(nb);
        for (std::size_t j = 0; j < nb; ++j) set.fill(b, j, picks[s + j], r);
        ws.reset();
        pred.assign(nb * C * A, 0.f);
        m.policy.predict(b, {pred.data(), nb * C}, ws, r);
        const auto lang_instr = m.language_words(b, dir_ids, ws);
        q = b;
        cand.clear();
        for (std::size_t j = 0; j < nb; ++j) {
            const auto ph = analysis::acl_phase(phase[s + j]);
            m.set_text(q, j, analysis::acl_question(ph, goal[refs[picks[s + j]].first]));
            cand.push_back(candidates(ph));
        }
        const auto lang = m.language_answers(q, cand, ws);
        for (std::size_t j = 0; j < nb; ++j) {
            const auto ph = analysis::acl_phase(phase[s + j]);
            const auto truth_chunk = m.raw_chunk(b, j);
            std::array<float, C * A> pc{};
            for (std::size_t c = 0; c < C; ++c)
                for (std::size_t k = 0; k < A; ++k) pc[c * A + k] = m.policy.action_norm.unnormalize(pred[(j * C + c) * A + k], k);
            const int truth = analysis::acl_label(ph, truth_chunk, A, m.cfg.acl);
            const int act = analysis::acl_label(ph, pc, A, m.cfg.acl);
            out.phase.add(ph, truth, lang[j], act);
            if (ph == analysis::acl_phase::direction) out.instruction.add(ph, truth, lang_instr[j], act);
        }
    }
    return out;
}

// The perturbation axes a run is evaluated on: the three LIBERO-PRO axes (level 1), then the
// eight LIBERO-Plus axes (at --level).
constexpr std::array<sim::axis, 3> pro_eval_axes{sim::axis::language_rephrase, sim::axis::object_swap, sim::axis::position_swap};
bool is_pro(sim::axis ax) { return std::find(pro_eval_axes.begin(), pro_eval_axes.end(), ax) != pro_eval_axes.end(); }
constexpr auto eval_axes = [] {
    std::array<sim::axis, pro_eval_axes.size() + sim::plus_axes.size()> a{};
    std::size_t i = 0;
    for (auto ax : pro_eval_axes) a[i++] = ax;
    for (auto ax : sim::plus_axes) a[i++] = ax;
    return a;
}();

// One (variant, seed) run's numbers, pooled into run_result in (variant, seed) order.
struct seed_result {
    sim::rate in_domain, pro, plus;
    std::map<sim::axis, sim::rate> per_axis;
    std::array<double, NB + 1> cka{}, probe{}, probe_anchor{};
    std::vector<std::pair<std::uint64_t, double>> curve;  // (finetuning step, held-out VQA accuracy)
    acl_result acl;
    double action_loss = 0, anchor_loss = 0, align_loss = 0, align_acc = 0, vqa_loss = 0;  // last 10% of steps
    double train_seconds = 0, eval_seconds = 0, analysis_seconds = 0;
};

// ACL counts as stored: per phase n, the three hit counts, and the label / answer histograms.
value acl_to_json(const analysis::acl_counts& a) {
    value acl = value::make_object();
    const auto words = [](const std::array<std::size_t, analysis::acl_counts::max_words>& h) {
        value x = value::make_array();
        for (auto c : h) x.push_back(value::make_number(std::uint64_t(c)));
        return x;
    };
    for (auto ph : analysis::all_acl_phases) {
        const auto p = std::size_t(ph);
        value e = value::make_object();
        e.set("n", value::make_number(std::uint64_t(a.n[p])));
        e.set("language", value::make_number(std::uint64_t(a.language[p])));
        e.set("action", value::make_number(std::uint64_t(a.action[p])));
        e.set("aligned", value::make_number(std::uint64_t(a.aligned[p])));
        e.set("truth_words", words(a.truth_words[p]));
        e.set("language_words", words(a.language_words[p]));
        acl.set(std::string(analysis::acl_phase_name(ph)), std::move(e));
    }
    return acl;
}
analysis::acl_counts acl_from_json(const value& x) {
    analysis::acl_counts a;
    const auto words = [](const value& v, std::array<std::size_t, analysis::acl_counts::max_words>& h) {
        const auto& arr = v.as_array();
        VLAT_CHECK(arr.size() == h.size(), arr.size() << " words, expected " << h.size());
        for (std::size_t w = 0; w < h.size(); ++w) h[w] = std::size_t(arr[w].as_u64());
    };
    for (auto ph : analysis::all_acl_phases) {
        const auto p = std::size_t(ph);
        const value& e = x.at(analysis::acl_phase_name(ph));
        a.n[p] = std::size_t(e.at("n").as_u64());
        a.language[p] = std::size_t(e.at("language").as_u64());
        a.action[p] = std::size_t(e.at("action").as_u64());
        a.aligned[p] = std::size_t(e.at("aligned").as_u64());
        words(e.at("truth_words"), a.truth_words[p]);
        words(e.at("language_words"), a.language_words[p]);
    }
    return a;
}

// A run as stored in DIR/runs/ (doubles round-trip exactly through the shortest decimal text, so
// a resumed run pools to the same tables as a computed one).
value to_json(const seed_result& sr) {
    value o = value::make_object();
    o.set("in_domain", examples::rate_to_json(sr.in_domain));
    o.set("libero_pro", examples::rate_to_json(sr.pro));
    o.set("libero_plus", examples::rate_to_json(sr.plus));
    value pa = value::make_object();
    for (const auto& [ax, r] : sr.per_axis) pa.set(std::string(sim::axis_name(ax)), examples::rate_to_json(r));
    o.set("per_axis", std::move(pa));
    auto layers = [](const std::array<double, NB + 1>& a) {
        value x = value::make_array();
        for (double d : a) x.push_back(value::make_number(d));
        return x;
    };
    o.set("cka_per_layer", layers(sr.cka));
    o.set("probe_r2_per_layer", layers(sr.probe));
    o.set("probe_r2_pretrained_per_layer", layers(sr.probe_anchor));
    value vc = value::make_array();
    for (const auto& [st, acc] : sr.curve) {
        value e = value::make_object();
        e.set("step", value::make_number(st));
        e.set("accuracy", value::make_number(acc));
        vc.push_back(std::move(e));
    }
    o.set("vqa_over_steps", std::move(vc));
    o.set("acl_counts", acl_to_json(sr.acl.phase));
    o.set("acl_instruction_counts", acl_to_json(sr.acl.instruction));
    o.set("action_loss", value::make_number(sr.action_loss));
    o.set("anchor_loss", value::make_number(sr.anchor_loss));
    o.set("align_loss", value::make_number(sr.align_loss));
    o.set("align_train_accuracy", value::make_number(sr.align_acc));
    o.set("vqa_loss", value::make_number(sr.vqa_loss));
    o.set("train_seconds", value::make_number(sr.train_seconds));
    o.set("eval_seconds", value::make_number(sr.eval_seconds));
    o.set("analysis_seconds", value::make_number(sr.analysis_seconds));
    return o;
}

// The member `name` of a stored run (or of its object `where`) read by f; a missing member or
// one of the wrong shape throws an error that names it.
template <class F>
auto member(const value& v, const std::string& name, F&& f, const std::string& where = "") {
    const value* x = v.find(name);
    VLAT_CHECK(x != nullptr, "stored run lacks '" << where << name << "'");
    try {
        return f(*x);
    } catch (const std::exception& e) {
        throw vlat::error("stored run: '" + where + name + "': " + e.what());
    }
}

// The inverse of to_json; checks the shape as well: every axis of eval_axes and no other, NB + 1
// layers per array, the VQA curve at curve_steps, every ACL phase.
seed_result seed_result_from_json(const value& v, const std::vector<std::uint64_t>& curve_steps) {
    seed_result sr;
    const auto rate = [](const value& x) { return examples::rate_from_json(x); };
    const auto number = [](const value& x) { return x.as_double(); };
    sr.in_domain = member(v, "in_domain", rate);
    sr.pro = member(v, "libero_pro", rate);
    sr.plus = member(v, "libero_plus", rate);
    const value* pa = v.find("per_axis");
    VLAT_CHECK(pa != nullptr && pa->is_object(), "stored run lacks the object 'per_axis'");
    for (sim::axis ax : eval_axes) sr.per_axis[ax] = member(*pa, std::string(sim::axis_name(ax)), rate, "per_axis.");
    VLAT_CHECK(pa->as_object().size() == sr.per_axis.size(),
               "stored run: 'per_axis' has " << pa->as_object().size() << " axes, expected " << sr.per_axis.size());
    auto layers = [&](const std::string& name, std::array<double, NB + 1>& out) {
        member(v, name, [&](const value& x) {
            const auto& a = x.as_array();
            VLAT_CHECK(a.size() == NB + 1, a.size() << " layers, expected " << NB + 1);
            for (std::size_t l = 0; l <= NB; ++l) out[l] = a[l].as_double();
            return 0;
        });
    };
    layers("cka_per_layer", sr.cka);
    layers("probe_r2_per_layer", sr.probe);
    layers("probe_r2_pretrained_per_layer", sr.probe_anchor);
    member(v, "vqa_over_steps", [&](const value& x) {
        const auto& a = x.as_array();
        VLAT_CHECK(a.size() == curve_steps.size(), a.size() << " points, expected " << curve_steps.size());
        for (std::size_t i = 0; i < a.size(); ++i) {
            const std::uint64_t st = a[i].at("step").as_u64();
            VLAT_CHECK(st == curve_steps[i], "point " << i << " is at step " << st << ", expected " << curve_steps[i]);
            sr.curve.push_back({st, a[i].at("accuracy").as_double()});
        }
        return 0;
    });
    sr.acl.phase = member(v, "acl_counts", acl_from_json);
    sr.acl.instruction = member(v, "acl_instruction_counts", acl_from_json);
    sr.action_loss = member(v, "action_loss", number);
    sr.anchor_loss = member(v, "anchor_loss", number);
    sr.align_loss = member(v, "align_loss", number);
    sr.align_acc = member(v, "align_train_accuracy", number);
    sr.vqa_loss = member(v, "vqa_loss", number);
    sr.train_seconds = member(v, "train_seconds", number);
    sr.eval_seconds = member(v, "eval_seconds", number);
    sr.analysis_seconds = member(v, "analysis_seconds", number);
    return sr;
}

// Everything that shapes a (variant, seed) run's result except its key: the stored runs count
// only under an equal fingerprint. `backbone` names the pretrained backbone the runs start from
// (the mini-VLM's cache key, or a loaded checkpoint's weights and vocabulary); the mini-VLM recipe
// also names the VQA scenes of the erosion curve and of knowledge insulation. --seeds, --only,
// --threads, --jobs, --cache, --json and --min-success do not change a run (kernels give the same
// bits at any thread count). Bump the format when a run computes something else or is stored
// differently.
value run_fingerprint(const options& o, const recipes::mini_vlm_recipe& rec, value backbone) {
    value c = examples::recipe_fingerprint("anchor_align", 2, o);
    c.set("axis_inits", value::make_number(std::uint64_t(o.axis_inits)));
    c.set("level", value::make_number(std::uint64_t(o.level)));
    c.set("normalization", value::make_string(policies::norm_mode_name(o.norm)));
    c.set("lambda_anchor", value::make_number(o.lambda_anchor));
    c.set("lambda_align", value::make_number(o.lambda_align));
    c.set("mini_vlm_recipe", rec.to_json());
    c.set("backbone", std::move(backbone));
    value vs = value::make_object();
    for (const auto& v : variants({})) vs.set(v.key, value::make_string(std::string(recipes::anchor_align_mode_name(v.m))));
    c.set("variants", std::move(vs));
    return c;
}

struct run_result {
    recipes::pooled_rate in_domain, pro, plus;
    std::map<sim::axis, recipes::pooled_rate> per_axis;
    std::array<double, NB + 1> cka{}, probe{}, probe_anchor{};  // averaged over seeds
    std::vector<std::pair<std::uint64_t, double>> vqa_curve;      // (step, accuracy averaged over seeds)
    acl_result acl;                                                // pooled over seeds
    double action_loss = 0, anchor_loss = 0, align_loss = 0, align_acc = 0, vqa_loss = 0;  // last 10% of steps, seed mean
    double train_seconds = 0, eval_seconds = 0, analysis_seconds = 0;
};

std::string pct(double x) { return recipes::fixed(100 * x, 1) + "%"; }

std::string acl_cell(std::size_t hit, std::size_t n) {
    if (!n) return "-";
    return sim::format_rate({int(hit), int(n), 0});
}

}  // namespace

int main(int argc, char** argv) {
    const options o = parse(argc, argv);
    try {
        examples::launch run(argc, argv);
        train::communicator& comm = run.comm();
        const double t_start = now();
        std::filesystem::create_directories(o.out);
        kernels::set_default_threads(std::size_t(o.threads));
        policies::word_tokenizer tok = policies::world_tokenizer();

        // ---- the pretrained backbone and its VQA sets ---------------------------------------------
        // The mini-VLM recipe names the VQA scenes: knowledge insulation co-trains on its training
        // questions, the erosion curve asks its held-out questions again.
        recipes::mini_vlm_recipe rec = o.quick ? recipes::mini_vlm_recipe::quick() : recipes::mini_vlm_recipe{};
        if (o.pretrain_steps) rec.steps = o.pretrain_steps;
        if (o.vqa_inits) rec.train_inits = o.vqa_inits;
        pre_t pre;
        std::string pre_source;
        value backbone_id = value::make_object();  // which backbone the runs start from (in the run fingerprint)
        double pretrain_seconds = 0;
        const double t_pre = now();
        if (!o.pretrained.empty()) {
            auto p = policies::load_pretrained_backbone<pre_cfg>(o.pretrained);
            pre = std::move(p.model);
            tok = std::move(p.tokenizer);
            pre_source = o.pretrained;
            backbone_id.set("weights", value::make_string(recipes::weights_fingerprint(pre)));
            backbone_id.set("vocabulary", value::make_string(tok.to_string()));
        } else {
            const auto log = [](const std::string& m) { std::fprintf(stderr, "anchor_align: %s\n", m.c_str()); };
            auto vlm = examples::root_first(comm, [&] { return recipes::pretrained_mini_vlm<pre_cfg>(o.cache, rec, log); });
            pre = std::move(vlm.pre.model);
            tok = std::move(vlm.pre.tokenizer);
            pre_source = vlm.path;
            backbone_id.set("mini_vlm", value::make_string(vlm.key));
            pretrain_seconds = vlm.built ? vlm.seconds : 0.0;
        }
        const recipes::vqa_set vqa_train = recipes::make_vqa_set(tok, recipes::mini_vlm_vqa_options(rec, false, L));
        const recipes::vqa_set vqa_test = recipes::make_vqa_set(tok, recipes::mini_vlm_vqa_options(rec, true, L));
        const recipes::vqa_scores pre_scores = recipes::vqa_accuracy(pre, vqa_test);
        const auto majority = recipes::vqa_majority_baseline(vqa_test);
        std::fprintf(stderr, "anchor_align: VQA backbone (%s): held-out accuracy %.3f (majority %.3f), %zu train / %zu held-out questions, %.0f s\n",
                     pre_source.c_str(), pre_scores.accuracy(), majority.overall, vqa_train.samples.size(), vqa_test.samples.size(),
                     now() - t_pre);

        // ---- demonstrations ---------------------------------------------------------------------
        const double t_demo = now();
        sim::dataset demos, held;
        std::vector<std::pair<sim::suite, int>> tasks;
        const int held_n = o.quick ? 1 : 3;
        for (auto s : o.suites)
            for (int k = 0; k < o.tasks; ++k) {
                tasks.push_back({s, k});
                for (auto& e : task_demos(s, k, sim::demo_pool_begin, sim::demo_pool_begin + o.demos).episodes)
                    demos.episodes.push_back(std::move(e));
                for (auto& e : task_demos(s, k, sim::demo_pool_begin + o.demos, sim::demo_pool_begin + o.demos + held_n).episodes)
                    held.episodes.push_back(std::move(e));
            }
        std::fprintf(stderr, "anchor_align: %zu demonstrations (%zu steps), %zu held out, in %.1f s\n", demos.episodes.size(),
                     demos.steps(), held.episodes.size(), now() - t_demo);
        std::vector<std::size_t> probe_train, probe_test;
        for (std::size_t i = 0; i < demos.steps(); i += o.quick ? 8 : 4) probe_train.push_back(i);
        for (std::size_t i = 0; i < held.steps(); i += 2) probe_test.push_back(i);

        // ---- episodes ---------------------------------------------------------------------------
        std::vector<sim::episode_spec> in_specs;
        for (auto [s, k] : tasks)
            for (int i = o.eval_first; i < o.eval_first + o.eval_inits; ++i) in_specs.push_back({s, k, i, {}});
        std::vector<std::pair<sim::axis, std::vector<sim::episode_spec>>> axis_specs;
        auto add_axis = [&](sim::axis ax, int level) {
            std::vector<sim::episode_spec> v;
            for (auto [s, k] : tasks)
                for (int i = 0; i < o.axis_inits; ++i) v.push_back({s, k, i, {ax, level, i}});
            axis_specs.push_back({ax, std::move(v)});
        };
        for (auto ax : eval_axes) add_axis(ax, is_pro(ax) ? 1 : o.level);
        const policies::execution_config ex{.replan_every = C, .temporal_ensemble = true, .noise_scale = 0.f};

        // ---- variants ---------------------------------------------------------------------------
        const auto vars = variants(o.only);
        std::map<std::string, run_result> res;
        std::vector<std::uint64_t> curve_steps;
        const int curve_points = o.quick ? 2 : 4;
        for (int q = 0; q <= curve_points; ++q) curve_steps.push_back(o.steps * std::uint64_t(q) / std::uint64_t(curve_points));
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
        auto run_one = [&](std::size_t job) {
            const auto& v = vars[job / std::size_t(o.seeds)];
            const int seed = int(job % std::size_t(o.seeds));
            seed_result sr;
            const std::uint64_t sd = std::uint64_t(seed + 1);
            auto m = std::make_unique<model_t>(tok, recipes::anchor_align_config{.mode = v.m,
                                                                                   .lambda_anchor = float(o.lambda_anchor),
                                                                                   .lambda_align = float(o.lambda_align),
                                                                                   .acl = {}});
            rng init_rng(sd);
            m->from_pretrained(pre, tok, init_rng);
            recipes::fit_normalizers(m->policy, demos, o.norm);
            const policies::demo_set<policy_t> data(demos, m->policy, {.shift = 0});
            train::adamw_config ac;
            ac.lr = o.lr;
            ac.weight_decay = 0.0;
            train::adamw opt(*m, ac);
            const train::warmup_cosine_schedule sched(o.lr, o.steps / 20, o.steps, o.lr * 0.05);
            train::ema avg(*m, 0.999);
            rng r(sd * 7919);
            policy_t::batch b;
            recipes::vqa_batch<bb_cfg> vb;
            std::vector<std::size_t> vidx(8);
            workspace ws;
            double al = 0, an = 0, lg = 0, vq = 0;
            std::size_t tail = 0, lab = 0, cor = 0;
            const std::uint64_t tail_from = o.steps - o.steps / 10;
            const double t1 = now();
            std::size_t ci = 0;
            double curve_s = 0;
            for (std::uint64_t step = 0; step <= o.steps; ++step) {
                if (step == o.steps) avg.copy_to(*m);  // the deployed weights: the last curve point and everything after
                if (ci < curve_steps.size() && curve_steps[ci] == step) {
                    const double te = now();
                    sr.curve.push_back({step, recipes::vqa_accuracy(m->policy.backbone, vqa_test).accuracy()});
                    curve_s += now() - te;
                    ++ci;
                }
                if (step == o.steps) break;
                data.sample(b, o.batch, r);
                const bool ki = v.m == mode::knowledge_insulation;
                if (ki) {
                    for (auto& i : vidx) i = std::size_t(r.below(vqa_train.samples.size()));
                    vb.fill(vqa_train, vidx);
                }
                ws.reset();
                train::zero_grad(*m);
                const auto Ls = m->loss_and_backward(b, ws, r, ki ? &vb : nullptr);
                train::clip_grad_norm(*m, 1.0);
                opt.set_lr(sched(step));
                opt.step(*m);
                avg.update(*m);
                if (step >= tail_from) {
                    al += Ls.action;
                    an += Ls.anchor;
                    lg += Ls.align;
                    vq += Ls.vqa;
                    lab += Ls.labelled;
                    cor += Ls.align_correct;
                    ++tail;
                }
            }
            const double train_s = now() - t1 - curve_s;
            sr.analysis_seconds += curve_s;
            sr.train_seconds = train_s;
            sr.action_loss = al / double(tail);
            sr.anchor_loss = an / double(tail);
            sr.align_loss = lg / double(tail);
            sr.vqa_loss = vq / double(tail);
            sr.align_acc = lab ? double(cor) / double(lab) : 0.0;

            const double t2 = now();
            sr.in_domain = recipes::success_of(recipes::evaluate(m->policy, in_specs, ex, sd, eval_threads, kernel_threads));
            recipes::pooled_rate pro_seed, plus_seed;
            for (const auto& [ax, specs] : axis_specs) {
                const auto rate = recipes::success_of(recipes::evaluate(m->policy, specs, ex, sd, eval_threads, kernel_threads));
                sr.per_axis[ax] = rate;
                (is_pro(ax) ? pro_seed : plus_seed).add(rate);
            }
            sr.pro = pro_seed.as_rate();
            sr.plus = plus_seed.as_rate();
            sr.eval_seconds = now() - t2;

            const double t3 = now();
            const double tf = now();
            const features anc_tr = extract(*m, demos, probe_train, false), anc_te = extract(*m, held, probe_test, false);
            const features pol_tr = extract(*m, demos, probe_train, true), pol_te = extract(*m, held, probe_test, true);
            for (std::size_t l = 0; l <= NB; ++l) {
                sr.cka[l] = analysis::linear_cka<float>(anc_te.text[l], D, pol_te.text[l], D);
                sr.probe[l] = analysis::ridge_probe_r2(pol_tr.pooled[l], pol_tr.target, pol_te.pooled[l], pol_te.target, D, A, 1.0);
                sr.probe_anchor[l] = analysis::ridge_probe_r2(anc_tr.pooled[l], anc_tr.target, anc_te.pooled[l], anc_te.target, D, A, 1.0);
            }
            const double tacl = now();
            const auto counts = acl_diagnostic(*m, held);
            std::fprintf(stderr, "anchor_align: %s seed %llu: VQA curve %.1f s, features/CKA/probes %.1f s, ACL %.1f s\n", v.key.c_str(),
                         (unsigned long long)sd, curve_s, tacl - tf, now() - tacl);
            sr.acl = counts;
            sr.analysis_seconds += now() - t3;
            std::fprintf(stderr, "anchor_align: %s seed %llu: in-domain %s, train %.0f s, eval %.0f s\n", v.key.c_str(),
                         (unsigned long long)sd, sim::format_rate(sr.in_domain).c_str(), train_s, t3 - t2);
            return to_json(sr);
        };
        kernels::set_default_threads(kernel_threads);
        const recipes::run_store store(o.out, run_fingerprint(o, rec, std::move(backbone_id)));
        const auto stored = recipes::run_jobs_resumable(
            n_runs, std::size_t(o.jobs), run_key, store, run_one,
            {.fresh = o.fresh, .progress = true, .label = "anchor_align",
             .validate = [&](const value& v) { (void)seed_result_from_json(v, curve_steps); }, .comm = &comm});
        if (!comm.is_root()) return examples::exit_ok;  // rank 0 reports
        for (std::size_t vi = 0; vi < vars.size(); ++vi) {
            run_result& rr = res[vars[vi].key];
            for (std::size_t i = 0; i < curve_steps.size(); ++i) rr.vqa_curve.push_back({curve_steps[i], 0.0});
            for (int seed = 0; seed < o.seeds; ++seed) {
                const seed_result sr = seed_result_from_json(stored[vi * std::size_t(o.seeds) + std::size_t(seed)], curve_steps);
                rr.in_domain.add(sr.in_domain);
                rr.pro.add(sr.pro);
                rr.plus.add(sr.plus);
                for (const auto& [ax, r] : sr.per_axis) rr.per_axis[ax].add(r);
                for (std::size_t l = 0; l <= NB; ++l) {
                    rr.cka[l] += sr.cka[l] / o.seeds;
                    rr.probe[l] += sr.probe[l] / o.seeds;
                    rr.probe_anchor[l] += sr.probe_anchor[l] / o.seeds;
                }
                for (std::size_t i = 0; i < curve_steps.size(); ++i) rr.vqa_curve[i].second += sr.curve[i].second / o.seeds;
                rr.acl.phase.merge(sr.acl.phase);
                rr.acl.instruction.merge(sr.acl.instruction);
                rr.action_loss += sr.action_loss / o.seeds;
                rr.anchor_loss += sr.anchor_loss / o.seeds;
                rr.align_loss += sr.align_loss / o.seeds;
                rr.vqa_loss += sr.vqa_loss / o.seeds;
                rr.align_acc += sr.align_acc / o.seeds;
                rr.train_seconds += sr.train_seconds;
                rr.eval_seconds += sr.eval_seconds;
                rr.analysis_seconds += sr.analysis_seconds;
            }
        }

        // ---- tables -----------------------------------------------------------------------------
        std::string suites;
        for (auto s : o.suites) suites += (suites.empty() ? "" : " + ") + std::string(sim::suite_name(s));
        std::printf("## Anchor-and-Align in miniature (%s, %d task(s) each, %d demos/task, %llu steps x batch %zu, LoRA r %zu alpha %zu, "
                    "%s normalization, lambda_anchor %.2f, lambda_align %.2f, seeds 1..%d)\n\n",
                    suites.c_str(), o.tasks, o.demos, (unsigned long long)o.steps, o.batch, lora.rank, lora.alpha,
                    policies::norm_mode_name(o.norm), o.lambda_anchor, o.lambda_align, o.seeds);
        std::printf("Pretrained VQA backbone: %s (%s); held-out VQA accuracy %s (per-type majority %s, %zu questions)\n\n",
                    std::filesystem::path(pre_source).filename().string().c_str(),
                    o.pretrained.empty() ? ("the mini-VLM, " + std::to_string(rec.steps) + " steps x batch " + std::to_string(rec.batch)).c_str()
                                         : "loaded",
                    pct(pre_scores.accuracy()).c_str(), pct(majority.overall).c_str(), vqa_test.samples.size());
        std::printf("### Success (in distribution: init ids %d..%d of each task; PRO: rephrase, object swap, position swap; Plus: 8 axes at "
                    "level %d; %d inits/task per axis)\n\n",
                    o.eval_first, o.eval_first + o.eval_inits - 1, o.level, o.axis_inits);
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                rows.push_back({v.label, r.in_domain.cell(), r.in_domain.seed_cell(), r.in_domain.seeds_cell(), r.pro.cell(), r.plus.cell(),
                                r.plus.seeds_cell()});
            }
            std::printf("%s\n", recipes::markdown_table({"variant", "in-distribution SR [95% CI]", "seed mean [t95]", "per seed %",
                                                          "LIBERO-PRO SR [95% CI]", "LIBERO-Plus SR [95% CI]", "per seed %"},
                                                         rows)
                                    .c_str());
        }
        std::printf("### Success per perturbation axis\n\n");
        {
            std::vector<std::string> header = {"axis"};
            for (const auto& v : vars) header.push_back(v.key);
            std::vector<std::vector<std::string>> rows;
            std::vector<std::string> clean = {"clean (in distribution)"};
            for (const auto& v : vars) clean.push_back(res[v.key].in_domain.cell());
            rows.push_back(std::move(clean));
            for (const auto& [ax, specs] : axis_specs) {
                std::vector<std::string> row = {std::string(is_pro(ax) ? "PRO " : "Plus ") + std::string(sim::axis_name(ax))};
                for (const auto& v : vars) row.push_back(res[v.key].per_axis[ax].cell());
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        std::printf("### Training losses (mean of the last 10%% of steps, seed mean)\n\n");
        {
            std::vector<std::vector<std::string>> rows;
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                const recipes::anchor_align_config cf{.mode = v.m};
                rows.push_back({v.key, recipes::fixed(r.action_loss, 4), cf.anchoring() ? recipes::fixed(r.anchor_loss, 5) : "-",
                                cf.aligning() ? recipes::fixed(r.align_loss, 4) : "-", cf.aligning() ? pct(r.align_acc) : "-",
                                v.m == mode::knowledge_insulation ? recipes::fixed(r.vqa_loss, 4) : "-"});
            }
            std::printf("%s\n", recipes::markdown_table({"variant", "L_action (L1)", "L_anchor", "L_align", "align train acc", "L_vqa"}, rows).c_str());
        }
        std::printf("### Linear CKA to the pretrained backbone per layer (text tokens of %zu held-out samples)\n\n", probe_test.size());
        {
            std::vector<std::string> header = {"layer"};
            for (const auto& v : vars) header.push_back(v.key);
            std::vector<std::vector<std::string>> rows;
            for (std::size_t l = 1; l <= NB; ++l) {
                std::vector<std::string> row = {std::to_string(l)};
                for (const auto& v : vars) row.push_back(recipes::fixed(res[v.key].cka[l], 3));
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        std::printf("### Ridge probe R^2 per layer (mean-pooled vision + text -> 256-bin action; %zu train / %zu held-out samples, lambda 1)\n\n",
                    probe_train.size(), probe_test.size());
        {
            std::vector<std::string> header = {"layer", "pretrained"};
            for (const auto& v : vars) header.push_back(v.key);
            std::vector<std::vector<std::string>> rows;
            for (std::size_t l = 0; l <= NB; ++l) {
                std::vector<std::string> row = {l == 0 ? "0 (embeddings)" : std::to_string(l),
                                                recipes::fixed(res[vars.front().key].probe_anchor[l], 3)};
                for (const auto& v : vars) row.push_back(recipes::fixed(res[v.key].probe[l], 3));
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        std::printf("### VQA accuracy over finetuning steps (held-out, %zu questions, seed mean)\n\n", vqa_test.samples.size());
        {
            std::vector<std::string> header = {"step"};
            for (const auto& v : vars) header.push_back(v.key);
            std::vector<std::vector<std::string>> rows;
            for (std::size_t i = 0; i < curve_steps.size(); ++i) {
                std::vector<std::string> row = {std::to_string(curve_steps[i])};
                for (const auto& v : vars) row.push_back(pct(res[v.key].vqa_curve[i].second));
                rows.push_back(std::move(row));
            }
            std::printf("%s\n", recipes::markdown_table(header, rows).c_str());
        }
        std::printf("### ACL diagnostic (held-out demonstrations, every 2nd step, pooled over seeds): each phase asks its own question, "
                    "answered at its last word through the LM head; chance = the best constant answer\n\n");
        {
            std::vector<std::vector<std::string>> rows;
            const auto add_rows = [&](const std::string& key, const analysis::acl_counts& a, bool instruction) {
                for (auto ph : analysis::all_acl_phases) {
                    const auto p = std::size_t(ph);
                    if (instruction && ph != analysis::acl_phase::direction) continue;
                    const auto words = analysis::acl_words(ph);
                    std::string lang = acl_cell(a.language[p], a.n[p]);
                    std::string answers = "-";
                    if (a.n[p]) {
                        answers = std::to_string(a.distinct_answers(ph)) + " of " + std::to_string(words.size());
                        if (a.constant_language(ph)) {
                            const int w = a.modal_answer(ph);
                            answers += w >= 0 ? " (always \"" + std::string(words[std::size_t(w)]) + "\")" : " (none)";
                            lang += " = chance";
                        }
                    }
                    rows.push_back({key, std::string(analysis::acl_phase_name(ph)),
                                    instruction ? std::string("(the instruction; L_align's readout)") : "\"" + analysis::acl_question(ph, "<goal>") + "\"",
                                    std::to_string(a.n[p]), a.n[p] ? pct(a.chance(ph)) : std::string("-"), lang, answers,
                                    acl_cell(a.action[p], a.n[p]), acl_cell(a.aligned[p], a.n[p])});
                }
            };
            for (const auto& v : vars) {
                add_rows(v.key, res[v.key].acl.phase, false);
                add_rows(v.key, res[v.key].acl.instruction, true);
            }
            std::printf("%s\n", recipes::markdown_table({"variant", "phase", "question", "n", "chance", "language acc", "answers used",
                                                         "action acc", "alignment acc"},
                                                        rows)
                                    .c_str());
        }
        double train_s = 0, eval_s = 0, an_s = 0;
        for (auto& [k, r] : res) {
            train_s += r.train_seconds;
            eval_s += r.eval_seconds;
            an_s += r.analysis_seconds;
        }
        std::printf("pretraining %.0f s, finetuning %.0f s, evaluation %.0f s, analyses %.0f s, wall %.0f s\n", pretrain_seconds, train_s,
                    eval_s, an_s, now() - t_start);

        // ---- plots ------------------------------------------------------------------------------
        // Values rounded to 4 decimals: the tables print 3, and a series that is constant up to
        // rounding noise (CKA = 1 - 1e-16) then has an exactly flat range.
        auto r4 = [](double v) { return std::round(v * 1e4) / 1e4; };
        {
            std::vector<train::plot_series> vq, ck, pr, sr;
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                train::plot_series a{v.key, {}, {}, "", false}, b{v.key, {}, {}, "", false}, c{v.key, {}, {}, "", false},
                    s{v.key, {}, {}, "", false};
                for (const auto& [st, acc] : r.vqa_curve) {
                    a.x.push_back(double(st));
                    a.y.push_back(r4(100 * acc));
                }
                for (std::size_t l = 1; l <= NB; ++l) {
                    b.x.push_back(double(l));
                    b.y.push_back(r4(r.cka[l]));
                }
                for (std::size_t l = 0; l <= NB; ++l) {
                    c.x.push_back(double(l));
                    c.y.push_back(r4(r.probe[l]));
                }
                s.x.push_back(0);
                s.y.push_back(r4(100 * r.in_domain.p()));
                for (std::size_t i = 0; i < axis_specs.size(); ++i) {
                    s.x.push_back(double(i + 1));
                    s.y.push_back(r4(100 * r.per_axis.at(axis_specs[i].first).p()));
                }
                vq.push_back(std::move(a));
                ck.push_back(std::move(b));
                pr.push_back(std::move(c));
                sr.push_back(std::move(s));
            }
            train::plot_options po;
            po.title = "VQA accuracy during finetuning (held-out)";
            po.x_label = "finetuning step";
            po.y_label = "accuracy %";
            train::write_svg_plot(o.out + "/vqa_over_steps.svg", vq, po);
            po.title = "Linear CKA to the pretrained backbone (text tokens)";
            po.x_label = "layer";
            po.y_label = "CKA";
            train::write_svg_plot(o.out + "/cka.svg", ck, po);
            po.title = "Ridge probe R^2 (pooled vision + text -> action bins)";
            po.y_label = "R^2";
            train::write_svg_plot(o.out + "/probe.svg", pr, po);
            po.title = "Success: 0 = clean, then rephrase, object_swap, position_swap, 8 Plus axes";
            po.x_label = "condition";
            po.y_label = "success %";
            train::write_svg_plot(o.out + "/success.svg", sr, po);
        }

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
            cfg.set("axis_inits", value::make_number(std::uint64_t(o.axis_inits)));
            cfg.set("level", value::make_number(std::uint64_t(o.level)));
            cfg.set("seeds", value::make_number(std::uint64_t(o.seeds)));
            cfg.set("chunk", value::make_number(std::uint64_t(C)));
            cfg.set("normalization", value::make_string(policies::norm_mode_name(o.norm)));
            cfg.set("head", value::make_string("L1 regression on the attention trunk (16 queries, 2 blocks, width 128)"));
            cfg.set("ema_decay", value::make_number(0.999));
            cfg.set("lora_rank", value::make_number(std::uint64_t(lora.rank)));
            cfg.set("lora_alpha", value::make_number(std::uint64_t(lora.alpha)));
            cfg.set("lambda_anchor", value::make_number(o.lambda_anchor));
            cfg.set("lambda_align", value::make_number(o.lambda_align));
            cfg.set("pretrained", value::make_string(std::filesystem::path(pre_source).filename().string()));
            if (o.pretrained.empty()) cfg.set("mini_vlm_recipe", rec.to_json());
            cfg.set("pretrained_vqa_accuracy", value::make_number(pre_scores.accuracy()));
            value sl = value::make_array();
            for (auto s : o.suites) sl.push_back(value::make_string(std::string(sim::suite_name(s))));
            cfg.set("suites", std::move(sl));
            root.set("config", std::move(cfg));
            value vs = value::make_object();
            for (const auto& v : vars) {
                const auto& r = res[v.key];
                value x = value::make_object();
                x.set("label", value::make_string(v.label));
                x.set("in_domain", r.in_domain.to_json());
                x.set("libero_pro", r.pro.to_json());
                x.set("libero_plus", r.plus.to_json());
                value pa = value::make_object();
                for (const auto& [ax, p] : r.per_axis) pa.set(std::string(sim::axis_name(ax)), p.to_json());
                x.set("per_axis", std::move(pa));
                value ck = value::make_array(), pr = value::make_array(), pa0 = value::make_array();
                for (std::size_t l = 0; l <= NB; ++l) {
                    ck.push_back(value::make_number(r.cka[l]));
                    pr.push_back(value::make_number(r.probe[l]));
                    pa0.push_back(value::make_number(r.probe_anchor[l]));
                }
                x.set("cka_per_layer", std::move(ck));
                x.set("probe_r2_per_layer", std::move(pr));
                x.set("probe_r2_pretrained_per_layer", std::move(pa0));
                value vc = value::make_array();
                for (const auto& [st, acc] : r.vqa_curve) {
                    value e = value::make_object();
                    e.set("step", value::make_number(st));
                    e.set("accuracy", value::make_number(acc));
                    vc.push_back(std::move(e));
                }
                x.set("vqa_over_steps", std::move(vc));
                const auto acl_json = [](const analysis::acl_counts& a, bool direction_only) {
                    value acl = value::make_object();
                    for (auto ph : analysis::all_acl_phases) {
                        if (direction_only && ph != analysis::acl_phase::direction) continue;
                        const auto p = std::size_t(ph);
                        value e = value::make_object();
                        e.set("n", value::make_number(std::uint64_t(a.n[p])));
                        e.set("language", value::make_number(analysis::acl_counts::rate(a.language[p], a.n[p])));
                        e.set("action", value::make_number(analysis::acl_counts::rate(a.action[p], a.n[p])));
                        e.set("alignment", value::make_number(analysis::acl_counts::rate(a.aligned[p], a.n[p])));
                        e.set("chance", value::make_number(a.chance(ph)));
                        e.set("answers_used", value::make_number(std::uint64_t(a.distinct_answers(ph))));
                        e.set("constant_language", value::make_bool(a.constant_language(ph)));
                        if (!direction_only) e.set("question", value::make_string(analysis::acl_question(ph, "<goal>")));
                        acl.set(std::string(analysis::acl_phase_name(ph)), std::move(e));
                    }
                    return acl;
                };
                x.set("acl", acl_json(r.acl.phase, false));
                x.set("acl_instruction", acl_json(r.acl.instruction, true));
                x.set("action_loss", value::make_number(r.action_loss));
                x.set("anchor_loss", value::make_number(r.anchor_loss));
                x.set("align_loss", value::make_number(r.align_loss));
                x.set("align_train_accuracy", value::make_number(r.align_acc));
                x.set("vqa_loss", value::make_number(r.vqa_loss));
                x.set("train_seconds", value::make_number(r.train_seconds));
                x.set("eval_seconds", value::make_number(r.eval_seconds));
                x.set("analysis_seconds", value::make_number(r.analysis_seconds));
                vs.set(v.key, std::move(x));
            }
            root.set("variants", std::move(vs));
            const std::string text = root.dump() + "\n";
            io::atomic_write_file(o.json, std::as_bytes(std::span(text)));
        }
        if (o.min_success >= 0 && res.count("action_only") && res["action_only"].in_domain.p() < o.min_success) {
            std::fprintf(stderr, "anchor_align: action_only in-distribution success %.3f is below --min-success %.3f\n",
                         res["action_only"].in_domain.p(), o.min_success);
            return examples::exit_below_min_success;
        }
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "anchor_align: %s\n", e.what());
        return 1;
    }
}
