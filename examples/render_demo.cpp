// render_demo -- renders the sample tabletop scene from a third-person and a wrist camera and
// writes the two views side by side as a PNG (default: render_demo.png), plus a 64x64 strip.
//   render_demo [out.png] [size]
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <vlat/sim/render.hpp>
#include <vlat/sim/render_scene.hpp>

int main(int argc, char** argv) {
    const std::string path = argc > 1 ? argv[1] : "render_demo.png";
    const int size = argc > 2 ? std::atoi(argv[2]) : 224;
    const std::vector<vlat::sim::render_primitive> scene = vlat::sim::sample_tabletop_scene(6, 7);
    const vlat::sim::render_settings settings;
    vlat::sim::rasterizer r;

    std::vector<vlat::sim::rgb_image> views(2);
    r.render(scene, vlat::sim::sample_agentview_camera(size, size), settings, views[0]);
    const vlat::sim::render_stats agent = r.stats();
    r.render(scene, vlat::sim::sample_wrist_camera(size, size), settings, views[1]);
    vlat::sim::write_png(path, vlat::sim::hstack(views));
    std::printf("%zu primitives; agentview: %d faces, %d triangles; wrist: %d faces, %d triangles -> %s (%dx%d)\n", scene.size(),
                agent.faces_drawn, agent.triangles, r.stats().faces_drawn, r.stats().triangles, path.c_str(), 2 * size, size);
    return 0;
}
