// safetensors reader: every malformed case of the format reference is rejected with a message
// naming the problem; the valid edge cases are accepted; the writer's files round-trip.
#include <catch2/catch.hpp>

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "vlat/io/safetensors.hpp"

using Catch::Matchers::Contains;
using vlat::io::dtype;
using vlat::io::safetensors_view;

namespace {

// 8-byte little-endian length + header text + data bytes.
std::vector<std::byte> make_file(const std::string& header, std::size_t data_bytes = 0, std::uint64_t declared = ~0ull) {
    const std::uint64_t n = declared == ~0ull ? header.size() : declared;
    std::vector<std::byte> out(8 + header.size() + data_bytes);
    for (int i = 0; i < 8; ++i) out[std::size_t(i)] = std::byte((n >> (8 * i)) & 0xFF);
    std::memcpy(out.data() + 8, header.data(), header.size());
    for (std::size_t i = 0; i < data_bytes; ++i) out[8 + header.size() + i] = std::byte(i & 0xFF);
    return out;
}

std::string parse_error(const std::vector<std::byte>& bytes) {
    try {
        (void)safetensors_view::parse(bytes);
    } catch (const vlat::error& e) {
        return e.what();
    }
    return "<accepted>";
}

}  // namespace

TEST_CASE("safetensors: malformed files are rejected with a message naming the problem", "[io]") {
    struct bad_case {
        const char* what;
        std::vector<std::byte> bytes;
        const char* message;
    };
    const std::string t1 = R"("a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]})";
    std::string bad_utf8 = "{\"a\xC3\x28\":{}}";
    std::string nul_hdr = std::string("{}") + '\0' + "xyz";
    std::vector<bad_case> cases = {
        {"file < 8 bytes", std::vector<std::byte>(5), "file too small: 5 bytes, need at least 8"},
        {"N above the cap", make_file("{}", 0, 100'000'001), "header length 100000001 exceeds limit 100000000"},
        {"8+N beyond the file", make_file("{}", 0, 64), "header length 64 exceeds file size 10"},
        {"N = 2^64-1 (overflow)", make_file("{}", 0, ~0ull - 1), "exceeds limit"},
        {"empty header", make_file("", 0), "empty header"},
        {"invalid UTF-8", make_file(bad_utf8), "header is not valid UTF-8 at byte 11"},
        {"overlong UTF-8", make_file("{\"\xC0\xAF\":1}"), "not valid UTF-8 at byte 10"},
        {"UTF-8 surrogate", make_file("{\"\xED\xA0\x80\":1}"), "not valid UTF-8 at byte 10"},
        {"NUL byte", make_file(nul_hdr), "NUL byte in header at byte 10"},
        {"not JSON", make_file("{x}"), "invalid JSON in safetensors header: expected a string key at byte 9"},
        {"trailing garbage", make_file("{} x"), "trailing characters after the top-level value at byte 11"},
        {"truncated JSON", make_file("{\"a\":"), "unexpected end of input"},
        {"top level array", make_file("[]"), "header must be a JSON object, got array"},
        {"top level number", make_file("1"), "header must be a JSON object, got number"},
        {"duplicate tensor", make_file("{" + t1 + "," + t1 + "}", 8), "duplicate key 'a' at byte"},
        {"duplicate __metadata__", make_file(R"({"__metadata__":{},"__metadata__":{}})"), "duplicate key '__metadata__'"},
        {"duplicate metadata key", make_file(R"({"__metadata__":{"k":"1","k":"2"}})"), "duplicate key 'k'"},
        {"metadata not an object", make_file(R"({"__metadata__":"x"})"), "__metadata__ (header byte 24) must be an object of strings"},
        {"metadata value not a string", make_file(R"({"__metadata__":{"unquoted_int":0}})"), "__metadata__['unquoted_int'] (header byte 40) must be a string, got number"},
        {"entry not an object", make_file(R"({"a":[1]})"), "tensor 'a' (header byte 13): entry must be an object, got array"},
        {"missing dtype", make_file(R"({"a":{"shape":[],"data_offsets":[0,4]}})", 4), "tensor 'a' (header byte 13): missing \"dtype\""},
        {"missing shape", make_file(R"({"a":{"dtype":"F32","data_offsets":[0,4]}})", 4), "missing \"shape\""},
        {"missing data_offsets", make_file(R"({"a":{"dtype":"F32","shape":[]}})", 4), "missing \"data_offsets\""},
        {"unknown dtype", make_file(R"({"a":{"dtype":"F33","shape":[],"data_offsets":[0,4]}})", 4), "tensor 'a' (header byte 13): unknown dtype 'F33'"},
        {"dtype case", make_file(R"({"a":{"dtype":"f32","shape":[],"data_offsets":[0,4]}})", 4), "unknown dtype 'f32'"},
        {"dtype not a string", make_file(R"({"a":{"dtype":32,"shape":[],"data_offsets":[0,4]}})", 4), "dtype must be a string"},
        {"negative dim", make_file(R"({"a":{"dtype":"F32","shape":[1,-2],"data_offsets":[0,4]}})", 4), "shape[1] must be a non-negative integer, got -2"},
        {"fractional dim", make_file(R"({"a":{"dtype":"F32","shape":[2.0],"data_offsets":[0,8]}})", 8), "shape[0] must be a non-negative integer, got 2.0"},
        {"exponent dim", make_file(R"({"a":{"dtype":"F32","shape":[1e1],"data_offsets":[0,40]}})", 40), "shape[0] must be a non-negative integer, got 1e1"},
        {"dim above 2^64", make_file(R"({"a":{"dtype":"F32","shape":[18446744073709551616],"data_offsets":[0,4]}})", 4), "shape[0] must be a non-negative integer"},
        {"shape not an array", make_file(R"({"a":{"dtype":"F32","shape":3,"data_offsets":[0,4]}})", 4), "shape must be an array"},
        {"data_offsets of 3", make_file(R"({"a":{"dtype":"F32","shape":[],"data_offsets":[0,4,8]}})", 4), "data_offsets must be [begin, end]"},
        {"data_offsets negative", make_file(R"({"a":{"dtype":"F32","shape":[],"data_offsets":[-1,4]}})", 4), "data_offsets must be [begin, end]"},
        {"end < begin", make_file(R"({"a":{"dtype":"U8","shape":[0],"data_offsets":[4,0]}})", 4), "tensor 'a' (header byte 13): data_offsets end 0 < begin 4"},
        {"element count overflow", make_file(R"({"a":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,4]}})", 4), "element count of shape [4294967296, 4294967296] x F32 overflows"},
        {"bit count overflow", make_file(R"({"a":{"dtype":"F64","shape":[2305843009213693952,2],"data_offsets":[0,4]}})", 4), "overflows"},
        {"sub-byte dtype", make_file(R"({"a":{"dtype":"F4","shape":[3],"data_offsets":[0,1]}})", 1), "F4 x 3 elements is not a whole number of bytes"},
        {"byte count mismatch", make_file(R"({"a":{"dtype":"F32","shape":[2,2],"data_offsets":[0,4]}})", 4), "shape [2, 2] F32 needs 16 bytes, data_offsets [0, 4] give 4"},
        {"overlap", make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", 8), "tensor 'b': data_offsets begin 4, expected 8 (overlaps the previous tensor)"},
        {"hole", make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[8,12]}})", 12), "tensor 'b': data_offsets begin 8, expected 4 (hole in the data section)"},
        {"first not at 0", make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", 8), "tensor 'a': data_offsets begin 4, expected 0"},
        {"identical duplicate aliases", make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", 4), "tensor 'b': data_offsets begin 0, expected 4 (overlaps"},
        {"trailing data", make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", 6), "data section is 6 bytes but tensors cover 4 (trailing data from byte"},
        {"truncated data", make_file(R"({"a":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}})", 10), "file truncated: tensors need 16 data bytes"},
        {"trailing bytes, no tensors", make_file("{}", 3), "data section is 3 bytes but tensors cover 0"},
        {"nesting too deep", make_file(R"({"a":{"shape":[[1]]}})"), "nesting too deep (limit 3)"},
        {"NUL escape in a name", make_file(R"({"a\u0000b":{"dtype":"F32","shape":[],"data_offsets":[0,4]}})", 4), "\\u0000 (NUL) in string at byte 11"},
        {"lone surrogate", make_file(R"({"\ud800":{}})"), "high surrogate not followed by a low surrogate"},
        {"raw control char", make_file("{\"a\tb\":1}"), "raw control character"},
        {"leading zero", make_file(R"({"a":{"dtype":"F32","shape":[01],"data_offsets":[0,4]}})", 4), "leading zero"},
        {"single quotes", make_file("{'a':1}"), "expected a string key"},
        {"trailing comma", make_file(R"({"__metadata__":{},})"), "expected a string key"},
    };
    for (const auto& c : cases) {
        INFO("case: " << c.what);
        const std::string msg = parse_error(c.bytes);
        CHECK_THAT(msg, Contains(c.message));
        CHECK_THAT(msg, Contains("safetensors:"));
    }
}

TEST_CASE("safetensors: accepted edge cases", "[io]") {
    SECTION("empty header object, no data") {
        auto v = safetensors_view::parse(make_file("{}"));
        CHECK(v.entries().empty());
        CHECK(v.metadata().empty());
    }
    SECTION("metadata only") {
        auto v = safetensors_view::parse(make_file(R"({"__metadata__":{"format":"pt","a\u00e9\ud83d\ude00":"x\"y"}})"));
        CHECK(v.metadata().at("format") == "pt");
        CHECK(v.metadata().at("a\xC3\xA9\xF0\x9F\x98\x80") == "x\"y");
    }
    SECTION("leading and trailing whitespace, header length not a multiple of 8") {
        auto v = safetensors_view::parse(make_file(" \t\r\n{\"a\":{\"dtype\":\"U8\",\"shape\":[3],\"data_offsets\":[0,3]}} \n\t\r", 3));
        CHECK(v.entry("a").shape_vector() == std::vector<std::size_t>{3});
        CHECK(v.to_f32("a") == std::vector<float>{0.f, 1.f, 2.f});
    }
    SECTION("scalar shape [] holds one element") {
        auto v = safetensors_view::parse(make_file(R"({"s":{"dtype":"F64","shape":[],"data_offsets":[0,8]}})", 8));
        CHECK(v.entry("s").numel() == 1);
        CHECK(v.to_f32("s").size() == 1);
    }
    SECTION("zero-size tensors may share an offset, in any order, with unknown extra fields") {
        auto v = safetensors_view::parse(make_file(
            R"({"z2":{"dtype":"F32","shape":[0,5],"data_offsets":[4,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4],"foo":{"x":1}},)"
            R"("z1":{"dtype":"BF16","shape":[3,0],"data_offsets":[4,4]},"z0":{"dtype":"I8","shape":[0],"data_offsets":[0,0]}})",
            4));
        CHECK(v.entries().size() == 4);
        CHECK(v.entries()[0].name == "z2");  // header order kept
        CHECK(v.to_f32("z1").empty());
        CHECK(v.contains("z0"));
        CHECK_FALSE(v.contains("zz"));
    }
    SECTION("the empty string is a valid tensor name") {
        auto v = safetensors_view::parse(make_file(R"({"":{"dtype":"I32","shape":[1],"data_offsets":[0,4]}})", 4));
        CHECK(v.contains(""));
    }
    SECTION("sub-byte dtypes with a whole number of bytes parse (values not convertible)") {
        auto v = safetensors_view::parse(make_file(R"({"q":{"dtype":"F4","shape":[2,2],"data_offsets":[0,2]}})", 2));
        CHECK(v.entry("q").dt == dtype::F4);
        CHECK_THROWS_WITH(v.to_f32("q"), Contains("tensor 'q': dtype F4 not supported by to_f32"));
    }
    SECTION("unaligned data is read correctly") {
        // header of 57 bytes: data starts at file offset 65, misaligned for floats.
        const float vals[2] = {1.5f, -2.25f};
        std::string h = R"({"p":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
        h += std::string(57 - h.size(), ' ');
        auto bytes = make_file(h, 8);
        std::memcpy(bytes.data() + 8 + h.size(), vals, 8);
        auto v = safetensors_view::parse(bytes);
        CHECK(v.data_offset() % 4 != 0);
        CHECK(v.to_f32("p") == std::vector<float>{1.5f, -2.25f});
    }
}

TEST_CASE("safetensors: lookups of missing names and bad destinations name the tensor", "[io]") {
    auto v = safetensors_view::parse(make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", 8));
    CHECK_THROWS_WITH(v.entry("b"), Contains("tensor 'b' not found (file has 1 tensors)"));
    CHECK_THROWS_WITH(v.to_f32("b"), Contains("tensor 'b' not found"));
    std::vector<float> small(1);
    CHECK_THROWS_WITH(v.to_f32("a", small), Contains("tensor 'a' has 2 elements, destination holds 1"));
}

TEST_CASE("safetensors: writer output round-trips and follows the reference layout", "[io]") {
    vlat::io::safetensors_writer w;
    std::vector<float> a(12), b(3), c;
    for (std::size_t i = 0; i < a.size(); ++i) a[i] = float(i) * 0.5f - 2.f;
    b = {1e-30f, -0.f, 3.4e38f};
    const std::uint16_t h[2] = {0x3C00, 0xC000};  // F16 1.0, -2.0
    w.add("layer.weight", {3, 4}, a.data());
    w.add("layer.bias", {3}, b.data());
    w.add("empty", {0, 7}, c.data());
    w.add_raw("half", dtype::F16, {2}, h, sizeof h);
    w.set_metadata("format", "pt");
    w.set_metadata("config", R"({"d":4,"name":"t\u00e9"})");
    CHECK_THROWS_WITH(w.add("layer.bias", {1}, b.data()), Contains("duplicate tensor 'layer.bias'"));
    CHECK_THROWS_WITH(w.add("__metadata__", {1}, b.data()), Contains("reserved"));
    CHECK_THROWS_WITH(w.add_raw("x", dtype::F16, {3}, h, 4), Contains("needs 6 bytes, got 4"));

    const auto bytes = w.serialize();
    auto v = safetensors_view::parse(bytes);
    CHECK(v.header_bytes() % 8 == 0);
    CHECK(v.entries().size() == 4);
    CHECK(v.to_f32("layer.weight") == a);
    const auto bb = v.to_f32("layer.bias");
    REQUIRE(bb.size() == 3);
    CHECK(std::memcmp(bb.data(), b.data(), 12) == 0);  // bit-exact, including -0
    CHECK(v.entry("empty").shape_vector() == std::vector<std::size_t>{0, 7});
    CHECK(v.to_f32("half") == std::vector<float>{1.f, -2.f});
    CHECK(v.metadata().at("config") == R"({"d":4,"name":"t\u00e9"})");
    // Sorted by element size then name: F32 tensors (empty, layer.bias, layer.weight), then F16;
    // every tensor aligned to its element size relative to the file start.
    CHECK(v.entry("empty").begin == 0);
    CHECK(v.entry("layer.bias").begin == 0);
    CHECK(v.entry("layer.weight").begin == 12);
    CHECK(v.entry("half").begin == 60);
    for (const auto& e : v.entries()) CHECK((v.data_offset() + e.begin) % (vlat::io::dtype_bits(e.dt) / 8) == 0);
}

TEST_CASE("safetensors: a header with 20,000 tensors parses (duplicate detection is not quadratic)", "[io]") {
    std::string h = "{";
    for (int i = 0; i < 20000; ++i) {
        if (i) h += ',';
        h += "\"t" + std::to_string(i) + "\":{\"dtype\":\"F32\",\"shape\":[0],\"data_offsets\":[0,0]}";
    }
    h += '}';
    const auto v = safetensors_view::parse(make_file(h));
    CHECK(v.entries().size() == 20000);
    CHECK(v.contains("t19999"));
    h.insert(h.size() - 1, ",\"t17\":{\"dtype\":\"F32\",\"shape\":[0],\"data_offsets\":[0,0]}");
    CHECK_THROWS_WITH(safetensors_view::parse(make_file(h)), Contains("duplicate key 't17'"));
}

TEST_CASE("safetensors_writer: duplicate names among many tensors; a refused tensor does not reserve its name", "[io]") {
    vlat::io::safetensors_writer w;
    const float x = 1.f;
    constexpr int n = 20000;
    for (int i = 0; i < n; ++i) w.add("blocks." + std::to_string(i) + ".w", {1}, &x);
    CHECK_THROWS_WITH(w.add("blocks.0.w", {1}, &x), Contains("safetensors_writer: duplicate tensor 'blocks.0.w'"));
    CHECK_THROWS_WITH(w.add_raw("blocks.19999.w", dtype::F32, {1}, &x, 4), Contains("safetensors_writer: duplicate tensor 'blocks.19999.w'"));
    CHECK_THROWS_WITH(w.add_raw("late", dtype::F32, {2}, &x, 4), Contains("needs 8 bytes, got 4"));
    CHECK_NOTHROW(w.add("late", {1}, &x));  // refused above, so the name is still free
    CHECK_THROWS_WITH(w.add("late", {1}, &x), Contains("duplicate tensor 'late'"));
    vlat::io::safetensors_writer copy = w;  // the copy keeps the index
    CHECK_THROWS_WITH(copy.add("blocks.7.w", {1}, &x), Contains("duplicate tensor 'blocks.7.w'"));
    CHECK(copy.size() == std::size_t(n) + 1);
    CHECK(safetensors_view::parse(w.serialize()).entries().size() == std::size_t(n) + 1);
}
