// The example of docs/sim.md, kept compiling and passing.
#include <catch2/catch.hpp>

#include "vlat/sim.hpp"

TEST_CASE("docs/sim.md example", "[sim][docs]") {
    using namespace vlat::sim;
    bool solved = false;
    // --- begin docs example ---
    world w;                                               // one per thread; the Panda model is shared
    const task_def& t = get_task(suite::spatial, 0);       // "pick up the black bowl between the plate and the ramekin ..."
    make_init_state(w, t, /*init_id=*/0);                  // ids 0-49: evaluation, 50-99: demonstrations
    scripted_expert expert(t, w);
    for (int k = 0; k < suite_max_steps(t.s); ++k)
        if (w.step(expert.act(w)).success) { solved = true; break; }  // success at the first step the goal holds

    // Any policy: a callable (const observation&, std::vector<action>& chunk); here the random baseline.
    const auto results = run_episodes(make_specs({suite::goal}, 0, 5), random_policy_factory{7});
    // --- end docs example ---
    CHECK(solved);
    CHECK(results.size() == 50);
}
