// vlat/sim/render.hpp -- cameras and the software rasterizer of the tabletop world.
//
// Conventions: world frame z-up, metres. Images: row 0 = top, pixel coordinates u right, v down,
// the centre of pixel (i, j) is (i + 0.5, j + 0.5).
//
// Camera (pinhole, OpenGL-style look-at): forward f = (target - eye)/|target - eye|, image right
// r = (f x up)/|f x up|, image down d = f x r. A world point p has camera coordinates
//   x = r.(p - eye), y = d.(p - eye), z = f.(p - eye)   (z = depth along the optical axis)
// and projects to
//   u = W/2 + f_px x / z,  v = H/2 + f_px y / z,  f_px = (H/2) / tan(fovy/2)   (square pixels).
// camera::from_pose takes a camera frame that looks along its +z with +y down (the wrist-camera
// convention, OpenCV's): its x, y, z axes are r, d, f above.
//
// Shading (flat, per face): colour = albedo * tint * (ambient + intensity * max(0, n . -l)),
// n the face's outward unit normal, l the unit light direction (the direction light travels),
// clamped to [0, 1] and rounded to 8 bits. Pixels no face covers get the background colour.
//
// Geometry: a box is 6 quads (12 triangles), a cylinder a 16-gon prism (16 side quads and two
// 16-gon caps, 60 triangles); see sim/raster_detail.hpp for clipping and the fill rule. Faces whose
// normal points away from the camera are culled; the z-buffer keeps the nearest face (1/z, ties keep
// the primitive drawn first), so the image does not depend on the order of non-touching primitives.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/sim/image.hpp"
#include "vlat/sim/png.hpp"
#include "vlat/sim/raster_detail.hpp"

namespace vlat::sim {

struct camera {  // pinhole, OpenGL-style look-at; world frame is z-up, metres
    Eigen::Vector3d eye{1.0, 0.0, 1.0}, target{0.0, 0.0, 0.0}, up{0, 0, 1};
    double fovy_deg = 45.0;
    int width = 64, height = 64;

    // Camera frame world_M_cam looks along its +z, with +y down in the image (wrist camera).
    static camera from_pose(const Eigen::Isometry3d& world_M_cam, double fovy_deg, int w, int h) {
        VLAT_CHECK(world_M_cam.matrix().allFinite(), "camera::from_pose: pose has non-finite entries");
        camera c;
        c.eye = world_M_cam.translation();
        c.target = c.eye + world_M_cam.linear().col(2);
        c.up = -world_M_cam.linear().col(1);
        c.fovy_deg = fovy_deg;
        c.width = w;
        c.height = h;
        return c;
    }

    // Camera frame (x right, y down, z forward) in the world; inverse of from_pose's input.
    Eigen::Isometry3d world_M_cam() const;
    // Focal length in pixels: (height/2) / tan(fovy/2).
    double focal_px() const;
};

enum class shape_kind : std::uint8_t { box, cylinder };  // cylinder axis = local z

enum class pattern_kind : std::uint8_t { none, checker, stripes };

// A procedural pattern on a box's faces (tables, walls, floors), in the box's frame: cells of side
// `period` metres; on each face, stripes alternate along its first in-plane axis (x for the top
// and bottom and the +-y faces, y for the +-x faces) and a checker along both. Odd cells take
// albedo `rgb2`, even cells the primitive's `rgb`. Shading is the same for both.
struct surface_pattern {
    pattern_kind kind = pattern_kind::none;
    Eigen::Vector3f rgb2{0.3f, 0.3f, 0.3f};
    double period = 0.05;
};

struct render_primitive {
    shape_kind kind = shape_kind::box;
    Eigen::Isometry3d world_M_obj = Eigen::Isometry3d::Identity();
    Eigen::Vector3d half_extents{0.01, 0.01, 0.01};  // box: half sizes; cylinder: (radius, radius, half_height)
    Eigen::Vector3f rgb{0.5f, 0.5f, 0.5f};           // albedo in [0, 1]
    surface_pattern pattern;                          // boxes only
};

struct lighting {
    Eigen::Vector3d direction{-0.3, -0.2, -1.0};  // direction the light travels (need not be unit)
    float intensity = 0.8f;
    float ambient = 0.3f;
    Eigen::Vector3f tint{1.f, 1.f, 1.f};  // light colour, multiplies ambient and diffuse
};

struct render_settings {
    Eigen::Vector3f background{0.9f, 0.9f, 0.92f};
    lighting light;
    float z_near = 0.005f;  // metres; geometry closer than this to the camera plane is clipped
};

// Counts of the last frame, for benchmarks and tests.
struct render_stats {
    int primitives_drawn = 0;  // primitives not rejected whole against the view volume
    int faces_drawn = 0;       // front faces that reached the rasterizer
    int triangles = 0;         // triangles after clipping
};

namespace detail {

// Validated camera: rotation world -> camera (rows r, d, f), eye, intrinsics.
struct camera_view {
    Eigen::Matrix3d cam_R_world;
    Eigen::Vector3d eye;
    double f = 0, cx = 0, cy = 0;
    int width = 0, height = 0;
};

inline camera_view make_view(const camera& cam) {
    VLAT_CHECK(cam.width >= 1 && cam.height >= 1 && cam.width <= 8192 && cam.height <= 8192,
               "camera: image size " << cam.width << "x" << cam.height << " outside [1, 8192]");
    VLAT_CHECK(std::isfinite(cam.fovy_deg) && cam.fovy_deg > 0.0 && cam.fovy_deg < 180.0,
               "camera: fovy_deg " << cam.fovy_deg << " outside (0, 180)");
    VLAT_CHECK(cam.eye.allFinite() && cam.target.allFinite() && cam.up.allFinite(), "camera: eye, target or up is not finite");
    const Eigen::Vector3d fwd = cam.target - cam.eye;
    VLAT_CHECK(fwd.norm() > 1e-12, "camera: eye and target coincide at (" << cam.eye.transpose() << ")");
    const Eigen::Vector3d f = fwd.normalized();
    const Eigen::Vector3d r_raw = f.cross(cam.up);
    VLAT_CHECK(r_raw.norm() > 1e-9 * cam.up.norm() && cam.up.norm() > 0.0,
               "camera: up (" << cam.up.transpose() << ") is zero or parallel to the view direction (" << f.transpose() << ")");
    const Eigen::Vector3d r = r_raw.normalized();
    const Eigen::Vector3d d = f.cross(r);
    camera_view v;
    v.cam_R_world.row(0) = r.transpose();
    v.cam_R_world.row(1) = d.transpose();
    v.cam_R_world.row(2) = f.transpose();
    v.eye = cam.eye;
    v.width = cam.width;
    v.height = cam.height;
    v.cx = 0.5 * cam.width;
    v.cy = 0.5 * cam.height;
    v.f = 0.5 * cam.height / std::tan(0.5 * cam.fovy_deg * 3.14159265358979323846 / 180.0);
    return v;
}

inline void check_primitive(const render_primitive& p, std::size_t index) {
    VLAT_CHECK(p.kind == shape_kind::box || p.kind == shape_kind::cylinder,
               "render: primitive " << index << " has unknown shape_kind " << int(p.kind));
    VLAT_CHECK(p.world_M_obj.matrix().allFinite(), "render: primitive " << index << " has a non-finite pose");
    VLAT_CHECK(p.half_extents.allFinite() && (p.half_extents.array() > 0.0).all(),
               "render: primitive " << index << " half_extents (" << p.half_extents.transpose() << ") must be finite and > 0");
    VLAT_CHECK(p.rgb.allFinite(), "render: primitive " << index << " rgb (" << p.rgb.transpose() << ") is not finite");
    if (p.pattern.kind != pattern_kind::none) {
        VLAT_CHECK(p.pattern.kind == pattern_kind::checker || p.pattern.kind == pattern_kind::stripes,
                   "render: primitive " << index << " has unknown pattern_kind " << int(p.pattern.kind));
        VLAT_CHECK(p.kind == shape_kind::box, "render: primitive " << index << " is a cylinder with a pattern; patterns are for boxes only");
        VLAT_CHECK(std::isfinite(p.pattern.period) && p.pattern.period > 0.0 && p.pattern.rgb2.allFinite(),
                   "render: primitive " << index << " pattern period (" << p.pattern.period << ") must be > 0 and rgb2 finite");
        VLAT_CHECK(p.half_extents.maxCoeff() / p.pattern.period <= 1048576.0,
                   "render: primitive " << index << " pattern has more than 2^20 cells per half extent (period " << p.pattern.period << ")");
    }
}

inline const unit_mesh& mesh_of(shape_kind k) noexcept { return k == shape_kind::cylinder ? unit_cylinder : unit_box; }

// Maps unit-mesh normals to world normals (before normalisation): R diag(1/h), the inverse
// transpose of the primitive's linear map R diag(h).
inline Eigen::Matrix3f normal_matrix(const render_primitive& p) {
    return (p.world_M_obj.linear() * p.half_extents.cwiseInverse().asDiagonal()).cast<float>();
}

// Light in the form the shading needs: unit direction towards the light, tinted ambient and diffuse.
struct shading {
    Eigen::Vector3f to_light;
    Eigen::Vector3f ambient, diffuse;
};

inline shading make_shading(const render_settings& s) {
    VLAT_CHECK(s.light.direction.allFinite() && s.light.direction.norm() > 0.0,
               "render: light direction (" << s.light.direction.transpose() << ") must be finite and non-zero");
    VLAT_CHECK(std::isfinite(s.light.intensity) && std::isfinite(s.light.ambient) && s.light.tint.allFinite() && s.background.allFinite(),
               "render: light intensity, ambient, tint and background must be finite");
    VLAT_CHECK(std::isfinite(s.z_near) && s.z_near > 0.f, "render: z_near must be > 0, got " << s.z_near);
    shading sh;
    sh.to_light = (-s.light.direction.normalized()).cast<float>();
    sh.ambient = s.light.ambient * s.light.tint;
    sh.diffuse = s.light.intensity * s.light.tint;
    return sh;
}

// Flat Lambert colour of a face with world normal n (unit).
inline std::array<std::uint8_t, 3> face_rgb(const Eigen::Vector3f& albedo, const Eigen::Vector3f& n, const shading& sh) noexcept {
    const float lambert = std::max(0.f, n.dot(sh.to_light));
    std::array<std::uint8_t, 3> c;
    for (int k = 0; k < 3; ++k) c[k] = clamp_round_u8(255.f * std::clamp(albedo[k] * (sh.ambient[k] + sh.diffuse[k] * lambert), 0.f, 1.f));
    return c;
}

// World unit normal of face `face` of primitive `p` given its normal matrix.
inline Eigen::Vector3f face_normal(const Eigen::Matrix3f& nm, const unit_face& face) noexcept {
    return (nm * Eigen::Vector3f(face.normal[0], face.normal[1], face.normal[2])).normalized();
}

inline std::array<std::uint8_t, 3> to_rgb8(const Eigen::Vector3f& c) noexcept {
    return {clamp_round_u8(255.f * c[0]), clamp_round_u8(255.f * c[1]), clamp_round_u8(255.f * c[2])};
}

}  // namespace detail

inline Eigen::Isometry3d camera::world_M_cam() const {
    const detail::camera_view v = detail::make_view(*this);
    Eigen::Isometry3d m = Eigen::Isometry3d::Identity();
    m.linear() = v.cam_R_world.transpose();
    m.translation() = v.eye;
    return m;
}

inline double camera::focal_px() const { return detail::make_view(*this).f; }

// (u, v, z): pixel coordinates and depth along the optical axis (z <= 0: behind the camera, u and
// v are then meaningless).
inline Eigen::Vector3d project_depth(const camera& cam, const Eigen::Vector3d& world_point) {
    const detail::camera_view v = detail::make_view(cam);
    const Eigen::Vector3d pc = v.cam_R_world * (world_point - v.eye);
    return {v.cx + v.f * pc.x() / pc.z(), v.cy + v.f * pc.y() / pc.z(), pc.z()};
}

// Pixel coordinates (u right, v down) of a point in front of the camera; throws for a point at or
// behind the camera plane.
inline Eigen::Vector2d project(const camera& cam, const Eigen::Vector3d& world_point) {
    const Eigen::Vector3d p = project_depth(cam, world_point);
    VLAT_CHECK(p.z() > 0.0, "project: point (" << world_point.transpose() << ") is not in front of the camera (depth " << p.z() << " m)");
    return p.head<2>();
}

// Owns its z-buffer; one per thread. After the first frame of a given size, render() allocates
// nothing (given an `out` that already held a frame of that size).
class rasterizer {
public:
    void render(std::span<const render_primitive> prims, const camera& cam, const render_settings& s, rgb_image& out);

    // 1/z (1/metres) of the nearest surface per pixel of the last frame, row-major, 0 = background.
    std::span<const float> inverse_depth() const noexcept { return inv_depth_; }
    const render_stats& stats() const noexcept { return stats_; }

private:
    void draw_primitive(const render_primitive& p, const detail::camera_view& v, const detail::shading& sh,
                        const std::array<detail::clip_plane, 5>& planes);

    std::vector<float> inv_depth_;
    std::vector<std::uint32_t> colour_;  // R | G << 8 | B << 16 per pixel, copied to the image at the end
    render_stats stats_;
};

inline void rasterizer::render(std::span<const render_primitive> prims, const camera& cam, const render_settings& s, rgb_image& out) {
    const detail::camera_view v = detail::make_view(cam);
    const detail::shading sh = detail::make_shading(s);
    for (std::size_t k = 0; k < prims.size(); ++k) detail::check_primitive(prims[k], k);

    const std::size_t n = std::size_t(v.width) * std::size_t(v.height);
    inv_depth_.assign(n, 0.f);
    const auto bg = detail::to_rgb8(s.background);
    colour_.assign(n, std::uint32_t(bg[0]) | std::uint32_t(bg[1]) << 8 | std::uint32_t(bg[2]) << 16);
    stats_ = {};

    // Inside: z >= z_near and u in [-W, 2W], v in [-H, 2H] (u = cx + f x/z, so u >= -W is
    // f x + (cx + W) z >= 0).
    const float f = float(v.f), cx = float(v.cx), cy = float(v.cy), W = float(v.width), H = float(v.height);
    const std::array<detail::clip_plane, 5> planes = {{{0.f, 0.f, 1.f, -s.z_near},
                                                        {f, 0.f, cx + W, 0.f},
                                                        {-f, 0.f, 2.f * W - cx, 0.f},
                                                        {0.f, f, cy + H, 0.f},
                                                        {0.f, -f, 2.f * H - cy, 0.f}}};
    for (const render_primitive& p : prims) draw_primitive(p, v, sh, planes);

    out.width = v.width;
    out.height = v.height;
    out.pixels.resize(3 * n);
    std::uint8_t* px = out.pixels.data();
    const std::uint32_t* colour = colour_.data();  // hoisted: byte stores may alias the vector's members
    for (std::size_t i = 0; i < n; ++i) {
        const std::uint32_t c = colour[i];
        px[3 * i] = std::uint8_t(c);
        px[3 * i + 1] = std::uint8_t(c >> 8);
        px[3 * i + 2] = std::uint8_t(c >> 16);
    }
}

inline void rasterizer::draw_primitive(const render_primitive& p, const detail::camera_view& v, const detail::shading& sh,
                                       const std::array<detail::clip_plane, 5>& planes) {
    using namespace detail;
    const unit_mesh& m = mesh_of(p.kind);

    // Unit mesh -> camera: x_cam = R_cw (R_wo diag(h) x + t_wo - eye).
    const Eigen::Matrix3d rc = v.cam_R_world * p.world_M_obj.linear();
    const Eigen::Matrix3f a = (rc * p.half_extents.asDiagonal()).cast<float>();
    const Eigen::Vector3f t = (v.cam_R_world * (p.world_M_obj.translation() - v.eye)).cast<float>();
    std::array<cam_vertex, unit_mesh::max_vertices> cv;
    std::array<std::uint8_t, unit_mesh::max_vertices> outcode;
    std::uint8_t all_out = 0x1F;
    for (int k = 0; k < m.n_vertices; ++k) {
        const auto& u = m.vertex[k];
        const Eigen::Vector3f x = a * Eigen::Vector3f(u[0], u[1], u[2]) + t;
        cv[k] = {x.x(), x.y(), x.z()};
        std::uint8_t code = 0;
        for (int q = 0; q < 5; ++q) code |= std::uint8_t((planes[q].eval(cv[k]) < 0.f) << q);
        outcode[k] = code;
        all_out &= code;
    }
    if (all_out != 0) return;  // every vertex outside one plane: the primitive is not visible
    ++stats_.primitives_drawn;

    const Eigen::Matrix3f nm = normal_matrix(p);
    const Eigen::Matrix3f cam_nm = v.cam_R_world.cast<float>() * nm;  // unit-mesh normal -> camera (unnormalised)
    const float f = float(v.f), cx = float(v.cx), cy = float(v.cy);
    const int width = v.width, height = v.height;
    float* zbuf = inv_depth_.data();
    std::uint32_t* cbuf = colour_.data();

    for (int fi = 0; fi < m.n_faces; ++fi) {
        const unit_face& face = m.face[fi];
        const std::uint8_t* idx = m.index.data() + face.first;
        const Eigen::Vector3f n_cam = cam_nm * Eigen::Vector3f(face.normal[0], face.normal[1], face.normal[2]);
        const cam_vertex& v0 = cv[idx[0]];
        if (n_cam.x() * v0.x + n_cam.y() * v0.y + n_cam.z() * v0.z >= 0.f) continue;  // back face or edge-on

        std::uint8_t face_and = 0x1F, face_or = 0;
        for (int k = 0; k < face.count; ++k) {
            face_and &= outcode[idx[k]];
            face_or |= outcode[idx[k]];
        }
        if (face_and != 0) continue;

        clip_polygon poly_a, poly_b;
        poly_a.n = face.count;
        for (int k = 0; k < face.count; ++k) poly_a.v[k] = cv[idx[k]];
        clip_polygon* poly = &poly_a;
        clip_polygon* spare = &poly_b;
        for (int q = 0; q < 5; ++q) {
            if (!(face_or & (1u << q))) continue;
            clip_against(*poly, planes[q], *spare);
            std::swap(poly, spare);
        }
        if (poly->n < 3) continue;
        ++stats_.faces_drawn;

        const Eigen::Vector3f n_world = face_normal(nm, face);
        const std::array<std::uint8_t, 3> rgb = face_rgb(p.rgb, n_world, sh);
        std::array<screen_vertex, clip_polygon::capacity> sv;
        for (int k = 0; k < poly->n; ++k) {
            const cam_vertex& c = poly->v[k];
            const float iz = 1.f / c.z;
            const float su = (cx + f * c.x * iz) * float(subpixel_one);
            const float sv_ = (cy + f * c.y * iz) * float(subpixel_one);
            sv[k] = {std::int64_t(std::floor(su + 0.5f)), std::int64_t(std::floor(sv_ + 0.5f)), iz};
        }
        const std::uint32_t packed = std::uint32_t(rgb[0]) | std::uint32_t(rgb[1]) << 8 | std::uint32_t(rgb[2]) << 16;
        if (p.pattern.kind == pattern_kind::none) {
            auto span = [zbuf, cbuf, width, packed](int j, int i_begin, int i_end, int i_base, float z_base, float z_dx) {
                const std::size_t row = std::size_t(j) * std::size_t(width);
                depth_span(zbuf + row, cbuf + row, i_begin, i_end, i_base, z_base, z_dx, packed);
            };
            for (int k = 1; k + 1 < poly->n; ++k) {
                ++stats_.triangles;
                rasterize_triangle(sv[0], sv[k], sv[k + 1], width, height, span);
            }
        } else {
            const std::array<std::uint8_t, 3> rgb2 = face_rgb(p.pattern.rgb2, n_world, sh);
            face_pattern fp;
            fp.even = packed;
            fp.odd = std::uint32_t(rgb2[0]) | std::uint32_t(rgb2[1]) << 8 | std::uint32_t(rgb2[2]) << 16;
            fp.checker = p.pattern.kind == pattern_kind::checker;
            fp.inv_period = float(1.0 / p.pattern.period);
            const Eigen::Matrix3f rcf = rc.cast<float>();  // object axes in camera coordinates
            auto axis = [&](int k) {
                const Eigen::Vector3f g = rcf.col(k);
                return pattern_axis{g.x() / f, g.y() / f, g.z() - g.x() * cx / f - g.y() * cy / f, -g.dot(t)};
            };
            fp.a = axis(face.plane_axes[0]);
            fp.b = axis(face.plane_axes[1]);
            auto span = [zbuf, cbuf, width, fp](int j, int i_begin, int i_end, int i_base, float z_base, float z_dx) {
                const std::size_t row = std::size_t(j) * std::size_t(width);
                depth_span_pattern(zbuf + row, cbuf + row, i_begin, i_end, i_base, z_base, z_dx, float(j) + 0.5f, fp);
            };
            for (int k = 1; k + 1 < poly->n; ++k) {
                ++stats_.triangles;
                rasterize_triangle(sv[0], sv[k], sv[k + 1], width, height, span);
            }
        }
    }
}

}  // namespace vlat::sim
