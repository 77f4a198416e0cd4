// vlat/sim/control.hpp -- LIBERO's 7-D end-effector delta action and the OSC-emulation tracker.
//
// Action (robosuite OSC_POSE as LIBERO configures it, tabletop-world.md §2.3): a in R^7 is clipped
// to [-1, 1]; dp = 0.05 a[0:3] m, dr = 0.5 a[3:6] rad (world-frame axis-angle, R_goal = exp(dr) R);
// a[6] > 0 closes the gripper, <= 0 opens it. Control period 0.05 s (20 Hz).
//
// OSC emulation (§2.3, "effective motion per step"): per axis a unit-mass critically damped tracker
//   x'' = kp (goal - x) - kd x',  kp = 150, kd = 2 sqrt(kp),
// integrated with 25 semi-implicit Euler substeps of 2 ms while the goal stays at (pose at the start
// of the step) + delta. The 25 substeps are one fixed 2x2 linear map M = A^25 of (x - goal, x'),
// applied in closed form. Rotation uses the same map on the axis-angle error relative to the goal
// (exact for a fixed axis, first order otherwise). A constant full action settles at ~1.33 cm per
// step; a single full pulse moves 0.66 cm in its own step.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

#include "vlat/core/assert.hpp"
#include "vlat/sim/arm.hpp"
#include "vlat/sim/observation.hpp"

namespace vlat::sim {

inline constexpr double action_pos_scale = 0.05;  // m per unit action
inline constexpr double action_rot_scale = 0.5;   // rad per unit action
inline constexpr double control_dt = 0.05;        // s (20 Hz)

enum class action_mode : std::uint8_t {
    osc_emulation,  // LIBERO-like lagged velocity response (default)
    ideal_delta,    // the IK target is exactly the current TCP pose + delta
};

struct scaled_action {
    vec3 dp = vec3::Zero();   // m, world frame
    vec3 dr = vec3::Zero();   // rad, world-frame axis-angle
    bool close = false;       // gripper command
    bool clipped = false;     // some component was outside [-1, 1]
};

inline scaled_action scale_action(const action& a) {
    scaled_action s;
    std::array<double, 7> c{};
    for (int i = 0; i < 7; ++i) {
        const double v = a[i];
        VLAT_CHECK(!std::isnan(v), "scale_action: action[" << i << "] is NaN (dims: dx dy dz drx dry drz gripper)");
        c[i] = std::clamp(v, -1.0, 1.0);
        s.clipped = s.clipped || c[i] != v;
    }
    s.dp = action_pos_scale * vec3(c[0], c[1], c[2]);
    s.dr = action_rot_scale * vec3(c[3], c[4], c[5]);
    s.close = c[6] > 0.0;
    return s;
}

// The closed-form 25-substep map of the critically damped tracker.
struct osc_tracker_params {
    double kp = 150.0;
    double damping_ratio = 1.0;
    int substeps = 25;
    double substep_dt = 0.002;
};

class osc_tracker {
public:
    explicit osc_tracker(const osc_tracker_params& p = {}) {
        const double kd = 2.0 * p.damping_ratio * std::sqrt(p.kp), h = p.substep_dt;
        // Semi-implicit Euler: v' = v + h (-kp x - kd v);  x' = x + h v'.
        Eigen::Matrix2d a;
        a << 1.0 - p.kp * h * h, h * (1.0 - kd * h),
             -p.kp * h, 1.0 - kd * h;
        m_.setIdentity();
        for (int i = 0; i < p.substeps; ++i) m_ = a * m_;
    }
    void reset() {
        v_.setZero();
        w_.setZero();
    }
    // Pose after one control step toward current * delta; `current` is the achieved TCP pose.
    iso3 step(const iso3& current, const vec3& dp, const vec3& dr) {
        iso3 out = iso3::Identity();
        const vec3 goal_p = current.translation() + dp;
        const vec3 x0 = -dp;  // position relative to the goal
        const vec3 x1 = m_(0, 0) * x0 + m_(0, 1) * v_;
        v_ = m_(1, 0) * x0 + m_(1, 1) * v_;
        out.translation() = goal_p + x1;
        const mat3 goal_r = rotation_exp(dr) * current.linear();
        const vec3 e0 = -dr;  // current = exp(e0) goal
        const vec3 e1 = m_(0, 0) * e0 + m_(0, 1) * w_;
        w_ = m_(1, 0) * e0 + m_(1, 1) * w_;
        out.linear() = rotation_exp(e1) * goal_r;
        return out;
    }
    const Eigen::Matrix2d& substep_map() const { return m_; }

private:
    Eigen::Matrix2d m_;
    vec3 v_ = vec3::Zero();  // m/s
    vec3 w_ = vec3::Zero();  // rad/s
};

}  // namespace vlat::sim
