// The io rows of docs/errors.md, each triggered once: the reader or writer throws vlat::error and
// the message names the file, the tensor, the key or the byte offset.
#include <catch2/catch.hpp>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "vlat/io.hpp"
#include "vlat/layers/linear.hpp"

using namespace vlat;
using Catch::Contains;

namespace {

std::vector<std::byte> file_bytes(const std::string& header, std::size_t data_bytes) {
    std::vector<std::byte> out(8 + header.size() + data_bytes);
    const std::uint64_t n = header.size();
    for (int i = 0; i < 8; ++i) out[std::size_t(i)] = std::byte((n >> (8 * i)) & 0xFF);
    std::memcpy(out.data() + 8, header.data(), header.size());
    return out;
}

std::string temp_path(const char* name) {
    const auto dir = std::filesystem::temp_directory_path() / "vlat_errors_io";
    std::filesystem::create_directories(dir);
    return (dir / name).string();
}

}  // namespace

TEST_CASE("errors: safetensors reader names the problem and the byte", "[io][errors]") {
    using io::safetensors_view;
    REQUIRE_THROWS_WITH(safetensors_view::parse(std::vector<std::byte>(5)), Contains("safetensors: file too small: 5 bytes, need at least 8"));
    auto b = file_bytes("{}", 0);
    b[0] = std::byte(200);
    REQUIRE_THROWS_WITH(safetensors_view::parse(b), Contains("safetensors: header length 200 exceeds file size 10"));
    REQUIRE_THROWS_WITH(safetensors_view::parse(file_bytes(R"({"w":{"dtype":"F33","shape":[1],"data_offsets":[0,4]}})", 4)),
                        Contains("unknown dtype 'F33'"));
    REQUIRE_THROWS_WITH(safetensors_view::parse(file_bytes(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}})", 4)),
                        Contains("shape [2] F32 needs 8"));
    REQUIRE_THROWS_WITH(safetensors_view::parse(file_bytes(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", 2)),
                        Contains("safetensors: file truncated: tensors need 4 data bytes"));
    REQUIRE_THROWS_WITH(safetensors_view::parse(file_bytes(R"({"w":{"dtype":"F32","shape":[1]}})", 0)),
                        Contains("missing \"data_offsets\""));
    REQUIRE_THROWS_WITH(safetensors_view::parse(file_bytes(R"({"w":1,"w":2})", 0)), Contains("duplicate key 'w'"));
    const auto ok = safetensors_view::parse(file_bytes(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", 4));
    REQUIRE_THROWS_WITH(ok.entry("v"), Contains("safetensors: tensor 'v' not found (file has 1 tensors)"));
    std::vector<float> two(2);
    REQUIRE_THROWS_WITH(ok.to_f32("w", two), Contains("safetensors: tensor 'w' has 1 elements, destination holds 2"));
    REQUIRE_THROWS_WITH(safetensors_view::load(temp_path("does_not_exist.safetensors")), Contains("cannot open for reading"));
}

TEST_CASE("errors: safetensors writer rejects bad names and sizes", "[io][errors]") {
    io::safetensors_writer w;
    const float x[2] = {1, 2};
    w.add("w", {2}, x);
    REQUIRE_THROWS_WITH(w.add("w", {2}, x), Contains("safetensors_writer: duplicate tensor 'w'"));
    REQUIRE_THROWS_WITH(w.add("__metadata__", {2}, x), Contains("'__metadata__' is reserved"));
    REQUIRE_THROWS_WITH(w.add_raw("b", io::dtype::F32, {3}, x, 8), Contains("safetensors_writer: tensor 'b': shape [3]"));
}

TEST_CASE("errors: JSON parser and accessors name the byte and the key", "[io][errors]") {
    REQUIRE_THROWS_WITH(io::json::parse(R"({"a": 1,})"), Contains("invalid JSON: expected a string key at byte 8"));
    REQUIRE_THROWS_WITH(io::json::parse(R"({"a": 1, "a": 2})"), Contains("invalid JSON: duplicate key 'a' at byte 9"));
    REQUIRE_THROWS_WITH(io::json::parse("[1, 2"), Contains("invalid JSON: expected ',' or ']' in array at byte 5"));
    REQUIRE_THROWS_WITH(io::json::parse("01"), Contains("invalid JSON: number with a leading zero at byte 0"));
    const auto v = io::json::parse(R"({"a": "x", "n": -1})");
    REQUIRE_THROWS_WITH(v.at("b"), Contains("json: missing key 'b'"));
    REQUIRE_THROWS_WITH(v.at("a").as_double(), Contains("json: expected number, got string"));
    REQUIRE_THROWS_WITH(v.at("n").as_u64(), Contains("json: expected a non-negative integer, got -1"));
}

TEST_CASE("errors: parameter and checkpoint loading name every mismatch", "[io][errors]") {
    const std::string path = temp_path("linear_4_3.safetensors");
    linear<4, 3> small;
    io::save_params(path, small);
    linear<4, 5> big;
    REQUIRE_THROWS_WITH(io::load_params(path, big),
                        Contains("problem(s), nothing was changed") && Contains("'weight': file has F32 [3, 4], model expects F32 [5, 4]"));
    REQUIRE_THROWS_WITH(io::load_checkpoint(path, small), Contains("checkpoint: not a vlat checkpoint (metadata 'vlat.checkpoint' missing)"));
    REQUIRE_THROWS_WITH(io::read_file(temp_path("missing.bin")), Contains("missing.bin: cannot open for reading"));
    REQUIRE_THROWS_WITH(io::atomic_write_file("", {}), Contains("atomic_write_file: empty path"));
}
