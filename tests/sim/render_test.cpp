#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/render.hpp"
#include "vlat/sim/render_ref.hpp"
#include "vlat/sim/render_scene.hpp"

namespace {

using vlat::sim::camera;
using vlat::sim::rasterizer;
using vlat::sim::render_primitive;
using vlat::sim::render_settings;
using vlat::sim::rgb_image;

// f_px for H = 64, fovy = 45 deg: 32 / tan(22.5 deg) = 32 / 0.41421356237 = 77.254833996.
constexpr double f64 = 77.25483399593904;

camera top_down(int w = 64, int h = 64) {  // at (0, 0, 1) looking at the origin: image right = +x, down = -y
    camera c;
    c.eye = {0, 0, 1};
    c.target = {0, 0, 0};
    c.up = {0, 1, 0};
    c.width = w;
    c.height = h;
    return c;
}

bool is_colour(const rgb_image& img, int x, int y, std::array<std::uint8_t, 3> c) {
    const std::uint8_t* p = img.pixel(x, y);
    return p[0] == c[0] && p[1] == c[1] && p[2] == c[2];
}

std::array<std::uint8_t, 3> rgb8(double r, double g, double b) {
    auto q = [](double v) { return std::uint8_t(std::lround(255.0 * std::min(1.0, std::max(0.0, v)))); };
    return {q(r), q(g), q(b)};
}

int count_mismatches(const rgb_image& a, const rgb_image& b) {
    int n = 0;
    for (int y = 0; y < a.height; ++y)
        for (int x = 0; x < a.width; ++x) {
            const std::uint8_t *p = a.pixel(x, y), *q = b.pixel(x, y);
            n += p[0] != q[0] || p[1] != q[1] || p[2] != q[2];
        }
    return n;
}

}  // namespace

TEST_CASE("project: the target lands on the image centre", "[sim][render]") {
    camera c = vlat::sim::sample_agentview_camera(64, 64);
    const Eigen::Vector2d p = vlat::sim::project(c, c.target);
    CHECK(p.x() == Approx(32.0).margin(1e-9));
    CHECK(p.y() == Approx(32.0).margin(1e-9));
    c.width = 128;
    c.height = 96;
    const Eigen::Vector2d q = vlat::sim::project(c, c.target);
    CHECK(q.x() == Approx(64.0).margin(1e-9));
    CHECK(q.y() == Approx(48.0).margin(1e-9));
}

TEST_CASE("project: known points from the pinhole formula", "[sim][render]") {
    const camera c = top_down();
    CHECK(c.focal_px() == Approx(f64).epsilon(1e-12));
    // Depth 2 (eye at z = 1, point at z = -1) and 1; image right = +x, image down = -y.
    //   (0.1, 0, -1):   u = 32 + 77.2548 * 0.1 / 2  = 35.862741700, v = 32
    //   (0, 0.1, 0):    u = 32, v = 32 - 77.2548 * 0.1 = 24.274516600
    //   (-0.2, -0.05, 0.5): depth 0.5, u = 32 - 77.2548 * 0.4 = 1.098066402, v = 32 + 77.2548 * 0.1 = 39.725483400
    const Eigen::Vector2d a = vlat::sim::project(c, {0.1, 0.0, -1.0});
    CHECK(a.x() == Approx(35.862741700).margin(1e-8));
    CHECK(a.y() == Approx(32.0).margin(1e-9));
    const Eigen::Vector2d b = vlat::sim::project(c, {0.0, 0.1, 0.0});
    CHECK(b.x() == Approx(32.0).margin(1e-9));
    CHECK(b.y() == Approx(24.274516600).margin(1e-8));
    const Eigen::Vector2d d = vlat::sim::project(c, {-0.2, -0.05, 0.5});
    CHECK(d.x() == Approx(1.098066402).margin(1e-8));
    CHECK(d.y() == Approx(39.725483400).margin(1e-8));
    // Behind the camera is an error, not a silent mirror image.
    CHECK_THROWS_AS(vlat::sim::project(c, {0.0, 0.0, 2.0}), vlat::error);
    CHECK(vlat::sim::project_depth(c, {0.0, 0.0, 2.0}).z() == Approx(-1.0));
}

TEST_CASE("camera::from_pose: +z is the optical axis, +x image right, +y image down", "[sim][render]") {
    // A wrist-like pose: rotated 30 deg about world z and pitched, somewhere above the table.
    const Eigen::Matrix3d rot = (Eigen::AngleAxisd(0.5236, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(2.6, Eigen::Vector3d::UnitX())).toRotationMatrix();
    Eigen::Isometry3d world_M_cam = Eigen::Isometry3d::Identity();
    world_M_cam.linear() = rot;
    world_M_cam.translation() = Eigen::Vector3d(0.3, -0.1, 0.5);
    const camera c = camera::from_pose(world_M_cam, 75.0, 128, 128);
    const double f = 64.0 / std::tan(37.5 * 3.14159265358979323846 / 180.0);  // 83.40
    CHECK(c.focal_px() == Approx(f).epsilon(1e-12));
    const Eigen::Matrix4d back = c.world_M_cam().matrix();
    double err = 0.0;
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) err = std::max(err, std::abs(back(i, j) - world_M_cam.matrix()(i, j)));
    CHECK(err < 1e-12);
    // A point at camera-frame (a, b, d) projects to (64 + f a/d, 64 + f b/d).
    const double pts[3][3] = {{0.0, 0.0, 0.4}, {0.05, 0.0, 0.25}, {-0.03, 0.02, 0.1}};
    for (const auto& q : pts) {
        const Eigen::Vector2d uv = vlat::sim::project(c, world_M_cam * Eigen::Vector3d(q[0], q[1], q[2]));
        CHECK(uv.x() == Approx(64.0 + f * q[0] / q[2]).margin(1e-9));
        CHECK(uv.y() == Approx(64.0 + f * q[1] / q[2]).margin(1e-9));
    }
}

TEST_CASE("camera: bad parameters are rejected with a message", "[sim][render]") {
    rasterizer r;
    rgb_image img;
    const std::vector<render_primitive> none;
    camera c = top_down();
    c.fovy_deg = 0.0;
    CHECK_THROWS_WITH(r.render(none, c, {}, img), Catch::Contains("fovy_deg 0"));
    c = top_down(0, 64);
    CHECK_THROWS_WITH(r.render(none, c, {}, img), Catch::Contains("image size 0x64"));
    c = top_down();
    c.target = c.eye;
    CHECK_THROWS_WITH(r.render(none, c, {}, img), Catch::Contains("eye and target coincide"));
    c = top_down();
    c.up = {0, 0, 1};
    CHECK_THROWS_WITH(r.render(none, c, {}, img), Catch::Contains("parallel to the view direction"));
}

TEST_CASE("render: bad primitives and settings are rejected, naming the primitive", "[sim][render]") {
    rasterizer r;
    rgb_image img;
    std::vector<render_primitive> prims(3);
    prims[1].half_extents = {0.1, -0.1, 0.1};
    CHECK_THROWS_WITH(r.render(prims, top_down(), {}, img), Catch::Contains("primitive 1 half_extents"));
    prims[1].half_extents = {0.1, 0.1, 0.1};
    prims[2].world_M_obj.translation().x() = std::nan("");
    CHECK_THROWS_WITH(r.render(prims, top_down(), {}, img), Catch::Contains("primitive 2 has a non-finite pose"));
    prims[2].world_M_obj.translation().x() = 0.0;
    render_settings s;
    s.light.direction = Eigen::Vector3d::Zero();
    CHECK_THROWS_WITH(r.render(prims, top_down(), s, img), Catch::Contains("light direction"));
}

TEST_CASE("render: an empty scene is the background colour", "[sim][render]") {
    rasterizer r;
    rgb_image img;
    render_settings s;
    s.background = {0.2f, 0.4f, 0.6f};
    r.render({}, top_down(32, 24), s, img);
    REQUIRE(img.width == 32);
    REQUIRE(img.height == 24);
    REQUIRE(img.pixels.size() == 32u * 24u * 3u);
    const auto bg = rgb8(0.2, 0.4, 0.6);  // (51, 102, 153)
    for (int y = 0; y < 24; ++y)
        for (int x = 0; x < 32; ++x) REQUIRE(is_colour(img, x, y, bg));
}

TEST_CASE("render: a box below a top-down camera covers its projected rectangle, Lambert-shaded", "[sim][render]") {
    // Top face at z = 0.05, depth 0.95: u in 32 -+ f 0.1/0.95 = [23.868, 40.132], v in 32 -+ f 0.05/0.95 =
    // [27.934, 36.066]. Pixel centres are >= 0.066 px from these edges, so coverage is exact:
    // columns 24..39, rows 28..35. The side faces are edge-on or facing away.
    render_primitive box = vlat::sim::make_box({0, 0, 0}, {0.1, 0.05, 0.05}, {0.5f, 0.2f, 0.8f});
    rasterizer r;
    rgb_image img;
    const render_settings s;
    r.render({&box, 1}, top_down(), s, img);
    // n = +z, light direction (-0.3, -0.2, -1): n . -l = 1/sqrt(1.13); shade = 0.3 + 0.8/sqrt(1.13).
    const double shade = 0.3 + 0.8 / std::sqrt(1.13);
    const auto top = rgb8(0.5 * shade, 0.2 * shade, 0.8 * shade);
    const auto bg = rgb8(0.9, 0.9, 0.92);
    const double u0 = 32 - f64 * 0.1 / 0.95, u1 = 32 + f64 * 0.1 / 0.95, v0 = 32 - f64 * 0.05 / 0.95, v1 = 32 + f64 * 0.05 / 0.95;
    int covered = 0;
    for (int y = 0; y < 64; ++y)
        for (int x = 0; x < 64; ++x) {
            const bool inside = x + 0.5 > u0 && x + 0.5 < u1 && y + 0.5 > v0 && y + 0.5 < v1;
            INFO("pixel " << x << ", " << y);
            REQUIRE(is_colour(img, x, y, inside ? top : bg));
            covered += inside;
        }
    CHECK(covered == 16 * 8);
    // The z-buffer holds 1/depth of the top face.
    CHECK(r.inverse_depth()[32 * 64 + 32] == Approx(1.0 / 0.95).epsilon(1e-6));
    CHECK(r.inverse_depth()[0] == 0.f);
}

TEST_CASE("render: the z-buffer shows the nearer box whatever the drawing order", "[sim][render]") {
    const render_primitive near_box = vlat::sim::make_box({0.02, 0.0, 0.3}, {0.05, 0.05, 0.02}, {1.f, 0.f, 0.f});
    const render_primitive far_box = vlat::sim::make_box({0.0, 0.0, 0.0}, {0.15, 0.15, 0.05}, {0.f, 0.f, 1.f});
    rasterizer r;
    rgb_image a, b;
    const std::vector<render_primitive> ab = {near_box, far_box}, ba = {far_box, near_box};
    r.render(ab, top_down(), {}, a);
    r.render(ba, top_down(), {}, b);
    CHECK(a.pixels == b.pixels);
    // The centre pixel sees the near box's top face (red channel only), a corner of the far box
    // blue only.
    CHECK(a.pixel(32, 32)[0] > 0);
    CHECK(a.pixel(32, 32)[2] == 0);
    const Eigen::Vector2d corner = vlat::sim::project(top_down(), {0.12, 0.12, 0.05});
    CHECK(a.pixel(int(corner.x()), int(corner.y()))[0] == 0);
    CHECK(a.pixel(int(corner.x()), int(corner.y()))[2] > 0);
    CHECK(r.inverse_depth()[32 * 64 + 32] == Approx(1.0 / 0.68).epsilon(1e-6));
}

TEST_CASE("rasterize_triangle: a triangulated square is covered exactly once, no cracks", "[sim][render]") {
    // A 8x8 lattice of cells over [8.5, 56.5]^2 (vertices at pixel centres on the boundary, so
    // boundary edges pass exactly through centres), interior vertices jittered by up to 1.5 px, each cell
    // split along a random diagonal, random winding. The top-left rule owns the left and top
    // boundary: exactly the pixels with 8.5 <= centre < 56.5 on both axes are covered, each once.
    using vlat::sim::detail::screen_vertex;
    const std::uint64_t seed = vlat::test::test_seed(11);
    INFO("seed " << seed);
    vlat::rng rng(seed);
    constexpr int cells = 8, W = 64;
    constexpr std::int64_t S = vlat::sim::detail::subpixel_one;
    for (int trial = 0; trial < 4; ++trial) {
        screen_vertex v[cells + 1][cells + 1];
        for (int a = 0; a <= cells; ++a)
            for (int b = 0; b <= cells; ++b) {
                const bool boundary = a == 0 || b == 0 || a == cells || b == cells;
                const std::int64_t range = 3 * S / 2;  // +-1.5 px; trial 3 jitters by whole pixels only
                std::int64_t jx = boundary ? 0 : std::int64_t(rng.below(std::uint64_t(2 * range + 1))) - range;
                std::int64_t jy = boundary ? 0 : std::int64_t(rng.below(std::uint64_t(2 * range + 1))) - range;
                if (trial == 3) {
                    jx = jx / S * S;
                    jy = jy / S * S;
                }
                // trial 0: no jitter, every vertex on a pixel centre.
                v[a][b] = {(8 * S + S / 2) + a * 6 * S + (trial ? jx : 0), (8 * S + S / 2) + b * 6 * S + (trial ? jy : 0), 1.f};
            }
        std::vector<int> count(W * W, 0);
        auto plot = [&](int j, int ib, int ie, int, float, float) {
            for (int i = ib; i < ie; ++i) ++count[j * W + i];
        };
        for (int a = 0; a < cells; ++a)
            for (int b = 0; b < cells; ++b) {
                const screen_vertex p00 = v[a][b], p10 = v[a + 1][b], p01 = v[a][b + 1], p11 = v[a + 1][b + 1];
                const bool diag = rng.below(2) == 0, flip = rng.below(2) == 0;
                auto tri = [&](screen_vertex x, screen_vertex y, screen_vertex z) {
                    if (flip) std::swap(y, z);
                    vlat::sim::detail::rasterize_triangle(x, y, z, W, W, plot);
                };
                if (diag) {
                    tri(p00, p10, p11);
                    tri(p00, p11, p01);
                } else {
                    tri(p00, p10, p01);
                    tri(p10, p11, p01);
                }
            }
        for (int j = 0; j < W; ++j)
            for (int i = 0; i < W; ++i) {
                const bool inside = i >= 8 && i < 56 && j >= 8 && j < 56;
                INFO("trial " << trial << " pixel " << i << ", " << j);
                REQUIRE(count[j * W + i] == (inside ? 1 : 0));
            }
    }
}

TEST_CASE("rasterize_triangle: a fan around a pixel centre covers each pixel once", "[sim][render]") {
    // 12 triangles around a centre vertex that sits exactly on a pixel centre, rim vertices on a
    // circle of radius 20 px: every pixel is covered at most once and the centre pixel exactly once.
    using vlat::sim::detail::screen_vertex;
    constexpr int W = 64;
    std::vector<int> count(W * W, 0);
    auto plot = [&](int j, int ib, int ie, int, float, float) {
        for (int i = ib; i < ie; ++i) ++count[j * W + i];
    };
    constexpr std::int64_t S = vlat::sim::detail::subpixel_one;
    const screen_vertex c{32 * S + S / 2, 32 * S + S / 2, 1.f};
    screen_vertex rim[12];
    for (int k = 0; k < 12; ++k) {
        const double a = 2.0 * 3.14159265358979323846 * k / 12.0;
        rim[k] = {c.x + std::int64_t(std::lround(20.0 * S * std::cos(a))), c.y + std::int64_t(std::lround(20.0 * S * std::sin(a))), 1.f};
    }
    for (int k = 0; k < 12; ++k) vlat::sim::detail::rasterize_triangle(c, rim[k], rim[(k + 1) % 12], W, W, plot);
    int covered = 0;
    for (int n : count) {
        REQUIRE(n <= 1);
        covered += n;
    }
    CHECK(count[32 * W + 32] == 1);
    // The 12-gon's area is 3 r^2 = 1200 px^2; the number of covered centres is within the perimeter's
    // order of it.
    CHECK(std::abs(covered - 1200) < 60);
}

TEST_CASE("render: a cylinder's silhouette width matches its projected diameter", "[sim][render]") {
    // Vertical cylinder of radius 0.1 at the origin, eye at distance D = 1 on +x: the tangent rays
    // give a half-width of f r / sqrt(D^2 - r^2) px. The width is measured on the centre row as the
    // number of covered pixel centres, averaged over 8 sub-pixel shifts of the cylinder (an interval
    // of length L covers L centres on average), for two rotations of the 16-gon about its axis.
    for (int size : {64, 128, 224}) {
        camera c;
        c.eye = {1, 0, 0};
        c.target = {0, 0, 0};
        c.width = c.height = size;
        const double f = c.focal_px();
        const double expected = 2.0 * f * 0.1 / std::sqrt(1.0 - 0.01);
        for (double rot : {0.0, 3.14159265358979323846 / 16.0}) {
            rasterizer r;
            rgb_image img;
            double sum = 0.0;
            for (int s = 0; s < 8; ++s) {
                const double shift = (s / 8.0) / f;  // 1/8 px at the axis's depth
                render_primitive cyl = vlat::sim::make_cylinder({0, shift, 0}, 0.1, 0.3, {0.2f, 0.7f, 0.3f},
                                                                Eigen::Quaterniond(Eigen::AngleAxisd(rot, Eigen::Vector3d::UnitZ())));
                r.render({&cyl, 1}, c, {}, img);
                int n = 0;
                for (int x = 0; x < size; ++x) n += r.inverse_depth()[std::size_t(size / 2) * std::size_t(size) + std::size_t(x)] > 0.f;
                sum += n;
            }
            INFO("size " << size << " rotation " << rot << " expected width " << expected);
            CHECK(std::abs(sum / 8.0 - expected) < 1.0);
        }
    }
}

TEST_CASE("render: matches the ray-cast reference on the sample scene", "[sim][render]") {
    // Only pixels whose centre is within snapping distance (1/512 px) of an edge, or on a contact
    // line between two surfaces (objects stand on the table), may differ; allow 0.2% of the image
    // (the 64x64 views differ in 1 pixel each, seen when this test was written).
    const std::vector<render_primitive> scene = vlat::sim::sample_tabletop_scene(6, 7);
    const render_settings s;
    rasterizer r;
    for (const camera& c : {vlat::sim::sample_agentview_camera(64, 64), vlat::sim::sample_wrist_camera(64, 64),
                            vlat::sim::sample_agentview_camera(128, 96)}) {
        rgb_image fast, ref;
        r.render(scene, c, s, fast);
        vlat::sim::render_reference(scene, c, s, ref);
        const int bad = count_mismatches(fast, ref);
        INFO(c.width << "x" << c.height << " mismatches " << bad);
        CHECK(bad <= c.width * c.height / 500);
    }
}

TEST_CASE("render: geometry crossing the near plane and the guard band is clipped, not lost", "[sim][render]") {
    // A low camera just above a large floor that extends behind it, and a wall it nearly touches:
    // both cross the near plane and the guard band; the reference needs no clipping.
    std::vector<render_primitive> prims = {
        vlat::sim::make_box({0, 0, -0.01}, {3, 3, 0.01}, {0.4f, 0.6f, 0.4f}),
        vlat::sim::make_box({0.3, 0.25, 0.2}, {0.3, 0.02, 0.2}, {0.8f, 0.3f, 0.2f}),
        vlat::sim::make_cylinder({0.02, -0.01, 0.03}, 0.02, 0.03, {0.2f, 0.3f, 0.9f}),
    };
    camera c;
    c.eye = {0.0, 0.0, 0.04};
    c.target = {1.0, 0.0, 0.0};
    c.fovy_deg = 90.0;
    const render_settings s;
    rasterizer r;
    rgb_image fast, ref;
    r.render(prims, c, s, fast);
    vlat::sim::render_reference(prims, c, s, ref);
    const int bad = count_mismatches(fast, ref);
    INFO("mismatches " << bad);
    CHECK(bad <= 64 * 64 / 200);
    // The floor fills the bottom row, the wall the right part of the image.
    CHECK(r.inverse_depth()[63 * 64 + 32] > 0.f);
    CHECK(count_mismatches(fast, vlat::sim::make_image(64, 64)) == 64 * 64);
}

TEST_CASE("render: bit-identical frames, no reallocation after the first frame of a size", "[sim][render]") {
    const std::vector<render_primitive> scene = vlat::sim::sample_tabletop_scene(8, 3);
    const camera c = vlat::sim::sample_agentview_camera(64, 64);
    const render_settings s;
    rasterizer r1, r2;
    rgb_image a, b, big;
    r1.render(scene, c, s, a);
    const std::vector<std::uint8_t> first = a.pixels;
    const std::uint8_t* pixels_at = a.pixels.data();
    const float* depth_at = r1.inverse_depth().data();
    for (int k = 0; k < 3; ++k) {
        r1.render(scene, c, s, a);
        CHECK(a.pixels == first);
        CHECK(a.pixels.data() == pixels_at);
        CHECK(r1.inverse_depth().data() == depth_at);
    }
    r2.render(scene, vlat::sim::sample_agentview_camera(224, 224), s, big);
    r2.render(scene, c, s, b);
    CHECK(b.pixels == first);

    // Two threads, one rasterizer each, rendering at the same time.
    std::vector<std::uint8_t> from_thread[2];
    {
        std::thread t[2];
        for (int k = 0; k < 2; ++k)
            t[k] = std::thread([&, k] {
                rasterizer r;
                rgb_image img;
                for (int n = 0; n < 20; ++n) r.render(scene, c, s, img);
                from_thread[k] = img.pixels;
            });
        for (auto& th : t) th.join();
    }
    CHECK(from_thread[0] == first);
    CHECK(from_thread[1] == first);
}

TEST_CASE("render: the sample scene matches its golden frames", "[sim][render]") {
    // tests/data/render/<camera>_64.rgb hold the raw 64x64x3 bytes this renderer produced when the
    // test was written (identical from g++ 12 and clang++ 14, x86-64). Another compiler or ISA may
    // round a vertex differently and flip a few edge pixels, so up to 0.2% may differ; a change of
    // the scene, camera, shading or fill rule changes far more. Regenerate with
    // VLAT_UPDATE_GOLDENS=1 after an intended change.
    const std::vector<render_primitive> scene = vlat::sim::sample_tabletop_scene(6, 7);
    rasterizer r;
    const std::pair<const char*, camera> cams[] = {{"agentview", vlat::sim::sample_agentview_camera(64, 64)},
                                                   {"wrist", vlat::sim::sample_wrist_camera(64, 64)}};
    for (const auto& [name, cam] : cams) {
        rgb_image img;
        r.render(scene, cam, {}, img);
        const std::string path = std::string(VLAT_TEST_DATA_DIR) + "/render/" + name + "_64.rgb";
        if (std::getenv("VLAT_UPDATE_GOLDENS")) {
            std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(img.pixels.data()), std::streamsize(img.pixels.size()));
        }
        std::ifstream in(path, std::ios::binary);
        REQUIRE(in.good());
        rgb_image golden = vlat::sim::make_image(64, 64);
        in.read(reinterpret_cast<char*>(golden.pixels.data()), std::streamsize(golden.pixels.size()));
        REQUIRE(in.gcount() == std::streamsize(golden.pixels.size()));
        const int bad = count_mismatches(img, golden);
        INFO(name << ": " << bad << " pixels differ from " << path);
        CHECK(bad <= 8);
    }
}

TEST_CASE("docs/render.md example", "[sim][render]") {
    const std::string png_path = (std::filesystem::temp_directory_path() / "vlat_render_doc_example.png").string();
    // --- begin docs/render.md example
    std::vector<vlat::sim::render_primitive> prims(2);
    prims[0].half_extents = {0.3, 0.3, 0.01};  // a thin slab, centred at the origin
    prims[0].rgb = {0.6f, 0.45f, 0.3f};
    prims[1].kind = vlat::sim::shape_kind::cylinder;  // a can standing on it
    prims[1].world_M_obj.translation() = Eigen::Vector3d(0.0, 0.05, 0.06);
    prims[1].half_extents = {0.03, 0.03, 0.05};  // radius, radius, half height
    prims[1].rgb = {0.8f, 0.1f, 0.1f};

    vlat::sim::camera cam;  // 64 x 64, fovy 45 deg, z up
    cam.eye = {0.6, 0.0, 0.5};
    cam.target = {0.0, 0.0, 0.0};

    vlat::sim::rasterizer r;  // one per thread; reuses its buffers
    vlat::sim::rgb_image img;
    r.render(prims, cam, vlat::sim::render_settings{}, img);
    const Eigen::Vector2d uv = vlat::sim::project(cam, prims[1].world_M_obj.translation());
    vlat::sim::write_png(png_path, img);
    // --- end docs/render.md example
    const std::uint8_t* centre = img.pixel(int(uv.x()), int(uv.y()));
    CHECK(centre[0] > 2 * centre[1]);  // the can is red
    const auto bytes = std::filesystem::file_size(png_path);  // a whole PNG, compressed
    CHECK(bytes > 57u);                                          // more than signature, IHDR and IEND
    CHECK(bytes < 64u * 64u * 3u);
    std::filesystem::remove(png_path);
}

TEST_CASE("render: checker and stripe patterns agree with the ray-cast reference", "[sim][render]") {
    // The rasterizer evaluates pattern coordinates perspective-correctly from 1/z in float; the
    // reference intersects in double and maps the hit point back to the object frame. Pixels whose
    // surface point lies within rounding of a cell boundary may differ: allow 0.5%.
    render_primitive table = vlat::sim::make_box({0.0, 0.0, -0.4}, {0.55, 0.7, 0.4}, {0.62f, 0.45f, 0.30f});
    table.pattern.kind = vlat::sim::pattern_kind::checker;
    table.pattern.rgb2 = {0.2f, 0.2f, 0.25f};
    table.pattern.period = 0.07;
    render_primitive wall = vlat::sim::make_box({-0.9, 0.0, 0.4}, {0.02, 2.0, 1.3}, {0.80f, 0.82f, 0.78f},
                                                Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ())));
    wall.pattern.kind = vlat::sim::pattern_kind::stripes;
    wall.pattern.period = 0.1;
    const std::vector<render_primitive> prims = {table, wall, vlat::sim::make_cylinder({0.1, 0.1, 0.05}, 0.04, 0.05, {0.9f, 0.1f, 0.1f})};
    const render_settings s;
    rasterizer r;
    for (const camera& c : {vlat::sim::sample_agentview_camera(64, 64), vlat::sim::sample_agentview_camera(128, 128), top_down(64, 64)}) {
        rgb_image fast, ref;
        r.render(prims, c, s, fast);
        vlat::sim::render_reference(prims, c, s, ref);
        const int bad = count_mismatches(fast, ref);
        // Both cell colours of the table top must be present in quantity.
        const double shade = 0.3 + 0.8 / std::sqrt(1.13);
        const auto even = rgb8(0.62 * shade, 0.45 * shade, 0.30 * shade), odd = rgb8(0.2 * shade, 0.2 * shade, 0.25 * shade);
        int n_even = 0, n_odd = 0;
        for (int y = 0; y < c.height; ++y)
            for (int x = 0; x < c.width; ++x) {
                n_even += is_colour(fast, x, y, even);
                n_odd += is_colour(fast, x, y, odd);
            }
        INFO(c.width << "x" << c.height << " mismatches " << bad << ", even " << n_even << ", odd " << n_odd);
        CHECK(bad <= c.width * c.height / 200);
        CHECK(n_even > c.width * c.height / 10);
        CHECK(n_odd > c.width * c.height / 10);
    }
    render_primitive cyl = prims[2];
    cyl.pattern.kind = vlat::sim::pattern_kind::checker;
    CHECK_THROWS_WITH(r.render({&cyl, 1}, top_down(), s, *std::make_unique<rgb_image>()), Catch::Contains("patterns are for boxes only"));
}
