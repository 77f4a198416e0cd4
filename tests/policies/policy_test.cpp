// policy<Backbone, Head>: normalizer, demo samples, zero-allocation act(), several threads on one
// policy, the closed-loop executor (replanning, temporal ensembling), checkpoint round trip.
#include <catch2/catch.hpp>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <new>
#include <string>
#include <thread>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/sim.hpp"
#include "vlat/train/optim.hpp"

#if defined(__GNUC__) && !defined(__clang__)
// g++ 12 flags free() in the replaced operator delete as mismatched with the replaced operator new
// it cannot see through (-Wmismatched-new-delete); both use malloc/free consistently.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

// ---- allocation counter: every operator new of this binary goes through here --------------------
namespace {
thread_local std::size_t g_thread_news = 0;
}
void* operator new(std::size_t n) {
    ++g_thread_news;
    if (void* p = std::malloc(n ? n : 1)) return p;
    throw std::bad_alloc();
}
void* operator new[](std::size_t n) {
    ++g_thread_news;
    if (void* p = std::malloc(n ? n : 1)) return p;
    throw std::bad_alloc();
}
void* operator new(std::size_t n, std::align_val_t a) {
    ++g_thread_news;
    const std::size_t al = std::size_t(a);
    if (void* p = std::aligned_alloc(al, (n + al - 1) / al * al)) return p;
    throw std::bad_alloc();
}
void* operator new[](std::size_t n, std::align_val_t a) { return operator new(n, a); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

using namespace vlat;

namespace {

// 64x64 frames in 16x16 patches (16 tokens), D = 16: the real observation path at test cost.
using bb_cfg = policies::backbone_config<16, 2, 32, 1, 20, 1, 1, true, false, gelu_erf, 64, 16, 8>;
using bb_t = policies::backbone<bb_cfg>;
using flow_t = heads::flow_matching_head<16, 4, 7, 16, 2, 32, 1>;
using policy_t = policies::policy<bb_t, flow_t>;

policies::word_tokenizer spatial_tokenizer() {
    std::vector<std::string> corpus;
    for (int k = 0; k < sim::tasks_per_suite; ++k) corpus.push_back(sim::get_task(sim::suite::spatial, k).language);
    return policies::word_tokenizer(corpus);
}

policy_t make_policy(std::uint64_t seed) {
    policy_t p(spatial_tokenizer());
    rng r(seed);
    p.init(r);
    return p;
}

sim::observation rendered_observation(int task, int init_id, sim::world& w, sim::episode& ep) {
    ep = sim::make_episode(w, sim::get_task(sim::suite::spatial, task), init_id, {});
    sim::observation obs;
    sim::observer ob;
    ob.render(w, ep.visual, obs.agentview, obs.wrist);
    obs.proprio = w.proprio();
    obs.language = ep.task.language;
    return obs;
}

}  // namespace

TEST_CASE("normalizer: q01/q99 and mean/std round trip, mask, JSON, bad statistics", "[policies]") {
    sim::dim_stats s;
    s.mean = {0.f, 1.f, 5.f};
    s.std = {1.f, 2.f, 0.f};
    s.q01 = {-2.f, -1.f, 3.f};
    s.q99 = {2.f, 3.f, 7.f};
    s.mask = {true, true, false};
    for (auto mode : {policies::norm_mode::q01_q99, policies::norm_mode::mean_std}) {
        policies::normalizer n(s, mode);
        for (float x : {-0.9f, 0.f, 0.7f, 1.9f})
            for (std::size_t k = 0; k < 3; ++k) CHECK(n.unnormalize(n.normalize(x, k), k) == Approx(x).margin(1e-5));
        CHECK(n.normalize(9.f, 2) == 9.f);  // masked out: passes through
        const auto back = policies::normalizer::from_json(io::json::parse(n.to_json().dump()), "test");
        CHECK(back.mode == mode);
        CHECK(back.q99 == n.q99);
        CHECK(back.mask == n.mask);
    }
    policies::normalizer q(s, policies::norm_mode::q01_q99);
    CHECK(q.normalize(-2.f, 0) == Approx(-1.f));
    CHECK(q.normalize(2.f, 0) == Approx(1.f));
    CHECK(q.normalize(10.f, 0) == 1.f);  // clipped
    s.q99[1] = -5.f;
    REQUIRE_THROWS_WITH(policies::normalizer(s, policies::norm_mode::q01_q99), Catch::Contains("dim 1"));
}

TEST_CASE("demo_set: chunks follow the episode, hold still past its end, normalized", "[policies]") {
    const auto d = sim::record_demos({sim::suite::spatial}, sim::demo_pool_begin, sim::demo_pool_begin + 1, true);
    auto p = make_policy(1);
    p.action_norm = policies::normalizer(sim::action_stats(d), policies::norm_mode::q01_q99);
    p.proprio_norm = policies::normalizer(sim::proprio_stats(d), policies::norm_mode::q01_q99);
    policies::demo_set<policy_t> ds(d, p, {.shift = 0});
    REQUIRE(ds.size() == d.steps());
    policy_t::batch b;
    b.resize(1);
    rng r(3);
    const auto& ep = d.episodes[0];
    const std::size_t n = ep.actions.size();
    // The last sample of episode 0: its chunk is the last action, then zero motion + gripper.
    ds.fill(b, 0, n - 1, r);
    for (std::size_t k = 0; k < 7; ++k) CHECK(b.actions[k] == Approx(p.action_norm.normalize(ep.actions[n - 1][k], k)));
    for (std::size_t c = 1; c < policy_t::C; ++c) {
        for (std::size_t k = 0; k < 6; ++k) CHECK(b.actions[c * 7 + k] == Approx(p.action_norm.normalize(0.f, k)));
        CHECK(b.actions[c * 7 + 6] == ep.actions[n - 1][6]);
    }
    ds.fill(b, 0, 0, r);
    CHECK(b.image[0] == Approx(ep.agentview[0].pixels[0] / 255.f));
    for (std::size_t k = 0; k < 8; ++k) CHECK(b.proprio[k] == Approx(p.proprio_norm.normalize(ep.proprio[0][k], k)));
    CHECK(p.tokenizer.decode(b.text) == "pick up the black bowl between the plate and the ramekin and place it on the plate");
}

TEST_CASE("policy: training on one batch lowers the loss; gradients reach the backbone", "[policies]") {
    auto p = make_policy(2);
    const auto d = sim::record_demos({sim::suite::spatial}, sim::demo_pool_begin, sim::demo_pool_begin + 1, true);
    policies::demo_set<policy_t> ds(d, p);
    policy_t::batch b;
    rng r(4);
    ds.sample(b, 8, r);
    train::adamw opt(p, train::adamw_config{.lr = 3e-3});
    workspace ws;
    float first = 0, last = 0;
    for (int s = 0; s < 60; ++s) {
        zero_grad(p);
        rng noise(99);  // the same t and eps every step: a fixed objective
        const float l = p.loss_and_backward(b, ws, noise);
        ws.reset();
        if (s == 0) {
            first = l;
            double g = 0;
            for (float v : p.backbone.patch_embed.proj.weight.grad.span()) g += std::abs(v);
            CHECK(g > 0);
        }
        last = l;
        opt.step(p);
    }
    INFO("loss " << first << " -> " << last);
    CHECK(last < 0.5f * first);
}

TEST_CASE("policy::act performs no heap allocation after the first call", "[policies]") {
    const auto p = make_policy(5);
    sim::world w;
    sim::episode ep;
    const auto obs = rendered_observation(0, 0, w, ep);
    policy_t::session s;
    std::array<sim::action, policy_t::C> out{};
    rng r(6);
    p.act(obs, s, out, r);  // first call: workspace blocks, the head's KV cache, the instruction ids
    p.act(obs, s, out, r);
    const std::size_t before = g_thread_news;
    for (int i = 0; i < 5; ++i) p.act(obs, s, out, r);
    const std::size_t news = g_thread_news - before;
    CHECK(news == 0);
    for (const auto& a : out)
        for (float v : a) CHECK(std::isfinite(v));
}

TEST_CASE("policy::act: one policy, several threads with their own sessions, same results", "[policies]") {
    const auto p = make_policy(7);
    sim::world w0, w1;
    sim::episode e0, e1;
    const auto o0 = rendered_observation(0, 0, w0, e0);
    const auto o1 = rendered_observation(3, 1, w1, e1);
    auto run = [&](const sim::observation& o, std::uint64_t seed, int calls) {
        policy_t::session s;
        rng r(seed);
        std::vector<sim::action> all;
        std::array<sim::action, policy_t::C> out{};
        for (int i = 0; i < calls; ++i) {
            p.act(o, s, out, r);
            all.insert(all.end(), out.begin(), out.end());
        }
        return all;
    };
    const auto ref0 = run(o0, 11, 6), ref1 = run(o1, 12, 6);
    std::vector<sim::action> got0, got1;
    std::thread t0([&] { got0 = run(o0, 11, 6); });
    std::thread t1([&] { got1 = run(o1, 12, 6); });
    t0.join();
    t1.join();
    CHECK(got0 == ref0);
    CHECK(got1 == ref1);
    CHECK(ref0 != ref1);
}

TEST_CASE("policy_runner: replanning executes k actions; temporal ensembling weights exp(-0.1 i)", "[policies]") {
    const auto p = make_policy(8);
    sim::world w;
    sim::episode ep;
    const auto obs = rendered_observation(1, 0, w, ep);
    {
        policies::policy_runner<policy_t> runner(p, {.replan_every = 3}, 1);
        auto ex = runner(ep);
        std::vector<sim::action> out;
        ex(obs, out);
        CHECK(out.size() == 3);
    }
    // Ensembling reproduced by hand from the same per-episode noise stream.
    policies::policy_runner<policy_t> runner(p, {.temporal_ensemble = true}, 1);
    auto ex = runner(ep);
    auto manual_runner = policies::policy_runner<policy_t>(p, {}, 1);
    auto chunks_ex = manual_runner(ep);  // same seed: the same chunks, whole
    std::vector<std::vector<sim::action>> chunks;
    std::vector<sim::action> out;
    for (int step = 0; step < 3; ++step) {
        std::vector<sim::action> c;
        chunks_ex(obs, c);
        chunks.push_back(c);
        ex(obs, out);
        REQUIRE(out.size() == 1);
        for (std::size_t k = 0; k < 7; ++k) {
            double num = 0, den = 0;
            for (int s = 0; s <= step; ++s) {  // oldest first, weight exp(-0.1 i)
                const double wgt = std::exp(-0.1 * s);
                num += wgt * chunks[std::size_t(s)][std::size_t(step - s)][k];
                den += wgt;
            }
            CHECK(out[0][k] == Approx(num / den).margin(1e-5));
        }
    }
    REQUIRE_THROWS_WITH((policies::policy_runner<policy_t>(p, {.replan_every = 9}, 1)), Catch::Contains("chunk length"));
}

TEST_CASE("policy: act() rejects wrong image sizes naming the camera", "[policies]") {
    const auto p = make_policy(9);
    sim::observation obs;
    obs.agentview = sim::make_image(32, 32);
    obs.wrist = sim::make_image(64, 64);
    obs.language = sim::get_task(sim::suite::spatial, 0).language;
    policy_t::session s;
    std::array<sim::action, policy_t::C> out{};
    rng r(1);
    REQUIRE_THROWS_WITH(p.act(obs, s, out, r), Catch::Contains("agentview image is 32x32"));
}

TEST_CASE("save_policy / load_policy: weights, normalizers, vocabulary; a bad file changes nothing", "[policies][io]") {
    const auto dir = std::filesystem::temp_directory_path() / "vlat_policy_test";
    std::filesystem::create_directories(dir);
    const std::string path = (dir / "policy.safetensors").string();
    auto p = make_policy(10);
    const auto d = sim::record_demos({sim::suite::spatial}, sim::demo_pool_begin, sim::demo_pool_begin + 1, false);
    p.action_norm = policies::normalizer(sim::action_stats(d), policies::norm_mode::mean_std);
    p.proprio_norm = policies::normalizer(sim::proprio_stats(d), policies::norm_mode::q01_q99);
    auto cfg = io::json::value::make_object();
    cfg.set("name", io::json::value::make_string("test"));
    policies::save_policy(path, p, cfg);

    policy_t q;  // no vocabulary yet: load_policy sizes it from the file
    const auto back = policies::load_policy(path, q);
    CHECK(back.find("name")->as_string() == "test");
    CHECK(q.tokenizer.to_string() == p.tokenizer.to_string());
    CHECK(q.action_norm.mode == policies::norm_mode::mean_std);
    CHECK(q.action_norm.mean == p.action_norm.mean);
    CHECK(q.proprio_norm.q99 == p.proprio_norm.q99);
    CHECK(q.backbone.text_embed.weight.value.span()[5] == p.backbone.text_embed.weight.value.span()[5]);
    CHECK(q.head.decoder.action_out_proj.weight.value[2 * 16 + 3] == p.head.decoder.action_out_proj.weight.value[2 * 16 + 3]);

    // Truncated file: rejected, q untouched.
    {
        std::ifstream in(path, std::ios::binary);
        std::vector<char> bytes((std::istreambuf_iterator<char>(in)), {});
        std::ofstream out((dir / "bad.safetensors").string(), std::ios::binary);
        out.write(bytes.data(), std::streamsize(bytes.size() - 100));
    }
    const float before = q.head.decoder.action_out_proj.weight.value[0];
    const auto vocab_before = q.tokenizer.size();
    REQUIRE_THROWS(policies::load_policy((dir / "bad.safetensors").string(), q));
    CHECK(q.head.decoder.action_out_proj.weight.value[0] == before);
    CHECK(q.tokenizer.size() == vocab_before);
    std::filesystem::remove_all(dir);
}
