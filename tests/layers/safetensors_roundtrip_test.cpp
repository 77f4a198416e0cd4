// Save/load round trips of layers through safetensors files (io::save_params / io::load_params):
// every parameter comes back bit-identical under its PyTorch name, and the loaded model computes
// the same outputs.
#include <catch2/catch.hpp>

#include <cstdio>
#include <filesystem>
#include <string>

#include "layer_test_util.hpp"
#include "vlat/io/params.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/transformer_block.hpp"

using namespace vlat;

namespace {
std::string temp_path(const char* name) {
    return (std::filesystem::temp_directory_path() / (std::string("vlat_layers_") + name + ".safetensors")).string();
}

template <class M>
void round_trip(M& a, const char* name) {
    test::randomize_params(a, 400);
    const auto path = temp_path(name);
    io::save_params(path, a);
    M b;
    auto rep = io::load_params(path, b);
    std::filesystem::remove(path);
    CHECK(rep.missing.empty());
    CHECK(rep.unexpected.empty());
    CHECK(rep.loaded.size() == test::param_names(a).size());
    CHECK(test::state_dict(b) == test::state_dict(a));
}
}  // namespace

TEST_CASE("safetensors round trip: plain, cross/adaRMS and LoRA blocks", "[layers][io]") {
    transformer_block<block_config<16, 4, 32, gelu_tanh>> plain;
    round_trip(plain, "plain_block");
    transformer_block<block_config<16, 4, 32, silu, norm_kind::rms_norm, true, 12, conditioning::ada_rms, 8>> cond;
    round_trip(cond, "cond_block");
    transformer_block<block_config<16, 4, 32, gelu_tanh, norm_kind::layer_norm, false, 16, conditioning::none, 1,
                                   lora_config{.rank = 4, .alpha = 8}>>
        lora;
    round_trip(lora, "lora_block");
}

TEST_CASE("safetensors round trip: conv, patch embedding, embedding", "[layers][io]") {
    conv1d<3, 5, 3, 1, 0, true> cv;
    round_trip(cv, "conv1d");
    patch_embedding<3, 16, 16, 8, 12> pe;
    round_trip(pe, "patch");
    embedding<11, 6> e;
    round_trip(e, "embedding");
}

TEST_CASE("safetensors: a block loads under a prefix and a wrong shape is refused by name", "[layers][io]") {
    using blk = transformer_block<block_config<8, 2, 16>>;
    blk a;
    test::randomize_params(a, 410);
    io::safetensors_writer w;
    a.visit_params([&](std::string_view name, auto& p) {
        auto sh = p.shape();
        w.add("blocks.3." + std::string(name), std::vector<std::size_t>(sh.begin(), sh.end()), p.value.data());
    });
    const auto path = temp_path("prefixed");
    w.write(path);
    blk b;
    io::load_options o;
    o.prefix = "blocks.3.";
    io::load_params(path, b, o);
    CHECK(test::state_dict(b) == test::state_dict(a));
    transformer_block<block_config<8, 2, 12>> other;  // mlp width 12, not 16
    REQUIRE_THROWS_WITH(io::load_params(path, other, o), Catch::Contains("blocks.3.mlp.fc1.weight"));
    std::filesystem::remove(path);
}
