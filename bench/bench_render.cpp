// bench_render -- the tabletop rasterizer: frames per second on the sample scene.
//   render/vlat/<W>x<H>/<n_prims>        sim::rasterizer, agentview camera
//   render/ref/<W>x<H>/<n_prims>         sim::render_reference (one double ray per pixel), the baseline
//   render_2cam/vlat/<W>x<H>/<n_prims>   agentview + wrist frame, one env step's images
//   render_pattern/vlat/<W>x<H>/<n_prims>  agentview with a checker table and a striped wall
//   gaussian_noise/vlat/<W>x<H>, color_jitter/vlat/<W>x<H>   post-processing of one frame
// Scenes are sim::sample_tabletop_scene(n_prims - 18, seed 7): table, floor, wall, cabinet with a
// drawer, a 7-link arm with hand and fingers, and n_prims - 18 boxes and cylinders.
#include <benchmark/benchmark.h>

#include <string>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/sim/image.hpp"
#include "vlat/sim/render.hpp"
#include "vlat/sim/render_ref.hpp"
#include "vlat/sim/render_scene.hpp"

namespace {

using namespace vlat::sim;

void set_counters(benchmark::State& state, const rasterizer& r, int frames_per_iter) {
    state.counters["frames/s"] = benchmark::Counter(double(frames_per_iter) * double(state.iterations()), benchmark::Counter::kIsRate);
    state.counters["tris"] = r.stats().triangles;
}

void bm_render(benchmark::State& state, int size, int n_prims) {
    const std::vector<render_primitive> scene = sample_tabletop_scene(n_prims - 18, 7);
    const camera cam = sample_agentview_camera(size, size);
    const render_settings s;
    rasterizer r;
    rgb_image img;
    for (auto _ : state) {
        r.render(scene, cam, s, img);
        benchmark::DoNotOptimize(img.pixels.data());
        benchmark::ClobberMemory();
    }
    set_counters(state, r, 1);
}

void bm_render_pattern(benchmark::State& state, int size, int n_prims) {
    std::vector<render_primitive> scene = sample_tabletop_scene(n_prims - 18, 7);
    scene[0].pattern = {pattern_kind::checker, {0.85f, 0.85f, 0.8f}, 0.08};  // table
    scene[2].pattern = {pattern_kind::stripes, {0.9f, 0.9f, 0.95f}, 0.1};   // back wall
    const camera cam = sample_agentview_camera(size, size);
    const render_settings s;
    rasterizer r;
    rgb_image img;
    for (auto _ : state) {
        r.render(scene, cam, s, img);
        benchmark::DoNotOptimize(img.pixels.data());
        benchmark::ClobberMemory();
    }
    set_counters(state, r, 1);
}

void bm_render_2cam(benchmark::State& state, int size, int n_prims) {
    const std::vector<render_primitive> scene = sample_tabletop_scene(n_prims - 18, 7);
    const camera agent = sample_agentview_camera(size, size), wrist = sample_wrist_camera(size, size);
    const render_settings s;
    rasterizer r;
    rgb_image a, w;
    for (auto _ : state) {
        r.render(scene, agent, s, a);
        r.render(scene, wrist, s, w);
        benchmark::DoNotOptimize(a.pixels.data());
        benchmark::DoNotOptimize(w.pixels.data());
        benchmark::ClobberMemory();
    }
    state.counters["steps/s"] = benchmark::Counter(double(state.iterations()), benchmark::Counter::kIsRate);
}

void bm_render_ref(benchmark::State& state, int size, int n_prims) {
    const std::vector<render_primitive> scene = sample_tabletop_scene(n_prims - 18, 7);
    const camera cam = sample_agentview_camera(size, size);
    const render_settings s;
    rgb_image img;
    for (auto _ : state) {
        render_reference(scene, cam, s, img);
        benchmark::DoNotOptimize(img.pixels.data());
        benchmark::ClobberMemory();
    }
    state.counters["frames/s"] = benchmark::Counter(double(state.iterations()), benchmark::Counter::kIsRate);
}

void bm_noise(benchmark::State& state, int size) {
    rgb_image img = make_image(size, size, {128, 128, 128});
    const rgb_image clean = img;
    vlat::rng r(1);
    for (auto _ : state) {
        img.pixels = clean.pixels;
        add_gaussian_noise(img, 8.f, r);
        benchmark::DoNotOptimize(img.pixels.data());
    }
}

void bm_jitter(benchmark::State& state, int size) {
    rgb_image img = make_image(size, size, {100, 150, 200});
    const color_jitter j{1.1f, 0.9f, 1.2f};
    for (auto _ : state) {
        apply_color_jitter(img, j);
        benchmark::DoNotOptimize(img.pixels.data());
    }
}

const int registered = [] {
    for (int size : {64, 128, 224}) {
        const std::string wh = std::to_string(size) + "x" + std::to_string(size);
        for (int n : {18, 24, 30}) {
            benchmark::RegisterBenchmark(("render/vlat/" + wh + "/" + std::to_string(n)).c_str(), bm_render, size, n)->Unit(benchmark::kMicrosecond);
        }
        benchmark::RegisterBenchmark(("render_2cam/vlat/" + wh + "/24").c_str(), bm_render_2cam, size, 24)->Unit(benchmark::kMicrosecond);
        benchmark::RegisterBenchmark(("render_pattern/vlat/" + wh + "/24").c_str(), bm_render_pattern, size, 24)->Unit(benchmark::kMicrosecond);
        if (size == 64) benchmark::RegisterBenchmark(("render/ref/" + wh + "/24").c_str(), bm_render_ref, size, 24)->Unit(benchmark::kMicrosecond);
        benchmark::RegisterBenchmark(("gaussian_noise/vlat/" + wh).c_str(), bm_noise, size)->Unit(benchmark::kMicrosecond);
        benchmark::RegisterBenchmark(("color_jitter/vlat/" + wh).c_str(), bm_jitter, size)->Unit(benchmark::kMicrosecond);
    }
    return 0;
}();

}  // namespace

BENCHMARK_MAIN();
