// sim_tour -- a tour of the bundled tabletop world: the scripted expert and a random policy on
// every suite (init states 0..N-1 of every task), a success table with Wilson 95% intervals, one
// perturbation sweep, and an episode strip PNG of the expert.
//   usage: sim_tour [init_states_per_task = 10] [strip.png = sim_tour_strip.png]
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "../common/cli.hpp"
#include "vlat/sim.hpp"

namespace {
const char* usage_text =
    "usage: sim_tour [init_states_per_task] [strip.png]\n"
    "  init_states_per_task  init states 0..N-1 of every task, 1..50 (default 10)\n"
    "  strip.png             where the expert's episode strip is written (default sim_tour_strip.png)\n";
}  // namespace

int main(int argc, char** argv) {
    using namespace vlat::sim;
    vlat::examples::positional_args(argc, argv, 2, "sim_tour", usage_text);
    const int n_init = argc > 1 ? vlat::examples::positional_count("sim_tour", "init_states_per_task", argv[1], 1, usage_text) : 10;
    if (n_init > demo_pool_begin) {
        std::fprintf(stderr, "sim_tour: init_states_per_task: %d is above %d\n%s", n_init, demo_pool_begin, usage_text);
        return vlat::examples::exit_usage;
    }
    const std::string strip_path = argc > 2 ? argv[2] : "sim_tour_strip.png";
    const std::vector<suite> suites(all_suites.begin(), all_suites.end());

    const auto specs = make_specs(suites, 0, n_init);
    eval_options opt;  // 2 threads, state-only observations
    const auto expert = run_episodes(specs, expert_policy_factory{}, opt);
    const auto random = run_episodes(specs, random_policy_factory{7}, opt);
    std::printf("## Clean evaluation (%d init states per task)\n\n%s\n", n_init,
                markdown_table(specs, {"expert", "random"}, {expert, random}, false).c_str());

    // The memorizer baseline under layout displacement: what a replaying policy loses.
    const dataset demos = record_demos({suite::spatial, suite::object}, demo_pool_begin, demo_pool_end, false);
    const replay_memorizer mem(demos);
    std::printf("## Nearest-demo replay, layout displacement (spatial + object)\n\n| level | SR [95%% CI] |\n|---|---|\n");
    for (int level = 0; level <= 5; ++level) {
        const auto s = make_specs({suite::spatial, suite::object}, 0, n_init, {axis::layout_displacement, level, 0});
        const auto r = run_episodes(s, mem, opt);
        std::vector<std::size_t> idx(s.size());
        for (std::size_t i = 0; i < idx.size(); ++i) idx[i] = i;
        std::printf("| L%d | %s |\n", level, format_rate(summarize(r, idx)).c_str());
    }

    // Episode strip: every 12th agentview frame of the expert on libero_goal task 3, init 0.
    eval_options ro = opt;
    ro.render = true;
    world w;
    observer ob;
    std::vector<rgb_image> frames;
    expert_policy_factory ef;
    const episode_result r = run_episode({suite::goal, 3, 0, {}}, ef, ro, w, &ob, &frames);
    std::vector<rgb_image> picked;
    for (std::size_t i = 0; i < frames.size(); i += 12) picked.push_back(upscale_nearest(frames[i], 2));
    write_png(strip_path, hstack(picked));
    std::printf("\nexpert on \"%s\": %s in %d steps; strip of %zu frames -> %s\n", get_task(suite::goal, 3).language.c_str(),
                r.success ? "success" : "failure", r.steps, picked.size(), strip_path.c_str());
    return 0;
}
