// bench_sim -- throughput of the kinematic tabletop world.
//   env_step/vlat/state_only            world::step under a scripted-expert action stream (OSC, IK, gripper, predicates)
//   env_step/vlat/2cam_64x64            the same plus both 64 x 64 cameras rendered every step
//   env_step/vlat/2cam_128x128          the same at 128 x 128
//   ik_step/vlat/panda                  one 2-iteration DLS IK step alone
//   ik_step/eigen_jacobisvd/panda       the same step with the damped pseudo-inverse from Eigen's JacobiSVD (baseline)
// Actions are recorded once from the expert on libero_goal task 3 (init 0) and replayed cyclically,
// resetting the world at the end of the recording, so every iteration does the work of a real episode.
#include <benchmark/benchmark.h>

#include <Eigen/SVD>
#include <vector>

#include "vlat/sim.hpp"

namespace {

using namespace vlat::sim;

struct recording {
    task_def task;
    std::vector<action> actions;
};
const recording& expert_recording() {
    static const recording r = [] {
        recording rec;
        rec.task = get_task(suite::goal, 3);
        world w;
        make_init_state(w, rec.task, 0);
        scripted_expert ex(rec.task, w);
        for (int k = 0; k < suite_max_steps(suite::goal); ++k) {
            rec.actions.push_back(ex.act(w));
            if (w.step(rec.actions.back()).success) break;
        }
        return rec;
    }();
    return r;
}

void bm_env_step(benchmark::State& state, int size) {
    const recording& rec = expert_recording();
    world w;
    make_init_state(w, rec.task, 0);
    const world start = w;
    observer ob;
    visual_settings vs;
    vs.width = vs.height = size;
    rgb_image ag, wr;
    std::size_t k = 0;
    for (auto _ : state) {
        if (k == rec.actions.size()) {
            w = start;
            k = 0;
        }
        const step_info info = w.step(rec.actions[k++]);
        benchmark::DoNotOptimize(info);
        if (size > 0) {
            ob.render(w, vs, ag, wr);
            benchmark::DoNotOptimize(ag.pixels.data());
        }
    }
    state.counters["steps/s"] = benchmark::Counter(double(state.iterations()), benchmark::Counter::kIsRate);
}

void bm_ik_vlat(benchmark::State& state) {
    const panda_model m;
    arm_data<7> d;
    d.q = m.q_home;
    m.forward_kinematics(d);
    const iso3 start = d.tcp;
    double t = 0;
    for (auto _ : state) {
        iso3 target = start;
        target.translation() += vec3(0.05 * std::sin(t), 0.05 * std::cos(t), 0.02 * std::sin(2 * t));
        t += 0.05;
        const ik_result r = ik_step(m, d, target);
        benchmark::DoNotOptimize(r);
    }
    state.counters["steps/s"] = benchmark::Counter(double(state.iterations()), benchmark::Counter::kIsRate);
}

// Same algorithm, the damped pseudo-inverse J^T (J J^T + l^2 I)^-1 through Eigen's JacobiSVD of J:
// J^+_l = V diag(s / (s^2 + l^2)) U^T (no posture or limit terms: the speed baseline of the solve).
void bm_ik_eigen_svd(benchmark::State& state) {
    const panda_model m;
    arm_data<7> d;
    d.q = m.q_home;
    m.forward_kinematics(d);
    const iso3 start = d.tcp;
    double t = 0;
    const double lambda = 0.03;
    for (auto _ : state) {
        iso3 target = start;
        target.translation() += vec3(0.05 * std::sin(t), 0.05 * std::cos(t), 0.02 * std::sin(2 * t));
        t += 0.05;
        for (int it = 0; it < 2; ++it) {
            m.forward_kinematics(d);
            m.compute_jacobian(d);
            vec6 e;
            e.head<3>() = target.translation() - d.tcp.translation();
            e.tail<3>() = rotation_log(target.linear() * d.tcp.linear().transpose());
            const Eigen::JacobiSVD<Eigen::Matrix<double, 6, 7>> svd(d.jacobian, Eigen::ComputeFullU | Eigen::ComputeFullV);
            const auto s = svd.singularValues();
            Eigen::Matrix<double, 7, 6> pinv = Eigen::Matrix<double, 7, 6>::Zero();
            for (int i = 0; i < 6; ++i) pinv += svd.matrixV().col(i) * (s[i] / (s[i] * s[i] + lambda * lambda)) * svd.matrixU().col(i).transpose();
            d.q += pinv * e;
        }
        benchmark::DoNotOptimize(d.q.data());
    }
    state.counters["steps/s"] = benchmark::Counter(double(state.iterations()), benchmark::Counter::kIsRate);
}

BENCHMARK_CAPTURE(bm_env_step, state_only, 0)->Name("env_step/vlat/state_only");
BENCHMARK_CAPTURE(bm_env_step, cam64, 64)->Name("env_step/vlat/2cam_64x64");
BENCHMARK_CAPTURE(bm_env_step, cam128, 128)->Name("env_step/vlat/2cam_128x128");
BENCHMARK(bm_ik_vlat)->Name("ik_step/vlat/panda");
BENCHMARK(bm_ik_eigen_svd)->Name("ik_step/eigen_jacobisvd/panda");

}  // namespace

BENCHMARK_MAIN();
