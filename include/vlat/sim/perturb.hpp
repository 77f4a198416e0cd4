// vlat/sim/perturb.hpp -- seeded, levelled perturbations mirroring LIBERO-Plus and LIBERO-PRO.
//
// Every (suite, task, init id, axis, level, variant) is one deterministic episode. Levels 1..5 grow
// the perturbation's parameter monotonically (tabletop-world.md §10.10); level 0 is clean.
//   camera      az +-{5,15,30,45,67.5} deg, el {0,0,15,15,15} deg, scale {1,1.15,1.3,1.5,1.875},
//               look yaw/pitch +-{2,4,6,8,10} deg, fov +-{0,0,0,5,10} deg
//   robot_init  q = q_home + r u, u uniform on S^6, r = 0.1 L rad; redrawn if a limit is violated
//               or the TCP is below table + 5 cm
//   language    the task's rewrite of kind L from the bank (synonyms, polite wrapper, added context,
//               descriptive references, goal-state phrasing with a constraint)
//   light       ambient {0.8,0.6,0.4,0.2,0.02} x 0.3/0.3, diffuse x {0.9,0.75,0.6,0.5,0.2},
//               direction azimuth +-{30,45,60,75,90} deg, tint up to {0,10,20,30,40} %
//   background  wall and table colours rotated in hue by {15,45,90,135,180} deg (table and wall
//               independently at L >= 4)
//   sensor      Gaussian noise sigma {4,8,12,20,32} (variant even) or Gaussian blur sigma
//               {0.5,0.8,1.2,1.8,2.5} px (variant odd); agentview only
//   distractors N = L extra groceries at free reachable spots
//   displacement the target and (independently) a movable receptacle moved by U{[1,2],[2,4],[4,7],
//               [7,10],[10,15]} cm in a random direction; redrawn if it overlaps or leaves reach
//   position_swap  (PRO) the target's and the receptacle's init positions exchanged; when the
//               receptacle is a fixture, the target is swapped with another movable object
//   object_swap (PRO) the target recoloured and resized x U(0.8, 1.2) keeping its noun (variant even)
//               or with the noun updated to the new colour (variant odd)
//   rephrase    (PRO) one of the bank's rewrites (variant mod 5)
//   task_swap   (PRO) the same scene with a different valid goal and its instruction
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/observe.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

enum class axis : std::uint8_t {
    none, camera, robot_init, language, light, background, sensor_noise, layout_distractors, layout_displacement,
    position_swap, object_swap, language_rephrase, task_swap
};
inline constexpr std::array<axis, 8> plus_axes{axis::camera, axis::robot_init, axis::language, axis::light,
                                               axis::background, axis::sensor_noise, axis::layout_distractors, axis::layout_displacement};
inline constexpr std::array<axis, 4> pro_axes{axis::position_swap, axis::object_swap, axis::language_rephrase, axis::task_swap};

inline std::string_view axis_name(axis a) {
    switch (a) {
        case axis::none: return "clean";
        case axis::camera: return "camera";
        case axis::robot_init: return "robot_init";
        case axis::language: return "language";
        case axis::light: return "light";
        case axis::background: return "background";
        case axis::sensor_noise: return "sensor_noise";
        case axis::layout_distractors: return "distractors";
        case axis::layout_displacement: return "displacement";
        case axis::position_swap: return "position_swap";
        case axis::object_swap: return "object_swap";
        case axis::language_rephrase: return "rephrase";
        case axis::task_swap: return "task_swap";
    }
    return "?";
}
inline bool is_binary(axis a) { return a == axis::position_swap || a == axis::object_swap || a == axis::language_rephrase || a == axis::task_swap; }

struct perturbation {
    axis ax = axis::none;
    int level = 0;    // 0 clean, 1..5 (binary axes: 1)
    int variant = 0;  // which draw of the (axis, level)
};

// ---------------------------------------------------------------------------------------------
// Language bank: five hand-written rewrite kinds per skill, composed over the task's plan.

namespace detail {
inline std::string describe(std::string_view noun) {  // descriptive references (kind 4)
    struct e { const char* n; const char* d; };
    static const e table[] = {
        {"black bowl", "dark round bowl"}, {"plate", "flat white dish"}, {"basket", "woven storage container"},
        {"stove", "cooktop"}, {"cabinet", "wooden chest of drawers"}, {"wine bottle", "tall green glass bottle"},
        {"rack", "wooden bottle holder"}, {"cream cheese", "small white box of spread"}, {"alphabet soup", "red soup can"},
        {"tomato sauce", "orange can of sauce"}, {"butter", "yellow butter pack"}, {"ketchup", "red condiment bottle"},
        {"milk", "white carton"}, {"orange juice", "orange carton"}, {"salad dressing", "green dressing bottle"},
        {"bbq sauce", "brown sauce bottle"}, {"chocolate pudding", "brown dessert box"}, {"moka pot", "metal coffee maker"},
        {"white mug", "plain white cup"}, {"yellow and white mug", "two-tone yellow cup"}, {"book", "dark hardcover"},
        {"back compartment", "rear slot"}, {"top drawer", "uppermost drawer"}, {"middle drawer", "centre drawer"},
        {"bottom drawer", "lowest drawer"}, {"knob", "dial"}};
    for (const e& x : table)
        if (noun == x.n) return x.d;
    return std::string(noun);
}
inline std::string phrase(int kind, const skill& s, const world& w, bool first) {
    const std::string a = w[w.require(s.a)].noun;
    const std::string b = s.b.empty() ? std::string() : w[w.require(s.b)].noun;
    const std::string da = describe(a), db = describe(b);
    switch (s.kind) {
        case skill_kind::place_on:
            switch (kind) {
                case 1: return "grab the " + a + " and set it on the " + b;
                case 2: return std::string(first ? "could you please " : "then kindly ") + "put the " + a + " onto the " + b;
                case 3: return "while the rest of the table stays as it is, take the " + a + " and place it on the " + b;
                case 4: return "move the " + da + " onto the " + db;
                default: return "make sure the " + a + " ends up resting on the " + b;
            }
        case skill_kind::place_in:
            switch (kind) {
                case 1: return "grab the " + a + " and drop it into the " + b;
                case 2: return std::string(first ? "could you please " : "then kindly ") + "put the " + a + " inside the " + b;
                case 3: return "we are tidying up, so pick up the " + a + " and place it in the " + b;
                case 4: return "put the " + da + " into the " + db;
                default: return "make sure the " + b + " contains the " + a;
            }
        case skill_kind::place_right_of:
            switch (kind) {
                case 1: return "set the " + a + " down to the right of the " + b;
                case 2: return std::string(first ? "could you please " : "then kindly ") + "put the " + a + " on the right side of the " + b;
                case 3: return "leaving the rest alone, move the " + a + " so it sits right of the " + b;
                case 4: return "place the " + da + " to the right of the " + db;
                default: return "make sure the " + a + " ends up on the right of the " + b;
            }
        case skill_kind::open_drawer:
            switch (kind) {
                case 1: return "pull open the " + a + " of the cabinet";
                case 2: return std::string(first ? "could you please " : "then kindly ") + "open the " + a;
                case 3: return "we need some storage space, so open the " + a + " of the cabinet";
                case 4: return "slide out the " + da;
                default: return "make sure the " + a + " is open";
            }
        case skill_kind::close_drawer:
            switch (kind) {
                case 1: return "push the " + a + " shut";
                case 2: return std::string(first ? "could you please " : "then kindly ") + "close the " + a;
                case 3: return "to keep things neat, close the " + a + " afterwards";
                case 4: return "slide the " + da + " back in";
                default: return "make sure the " + a + " ends up closed";
            }
        case skill_kind::turn_on:
            switch (kind) {
                case 1: return "switch on the stove";
                case 2: return std::string(first ? "could you please " : "then kindly ") + "turn the stove on";
                case 3: return "it is time to cook, so turn on the stove";
                case 4: return "turn the dial of the " + describe("stove") + " to on";
                default: return "make sure the stove is on";
            }
        case skill_kind::push_front_of:
            switch (kind) {
                case 1: return "slide the " + a + " in front of the " + b;
                case 2: return std::string(first ? "could you please " : "then kindly ") + "push the " + a + " to the front of the " + b;
                case 3: return "without lifting it, push the " + a + " over to the front of the " + b;
                case 4: return "nudge the " + da + " in front of the " + db;
                default: return "make sure the " + a + " ends up in front of the " + b;
            }
    }
    return {};
}
}  // namespace detail

// Rewrite `kind` (1..5) of the task's instruction, phrased from the world's nouns.
inline std::string rewrite(const task_def& t, const world& w, int kind) {
    VLAT_CHECK(kind >= 1 && kind <= 5, "rewrite: kind " << kind << " outside [1, 5]");
    std::string out;
    if (t.s == suite::spatial) {
        static const char* rel[10] = {"between the plate and the ramekin", "next to the ramekin", "at the table center", "on the cookie box",
                                      "in the top drawer of the wooden cabinet", "on the ramekin", "next to the cookie box", "on the stove",
                                      "next to the plate", "on the wooden cabinet"};
        const std::string r = rel[t.variant];
        switch (kind) {
            case 1: return "grab the black bowl " + r + " and set it on the plate";
            case 2: return "could you please pick up the black bowl " + r + " and put it on the plate";
            case 3: return "the table needs tidying: take the black bowl " + r + " and place it on the plate";
            case 4: return "lift the dark round bowl " + r + " and put it on the flat white dish";
            default: return "make sure the black bowl that is " + r + " ends up on the plate, and leave the other bowl alone";
        }
    }
    for (std::size_t i = 0; i < t.plan.size(); ++i) {
        if (i > 0) out += " and ";
        out += detail::phrase(kind, t.plan[i], w, i == 0);
    }
    if (kind == 5) out += ", without disturbing anything else";
    return out;
}

// ---------------------------------------------------------------------------------------------
// Episodes

struct episode {
    task_def task;               // possibly modified (language, goal, plan) by the perturbation
    visual_settings visual;
    int init_id = 0;
    perturbation pert;
    bool applicable = true;      // false when the axis has no valid instance for this task (task swap)
};

namespace detail {
inline bool in_reach(const vec2& p) { return p.x() >= -0.36 && p.x() <= 0.06 && std::abs(p.y()) <= 0.30; }

inline bool set_table_xy(world& w, int i, const vec2& xy) {
    body& b = w[i];
    const vec3 old = b.pos;
    b.support = -1;
    w.translate_tree(i, vec3(xy.x(), xy.y(), 0) - vec3(old.x(), old.y(), 0));
    w.translate_tree(i, vec3(0, 0, w.config().table_z + b.half.z() - b.pos.z()));
    return true;
}
inline Eigen::Vector3f hue_rotate(const Eigen::Vector3f& c, double deg) {
    // Rotation about the grey axis (1,1,1)/sqrt(3) in RGB space.
    const Eigen::Vector3f axis_v = Eigen::Vector3f::Ones().normalized();
    const Eigen::Matrix3f r = Eigen::AngleAxisf(static_cast<float>(deg * std::numbers::pi / 180.0), axis_v).toRotationMatrix();
    return (r * c).cwiseMax(0.f).cwiseMin(1.f);
}
}  // namespace detail

// Builds the world and settings of one (task, init id, perturbation) episode.
inline episode make_episode(world& w, const task_def& task, int init_id, const perturbation& p) {
    VLAT_CHECK(p.level >= 0 && p.level <= 5, "make_episode: level " << p.level << " outside [0, 5]");
    episode e;
    e.task = task;
    e.init_id = init_id;
    e.pert = p;
    make_init_state(w, task, init_id);
    if (p.ax == axis::none || p.level == 0) return e;
    const int L = p.level;
    vlat::rng r(init_seed(task.s, task.index, init_id, 1000 + 97 * static_cast<std::uint64_t>(p.ax) * 7 + 13 * static_cast<std::uint64_t>(L) + 100003ull * static_cast<std::uint64_t>(p.variant)));
    auto sgn = [&]() { return r.bernoulli(0.5) ? 1.0 : -1.0; };
    const int target = w.require(task.of_interest[0]);
    switch (p.ax) {
        case axis::none: break;
        case axis::camera: {
            static const double az[6] = {0, 5, 15, 30, 45, 67.5}, el[6] = {0, 0, 0, 15, 15, 15}, sc[6] = {1, 1, 1.15, 1.3, 1.5, 1.875},
                                look[6] = {0, 2, 4, 6, 8, 10}, fov[6] = {0, 0, 0, 0, 5, 10};
            camera_offset& o = e.visual.agent_offset;
            o.azimuth_deg = sgn() * az[L];
            o.elevation_deg = el[L];
            o.distance_scale = sc[L];
            o.look_yaw_deg = sgn() * look[L];
            o.look_pitch_deg = sgn() * look[L];
            o.fov_delta_deg = sgn() * fov[L];
            break;
        }
        case axis::robot_init: {
            const panda_model& m = w.model();
            for (int attempt = 0;; ++attempt) {
                VLAT_CHECK(attempt < 1000, "make_episode: no valid robot init at radius " << 0.1 * L);
                panda_model::vecq u;
                for (int i = 0; i < 7; ++i) u[i] = r.normal_d();
                const panda_model::vecq q = m.q_home + 0.1 * L * u.normalized();
                if ((q.array() < m.q_min.array()).any() || (q.array() > m.q_max.array()).any()) continue;
                w.reset_arm(q);
                if (w.tcp().translation().z() < w.config().table_z + 0.05) continue;
                break;
            }
            break;
        }
        case axis::language: e.task.language = rewrite(task, w, L); break;
        case axis::language_rephrase: e.task.language = rewrite(task, w, 1 + p.variant % 5); break;
        case axis::light: {
            static const double amb[6] = {1, 0.8, 0.6, 0.4, 0.2, 0.02}, dif[6] = {1, 0.9, 0.75, 0.6, 0.5, 0.2}, az[6] = {0, 30, 45, 60, 75, 90},
                                tint[6] = {0, 0, 0.1, 0.2, 0.3, 0.4};
            lighting& l = e.visual.render.light;
            l.ambient = static_cast<float>(l.ambient * amb[L]);
            l.intensity = static_cast<float>(l.intensity * dif[L]);
            const mat3 rz = Eigen::AngleAxisd(sgn() * az[L] * std::numbers::pi / 180.0, vec3::UnitZ()).toRotationMatrix();
            l.direction = rz * l.direction;
            const float t = static_cast<float>(tint[L]);
            l.tint = r.bernoulli(0.5) ? Eigen::Vector3f(1.f, 1.f - 0.5f * t, 1.f - t) : Eigen::Vector3f(1.f - t, 1.f - 0.5f * t, 1.f);
            break;
        }
        case axis::background: {
            static const double hue[6] = {0, 15, 45, 90, 135, 180};
            const double s = sgn();
            e.visual.render.background = detail::hue_rotate(e.visual.render.background.cwiseProduct(Eigen::Vector3f(0.8f, 0.9f, 1.0f)), s * hue[L]);
            e.visual.table_rgb = detail::hue_rotate(e.visual.table_rgb, (L >= 4 ? -s : s) * hue[L]);
            if (L == 5) e.visual.table_rgb = 0.5f * (e.visual.table_rgb + w[target].rgb);  // close to the target's colour
            break;
        }
        case axis::sensor_noise: {
            static const float sigma[6] = {0, 4, 8, 12, 20, 32}, blur[6] = {0, 0.5f, 0.8f, 1.2f, 1.8f, 2.5f};
            if (p.variant % 2 == 0) e.visual.noise_sigma = sigma[L];
            else e.visual.blur_sigma_px = blur[L];
            e.visual.noise_seed = r.next();
            break;
        }
        case axis::layout_distractors: {
            static const char* pool[] = {"milk", "butter", "ketchup", "orange_juice", "bbq_sauce", "salad_dressing", "chocolate_pudding", "tomato_sauce"};
            for (int n = 0; n < L; ++n) {
                body b = make_asset(pool[r.below(8)], "distractor_" + std::to_string(n));
                for (int attempt = 0; attempt < 500; ++attempt) {
                    const vec2 xy(-0.36 + 0.42 * r.uniform_d(), -0.30 + 0.60 * r.uniform_d());
                    b.pos = vec3(xy.x(), xy.y(), w.config().table_z + b.half.z());
                    b.yaw = r.uniform_d() * std::numbers::pi;
                    w.add(b);
                    if (!layout_overlaps(w)) break;
                    w.pop_body();  // overlapping draw: try another spot
                }
            }
            break;
        }
        case axis::layout_displacement: {
            static const double lo[6] = {0, 0.01, 0.02, 0.04, 0.07, 0.10}, hi[6] = {0, 0.02, 0.04, 0.07, 0.10, 0.15};
            std::vector<int> movers{target};
            if (task.of_interest.size() > 1) {
                const int rec = w.require(task.of_interest[1]);
                if (w[rec].movable && w[rec].kind == body_kind::object) movers.push_back(rec);
            }
            const world base = w;
            for (int attempt = 0;; ++attempt) {
                VLAT_CHECK(attempt < 2000, "make_episode: no feasible displacement at level " << L);
                w = base;
                bool ok = true;
                for (int i : movers) {
                    const double d = lo[L] + (hi[L] - lo[L]) * r.uniform_d();
                    const double ang = 2 * std::numbers::pi * r.uniform_d();
                    const vec2 xy = w[i].xy() + d * vec2(std::cos(ang), std::sin(ang));
                    if (!detail::in_reach(xy)) { ok = false; break; }
                    if (w[i].support == -1) w.translate_tree(i, vec3(xy.x() - w[i].pos.x(), xy.y() - w[i].pos.y(), 0));
                    else {
                        // Resting on something: keep it there if it still is, else put it on the table.
                        w.translate_tree(i, vec3(xy.x() - w[i].pos.x(), xy.y() - w[i].pos.y(), 0));
                        const int s = w[i].support;
                        if (s >= 0 && !(w[s].container ? inside_inner(w[s], xy) : inside_footprint(w[s], xy, 0.0))) detail::set_table_xy(w, i, xy);
                    }
                }
                if (ok && !layout_overlaps(w) && !w.goal_holds()) break;
            }
            break;
        }
        case axis::position_swap: {
            int other = -1;
            if (task.of_interest.size() > 1) {
                const int rec = w.require(task.of_interest[1]);
                if (w[rec].movable && w[rec].kind == body_kind::object) other = rec;
            }
            if (other < 0) {  // nearest other movable object resting on the table
                double best = 1e9;
                for (int i = 0; i < static_cast<int>(w.bodies().size()); ++i) {
                    if (i == target || !w[i].movable || w[i].kind != body_kind::object || w[i].support != -1) continue;
                    const double d = (w[i].xy() - w[target].xy()).norm();
                    if (d < best) { best = d; other = i; }
                }
            }
            if (other < 0) { e.applicable = false; break; }
            const vec2 a = w[target].xy(), b = w[other].xy();
            detail::set_table_xy(w, target, b);
            detail::set_table_xy(w, other, a);
            if (w.goal_holds()) e.applicable = false;
            break;
        }
        case axis::object_swap: {
            static const std::array<std::pair<const char*, Eigen::Vector3f>, 6> palette{{{"red", {0.85f, 0.1f, 0.1f}}, {"green", {0.1f, 0.7f, 0.2f}},
                {"blue", {0.15f, 0.3f, 0.9f}}, {"yellow", {0.95f, 0.85f, 0.1f}}, {"purple", {0.55f, 0.2f, 0.7f}}, {"white", {0.95f, 0.95f, 0.95f}}}};
            const auto& pc = palette[r.below(palette.size())];
            body& b = w[target];
            const std::string old_noun = b.noun;
            b.rgb = pc.second;
            double s = 0.8 + 0.4 * r.uniform_d();
            if (b.grasp == grasp_site::body) s = std::min(s, 0.075 / (2 * std::min(b.half.x(), b.half.y())));  // stay graspable
            const double dz = b.half.z() * (s - 1);
            b.half *= s;
            if (b.container) b.inner_half *= s;
            w.translate_tree(target, vec3(0, 0, dz));
            if (p.variant % 2 == 1) {
                const auto sp = old_noun.rfind(' ');
                b.noun = std::string(pc.first) + " " + (sp == std::string::npos ? old_noun : old_noun.substr(sp + 1));
                const auto pos = e.task.language.find(old_noun);
                if (pos != std::string::npos) e.task.language.replace(pos, old_noun.size(), b.noun);
            }
            break;
        }
        case axis::task_swap: {
            std::vector<int> options;
            switch (task.s) {
                case suite::goal:
                    for (int k = 0; k < tasks_per_suite; ++k) if (k != task.index) options.push_back(k);
                    break;
                case suite::object:
                    for (int k = 0; k < tasks_per_suite; ++k)
                        if (k != task.index && w.find(get_task(suite::object, k).of_interest[0]) >= 0) options.push_back(k);
                    break;
                case suite::long_horizon:
                    for (int k : {0, 1, 7, 2})
                        if (k != task.index && get_task(task.s, k).scene == task.scene) {
                            bool all = true;
                            for (const auto& n : get_task(task.s, k).of_interest) all = all && w.find(n) >= 0;
                            if (all) options.push_back(k);
                        }
                    break;
                case suite::spatial: {
                    // The other bowl, named by where it stands.
                    task_def t = task;
                    const auto& l = detail::spatial_layouts()[static_cast<std::size_t>(task.variant)];
                    const char* rel = (l.dx == -0.31 && l.dy == 0.08) ? "next to the ramekin" : (l.dx == -0.22 ? "from table center" : "next to the cookie box");
                    if (task.variant == 8 && l.dx == -0.22) rel = "from table center";
                    t.language = std::string("pick up the black bowl ") + rel + " and place it on the plate";
                    t.goal = {{pred_kind::on, "akita_black_bowl_2", "plate_1"}};
                    t.plan = {{skill_kind::place_on, "akita_black_bowl_2", "plate_1"}};
                    t.of_interest = {"akita_black_bowl_2", "plate_1"};
                    e.task = t;
                    break;
                }
            }
            if (task.s != suite::spatial) {
                if (options.empty()) { e.applicable = false; break; }
                const task_def& nt = get_task(task.s, options[static_cast<std::size_t>(p.variant) % options.size()]);
                e.task.language = nt.language;
                e.task.goal = nt.goal;
                e.task.plan = nt.plan;
                e.task.of_interest = nt.of_interest;
            }
            std::vector<predicate> g;
            for (const goal_term& gt : e.task.goal) g.push_back({gt.kind, w.require(gt.a), gt.b.empty() ? -1 : w.require(gt.b)});
            w.set_goal(std::move(g));
            if (w.goal_holds()) e.applicable = false;
            break;
        }
    }
    return e;
}

}  // namespace vlat::sim
