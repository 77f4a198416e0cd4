#include <catch2/catch.hpp>

#include <cmath>

#include "vlat/core/rng.hpp"
#include "vlat/sim/arm.hpp"

using namespace vlat::sim;

TEST_CASE("panda FK matches the reference fixtures", "[sim][arm]") {
    // Fixture values from tabletop-world.md §1.1 (printed to 4 decimals there, hence 1e-4).
    const panda_model m;
    arm_data<7> d;
    d.q.setZero();
    m.forward_kinematics(d);
    const vec3 fl = m.flange(d).translation();
    CHECK(fl.x() == Approx(0.0880).margin(1e-4));
    CHECK(fl.y() == Approx(0.0).margin(1e-4));
    CHECK(fl.z() == Approx(0.9260).margin(1e-4));
    CHECK(d.tcp.translation().x() == Approx(0.0880).margin(1e-4));
    CHECK(d.tcp.translation().z() == Approx(0.8226).margin(1e-4));
    CHECK(d.tcp.linear().col(2).z() == Approx(-1.0).margin(1e-9));

    d.q = m.q_home;  // LIBERO MountedPanda init
    m.forward_kinematics(d);
    CHECK(d.tcp.translation().x() == Approx(0.4511).margin(1e-4));
    CHECK(d.tcp.translation().y() == Approx(0.0).margin(1e-4));
    CHECK(d.tcp.translation().z() == Approx(0.2544).margin(1e-4));
    CHECK(m.flange(d).translation().x() == Approx(0.4570).margin(1e-4));
    CHECK(m.flange(d).translation().z() == Approx(0.3576).margin(1e-4));

    d.q << 0, -0.3, 0, -2.2, 0, 2.0, std::numbers::pi / 4;  // RTB qr
    m.forward_kinematics(d);
    CHECK(d.tcp.translation().x() == Approx(0.4840).margin(1e-4));
    CHECK(d.tcp.translation().z() == Approx(0.4126).margin(1e-4));
    CHECK(d.tcp.linear().col(2).x() == Approx(0.100).margin(1e-3));
}

template <class M>
static double jacobian_fd_error(const M& m, std::uint64_t seed, int trials) {
    vlat::rng r(seed);
    double worst = 0;
    for (int t = 0; t < trials; ++t) {
        arm_data<M::dof> d;
        for (int i = 0; i < M::dof; ++i) d.q[i] = m.q_min[i] + (m.q_max[i] - m.q_min[i]) * r.uniform_d();
        m.forward_kinematics(d);
        m.compute_jacobian(d);
        const double h = 1e-6;
        for (int i = 0; i < M::dof; ++i) {
            arm_data<M::dof> a = d, b = d;
            a.q[i] += h;
            b.q[i] -= h;
            m.forward_kinematics(a);
            m.forward_kinematics(b);
            const vec3 dp = (a.tcp.translation() - b.tcp.translation()) / (2 * h);
            const vec3 dw = rotation_log(a.tcp.linear() * b.tcp.linear().transpose()) / (2 * h);
            worst = std::max(worst, (dp - d.jacobian.template block<3, 1>(0, i)).cwiseAbs().maxCoeff());
            worst = std::max(worst, (dw - d.jacobian.template block<3, 1>(3, i)).cwiseAbs().maxCoeff());
        }
    }
    return worst;
}

TEST_CASE("geometric Jacobian matches central finite differences", "[sim][arm]") {
    // Central differences with h = 1e-6 have truncation O(h^2) and rounding O(eps/h) ~ 1e-10;
    // 1e-5 is the test plan's bound (§10.13).
    CHECK(jacobian_fd_error(panda_model{}, 11, 100) < 1e-5);
    CHECK(jacobian_fd_error(planar3_model{}, 12, 100) < 1e-5);
}

TEST_CASE("panda DLS IK tracks a LIBERO-sized random walk within limits", "[sim][arm]") {
    // §2.2 protocol, shortened to 4000 steps: TCP targets random-walk in base x in [0.30, 0.65],
    // |y| <= 0.30, z in [0, 0.35], <= 1.5 cm per step, top-down with the yaw walking over +-90 deg.
    const panda_model m;
    arm_data<7> d;
    d.q = m.q_home;
    m.forward_kinematics(d);
    vlat::rng r(2024);
    vec3 p = d.tcp.translation();
    double yaw = 0;
    double sum_err = 0, max_rot = 0;
    int clamps = 0, violations = 0;
    const int steps = 4000;
    for (int s = 0; s < steps; ++s) {
        vec3 step(r.uniform_d() * 2 - 1, r.uniform_d() * 2 - 1, r.uniform_d() * 2 - 1);
        p += 0.015 / std::sqrt(3.0) * step;
        p.x() = std::clamp(p.x(), 0.30, 0.65);
        p.y() = std::clamp(p.y(), -0.30, 0.30);
        p.z() = std::clamp(p.z(), 0.0, 0.35);
        yaw = std::clamp(yaw + 0.05 * (r.uniform_d() * 2 - 1), -std::numbers::pi / 2, std::numbers::pi / 2);
        iso3 target = iso3::Identity();
        target.translation() = p;
        target.linear() = (Eigen::AngleAxisd(yaw, vec3::UnitZ()) * Eigen::AngleAxisd(std::numbers::pi, vec3::UnitX()))
                              .toRotationMatrix();
        const ik_result res = ik_step(m, d, target);
        sum_err += res.position_error;
        max_rot = std::max(max_rot, res.rotation_error);
        clamps += res.limit_clamps;
        for (int i = 0; i < 7; ++i) violations += (d.q[i] < m.q_min[i] || d.q[i] > m.q_max[i]);
    }
    INFO("mean error " << sum_err / steps << " m, max rotation error " << max_rot << " rad");
    CHECK(sum_err / steps < 2e-3);  // test plan bound (mean < 2 mm)
    CHECK(max_rot < 0.05);
    // No configuration ever leaves the limits. Position clamps are the last-resort guard behind the
    // limit damper; the walk's trajectory depends on rounding (it differs between g++ and clang++),
    // and the measured count is 0 (g++ 12) and 22 (clang++ 14) of 8000 IK iterations, so the bound
    // is 1% of the steps.
    CHECK(clamps <= steps / 100);
    CHECK(violations == 0);
}

TEST_CASE("planar3 DLS IK converges to the closed-form solution's pose", "[sim][arm]") {
    const planar3_model m;
    vlat::rng r(5);
    for (int t = 0; t < 20; ++t) {
        arm_data<3> goal;
        for (int i = 0; i < 3; ++i) goal.q[i] = -1.5 + 3.0 * r.uniform_d();
        m.forward_kinematics(goal);
        const vec3 g = goal.tcp.translation();
        const double phi = std::atan2(goal.tcp.linear()(1, 0), goal.tcp.linear()(0, 0));
        planar3_model::vecq qc = planar3_model::vecq::Zero();
        REQUIRE(m.inverse_kinematics(g.x(), g.y(), phi, goal.q[1] >= 0 ? 1 : -1, qc));
        arm_data<3> chk;
        chk.q = qc;
        m.forward_kinematics(chk);
        CHECK((chk.tcp.translation() - g).norm() < 1e-9);

        arm_data<3> d;
        d.q = m.q_home;
        ik_params p;
        p.k_posture = 0;  // 3 DoF, 3 task dims: no redundancy, no posture term
        p.dt = 10.0;      // no per-step velocity cap: converge in one call
        p.iterations = 200;
        const ik_result res = ik_step(m, d, goal.tcp, p);
        if (!res.saturated) CHECK(res.position_error < 1e-4);
    }
}
