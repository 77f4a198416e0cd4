// vlat/sim/observe.hpp -- observations of the world: render primitives, cameras, visual settings.
//
// Primitives: the table (top at z = 0.90), every body as its box/cylinder (drawers with a handle bar,
// the stove with a burner disc that turns red when the knob is on), the arm as one cylinder per
// non-degenerate segment between consecutive modified-DH frame origins (radius 0.06 m for links 1-4,
// 0.05 m after), a hand box at the flange and two finger boxes whose gap is the gripper opening.
// Cameras (tabletop-world.md §3.2, §10.7):
//  - agentview: LIBERO's pose, pos (0.6586, 0, 1.6104), MuJoCo quat wxyz (0.6380, 0.3048, 0.3048,
//    0.6380), which looks along its -z with +y up; fovy 45 deg. Image right is world +y.
//    Camera perturbations follow LIBERO-Plus's _setup_camera: elevation about a y-parallel axis
//    through (0, 0, 0.8), azimuth about world z, distance scale from the pivot (0, 0, 0.8), then the
//    look direction turned by yaw (about world z) and pitch (about the camera's right axis).
//  - wrist: rigidly attached to the TCP, 9 cm behind the fingertips along the hand z axis and 5 cm
//    along the hand x axis, looking along hand +z with hand +y down; fovy 75 deg.
// Images are row 0 = top (no 180-degree flip; rotate_180 gives OpenVLA's convention).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <numbers>
#include <string_view>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/sim/image.hpp"
#include "vlat/sim/render.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

// LIBERO-Plus camera parameters (degrees, scale factor).
struct camera_offset {
    double azimuth_deg = 0, elevation_deg = 0, distance_scale = 1, look_yaw_deg = 0, look_pitch_deg = 0, fov_delta_deg = 0;
};

struct visual_settings {
    int width = 64, height = 64;
    camera_offset agent_offset{};
    double agent_fovy_deg = 45.0;
    double wrist_fovy_deg = 75.0;
    render_settings render{};                                  // background (wall) colour and light
    Eigen::Vector3f table_rgb{0.78f, 0.70f, 0.58f};
    float noise_sigma = 0.f;                                   // Gaussian sensor noise, 8-bit levels
    float blur_sigma_px = 0.f;                                 // Gaussian blur (separable, 3 sigma support)
    bool noise_wrist = false;                                  // LIBERO-Plus corrupts the agentview only
    std::uint64_t noise_seed = 0;
};

inline camera agentview_camera(const visual_settings& vs) {
    const Eigen::Quaterniond q(0.6380, 0.3048, 0.3048, 0.6380);
    const mat3 r = q.normalized().toRotationMatrix();
    vec3 eye(0.6586, 0, 1.6104);
    vec3 fwd = -r.col(2), up = r.col(1);
    const camera_offset& o = vs.agent_offset;
    const double d2r = std::numbers::pi / 180.0;
    const vec3 pivot(0, 0, 0.8);
    if (o.elevation_deg != 0) {
        const mat3 re = Eigen::AngleAxisd(-o.elevation_deg * d2r, vec3::UnitY()).toRotationMatrix();  // raises a camera on +x
        eye = vec3(0, 0, 0.8) + re * (eye - vec3(0, 0, 0.8));
        fwd = re * fwd;
        up = re * up;
    }
    if (o.azimuth_deg != 0) {
        const mat3 ra = Eigen::AngleAxisd(o.azimuth_deg * d2r, vec3::UnitZ()).toRotationMatrix();
        eye = ra * eye;
        fwd = ra * fwd;
        up = ra * up;
    }
    if (o.distance_scale != 1) eye = pivot + o.distance_scale * (eye - pivot);
    if (o.look_yaw_deg != 0) {
        const mat3 ry = Eigen::AngleAxisd(o.look_yaw_deg * d2r, vec3::UnitZ()).toRotationMatrix();
        fwd = ry * fwd;
        up = ry * up;
    }
    if (o.look_pitch_deg != 0) {
        const vec3 right = fwd.cross(up).normalized();
        const mat3 rp = Eigen::AngleAxisd(o.look_pitch_deg * d2r, right).toRotationMatrix();
        fwd = rp * fwd;
        up = rp * up;
    }
    camera c;
    c.eye = eye;
    c.target = eye + fwd;
    c.up = up;
    c.fovy_deg = vs.agent_fovy_deg + o.fov_delta_deg;
    c.width = vs.width;
    c.height = vs.height;
    return c;
}

inline camera wrist_camera(const world& w, const visual_settings& vs) {
    iso3 m = w.tcp();
    m.translate(vec3(0.05, 0, -0.09));
    return camera::from_pose(m, vs.wrist_fovy_deg, vs.width, vs.height);
}

// Appends the primitives of the world state to `out` (cleared first; capacity is reused).
inline void build_primitives(const world& w, const visual_settings& vs, std::vector<render_primitive>& out) {
    out.clear();
    auto add = [&](shape_kind k, const iso3& m, const vec3& half, const Eigen::Vector3f& rgb) {
        render_primitive p;
        p.kind = k;
        p.world_M_obj = m;
        p.half_extents = half;
        p.rgb = rgb;
        out.push_back(p);
    };
    auto pose = [](const vec3& c, double yaw) {
        iso3 m = iso3::Identity();
        m.translation() = c;
        m.linear() = Eigen::AngleAxisd(yaw, vec3::UnitZ()).toRotationMatrix();
        return m;
    };
    const world_config& cfg = w.config();
    add(shape_kind::box, pose(vec3(0, 0, cfg.table_z - cfg.table_half.z()), 0), cfg.table_half, vs.table_rgb);
    for (const body& b : w.bodies()) {
        const shape_kind k = b.shape == body_shape::cylinder ? shape_kind::cylinder : shape_kind::box;
        add(k, pose(b.pos, b.yaw), b.half, b.rgb);
        if (b.kind == body_kind::drawer) {
            add(shape_kind::box, pose(handle_point(b), 0), vec3(drawer_handle_half_x, drawer_handle_half_y, drawer_handle_half_z),
                Eigen::Vector3f(0.85f, 0.85f, 0.85f));
        }
        if (b.kind == body_kind::knob && b.parent >= 0) {
            const body& s = w[b.parent];
            const bool on = b.q >= 0.5;
            add(shape_kind::cylinder, pose(vec3(s.pos.x(), s.pos.y(), s.z_top() + 0.002), 0), vec3(0.06, 0.06, 0.002),
                on ? Eigen::Vector3f(0.95f, 0.25f, 0.10f) : Eigen::Vector3f(0.12f, 0.12f, 0.12f));
        }
    }
    // Arm: base pedestal, links, hand, fingers.
    const iso3& wb = w.world_M_base();
    add(shape_kind::cylinder, pose(wb.translation() + vec3(0, 0, -0.01), 0), vec3(0.08, 0.08, 0.03), Eigen::Vector3f(0.92f, 0.92f, 0.92f));
    const arm_data<7>& d = w.arm();
    vec3 prev = wb.translation();
    const Eigen::Vector3f link_rgb(0.93f, 0.93f, 0.95f);
    for (int i = 0; i <= 7; ++i) {
        const vec3 cur = i < 7 ? vec3(wb * d.frames[static_cast<std::size_t>(i)].translation()) : vec3(wb * w.model().flange(d).translation());
        const vec3 seg = cur - prev;
        const double len = seg.norm();
        if (len > 0.02) {
            iso3 m = iso3::Identity();
            m.translation() = 0.5 * (cur + prev);
            // Any frame with z along the segment (the cylinder is symmetric about z).
            const vec3 z = seg / len;
            const vec3 x = (std::abs(z.x()) < 0.9 ? vec3::UnitX() : vec3::UnitY()).cross(z).normalized();
            m.linear().col(0) = x;
            m.linear().col(1) = z.cross(x);
            m.linear().col(2) = z;
            const double r = i <= 4 ? 0.06 : 0.05;
            add(shape_kind::cylinder, m, vec3(r, r, 0.5 * len), link_rgb);
        }
        prev = cur;
    }
    const iso3& tcp = w.tcp();
    iso3 hand = tcp;
    hand.translate(vec3(0, 0, -0.075));
    add(shape_kind::box, hand, vec3(0.02, 0.1, 0.025), Eigen::Vector3f(0.85f, 0.85f, 0.88f));
    for (int sgn = -1; sgn <= 1; sgn += 2) {
        iso3 f = tcp;
        f.translate(vec3(0, sgn * (w.gripper_width() / 2 + 0.006), -0.025));
        add(shape_kind::box, f, vec3(0.01, 0.006, 0.025), Eigen::Vector3f(0.25f, 0.25f, 0.27f));
    }
}

// Separable Gaussian blur with a 3-sigma kernel, edge pixels clamped; in place.
inline void gaussian_blur(rgb_image& img, float sigma, std::vector<float>& scratch) {
    if (sigma <= 0.f) return;
    const int rad = std::max(1, static_cast<int>(std::ceil(3.f * sigma)));
    std::vector<float> k(static_cast<std::size_t>(2 * rad + 1));
    float sum = 0;
    for (int i = -rad; i <= rad; ++i) sum += k[static_cast<std::size_t>(i + rad)] = std::exp(-0.5f * float(i * i) / (sigma * sigma));
    for (float& v : k) v /= sum;
    const int w = img.width, h = img.height;
    scratch.assign(static_cast<std::size_t>(w) * h * 3, 0.f);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            for (int c = 0; c < 3; ++c) {
                float acc = 0;
                for (int i = -rad; i <= rad; ++i) {
                    const int xx = std::clamp(x + i, 0, w - 1);
                    acc += k[static_cast<std::size_t>(i + rad)] * img.pixels[static_cast<std::size_t>(3 * (y * w + xx) + c)];
                }
                scratch[static_cast<std::size_t>(3 * (y * w + x) + c)] = acc;
            }
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            for (int c = 0; c < 3; ++c) {
                float acc = 0;
                for (int i = -rad; i <= rad; ++i) {
                    const int yy = std::clamp(y + i, 0, h - 1);
                    acc += k[static_cast<std::size_t>(i + rad)] * scratch[static_cast<std::size_t>(3 * (yy * w + x) + c)];
                }
                img.pixels[static_cast<std::size_t>(3 * (y * w + x) + c)] = static_cast<std::uint8_t>(std::clamp(std::lround(acc), 0l, 255l));
            }
}

// Renders both cameras of the world into `agent` and `wrist`; one instance per thread.
class observer {
public:
    void render(const world& w, const visual_settings& vs, rgb_image& agent, rgb_image& wrist) {
        build_primitives(w, vs, prims_);
        raster_.render(prims_, agentview_camera(vs), vs.render, agent);
        raster_.render(prims_, wrist_camera(w, vs), vs.render, wrist);
        if (vs.noise_sigma > 0.f || vs.blur_sigma_px > 0.f) {
            // Seed per (episode noise seed, step) so frames are reproducible in any thread order.
            vlat::rng r(vs.noise_seed ^ (0x9E3779B97F4A7C15ull * static_cast<std::uint64_t>(w.steps() + 1)));
            gaussian_blur(agent, vs.blur_sigma_px, scratch_);
            if (vs.noise_sigma > 0.f) add_gaussian_noise(agent, vs.noise_sigma, r);
            if (vs.noise_wrist) {
                gaussian_blur(wrist, vs.blur_sigma_px, scratch_);
                if (vs.noise_sigma > 0.f) add_gaussian_noise(wrist, vs.noise_sigma, r);
            }
        }
    }
    const std::vector<render_primitive>& primitives() const { return prims_; }

private:
    rasterizer raster_;
    std::vector<render_primitive> prims_;
    std::vector<float> scratch_;
};

}  // namespace vlat::sim
