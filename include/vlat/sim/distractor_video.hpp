// vlat/sim/distractor_video.hpp -- action-free video of expert episodes with task-irrelevant
// dynamics, from two embodiments (UniVLA's pretraining corpus in miniature).
//
// A video episode is the scripted expert's rollout of one (suite, task, init id) rendered by both
// cameras, frames only: the actions that produced it are not stored. Distractors are applied at
// render time and never touch the world, so the task state of a frame is the same with or
// without them (the proprio trace is kept for that check; the latent action model and the
// latent-token policy read frames only):
//   moving object  a box of half size 4 cm, a colour drawn per episode, sliding along y at
//                  x = -0.42 m on the table (behind the task objects as the agentview camera sees
//                  them, in front of the robot base): y(t) = A sin(2 pi t / P + phi), A = 0.35 m,
//                  P = 40 steps, phi per episode; it is drawn, never collided with
//   light flicker  intensity * (1 + a sin(2 pi t / P_l + phi_l) + a/2 u_t), a = 0.25, P_l = 13 steps,
//                  u_t ~ U(-1, 1) per frame; both cameras
//   camera jitter  the agentview's look direction turned by yaw, pitch ~ U(-j, j) degrees per
//                  frame, j = 1.5
// The episode seed fixes phase, colour and the per-frame draws (seeded by (seed, step)), so a
// video is reproducible in any thread order.
// Embodiments: panda() is the world of the demonstrations (OSC-emulation controller, the demo
// expert). panda_b() is a second arm: the ideal-delta controller (no tracking lag), the expert
// at 0.6x its speed range, and orange links: the same tasks with other visual dynamics per step.
// With distractors off and panda(), record_video's frames equal observer::render's bit for bit.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cmath>
#include <cstdint>
#include <numbers>
#include <string>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/eval.hpp"
#include "vlat/sim/expert.hpp"
#include "vlat/sim/observe.hpp"
#include "vlat/sim/render.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"

namespace vlat::sim {

struct distractor_settings {
    bool moving_object = true;
    double object_amplitude = 0.35;  // m, along y
    double object_period = 40;       // steps
    bool light_flicker = true;
    float flicker_amplitude = 0.25f;
    double flicker_period = 13;      // steps
    bool camera_jitter = true;
    double jitter_deg = 1.5;
    static distractor_settings none() { return {.moving_object = false, .light_flicker = false, .camera_jitter = false}; }
    bool any() const noexcept { return moving_object || light_flicker || camera_jitter; }
};

struct embodiment {
    std::string name = "panda";
    world_config world{};
    double speed_scale = 1.0;            // multiplies the demo expert's speed range
    bool recolor_links = false;
    Eigen::Vector3f link_rgb{0.93f, 0.93f, 0.95f};
    static embodiment panda() { return {}; }
    static embodiment panda_b() {
        embodiment e;
        e.name = "panda_b";
        e.world.mode = action_mode::ideal_delta;
        e.speed_scale = 0.6;
        e.recolor_links = true;
        e.link_rgb = Eigen::Vector3f(0.95f, 0.55f, 0.15f);
        return e;
    }
};

struct video_episode {
    int suite = 0, task = 0, init_id = 0;
    std::uint64_t seed = 0;                        // of the distractors (video_seed)
    std::string language;
    std::string embodiment;
    std::vector<rgb_image> agentview, wrist;       // [T] frames
    std::vector<std::array<float, 8>> proprio;     // [T] arm state per frame (checks only; not a label)
    bool success = false;
    std::size_t size() const noexcept { return agentview.size(); }
};

// The moving object's y (m) at frame `step` of the episode with this seed (0 when it is off).
inline double distractor_object_y(const distractor_settings& ds, std::uint64_t episode_seed, int step) {
    if (!ds.moving_object) return 0;
    rng ep(episode_seed ^ 0xD157AC70ull);
    const double phase = 2 * std::numbers::pi * ep.uniform_d();
    return ds.object_amplitude * std::sin(2 * std::numbers::pi * double(step) / ds.object_period + phase);
}

// Renders one frame of the world with an episode's distractors and an embodiment's link colour.
class distractor_observer {
public:
    void render(const world& w, const visual_settings& vs, const distractor_settings& ds, const embodiment& emb,
                std::uint64_t episode_seed, int step, rgb_image& agent, rgb_image& wrist) {
        build_primitives(w, vs, prims_);
        if (emb.recolor_links) {
            const Eigen::Vector3f panda_link(0.93f, 0.93f, 0.95f);
            for (auto& p : prims_)
                if (p.kind == shape_kind::cylinder && p.rgb == panda_link) p.rgb = emb.link_rgb;
        }
        rng ep(episode_seed ^ 0xD157AC70ull);
        (void)ep.uniform_d();  // the moving object's phase (distractor_object_y draws it)
        const double phase_l = 2 * std::numbers::pi * ep.uniform_d();
        const Eigen::Vector3f obj_rgb(0.2f + 0.7f * ep.uniform(), 0.2f + 0.7f * ep.uniform(), 0.2f + 0.7f * ep.uniform());
        rng fr(episode_seed ^ (0x9E3779B97F4A7C15ull * std::uint64_t(step + 1)));
        const double t = double(step);
        if (ds.moving_object) {
            render_primitive p;
            p.kind = shape_kind::box;
            p.world_M_obj = Eigen::Isometry3d::Identity();
            const double y = distractor_object_y(ds, episode_seed, step);
            p.world_M_obj.translation() = vec3(-0.42, y, w.config().table_z + 0.04);
            p.half_extents = vec3(0.04, 0.04, 0.04);
            p.rgb = obj_rgb;
            prims_.push_back(p);
        }
        render_settings rs = vs.render;
        if (ds.light_flicker) {
            const double a = ds.flicker_amplitude;
            const double f = 1 + a * std::sin(2 * std::numbers::pi * t / ds.flicker_period + phase_l) + 0.5 * a * fr.uniform(-1.f, 1.f);
            rs.light.intensity = float(double(rs.light.intensity) * f);
            rs.light.ambient = float(double(rs.light.ambient) * f);
        }
        visual_settings v = vs;
        if (ds.camera_jitter) {
            v.agent_offset.look_yaw_deg += ds.jitter_deg * fr.uniform(-1.f, 1.f);
            v.agent_offset.look_pitch_deg += ds.jitter_deg * fr.uniform(-1.f, 1.f);
        }
        raster_.render(prims_, agentview_camera(v), rs, agent);
        raster_.render(prims_, wrist_camera(w, v), rs, wrist);
    }

private:
    rasterizer raster_;
    std::vector<render_primitive> prims_;
};

// Seed of a video episode's distractors.
inline std::uint64_t video_seed(const episode_spec& s, const embodiment& e) {
    std::uint64_t h = init_seed(s.s, s.task, s.init_id, 0x71DE0);
    for (unsigned char c : e.name) h = (h ^ c) * 1099511628211ull;
    return h;
}

// The demo expert's rollout of each spec (as record_demos: expert_options::demo with the same
// seeds, OpenVLA's no-op filter) on the embodiment, rendered with the distractors.
inline std::vector<video_episode> record_video(const std::vector<episode_spec>& specs, const embodiment& emb,
                                               const distractor_settings& ds, const visual_settings& vs = {}) {
    VLAT_CHECK(emb.speed_scale > 0, "record_video: embodiment '" << emb.name << "' has speed_scale " << emb.speed_scale);
    std::vector<video_episode> out;
    distractor_observer ob;
    for (const auto& s : specs) {
        const task_def& t = get_task(s.s, s.task);
        world w(emb.world);
        make_init_state(w, t, s.init_id);
        expert_options eo = expert_options::demo(init_seed(s.s, s.task, s.init_id, 0xD3));
        eo.speed_min *= emb.speed_scale;
        eo.speed_max *= emb.speed_scale;
        scripted_expert ex(t, w, eo);
        video_episode v;
        v.suite = int(s.s);
        v.task = s.task;
        v.init_id = s.init_id;
        v.language = t.language;
        v.embodiment = emb.name;
        const std::uint64_t seed = video_seed(s, emb);
        v.seed = seed;
        action prev{};
        bool has_prev = false;
        int frame = 0;
        for (int step = 0; step < suite_max_steps(s.s); ++step) {
            const action a = ex.act(w);
            if (is_noop(a, has_prev ? &prev : nullptr)) continue;
            rgb_image ag, wr;
            ob.render(w, vs, ds, emb, seed, frame++, ag, wr);
            v.agentview.push_back(std::move(ag));
            v.wrist.push_back(std::move(wr));
            v.proprio.push_back(w.proprio());
            prev = a;
            has_prev = true;
            if (w.step(a).success) {
                v.success = true;
                break;
            }
        }
        out.push_back(std::move(v));
    }
    return out;
}

}  // namespace vlat::sim
