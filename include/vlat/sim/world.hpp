// vlat/sim/world.hpp -- the kinematic tabletop world: bodies, fixtures, gripper rules, predicates.
//
// Frames (LIBERO's main table, tabletop-world.md §1.2, §10.2): world z up, metres; the table top is at
// z = 0.90 with its centre at the world xy origin; the Panda base sits at (-0.66, 0, 0.912) facing +x.
// The robot's left is world +y, its right world -y.
//
// There is no contact dynamics. Everything is kinematic (§10.5):
//  - grasp: on a close command, a movable body attaches when the TCP is at one of its grasp sites
//    (body site: within 1 cm horizontally of the centre and inside [bottom + 5 mm, top + 1 cm];
//    rim site: within 1 cm of the rim circle and inside [top - 3 cm, top + 1 cm]), the closing axis
//    (hand y) is within 20 deg of an allowed direction (box principal axes mod 90 deg, radial for a
//    rim, any for a small cylinder), the TCP z axis is tilted <= 30 deg from straight down, and the
//    width to close on satisfies 5 mm < w_g < the opening before the step. Fingers stop at w_g.
//  - while held: world_M_obj = world_M_tcp * tcp_M_obj, kept upright (yaw only).
//  - release: the body drops straight down onto the highest support under its centre (a container
//    floor, another body's top, else the table) and rests there (`support`).
//  - push: a closed, empty gripper is a sphere of radius 1.5 cm at the TCP; it moves any resting body
//    whose footprint it penetrates below the body's top by the minimal xy penetration vector.
//  - articulation: a drawer (prismatic, q in [-0.16, 0], open along `axis` as q decreases, LIBERO's
//    sign) or a knob (revolute, q in [0, 2.1]) is grabbed by closing at its handle; the drawer's q then
//    follows the TCP displacement along the axis, the knob's q the TCP yaw change. Bodies resting on
//    a moving body move with it.
// Predicates use LIBERO's thresholds (§3.5, §10.6): On (xy distance < 3 cm, or centre inside the top
// footprint shrunk by 1 cm for wide receptacles, plus contact within 5 mm), In (centre inside the
// receptacle's inner box), Open (q < -0.14), Close (q > -0.005), TurnOn (q >= 0.5), TurnOff (q < 0.005).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/sim/arm.hpp"
#include "vlat/sim/control.hpp"

namespace vlat::sim {

using vec2 = Eigen::Vector2d;

enum class body_shape : std::uint8_t { box, cylinder };              // cylinder axis = world z
enum class body_kind : std::uint8_t { object, fixture, drawer, knob };
enum class grasp_site : std::uint8_t { none, body, rim, handle };

struct body {
    std::string name;                      // unique id, e.g. "akita_black_bowl_1"
    std::string noun;                      // the words the instructions use, e.g. "black bowl"
    body_kind kind = body_kind::object;
    body_shape shape = body_shape::box;
    vec3 half{0.02, 0.02, 0.02};           // box half sizes; cylinder (r, r, half height)
    Eigen::Vector3f rgb{0.5f, 0.5f, 0.5f};
    vec3 pos = vec3::Zero();               // centre of the bounding volume, world frame
    double yaw = 0;                        // about world z
    grasp_site grasp = grasp_site::none;
    bool movable = true;
    bool container = false;                // open top; inner_half is the containment box (xy)
    vec2 inner_half = vec2::Zero();
    double floor = 0.01;                   // floor thickness above the bottom
    bool wide_top = false;                 // On accepts a centre anywhere on the shrunk top
    int support = -1;                      // the body this one rests on; -1 = the table
    // Articulation (drawer: pos = closed_pos + (-q) * axis; knob: yaw = base_yaw + q).
    double q = 0, q_lo = 0, q_hi = 0;
    vec3 closed_pos = vec3::Zero();
    vec3 axis = vec3::Zero();              // drawer opening direction (unit)
    double base_yaw = 0;
    int parent = -1;                       // the cabinet of a drawer, the stove of a knob

    double z_bottom() const { return pos.z() - half.z(); }
    double z_top() const { return pos.z() + half.z(); }
    vec2 xy() const { return pos.head<2>(); }
};

// Handle geometry of articulated bodies (drawer: a bar on the front face; knob: the knob itself).
inline vec3 handle_point(const body& b) {
    if (b.kind == body_kind::drawer) return b.pos + b.axis * (b.half.x() + 0.015);
    return b.pos;
}
inline constexpr double drawer_handle_half_x = 0.012, drawer_handle_half_y = 0.05, drawer_handle_half_z = 0.01;

// Is xy inside the body's footprint (box: rotated rectangle; cylinder: disc) shrunk by `margin`?
inline bool inside_footprint(const body& b, const vec2& p, double margin) {
    const vec2 d = p - b.xy();
    if (b.shape == body_shape::cylinder) return d.norm() <= b.half.x() - margin;
    const double c = std::cos(b.yaw), s = std::sin(b.yaw);
    const double lx = c * d.x() + s * d.y(), ly = -s * d.x() + c * d.y();
    return std::abs(lx) <= b.half.x() - margin && std::abs(ly) <= b.half.y() - margin;
}
inline bool inside_inner(const body& b, const vec2& p) {
    const vec2 d = p - b.xy();
    if (b.shape == body_shape::cylinder) return d.norm() <= b.inner_half.x();
    const double c = std::cos(b.yaw), s = std::sin(b.yaw);
    const double lx = c * d.x() + s * d.y(), ly = -s * d.x() + c * d.y();
    return std::abs(lx) <= b.inner_half.x() && std::abs(ly) <= b.inner_half.y();
}

// Footprint overlap with a clearance (conservative: boxes by their circumscribed rotated extents).
inline bool footprints_overlap(const body& a, const body& b, double clearance) {
    auto extent = [](const body& o, double ang) {  // support-function half width along direction ang
        if (o.shape == body_shape::cylinder) return o.half.x();
        const double rel = ang - o.yaw;
        return std::abs(std::cos(rel)) * o.half.x() + std::abs(std::sin(rel)) * o.half.y();
    };
    // Separating-axis test over the candidate axes of both bodies and the centre line.
    const vec2 d = b.xy() - a.xy();
    double axes[5] = {a.yaw, a.yaw + std::numbers::pi / 2, b.yaw, b.yaw + std::numbers::pi / 2, std::atan2(d.y(), d.x())};
    const int n = (a.shape == body_shape::cylinder && b.shape == body_shape::cylinder) ? 1 : 5;
    for (int k = 5 - n; k < 5; ++k) {
        const double ang = axes[k];
        const double proj = std::abs(std::cos(ang) * d.x() + std::sin(ang) * d.y());
        if (proj > extent(a, ang) + extent(b, ang) + clearance) return false;
    }
    return true;
}

// Grasp rule constants (§10.5), exposed for tests and docs.
struct grasp_rules {
    double horizontal_tol = 0.01;          // m, TCP to site
    double axis_tol_deg = 20.0;            // closing axis vs allowed direction
    double max_tilt_deg = 30.0;            // TCP z axis vs straight down
    double min_width = 0.005;              // m
    double rim_wall = 0.008;               // m, width closed on at a rim site
    double rim_inset = 0.004;              // m, rim circle radius = outer radius - inset
    double drawer_handle_width = 0.02;
};

// Width the fingers close on if `b` is graspable from `world_M_tcp` with opening `width_before`;
// a negative value when the grasp fails.
inline double grasp_width(const body& b, const iso3& world_M_tcp, double width_before, const grasp_rules& r = {}) {
    const vec3 tz = world_M_tcp.linear().col(2);
    const double tilt = std::acos(std::clamp(-tz.z(), -1.0, 1.0));
    if (tilt > r.max_tilt_deg * std::numbers::pi / 180.0) return -1;
    const vec3 p = world_M_tcp.translation();
    vec2 close_axis = world_M_tcp.linear().col(1).head<2>();
    if (close_axis.norm() < 1e-9) return -1;
    close_axis.normalize();
    const double cos_tol = std::cos(r.axis_tol_deg * std::numbers::pi / 180.0);
    double wg = -1;
    switch (b.grasp) {
        case grasp_site::none: return -1;
        case grasp_site::body: {
            if ((p.head<2>() - b.xy()).norm() > r.horizontal_tol) return -1;
            if (p.z() < b.z_bottom() + 0.005 || p.z() > b.z_top() + 0.01) return -1;
            if (b.shape == body_shape::cylinder) {
                wg = 2 * b.half.x();
            } else {
                const vec2 ax(std::cos(b.yaw), std::sin(b.yaw)), ay(-ax.y(), ax.x());
                if (std::abs(close_axis.dot(ax)) >= cos_tol) wg = 2 * b.half.x();
                else if (std::abs(close_axis.dot(ay)) >= cos_tol) wg = 2 * b.half.y();
                else return -1;
            }
            break;
        }
        case grasp_site::rim: {
            const vec2 d = p.head<2>() - b.xy();
            const double dist = d.norm();
            if (dist < 1e-9 || std::abs(dist - (b.half.x() - r.rim_inset)) > r.horizontal_tol) return -1;
            if (p.z() < b.z_top() - 0.03 || p.z() > b.z_top() + 0.01) return -1;
            if (std::abs(close_axis.dot(d / dist)) < cos_tol) return -1;
            wg = r.rim_wall;
            break;
        }
        case grasp_site::handle: {
            const vec3 h = handle_point(b);
            if (b.kind == body_kind::drawer) {
                const vec3 d = p - h;  // drawer axes are world-aligned (cabinet yaw 0)
                if (std::abs(d.x()) > drawer_handle_half_x + r.horizontal_tol ||
                    std::abs(d.y()) > drawer_handle_half_y + r.horizontal_tol ||
                    std::abs(d.z()) > drawer_handle_half_z + r.horizontal_tol)
                    return -1;
                wg = r.drawer_handle_width;
            } else {
                if ((p.head<2>() - h.head<2>()).norm() > r.horizontal_tol) return -1;
                if (p.z() < b.z_bottom() || p.z() > b.z_top() + 0.01) return -1;
                wg = 2 * b.half.x();
            }
            break;
        }
    }
    if (wg <= r.min_width || wg >= width_before) return -1;
    return wg;
}

// ---------------------------------------------------------------------------------------------
// Predicates

enum class pred_kind : std::uint8_t { on, in, open, close, turn_on, turn_off, right_of, front_of };

struct predicate {
    pred_kind kind = pred_kind::on;
    int a = -1;  // subject body
    int b = -1;  // reference body (unused by open/close/turn_on/turn_off)
};

struct world_config {
    action_mode mode = action_mode::osc_emulation;
    ik_params ik{};
    osc_tracker_params osc{};
    grasp_rules grasp{};
    double table_z = 0.90;
    vec3 table_half{0.5, 0.6, 0.025};
    vec3 base_pos{-0.66, 0.0, 0.912};
    double gripper_max = 0.08;    // Panda Hand opening, m
    double gripper_rate = 0.02;   // m per step: a full close takes 4 steps
    double push_radius = 0.015;   // m
};

inline const panda_model& default_panda() {
    static const panda_model m{};
    return m;
}

struct step_info {
    bool success = false;         // the goal holds at this step
    double progress = 0;          // in [0, 1]
    bool action_clipped = false;
    double ik_residual = 0;       // m
    bool ik_saturated = false;
};

// The world state. One instance per thread; the arm model is shared and constant.
class world {
public:
    explicit world(world_config cfg = {}, const panda_model& model = default_panda())
        : cfg_(cfg), model_(&model), tracker_(cfg.osc) {
        world_M_base_.setIdentity();
        world_M_base_.translation() = cfg_.base_pos;
        base_M_world_ = world_M_base_.inverse();
        reset_arm(model.q_home);
    }

    // -- scene -----------------------------------------------------------------------------
    int add(body b) {
        bodies_.push_back(std::move(b));
        return static_cast<int>(bodies_.size()) - 1;
    }
    // Removes the most recently added body (nothing may refer to it).
    void pop_body() {
        VLAT_CHECK(!bodies_.empty(), "world::pop_body: no bodies");
        bodies_.pop_back();
    }
    std::span<body> bodies() { return bodies_; }
    std::span<const body> bodies() const { return bodies_; }
    body& operator[](int i) { return bodies_.at(static_cast<std::size_t>(i)); }
    const body& operator[](int i) const { return bodies_.at(static_cast<std::size_t>(i)); }
    int find(std::string_view name) const {
        for (std::size_t i = 0; i < bodies_.size(); ++i)
            if (bodies_[i].name == name) return static_cast<int>(i);
        return -1;
    }
    int require(std::string_view name) const {
        const int i = find(name);
        VLAT_CHECK(i >= 0, "world: no body named '" << name << "'");
        return i;
    }
    void set_goal(std::vector<predicate> g) {
        for (const predicate& p : g) {
            VLAT_CHECK(p.a >= 0 && p.a < static_cast<int>(bodies_.size()), "world::set_goal: predicate subject " << p.a << " out of range");
            const bool needs_b = p.kind == pred_kind::on || p.kind == pred_kind::in || p.kind == pred_kind::right_of || p.kind == pred_kind::front_of;
            VLAT_CHECK(!needs_b || (p.b >= 0 && p.b < static_cast<int>(bodies_.size())), "world::set_goal: predicate reference " << p.b << " out of range");
        }
        goal_ = std::move(g);
    }
    const std::vector<predicate>& goal() const { return goal_; }

    // Drawer q: moves the drawer and everything resting on it.
    void set_joint(int i, double q) {
        body& b = bodies_.at(static_cast<std::size_t>(i));
        q = std::clamp(q, b.q_lo, b.q_hi);
        if (b.kind == body_kind::drawer) {
            const vec3 np = b.closed_pos + (-q) * b.axis;
            translate_tree(i, np - b.pos);
        } else if (b.kind == body_kind::knob) {
            b.yaw = b.base_yaw + q;
        }
        b.q = q;
    }

    // -- arm -------------------------------------------------------------------------------
    void reset_arm(const panda_model::vecq& q) {
        arm_.q = q;
        model_->forward_kinematics(arm_);
        tcp_ = world_M_base_ * arm_.tcp;
        tracker_.reset();
        width_ = cfg_.gripper_max;
        held_ = grabbed_ = -1;
        steps_ = 0;
        succeeded_ = false;
        first_success_ = -1;
    }
    const iso3& tcp() const { return tcp_; }
    const arm_data<7>& arm() const { return arm_; }
    const panda_model& model() const { return *model_; }
    const iso3& world_M_base() const { return world_M_base_; }
    const world_config& config() const { return cfg_; }
    double gripper_width() const { return width_; }
    int held() const { return held_; }
    int grabbed() const { return grabbed_; }
    int steps() const { return steps_; }
    int first_success_step() const { return first_success_; }  // -1 until the goal first holds

    // OpenVLA-OFT's 8-D LIBERO state: TCP xyz, TCP axis-angle (world), finger qpos (w/2, -w/2).
    std::array<float, 8> proprio() const {
        const vec3 p = tcp_.translation();
        const vec3 aa = rotation_log(tcp_.linear());
        return {float(p.x()), float(p.y()), float(p.z()), float(aa.x()), float(aa.y()), float(aa.z()),
                float(width_ / 2), float(-width_ / 2)};
    }

    // -- stepping --------------------------------------------------------------------------
    step_info step(const action& a) {
        const scaled_action s = scale_action(a);
        step_info info;
        info.action_clipped = s.clipped;
        iso3 target;
        if (cfg_.mode == action_mode::osc_emulation) {
            target = tracker_.step(tcp_, s.dp, s.dr);
        } else {
            target.setIdentity();
            target.translation() = tcp_.translation() + s.dp;
            target.linear() = rotation_exp(s.dr) * tcp_.linear();
        }
        const iso3 prev_tcp = tcp_;
        const ik_result r = ik_step(*model_, arm_, base_M_world_ * target, cfg_.ik);
        tcp_ = world_M_base_ * arm_.tcp;
        info.ik_residual = r.position_error;
        info.ik_saturated = r.saturated;
        update_gripper(s.close, prev_tcp);
        ++steps_;
        info.success = goal_holds();
        if (info.success && !succeeded_) {
            succeeded_ = true;
            first_success_ = steps_;
        }
        info.progress = progress();
        return info;
    }

    // -- predicates ------------------------------------------------------------------------
    bool holds(const predicate& p) const {
        const body& a = bodies_[static_cast<std::size_t>(p.a)];
        switch (p.kind) {
            case pred_kind::on: {
                const body& b = bodies_[static_cast<std::size_t>(p.b)];
                if (p.a == held_) return false;
                if (std::abs(a.z_bottom() - b.z_top()) > 0.005) return false;
                return (a.xy() - b.xy()).norm() < 0.03 || (b.wide_top && inside_footprint(b, a.xy(), 0.01));
            }
            case pred_kind::in: {
                const body& b = bodies_[static_cast<std::size_t>(p.b)];
                if (p.a == held_ || !b.container) return false;
                return inside_inner(b, a.xy()) && a.z_bottom() >= b.z_bottom() + b.floor - 0.005 && a.z_bottom() <= b.z_top();
            }
            case pred_kind::open: return a.q < -0.14;
            case pred_kind::close: return a.q > -0.005;
            case pred_kind::turn_on: return a.q >= 0.5;
            case pred_kind::turn_off: return a.q < 0.005;
            case pred_kind::right_of: {
                const body& b = bodies_[static_cast<std::size_t>(p.b)];
                return p.a != held_ && a.support == -1 && a.pos.y() < b.pos.y() - 0.05 && std::abs(a.pos.x() - b.pos.x()) < 0.12;
            }
            case pred_kind::front_of: {
                const body& b = bodies_[static_cast<std::size_t>(p.b)];
                const vec2 c = front_region_centre(b);
                return p.a != held_ && a.support == -1 && std::abs(a.pos.x() - c.x()) <= 0.10 && std::abs(a.pos.y() - c.y()) <= 0.10;
            }
        }
        return false;
    }
    // Region "in front of" a fixture: a 0.20 x 0.20 square beside its +x face.
    static vec2 front_region_centre(const body& b) { return b.xy() + vec2(b.half.x() + 0.10, 0.0); }

    bool goal_holds() const {
        if (goal_.empty()) return false;
        for (const predicate& p : goal_)
            if (!holds(p)) return false;
        return true;
    }
    // Fraction of satisfied conjuncts plus, for each unsatisfied one, a distance-shaped term < 0.5.
    double progress() const {
        if (goal_.empty()) return 0;
        double s = 0;
        for (const predicate& p : goal_) {
            if (holds(p)) { s += 1; continue; }
            const body& a = bodies_[static_cast<std::size_t>(p.a)];
            double d = 0;
            switch (p.kind) {
                case pred_kind::on: case pred_kind::in: case pred_kind::right_of:
                    d = (a.pos - bodies_[static_cast<std::size_t>(p.b)].pos).norm(); break;
                case pred_kind::front_of:
                    d = (a.xy() - front_region_centre(bodies_[static_cast<std::size_t>(p.b)])).norm(); break;
                case pred_kind::open: d = std::max(0.0, a.q + 0.14) ; break;
                case pred_kind::close: d = std::max(0.0, -a.q); break;
                case pred_kind::turn_on: d = std::max(0.0, 0.5 - a.q) * 0.2; break;
                case pred_kind::turn_off: d = std::max(0.0, a.q) * 0.2; break;
            }
            s += 0.5 * std::exp(-d / 0.1);
        }
        return std::min(1.0, s / static_cast<double>(goal_.size()));
    }

    // -- kinematic rules (public so tests and experts can exercise them directly) ------------
    // Moves body i and, recursively, everything resting on it.
    void translate_tree(int i, const vec3& delta, int depth = 0) {
        VLAT_CHECK(depth < 16, "world: support chain deeper than 16 (a support cycle?) at body " << i);
        bodies_[static_cast<std::size_t>(i)].pos += delta;
        for (std::size_t j = 0; j < bodies_.size(); ++j)
            if (bodies_[j].support == i && static_cast<int>(j) != held_) translate_tree(static_cast<int>(j), delta, depth + 1);
    }
    bool rests_on(int j, int i) const {  // is j (transitively) supported by i?
        for (int k = 0, s = bodies_[static_cast<std::size_t>(j)].support; s >= 0 && k < 16; ++k, s = bodies_[static_cast<std::size_t>(s)].support)
            if (s == i) return true;
        return false;
    }
    // Drops body i onto the highest support under its centre.
    void drop(int i) {
        body& o = bodies_[static_cast<std::size_t>(i)];
        double best = cfg_.table_z;
        int sup = -1;
        for (std::size_t j = 0; j < bodies_.size(); ++j) {
            if (static_cast<int>(j) == i || rests_on(static_cast<int>(j), i)) continue;
            const body& b = bodies_[j];
            double land;
            if (b.container && inside_inner(b, o.xy())) land = b.z_bottom() + b.floor;
            else if (inside_footprint(b, o.xy(), 0.0)) land = b.z_top();
            else continue;
            if (land <= o.z_bottom() + 0.01 && land > best) {
                best = land;
                sup = static_cast<int>(j);
            }
        }
        const vec3 delta(0, 0, best + o.half.z() - o.pos.z());
        o.support = sup;
        translate_tree(i, delta);
    }

private:
    void update_gripper(bool close, const iso3& prev_tcp) {
        const double width_before = width_;
        if (close) {
            if (held_ < 0 && grabbed_ < 0) try_grasp(width_before);
            const double floor_w = held_ >= 0 ? held_width_ : (grabbed_ >= 0 ? held_width_ : 0.0);
            width_ = std::max(floor_w, width_ - cfg_.gripper_rate);
        } else {
            if (held_ >= 0) {
                const int i = held_;
                held_ = -1;
                drop(i);
            }
            grabbed_ = -1;
            width_ = std::min(cfg_.gripper_max, width_ + cfg_.gripper_rate);
        }
        if (held_ >= 0) {
            body& o = bodies_[static_cast<std::size_t>(held_)];
            const iso3 w = tcp_ * tcp_M_obj_;
            const vec3 xa = w.linear().col(0);
            o.yaw = std::atan2(xa.y(), xa.x());
            translate_tree(held_, w.translation() - o.pos);
        } else if (grabbed_ >= 0) {
            body& b = bodies_[static_cast<std::size_t>(grabbed_)];
            if (b.kind == body_kind::drawer) {
                set_joint(grabbed_, grab_q0_ - (tcp_.translation() - grab_p0_).dot(b.axis));
            } else {
                set_joint(grabbed_, grab_q0_ + wrap_angle(tcp_yaw(tcp_) - grab_yaw0_));
            }
        } else if (width_ < 0.01) {
            push(prev_tcp);
        }
    }
    static double wrap_angle(double a) { return std::remainder(a, 2 * std::numbers::pi); }
    static double tcp_yaw(const iso3& t) {
        const vec3 xa = t.linear().col(0);
        return std::atan2(xa.y(), xa.x());
    }
    void try_grasp(double width_before) {
        double best_d = 1e9;
        int best = -1;
        double best_w = 0;
        for (std::size_t j = 0; j < bodies_.size(); ++j) {
            const body& b = bodies_[j];
            if (b.grasp == grasp_site::none) continue;
            if (b.grasp != grasp_site::handle && !b.movable) continue;
            const double wg = grasp_width(b, tcp_, width_before, cfg_.grasp);
            if (wg < 0) continue;
            // Movable objects take precedence over handles; then the nearest site wins.
            const double d = (handle_point(b) - tcp_.translation()).norm() + (b.grasp == grasp_site::handle ? 1.0 : 0.0);
            if (d < best_d) { best_d = d; best = static_cast<int>(j); best_w = wg; }
        }
        if (best < 0) return;
        body& b = bodies_[static_cast<std::size_t>(best)];
        held_width_ = best_w;
        if (b.grasp == grasp_site::handle) {
            grabbed_ = best;
            grab_q0_ = b.q;
            grab_p0_ = tcp_.translation();
            grab_yaw0_ = tcp_yaw(tcp_);
        } else {
            held_ = best;
            b.support = -1;
            iso3 w = iso3::Identity();
            w.translation() = b.pos;
            w.linear() = Eigen::AngleAxisd(b.yaw, vec3::UnitZ()).toRotationMatrix();
            tcp_M_obj_ = tcp_.inverse() * w;
        }
    }
    void push(const iso3& prev_tcp) {
        (void)prev_tcp;
        const vec3 p = tcp_.translation();
        const double r = cfg_.push_radius;
        for (std::size_t j = 0; j < bodies_.size(); ++j) {
            body& b = bodies_[j];
            if (!b.movable || b.kind != body_kind::object) continue;
            if (p.z() > b.z_top() || p.z() < b.z_bottom() - r) continue;
            vec2 d = b.xy() - p.head<2>();
            vec2 move = vec2::Zero();
            if (b.shape == body_shape::cylinder) {
                const double dist = d.norm(), pen = b.half.x() + r - dist;
                if (pen <= 0 || dist < 1e-12) continue;
                move = d / dist * pen;
            } else {
                const double c = std::cos(b.yaw), s = std::sin(b.yaw);
                const vec2 l(-(c * d.x() + s * d.y()), -(-s * d.x() + c * d.y()));  // TCP in body frame
                const vec2 q(std::clamp(l.x(), -b.half.x(), b.half.x()), std::clamp(l.y(), -b.half.y(), b.half.y()));
                const vec2 off = l - q;
                const double dist = off.norm();
                vec2 push_local;
                if (dist > 1e-12) {
                    if (dist >= r) continue;
                    push_local = -off / dist * (r - dist);
                } else {  // centre inside the box: leave through the nearest face
                    const double px = b.half.x() - std::abs(l.x()) + r, py = b.half.y() - std::abs(l.y()) + r;
                    push_local = px < py ? vec2(-std::copysign(px, l.x()), 0) : vec2(0, -std::copysign(py, l.y()));
                }
                move = vec2(c * push_local.x() - s * push_local.y(), s * push_local.x() + c * push_local.y());
            }
            translate_tree(static_cast<int>(j), vec3(move.x(), move.y(), 0));
        }
    }

    world_config cfg_;
    const panda_model* model_;
    osc_tracker tracker_;
    iso3 world_M_base_, base_M_world_;
    arm_data<7> arm_;
    iso3 tcp_ = iso3::Identity();
    std::vector<body> bodies_;
    std::vector<predicate> goal_;
    double width_ = 0.08, held_width_ = 0;
    int held_ = -1, grabbed_ = -1;
    iso3 tcp_M_obj_ = iso3::Identity();
    double grab_q0_ = 0, grab_yaw0_ = 0;
    vec3 grab_p0_ = vec3::Zero();
    int steps_ = 0;
    bool succeeded_ = false;
    int first_success_ = -1;
};

}  // namespace vlat::sim
