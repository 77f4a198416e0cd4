// The example of docs/io.md, compiled and run.
#include <catch2/catch.hpp>

#include <cstdio>
#include <string>
#include <vector>

#include <unistd.h>

#include <vlat/core/param.hpp>
#include <vlat/io.hpp>

namespace {

// --- begin docs/io.md example
struct tiny {
    vlat::param<float, 4, 3> weight;  // (Out, In) as torch.nn.Linear
    vlat::param<float, 4> bias;
    template <class F> void visit_params(F&& f) { f("fc.weight", weight); f("fc.bias", bias); }
};

void save_and_reload(const std::string& path) {
    tiny a;
    a.weight.value[0] = 1.5f;
    vlat::io::save_params(path, a, {{"format", "pt"}});      // atomic

    tiny b;
    vlat::io::load_report r = vlat::io::load_params(path, b);  // strict: throws on any mismatch
    // r.loaded == {"fc.weight", "fc.bias"}

    auto file = vlat::io::safetensors_view::load(path);       // any safetensors file
    std::vector<float> w = file.to_f32("fc.weight");          // F32 / F16 / BF16 / F64 / ints
    const vlat::io::tensor_entry& e = file.entry("fc.weight"); // dtype, shape, byte offsets
    // --- end docs/io.md example
    CHECK(r.loaded == std::vector<std::string>{"fc.weight", "fc.bias"});
    CHECK(b.weight.value[0] == 1.5f);
    CHECK(w[0] == 1.5f);
    CHECK(e.shape_vector() == std::vector<std::size_t>{4, 3});
}

}  // namespace

TEST_CASE("docs/io.md example", "[io]") {
    const std::string path = "/tmp/vlat_docs_io_" + std::to_string(::getpid()) + ".safetensors";
    save_and_reload(path);
    std::remove(path.c_str());
}
