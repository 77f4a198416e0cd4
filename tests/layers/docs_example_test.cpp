// The example of docs/layers.md, compiled and run; a second test checks the page still carries
// exactly this code.
#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <sstream>
#include <string>

// BEGIN DOC EXAMPLE
#include <vlat/layers.hpp>

#include <vector>

using namespace vlat;

// An image encoder: 64x64x3 image -> 64 patch tokens -> two pre-LN blocks, keeping each block's
// hidden state, then one training step's backward pass.
using block = transformer_block<block_config<64, 4, 256, gelu_tanh>>;

float encode_and_backprop() {
    rng r(0);
    patch_embedding<3, 64, 64, 8, 64> patches;  // "proj.weight" (64, 3, 8, 8)
    block blocks[2];
    patches.init(r);
    for (auto& b : blocks) b.init(r);

    std::vector<float> image(3 * 64 * 64);
    r.fill_uniform(image, 0.f, 1.f);
    workspace ws;  // activations and caches; kept until backward

    tensor<float, 64> tokens(64), hidden[2] = {tensor<float, 64>(64), tensor<float, 64>(64)};
    decltype(patches)::cache pc;
    block::cache bc[2];
    patches.forward(matrix_view<const float, 3 * 64 * 64>(image.data(), 1), tokens.view(), pc, ws);
    block::context ctx;  // batch 1, no mask
    blocks[0].forward(tokens.cview(), ctx, hidden[0].view(), bc[0], ws);
    blocks[1].forward(hidden[0].cview(), ctx, hidden[1].view(), bc[1], ws);  // hidden[i]: block i's state

    // L = mean of the last hidden state: dL/dy = 1 / size. Param grads accumulate (+=).
    tensor<float, 64> dy(64), dh(64), dtokens(64);
    dy.fill(1.f / float(dy.size()));
    blocks[1].backward(bc[1], dy.cview(), dh.view(), {}, ws);
    blocks[0].backward(bc[0], dh.cview(), dtokens.view(), {}, ws);
    patches.backward(pc, dtokens.cview(), {}, ws);  // no image gradient needed
    return patches.proj.weight.grad[0];
}
// END DOC EXAMPLE

namespace {
std::string read(const std::string& path) {
    std::ifstream f(path);
    std::stringstream s;
    s << f.rdbuf();
    return s.str();
}
std::string between(const std::string& s, const std::string& a, const std::string& b) {
    const auto i = s.find(a), j = s.find(b);
    if (i == std::string::npos || j == std::string::npos || j < i) return {};
    return s.substr(i + a.size(), j - i - a.size());
}
}  // namespace

TEST_CASE("docs/layers.md example runs", "[layers][docs]") {
    const float g = encode_and_backprop();
    CHECK(std::isfinite(g));
    CHECK(g != 0.f);
}

TEST_CASE("docs/layers.md carries the compiled example verbatim", "[layers][docs]") {
    const std::string src = read(__FILE__);
    const std::string doc = read(std::string(VLAT_TEST_DATA_DIR) + "/../../docs/layers.md");
    REQUIRE(!doc.empty());
    const std::string code = between(src, "// BEGIN DOC EXAMPLE\n", "// END DOC EXAMPLE");
    const std::string block = between(doc, "<!-- example: tests/layers/docs_example_test.cpp -->\n```cpp\n", "```\n<!-- end example -->");
    REQUIRE(!code.empty());
    CHECK(block == code);
}
