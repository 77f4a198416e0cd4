// The sim rows of docs/errors.md, each triggered once: world, tasks, episodes, actions and the
// dataset reader throw vlat::error naming the index, the body, the level or the file offset.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "vlat/sim.hpp"

using namespace vlat;
using Catch::Contains;

TEST_CASE("errors: world, tasks and episodes name the index and the level", "[sim][errors]") {
    sim::world w;
    REQUIRE_THROWS_WITH(sim::get_task(sim::suite::spatial, 10), Contains("get_task: task index 10 out of range [0, 10) for libero_spatial"));
    REQUIRE_THROWS_WITH(sim::make_asset("teapot"), Contains("make_asset: unknown asset type 'teapot'"));
    const auto& task = sim::get_task(sim::suite::spatial, 0);
    REQUIRE_THROWS_WITH(sim::make_init_state(w, task, -1), Contains("make_init_state: negative init id -1"));
    REQUIRE_THROWS_WITH(sim::make_episode(w, task, 0, {sim::axis::camera, 6, 0}), Contains("make_episode: level 6 outside [0, 5]"));
    (void)sim::make_episode(w, task, 0, {});
    REQUIRE_THROWS_WITH(w.require("teapot_1"), Contains("world: no body named 'teapot_1'"));
    REQUIRE_THROWS_WITH(sim::rewrite(task, w, 0), Contains("rewrite: kind 0 outside [1, 5]"));
    REQUIRE_THROWS_WITH(sim::make_image(-1, 4), Contains("make_image: negative size -1x4"));
}

TEST_CASE("errors: a NaN action is rejected before it reaches the arm", "[sim][errors]") {
    sim::world w;
    (void)sim::make_episode(w, sim::get_task(sim::suite::spatial, 0), 0, {});
    const auto q = w.arm().q;
    sim::action a{0, 0, 0, 0, 0, 0, -1};
    a[2] = std::nanf("");
    REQUIRE_THROWS_WITH(w.step(a), Contains("scale_action: action[2] is NaN"));
    CHECK(w.arm().q == q);  // the world did not move
    CHECK(w.steps() == 0);
    a[2] = 5.f;  // out of range is clipped, not an error
    CHECK(w.step(a).action_clipped);
}

TEST_CASE("errors: the dataset reader names the offset", "[sim][errors]") {
    REQUIRE_THROWS_WITH(sim::parse_dataset(std::vector<std::uint8_t>(4)),
                        Contains("load_dataset: safetensors: file too small: 4 bytes, need at least 8"));
    std::vector<std::uint8_t> b(16);
    b[0] = 100;
    REQUIRE_THROWS_WITH(sim::parse_dataset(b), Contains("load_dataset: safetensors: header length 100 exceeds file size 16"));
    const std::string header = "[1]";
    std::vector<std::uint8_t> arr(8 + header.size());
    arr[0] = std::uint8_t(header.size());
    std::memcpy(arr.data() + 8, header.data(), header.size());
    REQUIRE_THROWS_WITH(sim::parse_dataset(arr), Contains("load_dataset: safetensors: header must be a JSON object, got array at byte 8"));
    const auto missing = (std::filesystem::temp_directory_path() / "vlat_errors_no_such_dataset.bin").string();
    REQUIRE_THROWS_WITH(sim::load_dataset(missing), Contains("load_dataset: " + missing + ": cannot open for reading"));
}
