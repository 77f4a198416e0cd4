#include <catch2/catch.hpp>

#include <cmath>
#include <set>

#include "vlat/sim/observe.hpp"
#include "vlat/sim/perturb.hpp"

using namespace vlat::sim;

TEST_CASE("agentview is LIBERO's pose; known points project by the pinhole formula", "[sim][perturb]") {
    const visual_settings vs;
    const camera c = agentview_camera(vs);
    // Derived in tabletop-world.md §3.2: the optical axis is (-0.778, 0, -0.628) and meets the table
    // near world (-0.22, 0, 0.90); image right is world +y.
    const vec3 f = (c.target - c.eye).normalized();
    CHECK(f.x() == Approx(-0.778).margin(2e-3));
    CHECK(f.z() == Approx(-0.628).margin(2e-3));
    const double t = (0.90 - c.eye.z()) / f.z();
    CHECK((c.eye + t * f).x() == Approx(-0.22).margin(0.01));
    const Eigen::Vector2d centre = project(c, c.eye + 0.7 * f);
    CHECK(centre.x() == Approx(32).margin(1e-9));
    CHECK(centre.y() == Approx(32).margin(1e-9));
    // LIBERO-init TCP projects to NDC (0, +0.51) (y up), i.e. v = 32 (1 - 0.51) in 64 px (< 0.5 px).
    world w;
    const Eigen::Vector2d tcp = project(c, w.tcp().translation());
    CHECK(tcp.x() == Approx(32).margin(0.5));
    CHECK(tcp.y() == Approx(32 * (1 - 0.51)).margin(0.5));
    CHECK(project(c, vec3(-0.22, 0.1, 0.9)).x() > 32);  // +y is image right
}

TEST_CASE("LIBERO-Plus camera maths: azimuth, elevation, distance scale", "[sim][perturb]") {
    const vec3 eye0(0.6586, 0, 1.6104), pivot(0, 0, 0.8);
    visual_settings vs;
    vs.agent_offset.azimuth_deg = 90;
    CHECK((agentview_camera(vs).eye - vec3(0, 0.6586, 1.6104)).norm() < 1e-9);
    vs.agent_offset = {};
    vs.agent_offset.distance_scale = 2.0;
    CHECK((agentview_camera(vs).eye - (pivot + 2.0 * (eye0 - pivot))).norm() < 1e-9);
    vs.agent_offset = {};
    vs.agent_offset.elevation_deg = 15;
    const vec3 e = agentview_camera(vs).eye;
    const double r0 = (eye0 - pivot).norm();
    CHECK((e - pivot).norm() == Approx(r0));  // rotation about the pivot's y-parallel axis
    CHECK(std::atan2(e.z() - 0.8, e.x()) - std::atan2(eye0.z() - 0.8, eye0.x()) == Approx(15 * std::numbers::pi / 180));
}

TEST_CASE("perturbation levels grow by construction", "[sim][perturb]") {
    const task_def& t = get_task(suite::object, 3);
    double prev_r = 0, prev_az = -1, prev_d = 0;
    for (int level = 1; level <= 5; ++level) {
        world w;
        const episode e = make_episode(w, t, 2, {axis::robot_init, level, 0});
        const double r = (w.arm().q - w.model().q_home).norm();
        CHECK(r == Approx(0.1 * level).margin(1e-9));
        CHECK(r > prev_r);
        prev_r = r;
        for (int i = 0; i < 7; ++i) CHECK((w.arm().q[i] >= w.model().q_min[i] && w.arm().q[i] <= w.model().q_max[i]));
        world wc;
        const episode c = make_episode(wc, t, 2, {axis::camera, level, 0});
        CHECK(std::abs(c.visual.agent_offset.azimuth_deg) > prev_az);
        prev_az = std::abs(c.visual.agent_offset.azimuth_deg);
        world wd, w0;
        make_episode(wd, t, 2, {axis::layout_displacement, level, 0});
        make_init_state(w0, t, 2);
        const int target = w0.require(t.of_interest[0]);
        const double d = (wd[target].xy() - w0[target].xy()).norm();
        static const double lo[6] = {0, 0.01, 0.02, 0.04, 0.07, 0.10}, hi[6] = {0, 0.02, 0.04, 0.07, 0.10, 0.15};
        CHECK(d >= lo[level] - 1e-12);
        CHECK(d <= hi[level] + 1e-12);
        CHECK(d >= prev_d * 0.5);  // ranges are disjoint and increasing; draws inside them
        prev_d = d;
        world wn;
        const episode n = make_episode(wn, t, 2, {axis::layout_distractors, level, 0});
        CHECK(static_cast<int>(wn.bodies().size()) == static_cast<int>(w0.bodies().size()) + level);
        CHECK_FALSE(layout_overlaps(wn));
        world wl;
        const episode l = make_episode(wl, t, 2, {axis::light, level, 0});
        CHECK(l.visual.render.light.ambient < visual_settings{}.render.light.ambient);
    }
}

TEST_CASE("language bank: five distinct rewrites for every task; PRO swaps change the episode", "[sim][perturb]") {
    for (suite s : all_suites)
        for (int k = 0; k < tasks_per_suite; ++k) {
            const task_def& t = get_task(s, k);
            world w;
            make_init_state(w, t, 0);
            std::set<std::string> r;
            for (int kind = 1; kind <= 5; ++kind) r.insert(rewrite(t, w, kind));
            r.insert(t.language);
            CHECK(r.size() == 6);
            world ws;
            const episode sw = make_episode(ws, t, 0, {axis::task_swap, 1, 0});
            if (sw.applicable) CHECK(sw.task.language != t.language);
        }
    const task_def& t = get_task(suite::spatial, 0);
    world w0, w1;
    make_init_state(w0, t, 5);
    make_episode(w1, t, 5, {axis::position_swap, 1, 0});
    const int bowl = w0.require("akita_black_bowl_1"), plate = w0.require("plate_1");
    CHECK((w1[bowl].xy() - w0[plate].xy()).norm() < 1e-12);
    CHECK((w1[plate].xy() - w0[bowl].xy()).norm() < 1e-12);
    world wo;
    const episode o = make_episode(wo, get_task(suite::object, 0), 1, {axis::object_swap, 1, 1});
    CHECK(o.task.language != get_task(suite::object, 0).language);  // the noun follows the new colour
    CHECK_THROWS_WITH(make_episode(wo, t, 0, {axis::camera, 6, 0}), Catch::Contains("level 6 outside [0, 5]"));
}
