// vlat/sim/render_scene.hpp -- a representative tabletop scene for renderer benchmarks, tests and
// docs, independent of the world model.
//
// Table top at z = 0 (world z-up, metres), a back wall and a floor, a drawer cabinet, a
// Panda-sized arm as 7 link boxes on a base cylinder with a hand and two fingers, and n seeded
// objects (boxes and cylinders) on the table: 18 + n primitives, about 200 + 40 n triangles.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cmath>
#include <cstdint>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/render.hpp"

namespace vlat::sim {

inline render_primitive make_box(const Eigen::Vector3d& centre, const Eigen::Vector3d& half, const Eigen::Vector3f& rgb,
                                 const Eigen::Quaterniond& q = Eigen::Quaterniond::Identity()) {
    render_primitive p;
    p.kind = shape_kind::box;
    p.world_M_obj = Eigen::Isometry3d::Identity();
    p.world_M_obj.linear() = q.toRotationMatrix();
    p.world_M_obj.translation() = centre;
    p.half_extents = half;
    p.rgb = rgb;
    return p;
}

inline render_primitive make_cylinder(const Eigen::Vector3d& centre, double radius, double half_height, const Eigen::Vector3f& rgb,
                                      const Eigen::Quaterniond& q = Eigen::Quaterniond::Identity()) {
    render_primitive p = make_box(centre, {radius, radius, half_height}, rgb, q);
    p.kind = shape_kind::cylinder;
    return p;
}

// A box of square cross-section 2*half_width whose local x runs from a to b.
inline render_primitive make_link(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double half_width, const Eigen::Vector3f& rgb) {
    const Eigen::Vector3d d = b - a;
    VLAT_CHECK(d.norm() > 0.0, "make_link: end points coincide");
    // Frame with x along d; y horizontal where possible (any orthonormal completion would do).
    const Eigen::Vector3d x = d.normalized();
    const Eigen::Vector3d helper = std::abs(x.z()) < 0.9 ? Eigen::Vector3d::UnitZ() : Eigen::Vector3d::UnitY();
    const Eigen::Vector3d y = helper.cross(x).normalized();
    Eigen::Matrix3d rot;
    rot.col(0) = x;
    rot.col(1) = y;
    rot.col(2) = x.cross(y);
    return make_box(0.5 * (a + b), {0.5 * d.norm(), half_width, half_width}, rgb, Eigen::Quaterniond(rot));
}

inline std::vector<render_primitive> sample_tabletop_scene(int n_objects, std::uint64_t seed) {
    VLAT_CHECK(n_objects >= 0, "sample_tabletop_scene: n_objects must be >= 0, got " << n_objects);
    std::vector<render_primitive> s;
    s.push_back(make_box({0.0, 0.0, -0.4}, {0.55, 0.7, 0.4}, {0.62f, 0.45f, 0.30f}));     // table, top at z = 0
    s.push_back(make_box({0.0, 0.0, -0.81}, {2.0, 2.0, 0.01}, {0.55f, 0.55f, 0.58f}));    // floor
    s.push_back(make_box({-0.9, 0.0, 0.4}, {0.02, 2.0, 1.3}, {0.80f, 0.82f, 0.78f}));     // back wall
    s.push_back(make_box({0.05, -0.52, 0.15}, {0.14, 0.12, 0.15}, {0.45f, 0.30f, 0.20f})); // cabinet body
    s.push_back(make_box({0.21, -0.52, 0.2}, {0.02, 0.10, 0.05}, {0.55f, 0.38f, 0.26f}));  // drawer front
    s.push_back(make_box({0.24, -0.52, 0.2}, {0.01, 0.04, 0.01}, {0.85f, 0.85f, 0.85f}));  // drawer handle

    const Eigen::Vector3f white{0.92f, 0.92f, 0.92f}, dark{0.25f, 0.25f, 0.28f};
    s.push_back(make_cylinder({-0.45, 0.0, 0.05}, 0.08, 0.05, dark));  // arm base
    const Eigen::Vector3d joints[8] = {{-0.45, 0.0, 0.10}, {-0.45, 0.0, 0.33}, {-0.40, 0.0, 0.55}, {-0.25, 0.0, 0.62},
                                       {-0.10, 0.0, 0.56}, {0.00, 0.0, 0.46},  {0.05, 0.0, 0.36},  {0.05, 0.0, 0.27}};
    for (int k = 0; k < 7; ++k) s.push_back(make_link(joints[k], joints[k + 1], 0.045 - 0.003 * k, k % 2 ? dark : white));
    s.push_back(make_box({0.05, 0.0, 0.245}, {0.025, 0.09, 0.025}, white));   // hand
    s.push_back(make_box({0.05, 0.035, 0.19}, {0.01, 0.008, 0.03}, dark));    // fingers
    s.push_back(make_box({0.05, -0.035, 0.19}, {0.01, 0.008, 0.03}, dark));

    vlat::rng r(seed);
    const Eigen::Vector3f palette[6] = {{0.85f, 0.15f, 0.12f}, {0.15f, 0.55f, 0.20f}, {0.15f, 0.30f, 0.80f},
                                        {0.90f, 0.75f, 0.10f}, {0.60f, 0.20f, 0.65f}, {0.95f, 0.50f, 0.10f}};
    for (int k = 0; k < n_objects; ++k) {
        const double x = -0.2 + 0.45 * r.uniform_d(), y = -0.3 + 0.6 * r.uniform_d();
        const Eigen::Vector3f rgb = palette[r.below(6)];
        const double size = 0.025 + 0.02 * r.uniform_d(), height = 0.02 + 0.04 * r.uniform_d();
        if (r.below(2) == 0) {
            const Eigen::Quaterniond yaw(Eigen::AngleAxisd(3.14159265358979 * r.uniform_d(), Eigen::Vector3d::UnitZ()));
            s.push_back(make_box({x, y, height}, {size, 0.8 * size, height}, rgb, yaw));
        } else {
            s.push_back(make_cylinder({x, y, height}, size, height, rgb));
        }
    }
    return s;
}

// A third-person view of sample_tabletop_scene from the front, pitched down about 35 degrees.
inline camera sample_agentview_camera(int width = 64, int height = 64) {
    camera c;
    c.eye = {0.95, 0.0, 0.75};
    c.target = {-0.1, 0.0, 0.05};
    c.up = {0, 0, 1};
    c.fovy_deg = 45.0;
    c.width = width;
    c.height = height;
    return c;
}

// A wrist view: 5 cm behind the hand's fingertips, looking straight down, image right = world +y,
// image down = world +x.
inline camera sample_wrist_camera(int width = 64, int height = 64) {
    Eigen::Isometry3d world_M_cam = Eigen::Isometry3d::Identity();
    world_M_cam.linear().col(0) = Eigen::Vector3d(0, 1, 0);  // image right
    world_M_cam.linear().col(1) = Eigen::Vector3d(1, 0, 0);   // image down
    world_M_cam.linear().col(2) = Eigen::Vector3d(0, 0, -1);  // optical axis
    world_M_cam.translation() = Eigen::Vector3d(0.11, 0.0, 0.25);
    return camera::from_pose(world_M_cam, 75.0, width, height);
}

}  // namespace vlat::sim
