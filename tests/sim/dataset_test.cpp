#include <catch2/catch.hpp>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "support/corpus.hpp"
#include "vlat/io/safetensors.hpp"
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
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("load_dataset: safetensors: file too small: 5 bytes"));
    }
    {
        auto b = good;
        b.pop_back();
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("file truncated: tensors need"));
    }
    {
        auto b = good;
        b[0] = 0xff;
        b[1] = 0xff;
        b[2] = 0xff;
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("header length 16777215 exceeds file size"));
    }
    {
        auto b = good;
        b[9] = '[';  // JSON header no longer an object
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("at byte"));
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
    CHECK_THROWS_WITH(load_dataset("/nonexistent/x.safetensors"), Catch::Contains("load_dataset: /nonexistent/x.safetensors: cannot open"));
}

namespace {
// The bytes of a safetensors file whose header is `header` (padded to 8) followed by `data`.
std::vector<std::uint8_t> raw_file(std::string header, const std::vector<std::uint8_t>& data) {
    while (header.size() % 8) header += ' ';
    std::vector<std::uint8_t> out(8 + header.size() + data.size());
    const std::uint64_t n = header.size();
    std::memcpy(out.data(), &n, 8);
    std::memcpy(out.data() + 8, header.data(), header.size());
    if (!data.empty()) std::memcpy(out.data() + 8 + header.size(), data.data(), data.size());
    return out;
}
}  // namespace

TEST_CASE("dataset: one rule set with every other safetensors file (io::safetensors_view)", "[sim][dataset]") {
    using vlat::io::dtype;
    // Zero steps in the reference layout (tensors by element size, then name): the empty proprio
    // shares its offset with episode_success, which a walk sorted by (begin, name) called a hole.
    {
        vlat::io::safetensors_writer w;
        w.set_metadata("format", "vlat.sim.dataset");
        w.set_metadata("version", "1");
        const std::int64_t zero = 0;
        const std::int32_t task[2] = {2, 3}, init = 7;
        const std::uint8_t succ = 0;
        w.add_raw("actions", dtype::F32, {0, 7}, nullptr, 0);
        w.add_raw("proprio", dtype::F32, {0, 8}, nullptr, 0);
        w.add_raw("episode_ends", dtype::I64, {1}, &zero, 8);
        w.add_raw("language_ends", dtype::I64, {1}, &zero, 8);
        w.add_raw("episode_task", dtype::I32, {1, 2}, task, 8);
        w.add_raw("episode_init", dtype::I32, {1}, &init, 4);
        w.add_raw("episode_success", dtype::U8, {1}, &succ, 1);
        w.add_raw("language_bytes", dtype::U8, {0}, nullptr, 0);
        const auto bytes = w.serialize();
        const dataset d = parse_dataset(bytes);
        REQUIRE(d.episodes.size() == 1);
        CHECK(d.episodes[0].actions.empty());
        CHECK(d.episodes[0].task == 3);
        CHECK(d.episodes[0].init_id == 7);
    }
    dataset d = record_demos({suite::object}, demo_pool_begin, demo_pool_begin + 1, false);
    d.episodes.resize(1);
    const auto good = serialize_dataset(d);
    std::uint64_t hl = 0;
    std::memcpy(&hl, good.data(), 8);
    const std::string header(good.begin() + 8, good.begin() + 8 + std::ptrdiff_t(hl));
    const std::vector<std::uint8_t> data(good.begin() + 8 + std::ptrdiff_t(hl), good.end());
    // JSON escapes in the header are JSON: "\u0061" is "a".
    {
        std::string h = header;
        const auto at = h.find("vlat.sim.dataset");
        REQUIRE(at != std::string::npos);
        h.replace(at, std::string("vlat.sim.dataset").size(), "vlat.sim.d\\u0061taset");
        const dataset r = parse_dataset(raw_file(h.substr(0, h.find_last_not_of(' ') + 1), data));
        REQUIRE(r.episodes.size() == 1);
        CHECK(r.episodes[0].actions == d.episodes[0].actions);
    }
    // A shape that is not an array is an error, whichever tensor has it.
    {
        std::string h = header.substr(0, header.find_last_not_of(' ') + 1);
        h.pop_back();  // the closing brace
        h += ",\"zz_extra\":{\"dtype\":\"U8\",\"shape\":\"\",\"data_offsets\":[" + std::to_string(data.size()) + "," +
             std::to_string(data.size() + 1) + "]}}";
        auto more = data;
        more.push_back(0);
        CHECK_THROWS_WITH(parse_dataset(raw_file(h, more)), Catch::Contains("tensor 'zz_extra'") && Catch::Contains("shape must be an array"));
    }
    // An instruction that is not UTF-8 is rejected at its byte.
    {
        const vlat::io::safetensors_view v = vlat::io::safetensors_view::parse(std::vector<std::byte>(
            reinterpret_cast<const std::byte*>(good.data()), reinterpret_cast<const std::byte*>(good.data()) + good.size()));
        const std::size_t off = v.data_offset() + v.entry("language_bytes").begin + 2;
        auto b = good;
        b[off] = 0xff;
        CHECK_THROWS_WITH(parse_dataset(b), Catch::Contains("episode 0's instruction is not valid UTF-8 at file offset " + std::to_string(off)));
        dataset bad = d;
        bad.episodes[0].language[2] = char(0xff);
        CHECK_THROWS_WITH(serialize_dataset(bad), Catch::Contains("save_dataset: episode 0's instruction is not valid UTF-8"));
    }
}

TEST_CASE("dataset fuzz corpus: bad_* rejected, ok_* accepted", "[sim][dataset]") {
    const auto n = vlat::test::check_corpus("dataset", [](std::vector<std::byte> b) { (void)parse_dataset(std::move(b)); });
    CHECK(n.ok >= 8);
    CHECK(n.bad >= 48);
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
