// vlat/sim/render_ref.hpp -- reference renderer: one ray per pixel centre, in double precision.
//
// The oracle for sim::rasterizer. It shares only the unit meshes and the shading formula with it;
// projection, clipping, fixed-point edge functions and the z-buffer are replaced by
//   ray(i, j) = eye + t R^T ((i + 1/2 - cx)/f, (j + 1/2 - cy)/f, 1),   t = depth along the axis,
// intersected with every front face (plane hit, then inside-the-convex-polygon by the signs of
// n . (e_k x (x - v_k))), keeping the smallest t >= z_near (first primitive on ties).
// Pixels whose centre lies within 1/512 px of a projected edge (the rasterizer snaps vertices to
// 1/256 px) or on a line where two surfaces touch (depth ties within float precision) may
// legitimately differ; everything else must match bit for bit.
// Cost is O(pixels x faces): for tests and as the benchmark's baseline, not for the world.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

#include "vlat/sim/render.hpp"

namespace vlat::sim {

inline void render_reference(std::span<const render_primitive> prims, const camera& cam, const render_settings& s, rgb_image& out) {
    const detail::camera_view v = detail::make_view(cam);
    const detail::shading sh = detail::make_shading(s);
    for (std::size_t k = 0; k < prims.size(); ++k) detail::check_primitive(prims[k], k);

    // Front faces in world coordinates (double), with their shaded colour.
    struct face_data {
        std::array<Eigen::Vector3d, detail::unit_mesh::max_face_vertices> p;
        int n;
        Eigen::Vector3d normal;
        std::array<std::uint8_t, 3> rgb, rgb2;
        const render_primitive* prim;
        int axis_a, axis_b;
    };
    std::vector<face_data> faces;
    for (const render_primitive& prim : prims) {
        const detail::unit_mesh& m = detail::mesh_of(prim.kind);
        const Eigen::Matrix3f nm = detail::normal_matrix(prim);
        const Eigen::Matrix3d nm_d = prim.world_M_obj.linear() * prim.half_extents.cwiseInverse().asDiagonal();
        for (int fi = 0; fi < m.n_faces; ++fi) {
            const detail::unit_face& uf = m.face[fi];
            face_data fd;
            fd.n = uf.count;
            for (int k = 0; k < uf.count; ++k) {
                const auto& u = m.vertex[m.index[uf.first + k]];
                fd.p[k] = prim.world_M_obj * Eigen::Vector3d(prim.half_extents.x() * u[0], prim.half_extents.y() * u[1], prim.half_extents.z() * u[2]);
            }
            fd.normal = (nm_d * Eigen::Vector3d(uf.normal[0], uf.normal[1], uf.normal[2])).normalized();
            if (fd.normal.dot(fd.p[0] - v.eye) >= 0.0) continue;  // back face
            fd.rgb = detail::face_rgb(prim.rgb, detail::face_normal(nm, uf), sh);
            fd.rgb2 = detail::face_rgb(prim.pattern.rgb2, detail::face_normal(nm, uf), sh);
            fd.prim = &prim;
            fd.axis_a = uf.plane_axes[0];
            fd.axis_b = uf.plane_axes[1];
            faces.push_back(fd);
        }
    }

    out.width = v.width;
    out.height = v.height;
    out.pixels.assign(std::size_t(v.width) * std::size_t(v.height) * 3, 0);
    const auto bg = detail::to_rgb8(s.background);
    const Eigen::Matrix3d world_R_cam = v.cam_R_world.transpose();
    for (int j = 0; j < v.height; ++j) {
        for (int i = 0; i < v.width; ++i) {
            const Eigen::Vector3d d = world_R_cam * Eigen::Vector3d((i + 0.5 - v.cx) / v.f, (j + 0.5 - v.cy) / v.f, 1.0);
            double best = std::numeric_limits<double>::infinity();
            const face_data* hit = nullptr;
            for (const face_data& fd : faces) {
                const double den = fd.normal.dot(d);
                if (den >= 0.0) continue;
                const double t = fd.normal.dot(fd.p[0] - v.eye) / den;
                if (!(t >= double(s.z_near)) || !(t < best)) continue;
                const Eigen::Vector3d x = v.eye + t * d;
                int pos = 0, neg = 0;
                for (int k = 0; k < fd.n; ++k) {
                    const Eigen::Vector3d& a = fd.p[k];
                    const Eigen::Vector3d& b = fd.p[(k + 1) % fd.n];
                    const double side = fd.normal.dot((b - a).cross(x - a));
                    pos += side > 0.0;
                    neg += side < 0.0;
                }
                if (pos > 0 && neg > 0) continue;
                best = t;
                hit = &fd;
            }
            std::uint8_t* o = out.pixel(i, j);
            const std::array<std::uint8_t, 3>* c = hit ? &hit->rgb : &bg;
            if (hit && hit->prim->pattern.kind != pattern_kind::none) {
                // Object coordinates of the hit point; cell parity as documented in render.hpp.
                const Eigen::Vector3d q = hit->prim->world_M_obj.inverse() * (v.eye + best * d);
                const double period = hit->prim->pattern.period;
                long cell = long(std::floor(q[hit->axis_a] / period));
                if (hit->prim->pattern.kind == pattern_kind::checker) cell += long(std::floor(q[hit->axis_b] / period));
                if (cell & 1) c = &hit->rgb2;
            }
            o[0] = (*c)[0];
            o[1] = (*c)[1];
            o[2] = (*c)[2];
        }
    }
}

}  // namespace vlat::sim
