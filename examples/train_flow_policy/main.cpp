// train_flow_policy -- experiment driver (first version).
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "vlat/heads/flow_matching.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/ema.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/schedule.hpp"

#ifndef VLAT_PATCH
#define VLAT_PATCH 16
#endif
#ifndef VLAT_WRIST
#define VLAT_WRIST true
#endif
#ifndef VLAT_BLOCKS
#define VLAT_BLOCKS 2
#endif
namespace {
using namespace vlat;
constexpr std::size_t D = 128, C = 8;
using bb_cfg = policies::backbone_config<D, 4, 4 * D, VLAT_BLOCKS, 20, 1, 1, VLAT_WRIST, false, gelu_erf, 64, VLAT_PATCH, 8>;
using head_t = heads::flow_matching_head<D, C, 7, D, 4, 4 * D, 2>;
using policy_t = policies::policy<policies::backbone<bb_cfg>, head_t>;

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
}  // namespace

int main(int argc, char** argv) {
    std::uint64_t steps = 2000, seed = 7;
    std::size_t batch = 32, demos = 50, evals = 10, replan = 4;
    double lr = 3e-4;
    int threads = 2;
    int shift = 0;
    for (int i = 1; i < argc; ++i) {
        auto a = std::string(argv[i]);
        auto next = [&] { return std::string(argv[++i]); };
        if (a == "--steps") steps = std::stoull(next());
        else if (a == "--batch") batch = std::stoul(next());
        else if (a == "--demos") demos = std::stoul(next());
        else if (a == "--evals") evals = std::stoul(next());
        else if (a == "--replan") replan = std::stoul(next());
        else if (a == "--lr") lr = std::stod(next());
        else if (a == "--seed") seed = std::stoull(next());
        else if (a == "--threads") threads = std::stoi(next());
        else if (a == "--shift") shift = std::stoi(next());
    }
    const double t0 = now();
    std::vector<sim::suite> suites{sim::suite::spatial};
    sim::dataset demos_d = sim::record_demos(suites, sim::demo_pool_begin, sim::demo_pool_begin + int(demos), true);
    std::fprintf(stderr, "demos: %zu episodes, %zu steps, %.1fs\n", demos_d.episodes.size(), demos_d.steps(), now() - t0);

    std::vector<std::string> corpus;
    for (auto s : sim::all_suites)
        for (int k = 0; k < sim::tasks_per_suite; ++k) corpus.push_back(sim::get_task(s, k).language);
    auto pol = std::make_unique<policy_t>(policies::word_tokenizer(corpus));
    rng r(seed);
    pol->init(r);
    pol->action_norm = policies::normalizer(sim::action_stats(demos_d), policies::norm_mode::q01_q99);
    pol->proprio_norm = policies::normalizer(sim::proprio_stats(demos_d), policies::norm_mode::q01_q99);
    policies::demo_set<policy_t> ds(demos_d, *pol, {.shift = shift});

    kernels::set_default_threads(std::size_t(threads));
    train::adamw opt(*pol, train::adamw_config{.lr = lr, .weight_decay = 1e-4});
    train::warmup_cosine_schedule sched(lr, std::min<std::uint64_t>(200, steps / 10), steps, lr * 0.05);
    train::ema ema(*pol, 0.999);
    workspace ws;
    policy_t::batch b;
    double smooth = 0;
    const double t1 = now();
    for (std::uint64_t s = 0; s < steps; ++s) {
        zero_grad(*pol);
        ds.sample(b, batch, r);
        const float loss = pol->loss_and_backward(b, ws, r);
        ws.reset();
        train::clip_grad_norm(*pol, 1.0);
        opt.set_lr(sched(s));
        opt.step(*pol);
        ema.update(*pol);
        smooth = s == 0 ? loss : 0.98 * smooth + 0.02 * loss;
        if (s % 100 == 0 || s + 1 == steps)
            std::fprintf(stderr, "step %llu loss %.4f (smooth %.4f) %.1f it/s\n", (unsigned long long)s, loss, smooth,
                         double(s + 1) / (now() - t1));
    }
    std::fprintf(stderr, "train %.1fs\n", now() - t1);
    ema.copy_to(*pol);
    kernels::set_default_threads(1);
    const auto specs = sim::make_specs(suites, 0, int(evals));
    sim::eval_options eo;
    eo.threads = 2;
    eo.render = true;
    eo.replan_every = int(C);
    policies::policy_runner<policy_t> runner(*pol, {.replan_every = replan}, seed);
    const double t2 = now();
    const auto res = sim::run_episodes(specs, runner, eo);
    std::printf("%s\n", sim::markdown_table(specs, {"flow"}, {res}, true).c_str());
    std::fprintf(stderr, "eval %.1fs total %.1fs\n", now() - t2, now() - t0);
    return 0;
}
