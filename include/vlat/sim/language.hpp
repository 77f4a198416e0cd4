// vlat/sim/language.hpp -- the tabletop world's vocabulary and the VQA question templates.
//
// world_corpus() lists every text a policy of this library reads or answers:
//   - the instruction of every task of the four suites (sim/tasks.hpp);
//   - every rewrite the perturbation bank can produce for them (sim/perturb.hpp): language levels
//     1..5, rephrase variants, task swaps, and the object-swap renamings (palette colour + the
//     noun's last word, in the noun and in the instruction);
//   - every VQA question template instantiated on the bodies of every task's scene, and every
//     answer word (colour names, direction words, yes / no / nothing, object answer words).
// policies::world_tokenizer() (policies/vocabulary.hpp) is the word tokenizer built from it.
//
// Direction words follow the world frame as seen by the robot (docs/sim.md: the Panda base faces
// +x, its left is +y, z is up):
//   front = +x (away from the base)   back = -x (toward the base)
//   left  = +y                        right = -y
//   up    = +z                        down  = -z
// The agentview camera looks from +x back at the robot, so the robot's left (+y) is the image's
// right. Instruction nouns keep their own naming ("back compartment" of the caddy is its +x slot).
//
// Question templates (one-word answers):
//   colour        "what color is the <ref>"                              -> colour name
//   relation      "where is the <a> relative to the <b>"                 -> left right front back
//   relation_yn   "is the <a> left of | right of | in front of | behind the <b>"  -> yes no
//   object_at     "what is on | in the <receptacle>", "what is nearest to the <b>" -> object word, nothing
//   drawer_open   "is the <drawer> open"                                 -> yes no
//   gripper_dir   "which way is the <a> from the gripper"                -> up down left right front back
//   task_done     "task done <goal phrase>"                              -> yes no
// <ref> is a body's noun; when two bodies share a noun it is prefixed with "left" / "right" by their
// y coordinates (the goal phrase uses the same references). The goal phrase drops articles:
// "white mug on left plate and yellow and white mug on right plate", "top drawer open", "stove on".
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "vlat/core/assert.hpp"
#include "vlat/sim/perturb.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

namespace vocab {

// Direction words, indexed by axis and sign: 2 * axis + (negative ? 1 : 0).
inline constexpr std::array<std::string_view, 6> direction_words{"front", "back", "left", "right", "up", "down"};
// The word of a displacement d (world frame) along its dominant axis; "" when no axis dominates:
// |d_k| >= min_norm and |d_k| >= ratio * every other |d_j| (only x and y when planar).
inline std::string_view direction_word(const vec3& d, bool planar, double min_norm = 0.04, double ratio = 1.5) {
    const int n = planar ? 2 : 3;
    int k = 0;
    for (int j = 1; j < n; ++j)
        if (std::abs(d[j]) > std::abs(d[k])) k = j;
    if (std::abs(d[k]) < min_norm) return {};
    for (int j = 0; j < n; ++j)
        if (j != k && std::abs(d[k]) < ratio * std::abs(d[j])) return {};
    return direction_words[static_cast<std::size_t>(2 * k + (d[k] < 0 ? 1 : 0))];
}

// Colour names, one or more reference RGB points each; a body's colour is the name of the nearest
// point (squared RGB distance). The object-swap palette of sim/perturb.hpp is included.
struct colour_point {
    std::string_view name;
    float r, g, b;
};
inline constexpr std::array<colour_point, 16> colour_points{{
    {"black", 0.10f, 0.10f, 0.10f}, {"white", 0.95f, 0.95f, 0.95f}, {"grey", 0.70f, 0.70f, 0.72f},
    {"red", 0.85f, 0.10f, 0.10f},   {"orange", 1.00f, 0.55f, 0.10f}, {"yellow", 0.95f, 0.85f, 0.10f},
    {"yellow", 0.95f, 0.85f, 0.30f}, {"green", 0.10f, 0.70f, 0.20f}, {"green", 0.10f, 0.30f, 0.12f},
    {"blue", 0.15f, 0.30f, 0.90f},  {"blue", 0.45f, 0.55f, 0.70f},   {"purple", 0.55f, 0.20f, 0.70f},
    {"brown", 0.55f, 0.35f, 0.20f}, {"brown", 0.38f, 0.22f, 0.12f},  {"brown", 0.62f, 0.46f, 0.26f},
    {"green", 0.35f, 0.65f, 0.25f},
}};
inline std::string_view colour_name(const Eigen::Vector3f& rgb) {
    std::string_view best;
    float best_d = 1e30f;
    for (const colour_point& p : colour_points) {
        const float dr = rgb.x() - p.r, dg = rgb.y() - p.g, db = rgb.z() - p.b;
        const float d = dr * dr + dg * dg + db * db;
        if (d < best_d) {
            best_d = d;
            best = p.name;
        }
    }
    return best;
}

// One-word answer naming a body: the noun's last word, except where that word is shared by
// different things ("bbq sauce" -> bbq, "tomato sauce" -> tomato, "cookie box" -> cookie).
inline std::string answer_word(std::string_view noun) {
    if (noun == "bbq sauce") return "bbq";
    if (noun == "tomato sauce") return "tomato";
    if (noun == "cookie box") return "cookie";
    const auto sp = noun.rfind(' ');
    return std::string(sp == std::string_view::npos ? noun : noun.substr(sp + 1));
}
inline constexpr std::string_view nothing_word = "nothing";

// The reference of body i: its noun, prefixed "left" / "right" when another body shares the noun.
inline std::string refer(const world& w, int i) {
    const body& b = w[i];
    int same = 0, more_left = 0;
    for (int j = 0; j < static_cast<int>(w.bodies().size()); ++j) {
        if (j == i || w[j].noun != b.noun) continue;
        ++same;
        if (w[j].pos.y() > b.pos.y()) ++more_left;
    }
    if (same == 0) return b.noun;
    return std::string(more_left == 0 ? "left " : "right ") + b.noun;
}

// The goal as a short phrase over the world's references (see the file header).
inline std::string goal_phrase(const world& w) {
    std::string s;
    for (const predicate& p : w.goal()) {
        if (!s.empty()) s += " and ";
        const body& a = w[p.a];
        const std::string ra = refer(w, p.a), rb = p.b >= 0 ? refer(w, p.b) : std::string();
        const std::string owner = a.parent >= 0 ? refer(w, a.parent) : ra;  // a knob's stove
        switch (p.kind) {
            case pred_kind::on: s += ra + " on " + rb; break;
            case pred_kind::in: s += ra + " in " + rb; break;
            case pred_kind::open: s += ra + " open"; break;
            case pred_kind::close: s += ra + " closed"; break;
            case pred_kind::turn_on: s += owner + " on"; break;
            case pred_kind::turn_off: s += owner + " off"; break;
            case pred_kind::right_of: s += ra + " right of " + rb; break;
            case pred_kind::front_of: s += ra + " front of " + rb; break;
        }
    }
    return s;
}

// Question templates (the file header lists them with their answers).
inline std::string q_colour(std::string_view a) { return "what color is the " + std::string(a); }
inline std::string q_relation(std::string_view a, std::string_view b) {
    return "where is the " + std::string(a) + " relative to the " + std::string(b);
}
// dir: one of front back left right (the planar direction words).
inline std::string q_relation_yn(std::string_view a, std::string_view dir, std::string_view b) {
    std::string rel;
    if (dir == "left") rel = "left of";
    else if (dir == "right") rel = "right of";
    else if (dir == "front") rel = "in front of";
    else if (dir == "back") rel = "behind";
    VLAT_CHECK(!rel.empty(), "q_relation_yn: '" << dir << "' is not a planar direction word");
    return "is the " + std::string(a) + " " + rel + " the " + std::string(b);
}
inline std::string q_on(std::string_view r, bool container) {
    return std::string(container ? "what is in the " : "what is on the ") + std::string(r);
}
inline std::string q_nearest(std::string_view b) { return "what is nearest to the " + std::string(b); }
inline std::string q_drawer_open(std::string_view d) { return "is the " + std::string(d) + " open"; }
inline std::string q_gripper_dir(std::string_view a) { return "which way is the " + std::string(a) + " from the gripper"; }
inline std::string q_task_done(std::string_view goal) { return "task done " + std::string(goal); }

// Bodies questions may name: objects and fixtures (drawers and knobs only through their own
// questions and the goal phrase).
inline bool nameable(const body& b) { return b.kind == body_kind::object || b.kind == body_kind::fixture; }

// Every template instantiated on the bodies of w, appended to out.
inline void append_questions(const world& w, std::vector<std::string>& out) {
    const int n = static_cast<int>(w.bodies().size());
    for (int i = 0; i < n; ++i) {
        const body& a = w[i];
        const std::string ra = refer(w, i);
        if (a.kind == body_kind::drawer) {
            out.push_back(q_drawer_open(ra));
            out.push_back(q_on(ra, true));
            continue;
        }
        if (!nameable(a)) continue;
        out.push_back(q_colour(ra));
        out.push_back(q_on(ra, a.container));
        out.push_back(q_nearest(ra));
        out.push_back(q_gripper_dir(ra));
        out.push_back(answer_word(a.noun));
        for (int j = 0; j < n; ++j) {
            if (j == i || !nameable(w[j])) continue;
            const std::string rb = refer(w, j);
            out.push_back(q_relation(ra, rb));
            for (std::size_t k = 0; k < 4; ++k) out.push_back(q_relation_yn(ra, direction_words[k], rb));
        }
    }
    if (!w.goal().empty()) out.push_back(q_task_done(goal_phrase(w)));
}

}  // namespace vocab

// Every instruction, rewrite, question and answer word of the world (see the file header).
inline std::vector<std::string> world_corpus() {
    std::vector<std::string> out;
    for (std::string_view wd : vocab::direction_words) out.emplace_back(wd);
    for (const auto& c : vocab::colour_points) out.emplace_back(c.name);
    out.emplace_back("yes");
    out.emplace_back("no");
    out.emplace_back(vocab::nothing_word);
    static constexpr std::array<std::string_view, 6> swap_palette{"red", "green", "blue", "yellow", "purple", "white"};
    world w;
    for (suite s : all_suites) {
        for (int k = 0; k < tasks_per_suite; ++k) {
            const task_def& t = get_task(s, k);
            out.push_back(t.language);
            make_init_state(w, t, 0);
            for (int kind = 1; kind <= 5; ++kind) out.push_back(rewrite(t, w, kind));
            for (int v = 0; v < 10; ++v) {
                const episode e = make_episode(w, t, 0, {axis::task_swap, 1, v});
                out.push_back(e.task.language);
                vocab::append_questions(w, out);  // the swapped goal's phrase
            }
            make_init_state(w, t, 0);
            vocab::append_questions(w, out);
            for (const body& b : w.bodies()) {
                if (b.noun.empty()) continue;
                const auto sp = b.noun.rfind(' ');
                const std::string last = sp == std::string::npos ? b.noun : b.noun.substr(sp + 1);
                for (std::string_view c : swap_palette) {
                    const std::string renamed = std::string(c) + " " + last;
                    out.push_back(renamed);
                    std::string lang = t.language;
                    const auto pos = lang.find(b.noun);
                    if (pos != std::string::npos) out.push_back(lang.replace(pos, b.noun.size(), renamed));
                }
            }
        }
    }
    return out;
}

}  // namespace vlat::sim
