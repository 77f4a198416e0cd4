#include <catch2/catch.hpp>

#include <cmath>
#include <numbers>

#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"

using namespace vlat::sim;

namespace {
iso3 top_down_tcp(const vec3& p, double closing_axis_angle, double tilt_rad = 0) {
    // TCP y (closing axis) = (cos a, sin a, 0) when yaw = a + pi/2; tilt about the closing axis.
    const double yaw = closing_axis_angle + std::numbers::pi / 2;
    iso3 t = iso3::Identity();
    t.translation() = p;
    t.linear() = (Eigen::AngleAxisd(yaw, vec3::UnitZ()) * Eigen::AngleAxisd(std::numbers::pi, vec3::UnitX()) *
                  Eigen::AngleAxisd(tilt_rad, vec3::UnitY()))
                     .toRotationMatrix();
    return t;
}
body table_object(const char* type, double x, double y) {
    body b = make_asset(type);
    b.pos = vec3(x, y, 0.90 + b.half.z());
    return b;
}
}  // namespace

TEST_CASE("grasp rules: pass/fail table", "[sim][world]") {
    const double deg = std::numbers::pi / 180;
    const body cheese = table_object("cream_cheese", 0, 0);   // box 0.07 x 0.05: closes on y (0.05) or x (0.07)
    const body soup = table_object("alphabet_soup", 0, 0);    // cylinder r 0.033
    const body basket = table_object("basket", 0, 0);         // 0.18 x 0.14: wider than the opening
    const body bowl = table_object("akita_black_bowl", 0, 0); // rim site
    const double zc = cheese.pos.z();
    struct row { const char* what; const body* b; iso3 tcp; double width; bool pass; double wg; };
    const row rows[] = {
        {"centred, axis along y", &cheese, top_down_tcp({0, 0, zc}, std::numbers::pi / 2), 0.08, true, 0.05},
        {"centred, axis along x", &cheese, top_down_tcp({0, 0, zc}, 0), 0.08, true, 0.07},
        {"off-centre 0.9 cm", &cheese, top_down_tcp({0.009, 0, zc}, std::numbers::pi / 2), 0.08, true, 0.05},
        {"off-centre 1.1 cm", &cheese, top_down_tcp({0.011, 0, zc}, std::numbers::pi / 2), 0.08, false, 0},
        {"tilted 25 deg", &cheese, top_down_tcp({0, 0, zc}, std::numbers::pi / 2, 25 * deg), 0.08, true, 0.05},
        {"tilted 35 deg", &cheese, top_down_tcp({0, 0, zc}, std::numbers::pi / 2, 35 * deg), 0.08, false, 0},
        {"axis 19 deg off", &cheese, top_down_tcp({0, 0, zc}, std::numbers::pi / 2 + 19 * deg), 0.08, true, 0.05},
        {"axis 45 deg off", &cheese, top_down_tcp({0, 0, zc}, std::numbers::pi / 4), 0.08, false, 0},
        {"opening narrower than the box", &cheese, top_down_tcp({0, 0, zc}, std::numbers::pi / 2), 0.04, false, 0},
        {"above the top + 1 cm", &cheese, top_down_tcp({0, 0, cheese.z_top() + 0.011}, std::numbers::pi / 2), 0.08, false, 0},
        {"cylinder any axis", &soup, top_down_tcp({0, 0, soup.pos.z()}, 1.234), 0.08, true, 0.066},
        {"object wider than the opening", &basket, top_down_tcp({0, 0, basket.pos.z()}, 0), 0.08, false, 0},
        {"rim, radial axis", &bowl, top_down_tcp({-0.051, 0, bowl.z_top() - 0.01}, 0), 0.08, true, 0.008},
        {"rim, tangential axis", &bowl, top_down_tcp({-0.051, 0, bowl.z_top() - 0.01}, std::numbers::pi / 2), 0.08, false, 0},
        {"rim, 1.5 cm inside the rim", &bowl, top_down_tcp({-0.036, 0, bowl.z_top() - 0.01}, 0), 0.08, false, 0},
        {"bowl centre (no body site)", &bowl, top_down_tcp({0, 0, bowl.pos.z()}, 0), 0.08, false, 0},
    };
    for (const row& r : rows) {
        INFO(r.what);
        const double wg = grasp_width(*r.b, r.tcp, r.width);
        CHECK((wg > 0) == r.pass);
        if (r.pass) CHECK(wg == Approx(r.wg).margin(1e-9));
    }
}

TEST_CASE("predicates: thresholds just inside and just outside", "[sim][world]") {
    world w;
    const int plate = place(w, make_asset("plate"), 0, 0);
    const int ram = place(w, make_asset("glazed_rim_porcelain_ramekin"), -0.2, 0.2);
    const int cup = place(w, make_asset("alphabet_soup"), 0.2, 0.2);
    const int basket = place(w, make_asset("basket"), -0.2, -0.2);
    add_cabinet(w, 0.1, -0.3);
    const int drawer = w.require("wooden_cabinet_top_drawer");
    add_stove(w, -0.3, 0.3);
    const int knob = w.require("flat_stove_knob");

    auto on_top = [&](int a, int b, double dx, double dz) {
        w[a].pos = vec3(w[b].pos.x() + dx, w[b].pos.y(), w[b].z_top() + w[a].half.z() + dz);
        return w.holds({pred_kind::on, a, b});
    };
    // On(a, b): xy distance < 3 cm for a narrow receptacle (the ramekin), contact within 5 mm.
    CHECK(on_top(cup, ram, 0.029, 0.0));
    CHECK_FALSE(on_top(cup, ram, 0.031, 0.0));
    CHECK(on_top(cup, ram, 0.0, 0.0049));
    CHECK_FALSE(on_top(cup, ram, 0.0, 0.0051));
    // Wide receptacle (the plate, r 0.08): centre inside the top shrunk by 1 cm.
    CHECK(on_top(cup, plate, 0.069, 0.0));
    CHECK_FALSE(on_top(cup, plate, 0.071, 0.0));
    // In(a, basket): centre inside the inner box (0.08 x 0.06 half), resting on the floor.
    w[cup].pos = vec3(w[basket].pos.x() + 0.079, w[basket].pos.y(), w[basket].z_bottom() + 0.01 + w[cup].half.z());
    CHECK(w.holds({pred_kind::in, cup, basket}));
    w[cup].pos.x() += 0.002;
    CHECK_FALSE(w.holds({pred_kind::in, cup, basket}));
    // Drawer: open q < -0.14, closed q > -0.005 (LIBERO's sign: negative = open).
    w.set_joint(drawer, -0.1401);
    CHECK(w.holds({pred_kind::open, drawer, -1}));
    w.set_joint(drawer, -0.1399);
    CHECK_FALSE(w.holds({pred_kind::open, drawer, -1}));
    CHECK_FALSE(w.holds({pred_kind::close, drawer, -1}));
    w.set_joint(drawer, -0.0049);
    CHECK(w.holds({pred_kind::close, drawer, -1}));
    w.set_joint(drawer, -0.0051);
    CHECK_FALSE(w.holds({pred_kind::close, drawer, -1}));
    // Stove knob: on at q >= 0.5 rad.
    w.set_joint(knob, 0.5);
    CHECK(w.holds({pred_kind::turn_on, knob, -1}));
    w.set_joint(knob, 0.4999);
    CHECK_FALSE(w.holds({pred_kind::turn_on, knob, -1}));
    CHECK_FALSE(w.holds({pred_kind::turn_off, knob, -1}));
    w.set_joint(knob, 0.0);
    CHECK(w.holds({pred_kind::turn_off, knob, -1}));
    // Limits clamp: the drawer cannot open past -0.16.
    w.set_joint(drawer, -1.0);
    CHECK(w[drawer].q == Approx(-0.16));
}

TEST_CASE("release drops onto the highest support; drawers carry what rests in them", "[sim][world]") {
    world w;
    const int plate = place(w, make_asset("plate"), -0.1, 0.1);
    const int basket = place(w, make_asset("basket"), -0.1, -0.15);
    const int cup = place(w, make_asset("alphabet_soup"), -0.1, 0.1);
    w[cup].pos.z() = 1.2;
    w.drop(cup);
    CHECK(w[cup].support == plate);
    CHECK(w[cup].z_bottom() == Approx(w[plate].z_top()));
    w[cup].pos = vec3(-0.12, -0.16, 1.3);
    w.drop(cup);
    CHECK(w[cup].support == basket);
    CHECK(w[cup].z_bottom() == Approx(w[basket].z_bottom() + w[basket].floor));
    w[cup].pos = vec3(-0.3, 0.3, 1.3);
    w.drop(cup);
    CHECK(w[cup].support == -1);
    CHECK(w[cup].z_bottom() == Approx(0.90));

    add_cabinet(w, 0.06, 0.2);
    const int d = w.require("wooden_cabinet_bottom_drawer");
    w.set_joint(d, -0.16);
    w[cup].pos = vec3(w[d].pos.x(), w[d].pos.y(), 1.2);
    w.drop(cup);
    CHECK(w[cup].support == d);
    const double x_open = w[cup].pos.x();
    w.set_joint(d, 0.0);
    CHECK(w[cup].pos.x() - x_open == Approx(0.16));
    CHECK(w.holds({pred_kind::in, cup, d}));
}

TEST_CASE("the gripper grasps, carries and releases; a closed gripper pushes", "[sim][world]") {
    world_config cfg;
    cfg.mode = action_mode::ideal_delta;
    world w(cfg);
    // Put a can right under the TCP at grasp height, then close, lift, release.
    const vec3 p = w.tcp().translation();
    body can = make_asset("alphabet_soup");
    can.pos = vec3(p.x(), p.y(), p.z() - 0.02);
    const int c = w.add(can);
    w.step({0, 0, 0, 0, 0, 0, 1});
    CHECK(w.held() == c);
    for (int k = 0; k < 4; ++k) w.step({0, 0, 0, 0, 0, 0, 1});
    CHECK(w.gripper_width() == Approx(0.066));  // fingers stop at the can's width
    const double z0 = w[c].pos.z();
    w.step({0, 0, 0.2f, 0, 0, 0, 1});
    CHECK(w[c].pos.z() - z0 == Approx(w.tcp().translation().z() - p.z()).margin(1e-9));
    w.step({0, 0, 0, 0, 0, 0, -1});
    CHECK(w.held() == -1);
    CHECK(w[c].z_bottom() == Approx(0.90));

    // Push: closed and empty, the TCP sphere moves a can sideways by the penetration depth.
    world wp(cfg);
    for (int k = 0; k < 4; ++k) wp.step({0, 0, 0, 0, 0, 0, 1});  // close on nothing
    const vec3 q = wp.tcp().translation();
    body can2 = make_asset("alphabet_soup");
    can2.pos = vec3(q.x() + 0.033 + 0.015 + 0.002, q.y(), q.z() - 0.01);
    const int c2 = wp.add(can2);
    const double x0 = wp[c2].pos.x();
    wp.step({0.1f, 0, 0, 0, 0, 0, 1});  // 5 mm toward the can: 3 mm of penetration
    CHECK(wp.held() == -1);
    CHECK(wp[c2].pos.x() - x0 == Approx(0.003).margin(5e-4));  // IK tracking error <= 0.5 mm here
}

TEST_CASE("world reports bad names and bad goals", "[sim][world]") {
    world w;
    CHECK_THROWS_WITH(w.require("nope"), Catch::Contains("no body named 'nope'"));
    CHECK_THROWS_WITH(w.set_goal({{pred_kind::on, 0, 1}}), Catch::Contains("out of range"));
    CHECK_THROWS_WITH(make_asset("unicorn"), Catch::Contains("unknown asset type 'unicorn'"));
    CHECK_THROWS_WITH(get_task(suite::goal, 10), Catch::Contains("out of range"));
}
