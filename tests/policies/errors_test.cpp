// The policies rows of docs/errors.md, each triggered once: act / predict / loss_and_backward,
// the normalizer, the closed-loop runner and load_policy throw vlat::error naming what was wrong.
#include <catch2/catch.hpp>

#include <array>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "vlat/heads/regression.hpp"
#include "vlat/io/params.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/sim.hpp"

using namespace vlat;
using Catch::Contains;

namespace {

// The small configuration of policy_test.cpp: 64x64 frames in 16x16 patches, D = 16.
using bb_cfg = policies::backbone_config<16, 2, 32, 1, 20, 1, 1, true, false, gelu_erf, 64, 16, 8>;
using bb_t = policies::backbone<bb_cfg>;
using head_t = heads::regression_head<16, 4, 7, 16>;
using policy_t = policies::policy<bb_t, head_t>;

policy_t make_policy() {
    std::vector<std::string> corpus;
    for (int k = 0; k < sim::tasks_per_suite; ++k) corpus.push_back(sim::get_task(sim::suite::spatial, k).language);
    policy_t p{policies::word_tokenizer(corpus)};
    rng r(5);
    p.init(r);
    return p;
}

sim::observation blank_observation() {
    sim::observation obs;
    obs.agentview = sim::make_image(64, 64);
    obs.wrist = sim::make_image(64, 64);
    obs.language = sim::get_task(sim::suite::spatial, 0).language;
    return obs;
}

}  // namespace

TEST_CASE("errors: act, predict and loss_and_backward name the bad input", "[policies][errors]") {
    auto p = make_policy();
    rng r(1);
    policy_t::session s;
    auto obs = blank_observation();
    std::array<sim::action, policy_t::C> out{};
    std::array<sim::action, 3> short_out{};
    REQUIRE_THROWS_WITH(p.act(obs, s, short_out, r), Contains("policy::act: out holds 3 actions, the chunk has 4"));
    obs.agentview = sim::make_image(32, 32);
    REQUIRE_THROWS_WITH(p.act(obs, s, out, r), Contains("policy: agentview image is 32x32 (3072 bytes), the backbone takes 64x64 RGB"));
    obs = blank_observation();
    p.act(obs, s, out, r);  // valid input still works

    policy_t::batch b;
    b.resize(2);
    workspace ws;
    std::vector<float> chunk(2 * policy_t::C * policy_t::A);
    REQUIRE_THROWS_WITH(p.predict(b, {chunk.data(), policy_t::C}, ws, r), Contains("policy::predict: chunk has 4 rows, expected 8"));
    b.image.resize(10);
    REQUIRE_THROWS_WITH(p.loss_and_backward(b, ws, r), Contains("policy: batch image holds 10 floats, expected 2 x 12288"));
    b.resize(2);
    b.actions.resize(5);
    REQUIRE_THROWS_WITH(p.eval_loss(b, ws, r), Contains("policy: batch actions hold 5 floats, expected 2 x 4 x 7"));
    b.resize(2);
    b.text.resize(3);
    REQUIRE_THROWS_WITH(p.loss_and_backward(b, ws, r), Contains("policy: batch text holds 3 ids / 40 flags, expected 2 x 20"));
    policy_t::batch empty;
    REQUIRE_THROWS_WITH(p.loss_and_backward(empty, ws, r), Contains("policy: empty batch"));
}

TEST_CASE("errors: normalizer and closed-loop runner name dims and options", "[policies][errors]") {
    const auto n = policies::normalizer::identity(7);
    std::vector<float> x(10);
    REQUIRE_THROWS_WITH(n.normalize(std::span<float>(x)), Contains("normalizer::normalize: 10 values for 7 dims"));
    REQUIRE_THROWS_WITH(n.unnormalize(std::span<float>(x)), Contains("normalizer::unnormalize: 10 values for 7 dims"));
    REQUIRE_THROWS_WITH(policies::normalizer::from_json(io::json::parse(R"({"mode": "minmax"})"), "norm.json"),
                        Contains("norm.json: unknown mode 'minmax' (q01_q99 or mean_std)"));
    REQUIRE_THROWS_WITH(policies::normalizer::from_json(io::json::parse("[]"), "norm.json"), Contains("norm.json: expected a JSON object"));
    const auto p = make_policy();
    REQUIRE_THROWS_WITH((policies::policy_runner<policy_t>(p, {.replan_every = 5}, 1)),
                        Contains("policy_runner: replan_every 5 exceeds the chunk length 4"));
}

TEST_CASE("errors: load_policy names the file and leaves the policy unchanged", "[policies][errors]") {
    const auto dir = std::filesystem::temp_directory_path() / "vlat_errors_policies";
    std::filesystem::create_directories(dir);
    const std::string weights = (dir / "weights_only.safetensors").string();
    auto p = make_policy();
    io::save_params(weights, p);
    const auto values = [](policy_t& q) {
        std::vector<float> v;
        q.visit_params([&](std::string_view, auto& prm) { v.insert(v.end(), prm.value.begin(), prm.value.end()); });
        return v;
    };
    const auto before = values(p);
    REQUIRE_THROWS_WITH(policies::load_policy(weights, p), Contains(weights + ": not a policy checkpoint (metadata 'vocabulary' missing)"));
    REQUIRE_THROWS_WITH(policies::load_policy((dir / "missing.safetensors").string(), p), Contains("missing.safetensors: cannot open for reading"));
    CHECK(values(p) == before);
}
