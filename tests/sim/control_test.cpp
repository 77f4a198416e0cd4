#include <catch2/catch.hpp>

#include <cmath>

#include "vlat/sim/control.hpp"
#include "vlat/sim/world.hpp"

using namespace vlat::sim;

TEST_CASE("action scaling follows LIBERO's OSC_POSE limits", "[sim][control]") {
    const scaled_action s = scale_action({2.f, -0.5f, 0.f, 0.f, 0.2f, -3.f, 0.f});
    CHECK(s.clipped);
    CHECK(s.dp.x() == Approx(0.05));
    CHECK(s.dp.y() == Approx(-0.025));
    CHECK(s.dr.y() == Approx(0.1).epsilon(1e-6));
    CHECK(s.dr.z() == Approx(-0.5));
    CHECK_FALSE(s.close);  // 0 opens: only > 0 closes
    CHECK(scale_action({0, 0, 0, 0, 0, 0, 1e-3f}).close);
    CHECK_FALSE(scale_action({0, 0, 0, 0, 0, 0, 0.5f}).clipped);
}

TEST_CASE("OSC emulation step response: 0.66 cm pulse, 1.33 cm/step steady state", "[sim][control]") {
    // Independent oracle: integrate x'' = kp (g - x) - kd x' with 25 explicit substeps in a loop,
    // re-basing the goal every control step, and compare with the closed-form map; then check the
    // reference numbers of tabletop-world.md §2.3 / test plan item 4.
    const double kp = 150, kd = 2 * std::sqrt(150.0), h = 0.002;
    double x = 0, v = 0;
    osc_tracker tr;
    iso3 cur = iso3::Identity();
    std::vector<double> moves_ref, moves;
    for (int k = 0; k < 10; ++k) {
        const double g = x + 0.05;
        const double x0 = x;
        for (int i = 0; i < 25; ++i) {
            v += h * (kp * (g - x) - kd * v);
            x += h * v;
        }
        moves_ref.push_back(x - x0);
        const iso3 next = tr.step(cur, vec3(0.05, 0, 0), vec3::Zero());
        moves.push_back(next.translation().x() - cur.translation().x());
        cur = next;
    }
    for (int k = 0; k < 10; ++k) CHECK(moves[k] == Approx(moves_ref[k]).margin(1e-12));
    CHECK(moves[0] == Approx(0.0066).margin(0.0002));   // "a single step of a full action moves 0.66 cm"
    for (int k = 3; k < 10; ++k) CHECK(moves[k] == Approx(0.0133).margin(0.0005));  // 1.33 +- 0.05 cm

    // Rotation uses the same map: ~0.13 rad/step at full command once settled.
    osc_tracker rt;
    iso3 r = iso3::Identity();
    double last = 0;
    for (int k = 0; k < 8; ++k) {
        const iso3 n = rt.step(r, vec3::Zero(), vec3(0, 0, 0.5));
        last = rotation_log(n.linear() * r.linear().transpose()).norm();
        r = n;
    }
    CHECK(last == Approx(0.133).margin(0.005));
}

TEST_CASE("world step: constant full action moves the Panda TCP ~1.33 cm/step (OSC) or 5 cm (ideal)", "[sim][control]") {
    world w;
    const action a{1, 0, 0, 0, 0, 0, -1};
    double prev = w.tcp().translation().x();
    for (int k = 0; k < 6; ++k) {
        w.step(a);
        const double x = w.tcp().translation().x();
        // IK adds <= ~1 mm of tracking error per step (§2.2); the OSC map itself is exact.
        if (k >= 3) CHECK(x - prev == Approx(0.0133).margin(0.0015));
        prev = x;
    }
    world_config cfg;
    cfg.mode = action_mode::ideal_delta;
    cfg.ik.iterations = 8;  // converge the full 5 cm delta in one step
    world wi(cfg);
    const double x0 = wi.tcp().translation().x();
    wi.step({0.4f, 0, 0, 0, 0, 0, -1});
    CHECK(wi.tcp().translation().x() - x0 == Approx(0.02).margin(5e-4));
}

TEST_CASE("proprio is OpenVLA-OFT's 8-D LIBERO state", "[sim][control]") {
    world w;
    const auto s = w.proprio();
    const vec3 p = w.tcp().translation();
    CHECK(s[0] == Approx(p.x()));
    CHECK(s[2] == Approx(p.z()));
    // LIBERO init TCP in the world frame: base (-0.66, 0, 0.912) + (0.4511, 0, 0.2544) (§1.2).
    CHECK(p.x() == Approx(-0.2089).margin(2e-4));
    CHECK(p.z() == Approx(1.1664).margin(2e-4));
    CHECK(s[6] == Approx(0.04));
    CHECK(s[7] == Approx(-0.04));
    const vec3 aa(s[3], s[4], s[5]);
    CHECK((rotation_exp(aa) - w.tcp().linear()).norm() < 1e-5);
}
