#include <catch2/catch.hpp>

#include "vlat/sim/expert.hpp"
#include "vlat/sim/tasks.hpp"

using namespace vlat::sim;

namespace {
struct run { bool success; int steps; };
run run_expert(const task_def& t, int init_id, const expert_options& o) {
    world w;
    make_init_state(w, t, init_id);
    scripted_expert ex(t, w, o);
    const int limit = suite_max_steps(t.s);
    for (int k = 1; k <= limit; ++k)
        if (w.step(ex.act(w)).success) return {true, k};
    return {false, limit};
}
}  // namespace

TEST_CASE("suites mirror LIBERO: 4 x 10 tasks, instruction strings, step limits", "[sim][tasks]") {
    CHECK(get_task(suite::spatial, 0).language == "pick up the black bowl between the plate and the ramekin and place it on the plate");
    CHECK(get_task(suite::object, 9).language == "pick up the orange juice and place it in the basket");
    CHECK(get_task(suite::goal, 5).language == "push the plate to the front of the stove");
    CHECK(get_task(suite::long_horizon, 0).language == "put both the alphabet soup and the tomato sauce in the basket");
    CHECK(suite_max_steps(suite::spatial) == 220);
    CHECK(suite_max_steps(suite::object) == 280);
    CHECK(suite_max_steps(suite::goal) == 300);
    CHECK(suite_max_steps(suite::long_horizon) == 520);
    for (suite s : all_suites) CHECK(make_suite(s).size() == 10);
}

TEST_CASE("init states are seeded, jittered within +-1 cm, overlap-free, and distinct per id", "[sim][tasks]") {
    const task_def& t = get_task(suite::spatial, 0);
    world a, b, canon;
    make_init_state(a, t, 3);
    make_init_state(b, t, 3);
    build_scene(canon, t);
    const int bowl = a.require("akita_black_bowl_1");
    CHECK(a[bowl].pos == b[bowl].pos);
    CHECK(std::abs(a[bowl].pos.x() - canon[bowl].pos.x()) <= 0.01);
    CHECK(std::abs(a[bowl].pos.y() - canon[bowl].pos.y()) <= 0.01);
    world c;
    make_init_state(c, t, 4);
    CHECK(c[bowl].pos != a[bowl].pos);
    for (suite s : all_suites)
        for (int k = 0; k < 10; ++k) {
            world w;
            make_init_state(w, get_task(s, k), 0);
            CHECK_FALSE(layout_overlaps(w));
            CHECK_FALSE(w.goal_holds());  // no task starts solved
        }
}

TEST_CASE("scripted expert solves every clean evaluation init state within the step limits", "[sim][expert]") {
    // All 40 tasks x init ids 0..49 (2000 episodes, well under a second in Release).
    int failures = 0, longest_ratio_violations = 0;
    for (suite s : all_suites)
        for (int k = 0; k < tasks_per_suite; ++k) {
            const task_def& t = get_task(s, k);
            for (int id = 0; id < eval_init_states; ++id) {
                const run r = run_expert(t, id, {});
                if (!r.success) {
                    ++failures;
                    UNSCOPED_INFO("failed: " << suite_name(s) << " task " << k << " init " << id);
                }
                // Longest demo <= 0.9 x max_steps (§10.9).
                if (r.steps > 0.9 * suite_max_steps(s)) ++longest_ratio_violations;
            }
        }
    CHECK(failures == 0);
    CHECK(longest_ratio_violations == 0);
}

TEST_CASE("diverse demonstrations on the demo pool still succeed and differ", "[sim][expert]") {
    int ok = 0, n = 0;
    for (suite s : all_suites)
        for (int k = 0; k < tasks_per_suite; ++k)
            for (int id = demo_pool_begin; id < demo_pool_begin + 5; ++id) {
                ok += run_expert(get_task(s, k), id, expert_options::demo(init_seed(s, k, id, 1))).success;
                ++n;
            }
    CHECK(ok == n);
    // Two seeds on the same init state give different action streams.
    const task_def& t = get_task(suite::object, 2);
    world w1, w2;
    make_init_state(w1, t, 60);
    make_init_state(w2, t, 60);
    scripted_expert e1(t, w1, expert_options::demo(1)), e2(t, w2, expert_options::demo(2));
    double diff = 0;
    for (int k = 0; k < 30; ++k) {
        const action a1 = e1.act(w1), a2 = e2.act(w2);
        w1.step(a1);
        w2.step(a2);
        for (int i = 0; i < 7; ++i) diff += std::abs(a1[i] - a2[i]);
    }
    CHECK(diff > 1.0);
}
