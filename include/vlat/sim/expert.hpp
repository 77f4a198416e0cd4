// vlat/sim/expert.hpp -- scripted skill experts that solve every task from the privileged state.
//
// Each skill is a waypoint state machine (tabletop-world.md §10.9):
//   place_on / place_in / place_right_of: pre-grasp 0.10 m above the grasp site with the closing axis
//     aligned to the site (box: its narrower principal axis; rim: radial; cylinder: the current yaw),
//     descend, close (hold 4 steps), lift to a travel height that clears every body near the path,
//     transfer, descend to 1 cm above the landing height, open (hold 3 steps), retreat.
//   open_drawer / close_drawer: above the handle, descend, close, pull/push along the drawer axis,
//     open, retreat.   turn_on: above the knob, descend, close, turn the hand +0.9 rad, open, retreat.
//   push_front_of: close, go behind the object on the far side from the target region, descend below
//     its top, push in a straight line, retreat.
// Actions: a_xyz = clip(k_p (p_wp - p) / 0.05, -1, 1), a_rot = clip(k_r log(R_wp R^T) / 0.5, -1, 1),
// a waypoint is reached at <= 4 mm / 0.05 rad (2.5 mm before a grasp).
// Diversity for demonstrations: waypoint jitter (+-5 mm, +-2 mm on contact waypoints), a speed scale
// U(0.7, 1.0), N(0, sigma^2) action noise on the arm dims, and with probability p a DART-style burst of
// 3 random actions during a free-space phase, after which the closed loop recovers.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

struct expert_options {
    double k_p = 1.6;             // position gain (per 0.05 m of error, one unit of action)
    double k_r = 1.0;             // rotation gain
    double jitter = 0.0;          // m, free-space waypoint jitter (contact waypoints use 0.4x)
    double speed_min = 1.0, speed_max = 1.0;
    double action_noise = 0.0;    // std of the noise on the six arm dims
    double dart_prob = 0.0;       // probability of one 3-step perturbation burst per episode
    std::uint64_t seed = 0;
    static expert_options demo(std::uint64_t seed) {
        expert_options o;
        o.jitter = 0.005;
        o.speed_min = 0.7;
        o.speed_max = 1.0;
        o.action_noise = 0.05;
        o.dart_prob = 0.1;
        o.seed = seed;
        return o;
    }
};

class scripted_expert {
public:
    scripted_expert(const task_def& task, const world& w, const expert_options& o = {}) : opt_(o), rng_(o.seed ^ 0xE49E47ull) {
        for (const skill& s : task.plan) {
            resolved r;
            r.kind = s.kind;
            r.a = w.require(s.a);
            r.b = s.b.empty() ? -1 : w.require(s.b);
            r.slot = s.slot;
            plan_.push_back(r);
        }
        speed_ = opt_.speed_min + (opt_.speed_max - opt_.speed_min) * rng_.uniform_d();
        if (rng_.bernoulli(opt_.dart_prob)) dart_at_ = 5 + static_cast<int>(rng_.below(40));
    }

    bool done() const { return skill_ >= plan_.size(); }

    action act(const world& w) {
        action a{0, 0, 0, 0, 0, 0, -1};
        ++t_;
        if (done()) return a;
        if (dart_left_ > 0 || (t_ == dart_at_ && free_space_)) {
            if (dart_left_ == 0) dart_left_ = 3;
            --dart_left_;
            for (int i = 0; i < 3; ++i) a[i] = static_cast<float>(2 * rng_.uniform_d() - 1);
            a[6] = last_grip_;
            return a;
        }
        target tg = plan_step(w);
        while (tg.advance && !done()) tg = plan_step(w);
        if (done()) return a;
        const vec3 p = w.tcp().translation();
        const vec3 e = tg.p - p;
        const vec3 er = rotation_log(tg.r * w.tcp().linear().transpose());
        const double gain = speed_ * tg.speed;
        for (int i = 0; i < 3; ++i) {
            a[i] = static_cast<float>(std::clamp(opt_.k_p * e[i] / action_pos_scale * gain, -gain, gain));
            a[3 + i] = static_cast<float>(std::clamp(opt_.k_r * er[i] / action_rot_scale, -1.0, 1.0));
        }
        if (opt_.action_noise > 0)
            for (int i = 0; i < 6; ++i) a[i] = std::clamp(a[i] + static_cast<float>(opt_.action_noise * rng_.normal_d()), -1.f, 1.f);
        a[6] = tg.close ? 1.f : -1.f;
        last_grip_ = a[6];
        return a;
    }

private:
    struct resolved {
        skill_kind kind;
        int a = -1, b = -1, slot = 0;
    };
    struct target {
        vec3 p = vec3::Zero();
        mat3 r = mat3::Identity();
        bool close = false;
        double speed = 1.0;
        bool advance = false;  // the current phase just finished: plan again
    };

    static mat3 top_down(double yaw) {  // TCP z straight down, TCP x at `yaw`
        return (Eigen::AngleAxisd(yaw, vec3::UnitZ()) * Eigen::AngleAxisd(std::numbers::pi, vec3::UnitX())).toRotationMatrix();
    }
    static double current_yaw(const world& w) {
        const vec3 x = w.tcp().linear().col(0);
        return std::atan2(x.y(), x.x());
    }
    // TCP yaw whose closing axis (TCP y = (sin yaw, -cos yaw)) is along direction theta, nearest to now.
    static double yaw_for_axis(double theta, double now) {
        double y = theta + std::numbers::pi / 2;
        y = now + std::remainder(y - now, std::numbers::pi);
        return y;
    }
    // Highest top of the bodies whose footprint comes within 0.08 m of the segment a-b (xy).
    static double max_top_near(const world& w, const vec2& a, const vec2& b, int skip) {
        double top = w.config().table_z;
        const vec2 ab = b - a;
        const double len2 = std::max(ab.squaredNorm(), 1e-12);
        for (int i = 0; i < static_cast<int>(w.bodies().size()); ++i) {
            if (i == skip || (skip >= 0 && w.rests_on(i, skip))) continue;
            const body& o = w[i];
            const double t = std::clamp((o.xy() - a).dot(ab) / len2, 0.0, 1.0);
            const double d = (a + t * ab - o.xy()).norm() - std::max(o.half.x(), o.half.y());
            if (d < 0.08) top = std::max(top, o.z_top());
        }
        return top;
    }

    // The waypoint for the current phase; advances phases when reached.
    target plan_step(const world& w) {
        const resolved& s = plan_[skill_];
        target tg;
        const vec3 p = w.tcp().translation();
        auto reached = [&](const vec3& wp, double tol) { return (wp - p).norm() <= tol && rotation_log(tg.r * w.tcp().linear().transpose()).norm() <= 0.05; };
        auto next_phase = [&]() {
            ++phase_;
            phase_t_ = 0;
            jitter_ = vec3((2 * rng_.uniform_d() - 1), (2 * rng_.uniform_d() - 1), (2 * rng_.uniform_d() - 1)) * opt_.jitter;
            tg.advance = true;
        };
        auto next_skill = [&]() {
            ++skill_;
            phase_ = 0;
            phase_t_ = 0;
            tg.advance = true;
        };
        ++phase_t_;
        free_space_ = false;
        switch (s.kind) {
            case skill_kind::place_on:
            case skill_kind::place_in:
            case skill_kind::place_right_of: {
                const body& o = w[s.a];
                // Grasp site and closing direction.
                vec3 site = o.pos;
                double theta = 0;
                if (o.grasp == grasp_site::rim) {
                    const double rr = o.half.x() - w.config().grasp.rim_inset;
                    site = vec3(o.pos.x() - rr, o.pos.y(), o.z_top() - 0.012);
                    theta = 0;  // radial = world x at the -x rim point
                } else {
                    site.z() = std::max(o.z_bottom() + 0.02, std::min(o.z_top() - 0.03, o.z_bottom() + 0.08));
                    if (o.shape == body_shape::box) theta = o.half.x() <= o.half.y() ? o.yaw : o.yaw + std::numbers::pi / 2;
                    else theta = current_yaw(w) - std::numbers::pi / 2;
                }
                if (phase_ == 0) grasp_yaw_ = yaw_for_axis(theta, current_yaw(w));
                tg.r = top_down(grasp_yaw_);
                const bool holding = w.held() == s.a;
                // Landing centre for the object.
                const body& b = w[s.b];
                vec2 dest = b.xy();
                double land = b.container ? b.z_bottom() + b.floor : b.z_top();
                if (!b.container && b.wide_top && b.kind == body_kind::fixture) {
                    // Wide fixture tops: land on the part nearest the robot (top-down reach).
                    dest.x() = std::min(dest.x(), b.pos.x() - b.half.x() + std::max(o.half.x(), o.half.y()) + 0.02);
                }
                if (s.kind == skill_kind::place_right_of) {
                    dest = b.xy() + vec2(0, -0.15);
                    land = w.config().table_z;
                } else if (s.slot != 0) {
                    const double span = b.container ? std::max(0.0, std::min(b.inner_half.x(), b.inner_half.y()) - std::max(o.half.x(), o.half.y()) * 0.6)
                                                    : 0.045;
                    dest += vec2(0, s.slot * span);
                }
                const double obj_offset = holding ? p.z() - o.z_bottom() : site.z() - o.z_bottom();  // TCP above the object's bottom
                const vec2 hold_xy = holding ? vec2(p.head<2>() - o.xy()) : vec2(site.head<2>() - o.xy());
                const double travel_free = max_top_near(w, p.head<2>(), site.head<2>(), -1) + 0.06;
                const double travel_carry = max_top_near(w, p.head<2>(), dest + hold_xy, s.a) + 0.04 + obj_offset;
                switch (phase_) {
                    case 0: {  // rise/travel to above the site
                        free_space_ = true;
                        tg.p = vec3(site.x(), site.y(), std::max(site.z() + 0.10, travel_free)) + jitter_;
                        if ((tg.p.head<2>() - p.head<2>()).norm() > 0.03 && p.z() < travel_free - 0.02) tg.p = vec3(p.x(), p.y(), travel_free + 0.01);
                        else if (reached(tg.p, 0.01)) next_phase();
                        break;
                    }
                    case 1: {  // descend
                        tg.p = site + 0.4 * vec3(jitter_.x(), jitter_.y(), 0);
                        tg.speed = 0.7;
                        if (reached(tg.p, 0.004) || phase_t_ > 30) next_phase();
                        break;
                    }
                    case 2: {  // close and hold
                        tg.p = site;
                        tg.close = true;
                        if (phase_t_ >= 4) {
                            if (w.held() == s.a) next_phase();
                            else { phase_ = 0; phase_t_ = 0; }  // missed: retry from above
                        }
                        break;
                    }
                    case 3: {  // lift
                        tg.close = true;
                        tg.p = vec3(p.x(), p.y(), travel_carry + 0.01);
                        tg.p.head<2>() = (o.xy() + hold_xy);
                        if (reached(tg.p, 0.01)) next_phase();
                        break;
                    }
                    case 4: {  // transfer
                        tg.close = true;
                        free_space_ = true;
                        tg.p = vec3(dest.x() + hold_xy.x(), dest.y() + hold_xy.y(), travel_carry) + vec3(jitter_.x(), jitter_.y(), 0) * 0.4;
                        if (p.z() < travel_carry - 0.02 && (tg.p.head<2>() - p.head<2>()).norm() > 0.03) tg.p = vec3(p.x(), p.y(), travel_carry + 0.01);
                        else if (reached(tg.p, 0.006)) next_phase();
                        break;
                    }
                    case 5: {  // descend to 1 cm above landing
                        tg.close = true;
                        tg.speed = 0.7;
                        tg.p = vec3(dest.x() + hold_xy.x(), dest.y() + hold_xy.y(), land + obj_offset + 0.01);
                        if (reached(tg.p, 0.004) || phase_t_ > 60) next_phase();
                        break;
                    }
                    case 6: {  // open and hold
                        tg.p = p;
                        tg.close = false;
                        if (phase_t_ >= 3) next_phase();
                        break;
                    }
                    default: {  // retreat
                        tg.p = vec3(p.x(), p.y(), std::max(p.z(), land + obj_offset + 0.08));
                        if (phase_ == 7) { rest_z_ = tg.p.z(); }
                        tg.p.z() = rest_z_;
                        if (reached(tg.p, 0.01) || phase_t_ > 20) next_skill();
                        break;
                    }
                }
                break;
            }
            case skill_kind::open_drawer:
            case skill_kind::close_drawer: {
                const body& d = w[s.a];
                const vec3 h = handle_point(d);
                if (phase_ == 0) grasp_yaw_ = yaw_for_axis(0.0, current_yaw(w));
                tg.r = top_down(grasp_yaw_);
                const double goal_q = s.kind == skill_kind::open_drawer ? -0.16 : 0.0;
                const double travel = max_top_near(w, p.head<2>(), h.head<2>(), -1) + 0.05;
                switch (phase_) {
                    case 0:
                        free_space_ = true;
                        tg.p = vec3(h.x(), h.y(), std::max(h.z() + 0.08, std::min(travel, h.z() + 0.25))) + jitter_;
                        if (reached(tg.p, 0.01)) next_phase();
                        break;
                    case 1:
                        tg.p = h;
                        tg.speed = 0.7;
                        if (reached(tg.p, 0.003) || phase_t_ > 60) next_phase();
                        break;
                    case 2:
                        tg.p = h;
                        tg.close = true;
                        if (phase_t_ >= 3) {
                            if (w.grabbed() == s.a) next_phase();
                            else { phase_ = 0; phase_t_ = 0; }
                        }
                        break;
                    case 3:
                        tg.close = true;
                        tg.p = h + d.axis * (d.q - goal_q) + d.axis * (s.kind == skill_kind::open_drawer ? 0.005 : -0.005);
                        tg.speed = 0.8;
                        if ((s.kind == skill_kind::open_drawer ? d.q <= -0.155 : d.q >= -0.001) || phase_t_ > 80) next_phase();
                        break;
                    case 4:
                        tg.p = p;
                        if (phase_t_ >= 3) next_phase();
                        break;
                    default:
                        if (phase_ == 5) rest_z_ = p.z() + 0.08;
                        tg.p = vec3(p.x(), p.y(), rest_z_);
                        if (reached(tg.p, 0.01) || phase_t_ > 20) next_skill();
                        break;
                }
                break;
            }
            case skill_kind::turn_on: {
                const body& k = w[s.a];
                const vec3 site(k.pos.x(), k.pos.y(), k.pos.z());
                if (phase_ == 0) grasp_yaw_ = current_yaw(w);
                tg.r = top_down(grasp_yaw_);
                switch (phase_) {
                    case 0:
                        free_space_ = true;
                        tg.p = site + vec3(0, 0, 0.08) + jitter_;
                        if (reached(tg.p, 0.01)) next_phase();
                        break;
                    case 1:
                        tg.p = site;
                        tg.speed = 0.7;
                        if (reached(tg.p, 0.003) || phase_t_ > 60) next_phase();
                        break;
                    case 2:
                        tg.p = site;
                        tg.close = true;
                        if (phase_t_ >= 3) {
                            if (w.grabbed() == s.a) { next_phase(); turn_yaw_ = grasp_yaw_ + 0.9; }
                            else { phase_ = 0; phase_t_ = 0; }
                        }
                        break;
                    case 3:
                        tg.p = site;
                        tg.close = true;
                        tg.r = top_down(turn_yaw_);
                        if (k.q >= 0.7 || phase_t_ > 60) next_phase();
                        break;
                    case 4:
                        tg.p = p;
                        tg.r = w.tcp().linear();
                        if (phase_t_ >= 3) next_phase();
                        break;
                    default:
                        if (phase_ == 5) rest_z_ = p.z() + 0.08;
                        tg.r = w.tcp().linear();
                        tg.p = vec3(p.x(), p.y(), rest_z_);
                        if (reached(tg.p, 0.01) || phase_t_ > 20) next_skill();
                        break;
                }
                break;
            }
            case skill_kind::push_front_of: {
                const body& o = w[s.a];
                const vec2 c = world::front_region_centre(w[s.b]);
                if (phase_ == 0) {
                    push_dir_ = (c - o.xy()).normalized();
                    grasp_yaw_ = current_yaw(w);
                }
                tg.r = top_down(grasp_yaw_);
                tg.close = true;
                const double r = std::max(o.half.x(), o.half.y()) + w.config().push_radius;
                const vec2 behind = o.xy() - push_dir_ * (r + 0.02);
                const double z_push = std::max(o.z_top() - 0.006, o.z_bottom() + 0.003);
                const double travel = max_top_near(w, p.head<2>(), behind, -1) + 0.05;
                switch (phase_) {
                    case 0:
                        free_space_ = true;
                        tg.p = vec3(behind.x(), behind.y(), std::max(travel, o.z_top() + 0.06));
                        if (reached(tg.p, 0.008)) next_phase();
                        break;
                    case 1:
                        tg.p = vec3(behind.x(), behind.y(), z_push);
                        tg.speed = 0.7;
                        if (reached(tg.p, 0.003) || phase_t_ > 60) next_phase();
                        break;
                    case 2: {
                        // Re-aim every step: stay on the goal-to-object line, 1.2 cm inside the contact
                        // distance, so lateral drift of the pushed body is corrected.
                        const vec2 dir = (c - o.xy()).norm() > 1e-6 ? vec2((c - o.xy()).normalized()) : push_dir_;
                        const vec2 end = o.xy() - dir * (r - 0.012);
                        tg.p = vec3(end.x(), end.y(), z_push);
                        tg.speed = 0.6;
                        if ((o.xy() - c).norm() < 0.02 || phase_t_ > 120) next_phase();
                        break;
                    }
                    default:
                        if (phase_ == 3) rest_z_ = p.z() + 0.08;
                        tg.p = vec3(p.x(), p.y(), rest_z_);
                        tg.close = false;
                        if (reached(tg.p, 0.01) || phase_t_ > 20) next_skill();
                        break;
                }
                break;
            }
        }
        return tg;
    }

    expert_options opt_;
    vlat::rng rng_;
    std::vector<resolved> plan_;
    std::size_t skill_ = 0;
    int phase_ = 0, phase_t_ = 0, t_ = 0;
    double grasp_yaw_ = 0, turn_yaw_ = 0, rest_z_ = 0, speed_ = 1.0;
    vec2 push_dir_ = vec2::UnitX();
    vec3 jitter_ = vec3::Zero();
    int dart_at_ = -1, dart_left_ = 0;
    bool free_space_ = false;
    float last_grip_ = -1.f;
};

}  // namespace vlat::sim
