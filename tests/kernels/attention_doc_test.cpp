// The example of docs/kernels_attention.md, compiled and checked against the reference.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <vector>

#include "support/test_util.hpp"

// --- docs/kernels_attention.md example begins
#include <vlat/kernels/attention.hpp>

// Self-attention over (B*T, H*Dh) activations with openpi's prefix-LM mask: ar (B, T) is 0 for
// the bidirectional prefix (image + text) and 1 where each causal block (an action token) starts.
void prefix_lm_attention(const float* q, const float* k, const float* v, float* o, float* lse /* (B, H, T) */,
                         const std::uint8_t* ar, std::size_t B, std::size_t T, std::size_t H, std::size_t Dh) {
    using namespace vlat::kernels;
    const attention_shape s{B, H, T, T, Dh};
    attention_mask m;
    m.kind = mask_kind::prefix_lm;
    m.ar_flags = ar;
    const std::size_t ld = H * Dh;  // row stride of the activation matrix
    attention_forward(s, heads_view(q, T, Dh, ld), heads_view(k, T, Dh, ld), heads_view(v, T, Dh, ld),
                      heads_view(o, T, Dh, ld), lse, m, 1.f / std::sqrt(float(Dh)));
}
// --- example ends

TEST_CASE("attention doc example runs and matches the reference", "[kernels][attention]") {
    const std::size_t B = 2, T = 24, H = 4, Dh = 64, n = B * T * H * Dh;
    const auto q = vlat::test::random_normal(n, 1), k = vlat::test::random_normal(n, 2), v = vlat::test::random_normal(n, 3);
    std::vector<std::uint8_t> ar(B * T, 0);
    for (std::size_t b = 0; b < B; ++b)
        for (std::size_t t = 16; t < T; ++t) ar[b * T + t] = 1;  // 16 prefix tokens, then 8 causal actions
    std::vector<float> o(n), lse(B * H * T), o_ref(n), lse_ref(B * H * T);
    prefix_lm_attention(q.data(), k.data(), v.data(), o.data(), lse.data(), ar.data(), B, T, H, Dh);
    using namespace vlat::kernels;
    attention_mask m;
    m.kind = mask_kind::prefix_lm;
    m.ar_flags = ar.data();
    const auto view = [&](const float* p) { return heads_view(p, T, Dh, H * Dh); };
    ref::attention_forward({B, H, T, T, Dh}, view(q.data()), view(k.data()), view(v.data()),
                           heads_view(o_ref.data(), T, Dh, H * Dh), lse_ref.data(), m, 0.125f);
    CHECK(vlat::test::nmse(o, o_ref) < 1e-10);  // float kernel vs double reference (attention_test.cpp)
    CHECK(vlat::test::max_abs_diff(lse, lse_ref) < 1e-5);
}
