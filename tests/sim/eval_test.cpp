#include <catch2/catch.hpp>

#include <cstdio>
#include <fstream>
#include <set>

#include "vlat/sim.hpp"

using namespace vlat::sim;

TEST_CASE("Wilson 95% interval matches published values", "[sim][eval]") {
    // Reference values from the closed form (e.g. Brown, Cai & DasGupta 2001, Table; statsmodels
    // proportion_confint(method="wilson")): 5/10 -> [0.2366, 0.7634]; 0/10 -> [0, 0.2775]; 50/50 -> [0.9287, 1].
    auto [a, b] = wilson95(5, 10);
    CHECK(a == Approx(0.2366).margin(1e-4));
    CHECK(b == Approx(0.7634).margin(1e-4));
    auto [c, d] = wilson95(0, 10);
    CHECK(c == Approx(0.0).margin(1e-12));
    CHECK(d == Approx(0.2775).margin(1e-4));
    auto [e, f] = wilson95(50, 50);
    CHECK(e == Approx(0.9287).margin(1e-4));
    CHECK(f == Approx(1.0).margin(1e-12));
}

TEST_CASE("harness: expert ~100%, random ~0%, identical results on 1 and 2 threads", "[sim][eval]") {
    const auto specs = make_specs({suite::spatial, suite::goal}, 0, 3);
    eval_options o1, o2;
    o1.threads = 1;
    o2.threads = 2;
    const auto e1 = run_episodes(specs, expert_policy_factory{}, o1);
    const auto e2 = run_episodes(specs, expert_policy_factory{}, o2);
    REQUIRE(e1.size() == e2.size());
    for (std::size_t i = 0; i < e1.size(); ++i) {
        CHECK(e1[i].success);
        CHECK(e1[i].steps == e2[i].steps);
        CHECK(e1[i].state_hash == e2[i].state_hash);
    }
    const auto rnd = run_episodes(specs, random_policy_factory{7}, o2);
    std::vector<std::size_t> all(specs.size());
    for (std::size_t i = 0; i < all.size(); ++i) all[i] = i;
    CHECK(summarize(rnd, all).p() <= 0.1);
    const std::string md = markdown_table(specs, {"expert", "random"}, {e1, rnd}, false);
    CHECK(md.find("| libero_spatial | all | 100.0% [") != std::string::npos);
}

TEST_CASE("action chunks: the harness executes replan_every actions per query", "[sim][eval]") {
    struct counting_factory {
        int* calls;
        auto operator()(const episode&) const {
            return [c = calls](const observation&, std::vector<action>& chunk) {
                ++*c;
                for (int k = 0; k < 8; ++k) chunk.push_back({0, 0, 0, 0, 0, 0, -1});
            };
        }
    };
    int calls = 0;
    eval_options o;
    o.threads = 1;
    o.replan_every = 4;
    o.max_steps_override = 40;
    run_episodes({{suite::object, 0, 0, {}}}, counting_factory{&calls}, o);
    CHECK(calls == 10);
}

TEST_CASE("rendered observations are bit-identical for the same seed, on 1 and 2 threads", "[sim][eval]") {
    // Hash every agentview and wrist frame of a short noisy-camera episode.
    struct hashing_factory {
        std::vector<std::uint64_t>* sink;
        auto operator()(const episode& ep) const {
            struct policy {
                std::vector<std::uint64_t>* sink;
                scripted_expert* dummy;
                std::optional<scripted_expert> ex;
                const episode* ep;
                void operator()(const observation& obs, std::vector<action>& chunk) {
                    std::uint64_t h = 1469598103934665603ull;
                    for (auto b : obs.agentview.pixels) h = (h ^ b) * 1099511628211ull;
                    for (auto b : obs.wrist.pixels) h = (h ^ b) * 1099511628211ull;
                    sink->push_back(h);
                    if (!ex) ex.emplace(ep->task, *obs.state);
                    chunk.push_back(ex->act(*obs.state));
                }
            };
            return policy{sink, nullptr, std::nullopt, &ep};
        }
    };
    std::vector<std::uint64_t> h1, h2;
    eval_options o;
    o.render = true;
    o.threads = 1;
    o.max_steps_override = 12;
    const std::vector<episode_spec> spec{{suite::goal, 7, 3, {axis::sensor_noise, 3, 0}}};
    run_episodes(spec, hashing_factory{&h1}, o);
    o.threads = 2;
    run_episodes(spec, hashing_factory{&h2}, o);
    REQUIRE(h1.size() == 12);
    CHECK(h1 == h2);
    CHECK(std::set<std::uint64_t>(h1.begin(), h1.end()).size() > 6);  // frames change as the arm moves
}

TEST_CASE("replay memorizer: high clean success, collapses under position swap and large displacement", "[sim][eval]") {
    const std::vector<suite> suites{suite::spatial, suite::object};
    const dataset demos = record_demos(suites, demo_pool_begin, demo_pool_end, false);
    const replay_memorizer mem(demos);
    eval_options o;
    std::vector<double> sr;
    for (int level = 0; level <= 5; ++level) {
        const auto specs = make_specs(suites, 0, 10, {axis::layout_displacement, level, 0});
        const auto r = run_episodes(specs, mem, o);
        std::vector<std::size_t> idx(specs.size());
        for (std::size_t i = 0; i < idx.size(); ++i) idx[i] = i;
        sr.push_back(summarize(r, idx).p());
    }
    const auto swap_specs = make_specs(suites, 0, 10, {axis::position_swap, 1, 0});
    const auto rs = run_episodes(swap_specs, mem, o);
    std::vector<std::size_t> idx(swap_specs.size());
    for (std::size_t i = 0; i < idx.size(); ++i) idx[i] = i;
    const double swap_sr = summarize(rs, idx).p();
    INFO("memorizer SR by displacement level: " << sr[0] << " " << sr[1] << " " << sr[2] << " " << sr[3] << " " << sr[4] << " " << sr[5]
                                                << ", position swap " << swap_sr);
    CHECK(sr[0] >= 0.6);
    // Non-increasing in level while the displacement is within grasp reach of the replay (L0-L2);
    // from L3 on (>= 4 cm) every level is at the coincidence floor (a displaced object landing back
    // within the 1 cm grasp tolerance), which is <= 3% of the 200 episodes and below L2.
    CHECK(sr[1] <= sr[0]);
    CHECK(sr[2] <= sr[1]);
    for (int l = 3; l <= 5; ++l) {
        CHECK(sr[static_cast<std::size_t>(l)] <= 0.03);
        CHECK(sr[static_cast<std::size_t>(l)] < sr[2]);
    }
    CHECK(sr[3] <= 0.1);
    CHECK(swap_sr <= 0.05);
    // The closed-loop expert still solves displaced layouts (the axis is solvable): >= 90% at L3 and
    // L5; the rest are targets moved where the top-down grasp or the travel height fails.
    const auto ex3 = run_episodes(make_specs(suites, 0, 3, {axis::layout_displacement, 3, 0}), expert_policy_factory{}, o);
    int ok3 = 0;
    for (const auto& e : ex3) ok3 += e.success;
    CHECK(ok3 >= 0.9 * static_cast<double>(ex3.size()));
    const auto ex5 = run_episodes(make_specs(suites, 0, 3, {axis::layout_displacement, 5, 0}), expert_policy_factory{}, o);
    int ok5 = 0;
    for (const auto& e : ex5) ok5 += e.success;
    CHECK(ok5 >= 0.9 * static_cast<double>(ex5.size()));
}
