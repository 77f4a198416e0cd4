#include <catch2/catch.hpp>

#include <cstdio>
#include <fstream>
#include <string>

#include "vlat/sim/dataset.hpp"
#include "vlat/sim/eval.hpp"

using namespace vlat::sim;

namespace {
std::string tmp_path(const char* name) { return std::string("/tmp/vlat_sim_") + name + ".safetensors"; }
std::vector<std::uint8_t> read_all(const std::string& p) {
    std::ifstream f(p, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}
}  // namespace

TEST_CASE("dataset: save/load round trip with images, proprio, actions, language", "[sim][dataset]") {
    visual_settings vs;
    vs.width = vs.height = 32;
    dataset d = record_demos({suite::goal}, demo_pool_begin, demo_pool_begin + 1, true, vs);
    d.episodes.resize(3);
    REQUIRE(d.episodes[0].agentview.size() == d.episodes[0].actions.size());
    const std::string p = tmp_path("roundtrip");
    save_dataset(d, p);
    const dataset r = load_dataset(p);
    REQUIRE(r.episodes.size() == 3);
    for (std::size_t e = 0; e < 3; ++e) {
        CHECK(r.episodes[e].language == d.episodes[e].language);
        CHECK(r.episodes[e].task == d.episodes[e].task);
        CHECK(r.episodes[e].init_id == d.episodes[e].init_id);
        CHECK(r.episodes[e].success == d.episodes[e].success);
        CHECK(r.episodes[e].actions == d.episodes[e].actions);
        CHECK(r.episodes[e].proprio == d.episodes[e].proprio);
        REQUIRE(r.episodes[e].wrist.size() == d.episodes[e].wrist.size());
        CHECK(r.episodes[e].wrist.back().pixels == d.episodes[e].wrist.back().pixels);
        CHECK(r.episodes[e].agentview.front().pixels == d.episodes[e].agentview.front().pixels);
    }
    // The file is safetensors: header length, JSON header, padded to 8, data to the end.
    const auto buf = read_all(p);
    std::uint64_t hl = 0;
    std::memcpy(&hl, buf.data(), 8);
    CHECK(hl % 8 == 0);
    CHECK(buf[8] == '{');
    const std::string header(buf.begin() + 8, buf.begin() + 8 + static_cast<std::ptrdiff_t>(hl));
    CHECK(header.find("\"images.agentview\":{\"dtype\":\"U8\",\"shape\":[") != std::string::npos);
    std::remove(p.c_str());
}

TEST_CASE("dataset: malformed files are rejected with the offset", "[sim][dataset]") {
    dataset d = record_demos({suite::object}, demo_pool_begin, demo_pool_begin + 1, false);
    d.episodes.resize(2);
    const std::string p = tmp_path("bad");
    save_dataset(d, p);
    const auto good = read_all(p);
    std::remove(p.c_str());
    CHECK_NOTHROW(parse_dataset(good));
    {
        auto b = good;
        b.resize(5);
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("shorter than the 8-byte header length at offset 0"));
    }
    {
        auto b = good;
        b.pop_back();
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("but the file has"));
    }
    {
        auto b = good;
        b[0] = 0xff;
        b[1] = 0xff;
        b[2] = 0xff;
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("at offset 0"));
    }
    {
        auto b = good;
        b[9] = '[';  // JSON header no longer an object
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("file offset"));
    }
    {
        // Shift one tensor's end offset: sizes no longer match the shape.
        std::string s(good.begin(), good.end());
        const auto pos = s.find("\"actions\":{\"dtype\":\"F32\",\"shape\":[");
        REQUIRE(pos != std::string::npos);
        const auto sh = s.find("F32", pos);
        s.replace(sh, 3, "I32");  // same size, wrong dtype for actions
        CHECK_THROWS_WITH(parse_dataset(std::vector<std::uint8_t>(s.begin(), s.end())), Catch::Contains("tensor 'actions' must be F32"));
    }
    CHECK_THROWS_WITH(load_dataset("/nonexistent/x.safetensors"), Catch::Contains("cannot open"));
}

TEST_CASE("normalization statistics: mean/std, q01/q99, gripper left unnormalized", "[sim][dataset]") {
    // 101 steps with action dim 0 = 0, 0.01, ..., 1: q01 = 0.01, q99 = 0.99 (linear interpolation),
    // mean 0.5, population std sqrt((101^2 - 1)/12) * 0.01.
    dataset d;
    episode_record e;
    for (int t = 0; t <= 100; ++t) {
        e.actions.push_back({float(t) * 0.01f, 0, 0, 0, 0, 0, t % 2 ? 1.f : -1.f});
        e.proprio.push_back({});
    }
    d.episodes.push_back(e);
    const dim_stats s = action_stats(d);
    CHECK(s.mean[0] == Approx(0.5).margin(1e-6));
    CHECK(s.std[0] == Approx(std::sqrt((101.0 * 101.0 - 1) / 12.0) * 0.01).margin(1e-5));
    CHECK(s.q01[0] == Approx(0.01).margin(1e-6));
    CHECK(s.q99[0] == Approx(0.99).margin(1e-6));
    CHECK_FALSE(s.mask[6]);
    CHECK(normalize_q99(0.5f, s, 0) == Approx(0.0).margin(1e-5));
    CHECK(normalize_q99(0.99f, s, 0) == Approx(1.0).margin(1e-5));
    CHECK(normalize_q99(2.0f, s, 0) == Approx(1.0));
    CHECK(normalize_q99(-1.f, s, 6) == -1.f);  // gripper passes through
    CHECK(unnormalize_q99(normalize_q99(0.3f, s, 0), s, 0) == Approx(0.3).margin(1e-5));
    CHECK(is_noop({0, 0, 0, 0, 0, 0, -1}, nullptr));
    const action prev{0, 0, 0, 0, 0, 0, -1};
    CHECK_FALSE(is_noop({0, 0, 0, 0, 0, 0, 1}, &prev));  // a gripper change is not a no-op
}
