// Every head saved with io::save_params (safetensors, visit_params names) and loaded into a fresh
// instance predicts the same chunk.
#include <catch2/catch.hpp>

#include <filesystem>
#include <string>

#include "head_test_util.hpp"
#include "vlat/heads.hpp"
#include "vlat/io/params.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t D = 8, C = 4, A = 3;
using flow_h = flow_matching_head<D, C, A, 16, 2, 32, 1, time_fusion::ada_rms>;
using diffusion_h = masked_diffusion_head<D, action_tokenizer<C, A, 2, 8, 4, 8>, 16, 2, 32, 1>;
using latent_h = latent_action_decoder<D, C, A, 2, 16>;
using oft_h = regression_head<D, C, A, 16, mlp_resnet<16, 24, A, 2>>;
using fone_h = fone_head<D, C, A, fone_digits<1, 3, 2, 5>, 16>;
}  // namespace

TEMPLATE_TEST_CASE("heads: io::save_params / load_params round trip through safetensors", "[heads][io]", flow_h,
                   diffusion_h, latent_h, oft_h, fone_h) {
    TestType a, b;
    test::randomize_params(a, 31, -0.3f, 0.3f);
    if constexpr (requires { a.decoding; }) a.decoding.groups = b.decoding.groups = 2;  // L = 2 tokens
    const auto path = (std::filesystem::temp_directory_path() /
                       ("vlat_heads_round_trip_" + std::to_string(sizeof(TestType)) + ".safetensors"))
                          .string();
    io::save_params(path, a);
    const auto rep = io::load_params(path, b);
    std::filesystem::remove(path);
    CHECK(rep.missing.empty());
    CHECK(rep.unexpected.empty());
    CHECK(test::state_dict(a) == test::state_dict(b));
    tensor<float, D> cond(2 * 5);
    rng(32).fill_uniform(cond.span(), -1.f, 1.f);
    tensor<float, A> ya(2 * C), yb(2 * C);
    workspace ws;
    rng r1(7), r2(7);
    a.predict(cond.cview(), ya.view(), ws, r1);
    b.predict(cond.cview(), yb.view(), ws, r2);
    CHECK(test::max_abs_diff(ya.span(), yb.span()) == 0.0);
}
