// Loading into models by visit_params names: strict by default, partial loads reported, and a
// failed load changes nothing.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <limits>
#include <fstream>
#include <string>
#include <string_view>
#include <unistd.h>
#include <vector>

#include "vlat/core/param.hpp"
#include "vlat/io/params.hpp"

using Catch::Matchers::Contains;

namespace {

struct tiny_model {
    vlat::param<float, 3, 4> weight;
    vlat::param<float, 3> bias;
    vlat::dparam<float> table{std::vector<std::size_t>{2, 5}};
    // Non-const only, as most layers write it: save_params must still accept a const model.
    template <class F>
    void visit_params(F&& f) {
        f("0.weight", weight);
        f("0.bias", bias);
        f("emb.weight", table);
    }
};

void fill(tiny_model& m, float base) {
    for (std::size_t i = 0; i < m.weight.size(); ++i) m.weight.value[i] = base + float(i);
    for (std::size_t i = 0; i < m.bias.size(); ++i) m.bias.value[i] = base - float(i);
    for (std::size_t i = 0; i < m.table.size(); ++i) m.table.value[i] = base * 2 + float(i);
}

std::vector<float> flat(const tiny_model& m) {
    std::vector<float> out(m.weight.value.begin(), m.weight.value.end());
    out.insert(out.end(), m.bias.value.begin(), m.bias.value.end());
    out.insert(out.end(), m.table.value.begin(), m.table.value.end());
    return out;
}

std::string temp_path(const char* tag) {
    return std::string("/tmp/vlat_io_") + tag + "_" + std::to_string(::getpid()) + ".safetensors";
}

}  // namespace

TEST_CASE("params: save then load round-trips every parameter by name", "[io]") {
    tiny_model a, b;
    fill(a, 1.5f);
    const tiny_model& ca = a;
    const std::string path = temp_path("roundtrip");
    vlat::io::save_params(path, ca, {{"format", "pt"}});
    const auto report = vlat::io::load_params(path, b);
    CHECK(flat(b) == flat(a));
    CHECK(report.loaded == std::vector<std::string>{"0.weight", "0.bias", "emb.weight"});
    CHECK(report.missing.empty());
    CHECK(report.unexpected.empty());
    const auto v = vlat::io::safetensors_view::load(path);
    CHECK(v.metadata().at("format") == "pt");
    CHECK(v.entry("0.weight").shape_vector() == std::vector<std::size_t>{3, 4});
    std::remove(path.c_str());
}

TEST_CASE("params: strict load rejects missing, unexpected and mis-shaped tensors and changes nothing", "[io]") {
    tiny_model m;
    fill(m, 7.f);
    const auto before = flat(m);

    SECTION("mis-shaped names both shapes") {
        vlat::io::safetensors_writer w;
        std::vector<float> wt(12, 1.f), bs(3, 2.f), tb(10, 3.f);
        w.add("0.weight", {4, 3}, wt.data());  // transposed
        w.add("0.bias", {3}, bs.data());
        w.add("emb.weight", {2, 5}, tb.data());
        const auto v = vlat::io::safetensors_view::parse(w.serialize());
        CHECK_THROWS_WITH(vlat::io::load_params(v, m), Contains("'0.weight': file has F32 [4, 3], model expects F32 [3, 4]") &&
                                                           Contains("nothing was changed"));
        CHECK(flat(m) == before);  // 0.bias and emb.weight validated but were not written
    }
    SECTION("missing and unexpected") {
        vlat::io::safetensors_writer w;
        std::vector<float> wt(12, 1.f), bs(3, 2.f);
        w.add("0.weight", {3, 4}, wt.data());
        w.add("1.bias", {3}, bs.data());
        const auto v = vlat::io::safetensors_view::parse(w.serialize());
        try {
            vlat::io::load_params(v, m);
            FAIL("strict load accepted a file with missing tensors");
        } catch (const vlat::error& e) {
            const std::string msg = e.what();
            CHECK_THAT(msg, Contains("'0.bias' missing from file (model expects [3])"));
            CHECK_THAT(msg, Contains("'emb.weight' missing from file (model expects [2, 5])"));
            CHECK_THAT(msg, Contains("unexpected tensor '1.bias' F32 [3]"));
            CHECK_THAT(msg, Contains("3 problem(s)"));
        }
        CHECK(flat(m) == before);
    }
    SECTION("an unconvertible dtype is a problem, not a crash") {
        vlat::io::safetensors_writer w;
        std::vector<float> wt(12, 1.f), bs(3, 2.f), tb(10, 3.f);
        std::vector<unsigned char> f8(12, 0x38);
        w.add_raw("0.weight", vlat::io::dtype::F8_E4M3, {3, 4}, f8.data(), f8.size());
        w.add("0.bias", {3}, bs.data());
        w.add("emb.weight", {2, 5}, tb.data());
        const auto v = vlat::io::safetensors_view::parse(w.serialize());
        CHECK_THROWS_WITH(vlat::io::load_params(v, m), Contains("'0.weight': file has F8_E4M3 [3, 4], model expects F32 [3, 4] (dtype cannot be converted)"));
        CHECK(flat(m) == before);
    }
    SECTION("file errors carry the path") {
        const std::string path = temp_path("missingfile");
        CHECK_THROWS_WITH(vlat::io::load_params(path, m), Contains(path) && Contains("cannot open"));
    }
}

TEST_CASE("params: partial load reports loaded, missing, unexpected and skipped", "[io]") {
    tiny_model m;
    fill(m, 7.f);
    vlat::io::safetensors_writer w;
    std::vector<float> wt(12, 1.f), bs(5, 2.f), extra(2, 4.f);
    const std::uint16_t tb_bf16[10] = {0x3F80, 0x4000, 0x4040, 0x4080, 0x40A0, 0x40C0, 0x40E0, 0x4100, 0x4110, 0x4120};
    w.add("0.weight", {3, 4}, wt.data());
    w.add("0.bias", {5}, bs.data());
    w.add_raw("emb.weight", vlat::io::dtype::BF16, {2, 5}, tb_bf16, sizeof tb_bf16);
    w.add("head.weight", {2}, extra.data());
    const auto v = vlat::io::safetensors_view::parse(w.serialize());
    vlat::io::load_options opt;
    opt.strict = false;
    const auto r = vlat::io::load_params(v, m, opt);
    CHECK(r.loaded == std::vector<std::string>{"0.weight", "emb.weight"});
    CHECK(r.skipped == std::vector<std::string>{"0.bias"});
    CHECK(r.missing.empty());
    CHECK(r.unexpected == std::vector<std::string>{"head.weight"});
    CHECK(m.weight.value[5] == 1.f);
    CHECK(m.bias.value[1] == 7.f - 1.f);  // skipped: unchanged
    CHECK(m.table.value[9] == 10.f);      // BF16 converted
}

TEST_CASE("params: a prefix loads a sub-module out of a larger file", "[io]") {
    tiny_model src, dst;
    fill(src, -3.f);
    vlat::io::safetensors_writer w;
    vlat::io::detail::add_params(w, src, "policy.backbone.");
    std::vector<float> other(4, 1.f);
    w.add("policy.head.weight", {4}, other.data());
    const auto v = vlat::io::safetensors_view::parse(w.serialize());
    vlat::io::load_options opt;
    opt.prefix = "policy.backbone.";
    const auto r = vlat::io::load_params(v, dst, opt);
    CHECK(flat(dst) == flat(src));
    CHECK(r.unexpected.empty());  // tensors outside the prefix are not this module's business
    CHECK(r.loaded.front() == "policy.backbone.0.weight");
}

TEST_CASE("params: sharded checkpoints load through model.safetensors.index.json", "[io]") {
    tiny_model src, dst;
    fill(src, 2.f);
    const std::string dir = "/tmp";
    const std::string tag = "vlat_shard_" + std::to_string(::getpid());
    const std::string s1 = tag + "-00001-of-00002.safetensors", s2 = tag + "-00002-of-00002.safetensors";
    {
        vlat::io::safetensors_writer a, b;
        a.add("0.weight", {3, 4}, src.weight.value.data());
        a.add("0.bias", {3}, src.bias.value.data());
        b.add("emb.weight", {2, 5}, src.table.value.data());
        a.write(dir + "/" + s1);
        b.write(dir + "/" + s2);
    }
    const std::string index = dir + "/" + tag + ".index.json";
    auto write_index = [&](const std::string& text) { std::ofstream(index) << text; };
    write_index(R"({"metadata":{"total_size":100},"weight_map":{"0.weight":")" + s1 + R"(","0.bias":")" + s1 +
                R"(","emb.weight":")" + s2 + R"("}})");
    const auto r = vlat::io::load_sharded_params(index, dst);
    CHECK(r.loaded.size() == 3);
    CHECK(flat(dst) == flat(src));

    tiny_model untouched;
    fill(untouched, -1.f);
    const auto before = flat(untouched);
    write_index(R"({"weight_map":{"0.weight":")" + s1 + R"(","0.bias":")" + s2 + R"(","emb.weight":")" + s2 + R"("}})");
    CHECK_THROWS_WITH(vlat::io::load_sharded_params(index, untouched), Contains("tensor '0.bias' of " + s1 + " is listed under " + s2));
    write_index(R"({"weight_map":{"0.weight":"../etc/passwd"}})");
    CHECK_THROWS_WITH(vlat::io::load_sharded_params(index, untouched), Contains("is not a plain file name"));
    write_index(R"({"weight_map":{"0.weight":")" + s1 + R"(","0.bias":")" + s1 + R"("}})");
    CHECK_THROWS_WITH(vlat::io::load_sharded_params(index, untouched), Contains("'emb.weight' missing from file"));
    write_index(R"({"weight_map": 3})");
    CHECK_THROWS_WITH(vlat::io::load_sharded_params(index, untouched), Contains("expected an object with a \"weight_map\" object"));
    CHECK(flat(untouched) == before);
    std::remove((dir + "/" + s1).c_str());
    std::remove((dir + "/" + s2).c_str());
    std::remove(index.c_str());
}

TEST_CASE("params: a NaN or Inf value is refused naming file, tensor and index, unless allowed", "[io]") {
    const std::string path = "/tmp/vlat_io_params_nonfinite_" + std::to_string(::getpid()) + ".safetensors";
    tiny_model src;
    fill(src, 1.f);
    src.bias.value[2] = std::numeric_limits<float>::quiet_NaN();
    src.table.value[7] = -std::numeric_limits<float>::infinity();
    vlat::io::save_params(path, src);

    tiny_model dst;
    fill(dst, 5.f);
    const auto before = flat(dst);
    REQUIRE_THROWS_WITH(vlat::io::load_params(path, dst),
                        Contains(path + ": load: 2 problem(s), nothing was changed:\n"
                                        "  '0.bias': element 2 of [3] is NaN (load_options::allow_non_finite loads it anyway)\n"
                                        "  'emb.weight': element 7 of [2, 5] is -Inf (load_options::allow_non_finite loads it anyway)"));
    CHECK(flat(dst) == before);
    // The checkpoint reader shares the check.
    REQUIRE_THROWS_WITH(vlat::io::load_params(vlat::io::safetensors_view::load(path), dst), Contains("'0.bias': element 2 of [3] is NaN"));

    // Non-strict: the finite tensors load, the others are skipped and reported.
    vlat::io::load_options lenient;
    lenient.strict = false;
    const auto r = vlat::io::load_params(path, dst, lenient);
    CHECK(r.loaded == std::vector<std::string>{"0.weight"});
    CHECK(r.skipped == std::vector<std::string>{"0.bias", "emb.weight"});
    CHECK(dst.bias.value[2] == before[12 + 2]);

    // Opt-out: loaded as they are.
    vlat::io::load_options allow;
    allow.allow_non_finite = true;
    vlat::io::load_params(path, dst, allow);
    CHECK(std::isnan(dst.bias.value[2]));
    CHECK(std::isinf(dst.table.value[7]));
    std::remove(path.c_str());
}
