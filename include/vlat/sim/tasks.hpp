// vlat/sim/tasks.hpp -- assets, scenes and the four LIBERO-like suites (tabletop-world.md §3.1, §10.8).
//
// Instruction strings are LIBERO's task names (BDDL file names with "_" -> " "), verbatim, except the
// one substitution listed in docs/sim.md (libero_10 task 9 uses a drawer instead of the microwave).
// Layouts are our own, inside the top-down reachable patch x in [-0.36, 0.08], |y| <= 0.32 (§1.2),
// keeping each task's relations (between, next to, on, in, left/right, front).
// Init states: id -> seed = hash(suite, task, id); every table-resting object is jittered uniformly by
// +-1 cm in x and y and +-0.05 rad in yaw (LIBERO region size), rejecting overlapping draws. Ids 0-49
// are the evaluation states; ids 50-99 are the disjoint pool for demonstrations.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

enum class suite : std::uint8_t { spatial = 0, object = 1, goal = 2, long_horizon = 3 };
inline constexpr std::array<suite, 4> all_suites{suite::spatial, suite::object, suite::goal, suite::long_horizon};

inline std::string_view suite_name(suite s) {
    switch (s) {
        case suite::spatial: return "libero_spatial";
        case suite::object: return "libero_object";
        case suite::goal: return "libero_goal";
        case suite::long_horizon: return "libero_10";
    }
    return "?";
}
// OpenVLA's max_steps per suite (run_libero_eval.py).
inline int suite_max_steps(suite s) {
    switch (s) {
        case suite::spatial: return 220;
        case suite::object: return 280;
        case suite::goal: return 300;
        case suite::long_horizon: return 520;
    }
    return 0;
}
inline constexpr int tasks_per_suite = 10;
inline constexpr int eval_init_states = 50;   // ids 0..49
inline constexpr int demo_pool_begin = 50;    // ids 50..99
inline constexpr int demo_pool_end = 100;

// ---------------------------------------------------------------------------------------------
// Assets (sizes in metres, §10.6 with the changes noted in docs/sim.md)

inline body make_asset(std::string_view type, std::string name = {}) {
    body b;
    b.name = name.empty() ? std::string(type) : std::move(name);
    auto cyl = [&](double r, double h, Eigen::Vector3f c, std::string noun) {
        b.shape = body_shape::cylinder;
        b.half = vec3(r, r, h / 2);
        b.rgb = c;
        b.noun = std::move(noun);
        b.grasp = 2 * r < 0.08 ? grasp_site::body : grasp_site::none;
    };
    auto box = [&](double x, double y, double h, Eigen::Vector3f c, std::string noun) {
        b.shape = body_shape::box;
        b.half = vec3(x / 2, y / 2, h / 2);
        b.rgb = c;
        b.noun = std::move(noun);
        b.grasp = std::min(x, y) < 0.08 ? grasp_site::body : grasp_site::none;
    };
    using C = Eigen::Vector3f;
    if (type == "akita_black_bowl") {
        cyl(0.055, 0.05, C(0.08f, 0.08f, 0.09f), "black bowl");
        b.grasp = grasp_site::rim;
        b.container = true;
        b.inner_half = vec2(0.045, 0.045);
    } else if (type == "plate") {
        cyl(0.08, 0.015, C(0.92f, 0.92f, 0.88f), "plate");
        b.wide_top = true;
    } else if (type == "glazed_rim_porcelain_ramekin") {
        cyl(0.04, 0.04, C(0.85f, 0.78f, 0.62f), "ramekin");
        b.grasp = grasp_site::none;
    } else if (type == "cookies") {
        box(0.14, 0.09, 0.04, C(0.85f, 0.55f, 0.20f), "cookie box");
        b.grasp = grasp_site::none;
        b.wide_top = true;
    } else if (type == "basket") {
        box(0.18, 0.14, 0.08, C(0.62f, 0.46f, 0.26f), "basket");
        b.grasp = grasp_site::none;
        b.container = true;
        b.inner_half = vec2(0.08, 0.06);
    } else if (type == "alphabet_soup") {
        cyl(0.033, 0.10, C(0.85f, 0.15f, 0.12f), "alphabet soup");
    } else if (type == "cream_cheese") {
        box(0.07, 0.05, 0.05, C(0.85f, 0.88f, 0.95f), "cream cheese");
    } else if (type == "salad_dressing") {
        cyl(0.03, 0.14, C(0.35f, 0.65f, 0.25f), "salad dressing");
    } else if (type == "bbq_sauce") {
        box(0.06, 0.05, 0.13, C(0.40f, 0.20f, 0.10f), "bbq sauce");
    } else if (type == "ketchup") {
        box(0.06, 0.045, 0.15, C(0.80f, 0.05f, 0.05f), "ketchup");
    } else if (type == "tomato_sauce") {
        cyl(0.033, 0.09, C(0.95f, 0.40f, 0.15f), "tomato sauce");
    } else if (type == "butter") {
        box(0.07, 0.04, 0.04, C(0.95f, 0.90f, 0.35f), "butter");
    } else if (type == "milk") {
        box(0.06, 0.06, 0.14, C(0.95f, 0.95f, 0.95f), "milk");
    } else if (type == "chocolate_pudding") {
        box(0.06, 0.05, 0.05, C(0.35f, 0.22f, 0.12f), "chocolate pudding");
    } else if (type == "orange_juice") {
        box(0.06, 0.06, 0.14, C(1.00f, 0.60f, 0.05f), "orange juice");
    } else if (type == "wine_bottle") {
        cyl(0.035, 0.20, C(0.10f, 0.30f, 0.12f), "wine bottle");
    } else if (type == "wine_rack") {
        box(0.12, 0.16, 0.06, C(0.50f, 0.30f, 0.15f), "rack");
        b.grasp = grasp_site::none;
        b.movable = false;
        b.kind = body_kind::fixture;
        b.container = true;
        b.inner_half = vec2(0.05, 0.07);
    } else if (type == "moka_pot") {
        cyl(0.035, 0.12, C(0.70f, 0.70f, 0.72f), "moka pot");
    } else if (type == "white_mug") {
        cyl(0.035, 0.09, C(0.97f, 0.97f, 0.97f), "white mug");
    } else if (type == "yellow_white_mug") {
        cyl(0.035, 0.09, C(0.95f, 0.85f, 0.30f), "yellow and white mug");
    } else if (type == "black_book") {
        box(0.04, 0.15, 0.20, C(0.12f, 0.12f, 0.14f), "book");
    } else if (type == "caddy_compartment") {
        box(0.10, 0.20, 0.06, C(0.45f, 0.55f, 0.70f), "compartment");
        b.grasp = grasp_site::none;
        b.movable = false;
        b.kind = body_kind::fixture;
        b.container = true;
        b.inner_half = vec2(0.04, 0.09);
    } else {
        VLAT_CHECK(false, "make_asset: unknown asset type '" << type << "'");
    }
    return b;
}

// Places a body resting on the table (or on `support`) with its centre at (x, y).
inline int place(world& w, body b, double x, double y, double yaw = 0, int support = -1) {
    const double base = support < 0 ? w.config().table_z : (w[support].container ? w[support].z_bottom() + w[support].floor : w[support].z_top());
    b.pos = vec3(x, y, base + b.half.z());
    b.yaw = yaw;
    b.support = support;
    return w.add(std::move(b));
}

// Wooden cabinet facing the robot (front face toward -x) with top/middle/bottom drawers that open
// along -x, and a wide top surface. Returns the cabinet index; drawers are "<name>_<level>_drawer".
inline int add_cabinet(world& w, double x, double y, std::string name = "wooden_cabinet") {
    body c;
    c.name = name;
    c.noun = "cabinet";
    c.kind = body_kind::fixture;
    c.movable = false;
    c.half = vec3(0.09, 0.11, 0.11);
    c.rgb = Eigen::Vector3f(0.55f, 0.36f, 0.20f);
    c.wide_top = true;
    const int ci = place(w, c, x, y);
    const char* levels[3] = {"bottom", "middle", "top"};
    for (int k = 0; k < 3; ++k) {
        body d;
        d.name = name + "_" + levels[k] + "_drawer";
        d.noun = std::string(levels[k]) + " drawer";
        d.kind = body_kind::drawer;
        d.movable = false;
        d.grasp = grasp_site::handle;
        d.half = vec3(0.085, 0.10, 0.03);
        d.rgb = Eigen::Vector3f(0.62f, 0.42f, 0.25f);
        d.container = true;
        d.inner_half = vec2(0.075, 0.09);
        d.floor = 0.005;
        d.axis = vec3(-1, 0, 0);
        d.closed_pos = vec3(x - 0.09 + 0.085 + 0.002, y, w.config().table_z + 0.04 + 0.07 * k);
        d.pos = d.closed_pos;
        d.q_lo = -0.16;
        d.q_hi = 0.0;
        d.parent = ci;
        d.support = -2;  // fixture part: never dropped onto the table
        w.add(std::move(d));
    }
    return ci;
}

// Flat stove with a knob near its front-right corner (robot view). Returns the stove index; the
// knob is "<name>_knob".
inline int add_stove(world& w, double x, double y, std::string name = "flat_stove") {
    body s;
    s.name = name;
    s.noun = "stove";
    s.kind = body_kind::fixture;
    s.movable = false;
    s.half = vec3(0.10, 0.10, 0.01);
    s.rgb = Eigen::Vector3f(0.25f, 0.25f, 0.27f);
    s.wide_top = true;
    const int si = place(w, s, x, y);
    body k;
    k.name = name + "_knob";
    k.noun = "knob";
    k.kind = body_kind::knob;
    k.shape = body_shape::cylinder;
    k.movable = false;
    k.grasp = grasp_site::handle;
    k.half = vec3(0.015, 0.015, 0.01);
    k.rgb = Eigen::Vector3f(0.75f, 0.75f, 0.78f);
    k.q_lo = 0.0;
    k.q_hi = 2.1;
    k.parent = si;
    k.support = -2;
    place(w, k, x - 0.075, y - 0.075, 0, si);
    w[w.find(name + "_knob")].support = -2;
    return si;
}

// ---------------------------------------------------------------------------------------------
// Tasks

enum class skill_kind : std::uint8_t { place_on, place_in, place_right_of, open_drawer, close_drawer, turn_on, push_front_of };

struct skill {
    skill_kind kind;
    std::string a;   // the body acted on (object, drawer, stove)
    std::string b;   // the receptacle / reference, if any
    int slot = 0;    // placement slot when several objects go to one receptacle (-1, 0, +1)
};

struct goal_term {
    pred_kind kind;
    std::string a, b;
};

struct task_def {
    suite s = suite::spatial;
    int index = 0;
    std::string language;
    std::vector<goal_term> goal;
    std::vector<skill> plan;
    std::vector<std::string> of_interest;  // target first, then receptacle(s): perturbations move these
    int scene = 0;                         // scene builder id within the suite
    int variant = 0;                       // per-task layout parameter for the builder
};

namespace detail {
// Spatial: bowl_1 location per task (REL_k), bowl_2 location (a non-confusable spot).
struct spatial_layout { double bx, by; int bowl_on; double dx, dy; };  // bowl_on: 0 table, 1 box, 2 drawer, 3 ramekin, 4 stove, 5 cabinet
inline const std::array<spatial_layout, 10>& spatial_layouts() {
    static const std::array<spatial_layout, 10> l{{
        {-0.165, 0.20, 0, -0.12, -0.10},  // between the plate and the ramekin
        {-0.31, 0.08, 0, -0.12, -0.10},   // next to the ramekin
        {-0.22, 0.0, 0, -0.12, -0.10},     // from table center
        {-0.06, 0.03, 1, -0.31, 0.08},     // on the cookie box
        {-0.12, -0.20, 2, -0.22, 0.0},     // in the top drawer of the wooden cabinet
        {-0.31, 0.20, 3, -0.22, 0.0},      // on the ramekin
        {-0.12, -0.10, 0, -0.31, 0.08},   // next to the cookie box
        {-0.30, -0.20, 4, -0.31, 0.08},    // on the stove
        {-0.16, 0.21, 0, -0.22, 0.0},      // next to the plate (ramekin moved away)
        {0.01, -0.22, 5, -0.31, 0.08},     // on the wooden cabinet
    }};
    return l;
}
inline const std::array<const char*, 10>& grocery_types() {
    static const std::array<const char*, 10> g{"alphabet_soup", "cream_cheese", "salad_dressing", "bbq_sauce", "ketchup",
                                               "tomato_sauce", "butter", "milk", "chocolate_pudding", "orange_juice"};
    return g;
}
}  // namespace detail

inline std::vector<task_def> make_suite(suite s) {
    std::vector<task_def> t;
    auto add = [&](std::string lang, std::vector<goal_term> g, std::vector<skill> plan, std::vector<std::string> oi, int scene, int variant) {
        task_def d;
        d.s = s;
        d.index = static_cast<int>(t.size());
        d.language = std::move(lang);
        d.goal = std::move(g);
        d.plan = std::move(plan);
        d.of_interest = std::move(oi);
        d.scene = scene;
        d.variant = variant;
        t.push_back(std::move(d));
    };
    using P = pred_kind;
    using K = skill_kind;
    switch (s) {
        case suite::spatial: {
            const char* rel[10] = {"between the plate and the ramekin", "next to the ramekin", "from table center", "on the cookie box",
                                   "in the top drawer of the wooden cabinet", "on the ramekin", "next to the cookie box", "on the stove",
                                   "next to the plate", "on the wooden cabinet"};
            for (int k = 0; k < 10; ++k)
                add(std::string("pick up the black bowl ") + rel[k] + " and place it on the plate",
                    {{P::on, "akita_black_bowl_1", "plate_1"}}, {{K::place_on, "akita_black_bowl_1", "plate_1"}},
                    {"akita_black_bowl_1", "plate_1"}, 0, k);
            break;
        }
        case suite::object: {
            for (int k = 0; k < 10; ++k) {
                const std::string obj = std::string(detail::grocery_types()[static_cast<std::size_t>(k)]) + "_1";
                const std::string noun = make_asset(detail::grocery_types()[static_cast<std::size_t>(k)]).noun;
                add("pick up the " + noun + " and place it in the basket", {{P::in, obj, "basket_1"}},
                    {{K::place_in, obj, "basket_1"}}, {obj, "basket_1"}, 0, k);
            }
            break;
        }
        case suite::goal: {
            const std::string bowl = "akita_black_bowl_1", plate = "plate_1", wine = "wine_bottle_1", cheese = "cream_cheese_1";
            const std::string cab = "wooden_cabinet", top = "wooden_cabinet_top_drawer", mid = "wooden_cabinet_middle_drawer";
            add("open the middle drawer of the cabinet", {{P::open, mid, ""}}, {{K::open_drawer, mid, ""}}, {mid}, 0, 0);
            add("put the bowl on the stove", {{P::on, bowl, "flat_stove"}}, {{K::place_on, bowl, "flat_stove"}}, {bowl, "flat_stove"}, 0, 1);
            add("put the wine bottle on top of the cabinet", {{P::on, wine, cab}}, {{K::place_on, wine, cab}}, {wine, cab}, 0, 2);
            add("open the top drawer and put the bowl inside", {{P::open, top, ""}, {P::in, bowl, top}},
                {{K::open_drawer, top, ""}, {K::place_in, bowl, top}}, {bowl, top}, 0, 3);
            add("put the bowl on top of the cabinet", {{P::on, bowl, cab}}, {{K::place_on, bowl, cab}}, {bowl, cab}, 0, 4);
            add("push the plate to the front of the stove", {{P::front_of, plate, "flat_stove"}}, {{K::push_front_of, plate, "flat_stove"}},
                {plate, "flat_stove"}, 0, 5);
            add("put the cream cheese in the bowl", {{P::in, cheese, bowl}}, {{K::place_in, cheese, bowl}}, {cheese, bowl}, 0, 6);
            add("turn on the stove", {{P::turn_on, "flat_stove_knob", ""}}, {{K::turn_on, "flat_stove_knob", ""}}, {"flat_stove"}, 0, 7);
            add("put the bowl on the plate", {{P::on, bowl, plate}}, {{K::place_on, bowl, plate}}, {bowl, plate}, 0, 8);
            add("put the wine bottle on the rack", {{P::in, wine, "wine_rack_1"}}, {{K::place_in, wine, "wine_rack_1"}}, {wine, "wine_rack_1"}, 0, 9);
            break;
        }
        case suite::long_horizon: {
            const std::string soup = "alphabet_soup_1", tomato = "tomato_sauce_1", cheese = "cream_cheese_1", butter = "butter_1", basket = "basket_1";
            add("put both the alphabet soup and the tomato sauce in the basket", {{P::in, soup, basket}, {P::in, tomato, basket}},
                {{K::place_in, soup, basket, -1}, {K::place_in, tomato, basket, 1}}, {soup, basket, tomato}, 0, 0);
            add("put both the cream cheese box and the butter in the basket", {{P::in, cheese, basket}, {P::in, butter, basket}},
                {{K::place_in, cheese, basket, -1}, {K::place_in, butter, basket, 1}}, {cheese, basket, butter}, 0, 1);
            add("turn on the stove and put the moka pot on it", {{P::turn_on, "flat_stove_knob", ""}, {P::on, "moka_pot_1", "flat_stove"}},
                {{K::turn_on, "flat_stove_knob", ""}, {K::place_on, "moka_pot_1", "flat_stove"}}, {"moka_pot_1", "flat_stove"}, 1, 0);
            add("put the black bowl in the bottom drawer of the cabinet and close it",
                {{P::in, "akita_black_bowl_1", "wooden_cabinet_bottom_drawer"}, {P::close, "wooden_cabinet_bottom_drawer", ""}},
                {{K::place_in, "akita_black_bowl_1", "wooden_cabinet_bottom_drawer"}, {K::close_drawer, "wooden_cabinet_bottom_drawer", ""}},
                {"akita_black_bowl_1", "wooden_cabinet_bottom_drawer"}, 2, 0);
            add("put the white mug on the left plate and put the yellow and white mug on the right plate",
                {{P::on, "white_mug_1", "plate_1"}, {P::on, "yellow_white_mug_1", "plate_2"}},
                {{K::place_on, "white_mug_1", "plate_1"}, {K::place_on, "yellow_white_mug_1", "plate_2"}},
                {"white_mug_1", "plate_1", "yellow_white_mug_1", "plate_2"}, 3, 0);
            add("pick up the book and place it in the back compartment of the caddy", {{P::in, "black_book_1", "caddy_back"}},
                {{K::place_in, "black_book_1", "caddy_back"}}, {"black_book_1", "caddy_back"}, 4, 0);
            add("put the white mug on the plate and put the chocolate pudding to the right of the plate",
                {{P::on, "white_mug_1", "plate_1"}, {P::right_of, "chocolate_pudding_1", "plate_1"}},
                {{K::place_on, "white_mug_1", "plate_1"}, {K::place_right_of, "chocolate_pudding_1", "plate_1"}},
                {"white_mug_1", "plate_1", "chocolate_pudding_1"}, 3, 1);
            add("put both the alphabet soup and the cream cheese box in the basket", {{P::in, soup, basket}, {P::in, cheese, basket}},
                {{K::place_in, soup, basket, -1}, {K::place_in, cheese, basket, 1}}, {soup, basket, cheese}, 0, 2);
            add("put both moka pots on the stove", {{P::on, "moka_pot_1", "flat_stove"}, {P::on, "moka_pot_2", "flat_stove"}},
                {{K::place_on, "moka_pot_1", "flat_stove", -1}, {K::place_on, "moka_pot_2", "flat_stove", 1}},
                {"moka_pot_1", "flat_stove", "moka_pot_2"}, 1, 1);
            // Substitution: LIBERO's "put the yellow and white mug in the microwave and close it"; the
            // world has no microwave, so the same In + Close structure uses the cabinet's top drawer.
            add("put the yellow and white mug in the top drawer of the cabinet and close it",
                {{P::in, "yellow_white_mug_1", "wooden_cabinet_top_drawer"}, {P::close, "wooden_cabinet_top_drawer", ""}},
                {{K::place_in, "yellow_white_mug_1", "wooden_cabinet_top_drawer"}, {K::close_drawer, "wooden_cabinet_top_drawer", ""}},
                {"yellow_white_mug_1", "wooden_cabinet_top_drawer"}, 2, 1);
            break;
        }
    }
    return t;
}

inline const task_def& get_task(suite s, int index) {
    static const std::array<std::vector<task_def>, 4> all{make_suite(suite::spatial), make_suite(suite::object),
                                                          make_suite(suite::goal), make_suite(suite::long_horizon)};
    const auto& v = all[static_cast<std::size_t>(s)];
    VLAT_CHECK(index >= 0 && index < static_cast<int>(v.size()),
               "get_task: task index " << index << " out of range [0, " << v.size() << ") for " << suite_name(s));
    return v[static_cast<std::size_t>(index)];
}

// Builds the canonical (un-jittered) scene of a task into an empty world.
inline void build_scene(world& w, const task_def& t) {
    switch (t.s) {
        case suite::spatial: {
            const auto& l = detail::spatial_layouts()[static_cast<std::size_t>(t.variant)];
            const int cab = add_cabinet(w, 0.06, -0.22);
            (void)cab;
            const int stove = add_stove(w, -0.31, -0.22);
            place(w, make_asset("plate", "plate_1"), 0.0, 0.20);
            const bool ramekin_far = t.variant == 8;
            const int ram = place(w, make_asset("glazed_rim_porcelain_ramekin", "glazed_rim_porcelain_ramekin_1"),
                                  ramekin_far ? -0.31 : -0.31, ramekin_far ? 0.08 : 0.20);
            const int cookies = place(w, make_asset("cookies", "cookies_1"), -0.06, 0.03);
            int sup = -1;
            if (l.bowl_on == 1) sup = cookies;
            if (l.bowl_on == 2) {
                const int d = w.require("wooden_cabinet_top_drawer");
                w.set_joint(d, -0.16);
                sup = d;
            }
            if (l.bowl_on == 3) sup = ram;
            if (l.bowl_on == 4) sup = stove;
            if (l.bowl_on == 5) sup = w.require("wooden_cabinet");
            double bx = l.bx, by = l.by;
            if (sup >= 0 && l.bowl_on != 2) { bx = w[sup].pos.x(); by = w[sup].pos.y(); }
            if (l.bowl_on == 5) bx = 0.01;
            if (l.bowl_on == 2) { bx = w[sup].pos.x(); by = w[sup].pos.y(); }
            place(w, make_asset("akita_black_bowl", "akita_black_bowl_1"), bx, by, 0, sup);
            double dx = l.dx, dy = l.dy;
            if (ramekin_far && dx == -0.31 && dy == 0.08) { dx = -0.22; dy = 0.0; }
            place(w, make_asset("akita_black_bowl", "akita_black_bowl_2"), dx, dy);
            break;
        }
        case suite::object: {
            place(w, make_asset("basket", "basket_1"), -0.06, 0.19);
            // Six of the ten groceries: the target and the next five (cyclically), in fixed slots.
            const std::array<std::array<double, 2>, 6> slots{{{-0.32, 0.04}, {-0.20, 0.04}, {-0.08, 0.01}, {-0.32, -0.12}, {-0.20, -0.12}, {-0.06, -0.13}}};
            for (int k = 0; k < 6; ++k) {
                const auto* type = detail::grocery_types()[static_cast<std::size_t>((t.variant + k) % 10)];
                const auto& sl = slots[static_cast<std::size_t>((t.variant * 7 + k * 5) % 6)];
                place(w, make_asset(type, std::string(type) + "_1"), sl[0], sl[1]);
            }
            break;
        }
        case suite::goal: {
            add_cabinet(w, 0.06, -0.22);
            add_stove(w, -0.30, -0.20);
            place(w, make_asset("plate", "plate_1"), -0.11, 0.07);
            place(w, make_asset("akita_black_bowl", "akita_black_bowl_1"), -0.29, 0.10);
            place(w, make_asset("wine_bottle", "wine_bottle_1"), 0.0, 0.24);
            place(w, make_asset("wine_rack", "wine_rack_1"), -0.25, 0.26);
            place(w, make_asset("cream_cheese", "cream_cheese_1"), 0.03, 0.04, std::numbers::pi / 2);
            break;
        }
        case suite::long_horizon: {
            switch (t.scene) {
                case 0: {  // basket scene
                    place(w, make_asset("basket", "basket_1"), -0.06, 0.19);
                    place(w, make_asset("alphabet_soup", "alphabet_soup_1"), -0.30, 0.05);
                    place(w, make_asset("tomato_sauce", "tomato_sauce_1"), -0.18, 0.02);
                    place(w, make_asset("cream_cheese", "cream_cheese_1"), -0.06, -0.02);
                    place(w, make_asset("butter", "butter_1"), -0.30, -0.10);
                    place(w, make_asset("ketchup", "ketchup_1"), -0.18, -0.13);
                    place(w, make_asset("milk", "milk_1"), -0.04, -0.15);
                    break;
                }
                case 1: {  // stove + moka pots
                    add_stove(w, -0.20, -0.16);
                    place(w, make_asset("moka_pot", "moka_pot_1"), -0.28, 0.12);
                    if (t.variant == 1) place(w, make_asset("moka_pot", "moka_pot_2"), -0.14, 0.12);
                    place(w, make_asset("plate", "plate_1"), 0.0, 0.16);
                    break;
                }
                case 2: {  // cabinet scene: the drawer starts open
                    add_cabinet(w, 0.06, -0.18);
                    const char* drawer = t.variant == 0 ? "wooden_cabinet_bottom_drawer" : "wooden_cabinet_top_drawer";
                    w.set_joint(w.require(drawer), -0.16);
                    if (t.variant == 0) place(w, make_asset("akita_black_bowl", "akita_black_bowl_1"), -0.22, 0.12);
                    else place(w, make_asset("yellow_white_mug", "yellow_white_mug_1"), -0.22, 0.12);
                    place(w, make_asset("plate", "plate_1"), -0.02, 0.18);
                    break;
                }
                case 3: {  // mugs + plates; variant 1 adds the pudding and uses one plate
                    place(w, make_asset("plate", "plate_1"), -0.12, t.variant == 0 ? 0.17 : 0.10);
                    if (t.variant == 0) place(w, make_asset("plate", "plate_2"), -0.12, -0.14);
                    place(w, make_asset("white_mug", "white_mug_1"), -0.30, t.variant == 0 ? 0.02 : -0.14);
                    if (t.variant == 0) place(w, make_asset("yellow_white_mug", "yellow_white_mug_1"), 0.02, 0.01);
                    else place(w, make_asset("chocolate_pudding", "chocolate_pudding_1"), 0.0, -0.10);
                    break;
                }
                case 4: {  // caddy + book: back = farther from the robot (+x)
                    body front = make_asset("caddy_compartment", "caddy_front");
                    front.noun = "front compartment";
                    place(w, front, -0.10, -0.16);
                    body back = make_asset("caddy_compartment", "caddy_back");
                    back.noun = "back compartment";
                    place(w, back, 0.0, -0.16);
                    place(w, make_asset("black_book", "black_book_1"), -0.25, 0.14);
                    place(w, make_asset("white_mug", "white_mug_1"), -0.05, 0.16);
                    break;
                }
            }
            break;
        }
    }
    std::vector<predicate> g;
    for (const goal_term& gt : t.goal) g.push_back({gt.kind, w.require(gt.a), gt.b.empty() ? -1 : w.require(gt.b)});
    w.set_goal(std::move(g));
}

// Seed of (suite, task, init id, salt): SplitMix64 over the packed fields.
inline std::uint64_t init_seed(suite s, int task, int init_id, std::uint64_t salt = 0) {
    std::uint64_t x = (std::uint64_t(s) << 56) ^ (std::uint64_t(std::uint32_t(task)) << 40) ^ std::uint64_t(std::uint32_t(init_id)) ^ (salt * 0x9E3779B97F4A7C15ull);
    splitmix64_next(x);
    return splitmix64_next(x);
}

// True when two table-resting bodies overlap with 5 mm clearance (fixture pairs are placed by design).
inline bool layout_overlaps(const world& w) {
    const auto bs = w.bodies();
    for (std::size_t i = 0; i < bs.size(); ++i) {
        if (bs[i].support != -1 || bs[i].kind == body_kind::drawer || bs[i].kind == body_kind::knob) continue;
        for (std::size_t j = i + 1; j < bs.size(); ++j) {
            if (bs[j].support != -1 || bs[j].kind == body_kind::drawer || bs[j].kind == body_kind::knob) continue;
            if (bs[i].kind == body_kind::fixture && bs[j].kind == body_kind::fixture) continue;  // fixed by design
            if (footprints_overlap(bs[i], bs[j], 0.005)) return true;
        }
    }
    return false;
}

// Jitters every movable table-resting object by +-`xy` (m) and +-`yaw` (rad); resamples on overlap.
inline void jitter_layout(world& w, vlat::rng& r, double xy = 0.01, double yaw = 0.05) {
    std::vector<vec3> pos0;
    std::vector<double> yaw0;
    for (const body& b : w.bodies()) {
        pos0.push_back(b.pos);
        yaw0.push_back(b.yaw);
    }
    for (int attempt = 0; attempt < 200; ++attempt) {
        for (std::size_t i = 0; i < w.bodies().size(); ++i) {
            body& b = w.bodies()[i];
            if (!b.movable || b.kind != body_kind::object) continue;
            const vec3 delta((2 * r.uniform_d() - 1) * xy, (2 * r.uniform_d() - 1) * xy, 0);
            const double dyaw = (2 * r.uniform_d() - 1) * yaw;
            if (b.support == -1 || w[b.support].kind == body_kind::object || w[b.support].kind == body_kind::fixture ||
                w[b.support].kind == body_kind::drawer) {
                w.translate_tree(static_cast<int>(i), pos0[i] - b.pos + delta);
                b.yaw = yaw0[i] + dyaw;
            }
        }
        if (!layout_overlaps(w)) return;
    }
    VLAT_CHECK(false, "jitter_layout: no overlap-free layout after 200 draws");
}

// The world of (task, init id): canonical scene, then the seeded jitter.
inline void make_init_state(world& w, const task_def& t, int init_id) {
    VLAT_CHECK(init_id >= 0, "make_init_state: negative init id " << init_id);
    w = world(w.config(), w.model());
    build_scene(w, t);
    vlat::rng r(init_seed(t.s, t.index, init_id));
    jitter_layout(w, r);
}

}  // namespace vlat::sim
