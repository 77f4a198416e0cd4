// vlat/sim/arm.hpp -- serial arm kinematics: a constant model and a per-thread data block.
//
// Panda: Franka's modified (Craig) DH table, per row  T_i = Rx(alpha_i) Tx(a_i) Rz(q_i) Tz(d_i),
// flange Tz(0.107), Franka Hand TCP Rz(-pi/4) Tz(0.1034) after the flange (tabletop-world.md §1.1).
// Geometric Jacobian at the TCP in the arm base frame: column i = [z_i x (p - o_i); z_i] with z_i, o_i
// the z axis and origin of frame i after its own transform (the joint axis of a modified-DH row).
// Planar3: three revolute joints about z in the xy plane, links (0.30, 0.25, 0.10) m, a closed-form
// two-link-plus-wrist IK; it sits behind the same interface so that IK, action and predicate code can
// be tested without the 7-DoF arm.
//
// IK (ik_step): damped least squares with a posture pull in the null space and a Robotics-Toolbox
// style joint-limit damper (§2.1-§2.2):
//   dq = J^T (J J^T + lambda^2 I)^-1 e + (I - J^+_lambda J) qdot0,
//   qdot0 = -k_n (q - q_home) + k_l * sigma(q),  sigma_i = +-((d_i - pi)^2 / (ps - pi)^2) for d_i <= pi,
// then |dq_i| <= qdot_max_i * dt over the whole control step and q clamped to [q_min, q_max].
// e = [p* - p; log(R* R^T)] (world-frame axis-angle).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <concepts>
#include <numbers>

namespace vlat::sim {

using vec3 = Eigen::Vector3d;
using mat3 = Eigen::Matrix3d;
using iso3 = Eigen::Isometry3d;
using vec6 = Eigen::Matrix<double, 6, 1>;

// Axis-angle vector of a rotation matrix (log map) through the unit quaternion (w, v):
// angle = 2 atan2(|v|, w) with w >= 0 (the shorter rotation), which stays accurate near 0 and pi.
inline vec3 rotation_log(const mat3& r) {
    const Eigen::Quaterniond q(r);
    vec3 v = q.vec();
    double w = q.w();
    if (w < 0) {
        v = -v;
        w = -w;
    }
    const double n = v.norm();
    if (n < 1e-12) return (2.0 / w) * v;  // small angle: angle/n -> 2/w
    return v * (2.0 * std::atan2(n, w) / n);
}
// Rotation matrix of an axis-angle vector (exp map).
inline mat3 rotation_exp(const vec3& w) {
    const double th = w.norm();
    if (th < 1e-12) return mat3::Identity();
    return Eigen::AngleAxisd(th, w / th).toRotationMatrix();
}

// Per-thread kinematic state of an arm with Dof joints: configuration, frames, TCP pose, Jacobian.
template <int Dof>
struct arm_data {
    using vecq = Eigen::Matrix<double, Dof, 1>;
    vecq q = vecq::Zero();
    std::array<iso3, Dof> frames{};             // base_M_frame_i after row i
    iso3 tcp = iso3::Identity();                // base_M_tcp
    Eigen::Matrix<double, 6, Dof> jacobian = Eigen::Matrix<double, 6, Dof>::Zero();  // [v; w] rows
};

template <class M>
concept arm_model = requires(const M& m, arm_data<M::dof>& d) {
    { M::dof } -> std::convertible_to<int>;
    m.forward_kinematics(d);                    // fills frames and tcp from d.q
    m.compute_jacobian(d);                      // needs forward_kinematics first
    { m.q_min } -> std::convertible_to<Eigen::Matrix<double, M::dof, 1>>;
    { m.q_max } -> std::convertible_to<Eigen::Matrix<double, M::dof, 1>>;
    { m.qd_max } -> std::convertible_to<Eigen::Matrix<double, M::dof, 1>>;
    { m.q_home } -> std::convertible_to<Eigen::Matrix<double, M::dof, 1>>;
};

namespace detail {
template <int Dof>
inline void geometric_jacobian(arm_data<Dof>& d) {
    const vec3 p = d.tcp.translation();
    for (int i = 0; i < Dof; ++i) {
        const vec3 z = d.frames[i].linear().col(2);
        const vec3 o = d.frames[i].translation();
        d.jacobian.template block<3, 1>(0, i) = z.cross(p - o);
        d.jacobian.template block<3, 1>(3, i) = z;
    }
}
}  // namespace detail

// Franka Emika Panda, modified DH (RTB Panda.py / Franka control_parameters), limits from libfranka.
struct panda_model {
    static constexpr int dof = 7;
    using vecq = Eigen::Matrix<double, 7, 1>;
    static constexpr double pi = std::numbers::pi;
    std::array<double, 7> a{0, 0, 0, 0.0825, -0.0825, 0, 0.088};
    std::array<double, 7> d{0.333, 0, 0.316, 0, 0.384, 0, 0};
    std::array<double, 7> alpha{0, -pi / 2, pi / 2, pi / 2, -pi / 2, pi / 2, pi / 2};
    vecq q_min = (vecq() << -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973).finished();
    vecq q_max = (vecq() << 2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973).finished();
    vecq qd_max = (vecq() << 2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61).finished();
    // LIBERO MountedPanda init_qpos.
    vecq q_home = (vecq() << 0, -0.161037389, 0, -2.44459747, 0, 2.2267522, pi / 4).finished();
    double flange_d = 0.107;
    double hand_yaw = -pi / 4;
    double hand_d = 0.1034;

    void forward_kinematics(arm_data<7>& dd) const {
        iso3 t = iso3::Identity();
        for (int i = 0; i < 7; ++i) {
            const double ca = std::cos(alpha[i]), sa = std::sin(alpha[i]);
            const double ct = std::cos(dd.q[i]), st = std::sin(dd.q[i]);
            Eigen::Matrix4d m;
            m << ct, -st, 0, a[i],
                 st * ca, ct * ca, -sa, -d[i] * sa,
                 st * sa, ct * sa, ca, d[i] * ca,
                 0, 0, 0, 1;
            t = t * iso3(m);
            dd.frames[i] = t;
        }
        iso3 tool = iso3::Identity();
        tool.translate(vec3(0, 0, flange_d));
        tool.rotate(Eigen::AngleAxisd(hand_yaw, vec3::UnitZ()));
        tool.translate(vec3(0, 0, hand_d));
        dd.tcp = t * tool;
    }
    iso3 flange(const arm_data<7>& dd) const {
        iso3 f = dd.frames[6];
        f.translate(vec3(0, 0, flange_d));
        return f;
    }
    void compute_jacobian(arm_data<7>& dd) const { detail::geometric_jacobian<7>(dd); }
};

// Planar 3-link arm in the base xy plane (joints about z), for fast tests.
struct planar3_model {
    static constexpr int dof = 3;
    using vecq = Eigen::Matrix<double, 3, 1>;
    std::array<double, 3> link{0.30, 0.25, 0.10};
    vecq q_min = vecq::Constant(-2.8);
    vecq q_max = vecq::Constant(2.8);
    vecq qd_max = vecq::Constant(3.0);
    vecq q_home = vecq(0.3, 0.9, 0.6);

    void forward_kinematics(arm_data<3>& dd) const {
        iso3 t = iso3::Identity();
        for (int i = 0; i < 3; ++i) {
            if (i > 0) t.translate(vec3(link[i - 1], 0, 0));
            t.rotate(Eigen::AngleAxisd(dd.q[i], vec3::UnitZ()));
            dd.frames[i] = t;
        }
        dd.tcp = t;
        dd.tcp.translate(vec3(link[2], 0, 0));
    }
    void compute_jacobian(arm_data<3>& dd) const { detail::geometric_jacobian<3>(dd); }

    // Closed-form IK for the task (x, y, phi) (elbow sign +1 or -1); false if out of reach.
    bool inverse_kinematics(double x, double y, double phi, int elbow, vecq& q) const {
        const double wx = x - link[2] * std::cos(phi), wy = y - link[2] * std::sin(phi);
        const double l1 = link[0], l2 = link[1];
        const double c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2 * l1 * l2);
        if (c2 < -1.0 || c2 > 1.0) return false;
        const double q2 = elbow * std::acos(c2);
        const double q1 = std::atan2(wy, wx) - std::atan2(l2 * std::sin(q2), l1 + l2 * std::cos(q2));
        q = vecq(q1, q2, phi - q1 - q2);
        return true;
    }
};

static_assert(arm_model<panda_model>);
static_assert(arm_model<planar3_model>);

struct ik_params {
    double lambda = 0.03;          // DLS damping (m); 0.02-0.05 is the measured sweet spot (§2.2)
    int iterations = 2;            // per control step
    double k_posture = 0.1;        // null-space pull toward q_home
    double k_limit = 0.5;          // joint-limit damper gain
    double limit_ps = 0.05;        // minimum allowed distance to a limit (rad)
    double limit_pi = 0.3;         // influence distance (rad)
    double dt = 0.05;              // control period: |dq_i| <= qd_max_i * dt per step
    double saturation_residual = 0.02;  // position residual (m) above which the target counts as unreachable
};

struct ik_result {
    double position_error = 0;     // |p* - p| after the step (m)
    double rotation_error = 0;     // |log(R* R^T)| after the step (rad)
    int limit_clamps = 0;          // joints clamped to a position limit in this step
    bool saturated = false;        // position_error > saturation_residual
};

// One control step of DLS IK toward base_M_target. Updates d.q, d.frames, d.tcp, d.jacobian.
template <arm_model M>
ik_result ik_step(const M& m, arm_data<M::dof>& d, const iso3& target, const ik_params& p = {}) {
    constexpr int n = M::dof;
    using vecq = Eigen::Matrix<double, n, 1>;
    const vecq q_start = d.q;
    ik_result res;
    for (int it = 0; it < p.iterations; ++it) {
        m.forward_kinematics(d);
        m.compute_jacobian(d);
        vec6 e;
        e.template head<3>() = target.translation() - d.tcp.translation();
        e.template tail<3>() = rotation_log(target.linear() * d.tcp.linear().transpose());
        const auto& jac = d.jacobian;
        Eigen::Matrix<double, 6, 6> jjt = jac * jac.transpose();
        jjt.diagonal().array() += p.lambda * p.lambda;
        const Eigen::LLT<Eigen::Matrix<double, 6, 6>> llt(jjt);
        vecq qd0 = -p.k_posture * (d.q - m.q_home);
        for (int i = 0; i < n; ++i) {
            const double dlo = d.q[i] - m.q_min[i], dhi = m.q_max[i] - d.q[i];
            const double den = (p.limit_ps - p.limit_pi) * (p.limit_ps - p.limit_pi);
            if (dlo <= p.limit_pi) qd0[i] += p.k_limit * (dlo - p.limit_pi) * (dlo - p.limit_pi) / den;
            if (dhi <= p.limit_pi) qd0[i] -= p.k_limit * (dhi - p.limit_pi) * (dhi - p.limit_pi) / den;
        }
        const vec6 rhs = e - jac * qd0;  // task + null-space in one solve: dq = qd0 + J^+ (e - J qd0)
        vecq dq = qd0 + jac.transpose() * llt.solve(rhs);
        vecq qn = d.q + dq;
        for (int i = 0; i < n; ++i) {
            const double step = m.qd_max[i] * p.dt;
            qn[i] = std::clamp(qn[i], q_start[i] - step, q_start[i] + step);
            if (qn[i] < m.q_min[i]) { qn[i] = m.q_min[i]; ++res.limit_clamps; }
            if (qn[i] > m.q_max[i]) { qn[i] = m.q_max[i]; ++res.limit_clamps; }
        }
        d.q = qn;
    }
    m.forward_kinematics(d);
    res.position_error = (target.translation() - d.tcp.translation()).norm();
    res.rotation_error = rotation_log(target.linear() * d.tcp.linear().transpose()).norm();
    res.saturated = res.position_error > p.saturation_residual;
    return res;
}

}  // namespace vlat::sim
