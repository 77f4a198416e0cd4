// render_demo -- renders the sample tabletop scene and writes two PNGs:
//   <out_dir>/render_demo.png      third-person and wrist views at <size> x <size>, side by side
//   <out_dir>/render_variants.png  64 x 64 agentview frames (shown 3x): clean, dim warm light,
//                                  Gaussian noise sigma 12, colour jitter, camera azimuth +30 deg,
//                                  checker table and striped wall, and the wrist view
// Usage: render_demo [out_dir = .] [size = 224]
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "common/cli.hpp"
#include <vlat/core/rng.hpp>
#include <vlat/sim/render.hpp>
#include <vlat/sim/render_scene.hpp>

namespace {
const char* usage_text =
    "usage: render_demo [out_dir] [size]\n"
    "  out_dir  where render_demo.png and render_variants.png are written (default .)\n"
    "  size     side of the two views of render_demo.png in pixels, 8..2048 (default 224)\n";
}  // namespace

int main(int argc, char** argv) {
    using namespace vlat::sim;
    vlat::examples::positional_args(argc, argv, 2, "render_demo", usage_text);
    const std::string dir = argc > 1 ? argv[1] : ".";
    const int size = argc > 2 ? vlat::examples::positional_count("render_demo", "size", argv[2], 8, usage_text) : 224;
    if (size > 2048) {
        std::fprintf(stderr, "render_demo: size: %d is above 2048\n%s", size, usage_text);
        return vlat::examples::exit_usage;
    }
    const std::vector<render_primitive> scene = sample_tabletop_scene(6, 7);
    const render_settings settings;
    rasterizer r;

    std::vector<rgb_image> views(2);
    r.render(scene, sample_agentview_camera(size, size), settings, views[0]);
    const render_stats agent = r.stats();
    r.render(scene, sample_wrist_camera(size, size), settings, views[1]);
    write_png(dir + "/render_demo.png", hstack(views));
    std::printf("%zu primitives; agentview: %d faces, %d triangles; wrist: %d faces, %d triangles\n", scene.size(), agent.faces_drawn,
                agent.triangles, r.stats().faces_drawn, r.stats().triangles);

    std::vector<rgb_image> frames(7);
    const camera cam = sample_agentview_camera(64, 64);
    r.render(scene, cam, settings, frames[0]);

    render_settings dim = settings;
    dim.light.ambient = 0.15f;
    dim.light.intensity = 0.5f;
    dim.light.tint = {1.0f, 0.75f, 0.5f};
    r.render(scene, cam, dim, frames[1]);

    vlat::rng noise_rng(12);
    frames[2] = frames[0];
    add_gaussian_noise(frames[2], 12.f, noise_rng);

    frames[3] = frames[0];
    apply_color_jitter(frames[3], {1.3f, 0.6f, 1.6f});

    camera turned = cam;  // azimuth +30 deg about the world z axis through the target
    const Eigen::AngleAxisd az(30.0 * 3.14159265358979323846 / 180.0, Eigen::Vector3d::UnitZ());
    turned.eye = cam.target + az * (cam.eye - cam.target);
    r.render(scene, turned, settings, frames[4]);

    std::vector<render_primitive> patterned = scene;  // primitive 0 is the table, 2 the back wall
    patterned[0].pattern = {pattern_kind::checker, {0.85f, 0.85f, 0.8f}, 0.08};
    patterned[2].rgb = {0.55f, 0.65f, 0.8f};
    patterned[2].pattern = {pattern_kind::stripes, {0.9f, 0.9f, 0.95f}, 0.1};
    r.render(patterned, cam, settings, frames[5]);

    r.render(scene, sample_wrist_camera(64, 64), settings, frames[6]);
    for (rgb_image& f : frames) f = upscale_nearest(f, 3);
    write_png(dir + "/render_variants.png", hstack(frames));
    std::printf("wrote %s/render_demo.png (%dx%d) and %s/render_variants.png (%dx%d)\n", dir.c_str(), 2 * size, size, dir.c_str(), 7 * 192, 192);
    return 0;
}
