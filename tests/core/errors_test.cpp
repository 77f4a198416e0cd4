// Every run-time check of docs/errors.md for core, kernels, layers and heads, triggered once: the
// call throws vlat::error and the message names what was wrong. (io, train, sim and policies:
// tests/<area>/errors_test.cpp.)
#include <catch2/catch.hpp>

#include <cstdint>
#include <span>
#include <vector>

#include "vlat/core.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/heads/vq_codebook.hpp"
#include "vlat/kernels.hpp"
#include "vlat/layers/attention.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/lora.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/sequential.hpp"

using namespace vlat;
using Catch::Contains;

TEST_CASE("errors: tensor and view constructors, slices and row checks", "[core][errors]") {
    std::vector<float> s(64);
    REQUIRE_THROWS_WITH((matrix_view<float, 4>(std::span<float>(s.data(), 10), 3)),
                        Contains("matrix_view: storage of 10 elements is too small for 3x4 = 12"));
    REQUIRE_THROWS_WITH((dmatrix_view<float>(std::span<float>(s.data(), 10), 2, 6)),
                        Contains("dmatrix_view: storage of 10 elements is too small for 2x6 = 12"));
    REQUIRE_THROWS_WITH((matrix_view<float, 8>(s.data(), 2, 5)), Contains("matrix_view: row stride 5 < cols 8"));
    REQUIRE_THROWS_WITH((dmatrix_view<float>(s.data(), 2, 8, 7)), Contains("dmatrix_view: row stride 7 < cols 8"));
    REQUIRE_THROWS_WITH((matrix_view<float, 4>(nullptr, 2)), Contains("matrix_view: null data for 2 rows of 4"));
    REQUIRE_THROWS_WITH((dmatrix_view<float>(nullptr, 2, 3)), Contains("dmatrix_view: null data for a 2x3 view"));
    const dmatrix_view<float> d(s.data(), 3, 4);
    REQUIRE_THROWS_WITH((matrix_view<float, 6>(d)), Contains("matrix_view: runtime view has 4 cols, expected 6"));
    REQUIRE_THROWS_WITH(d.middle_rows(2, 2), Contains("dmatrix_view::middle_rows: rows [2, 4) out of 3"));
    REQUIRE_THROWS_WITH(d.middle_cols(3, 2), Contains("dmatrix_view::middle_cols: cols [3, 5) out of 4"));
    const matrix_view<float, 4> a(s.data(), 3), b(s.data(), 2);
    REQUIRE_THROWS_WITH(a.middle_rows(1, 3), Contains("matrix_view::middle_rows: rows [1, 4) out of 3"));
    REQUIRE_THROWS_WITH(check_same_rows(a, b, "my_op x vs y"), Contains("my_op x vs y: row counts differ: 3 vs 2"));
}

TEST_CASE("errors: workspace, parameters, thread pool", "[core][errors]") {
    workspace ws(256, workspace::growth::fixed);
    REQUIRE_THROWS_WITH(ws.alloc<float>(1000), Contains("workspace: out of memory: requested"));
    dparam<float> p;
    p.reshape({2, 3, 4});
    REQUIRE_THROWS_WITH(p.view(), Contains("dparam::view: rank 3 != 2"));
    REQUIRE_THROWS_WITH(kernels::thread_pool(0), Contains("thread_pool: thread count 0 not in [1, 1024]"));
}

TEST_CASE("errors: GEMM shapes and leading dimensions", "[kernels][errors]") {
    std::vector<float> s(64);
    const dmatrix_view<const float> a(s.data(), 2, 3), b(s.data(), 4, 5);
    const dmatrix_view<float> c(s.data(), 2, 5);
    REQUIRE_THROWS_WITH(kernels::gemm_nn(a, b, c), Contains("gemm_nn: A (2, 3) * B (4, 5) -> C (2, 5)"));
    REQUIRE_THROWS_WITH(kernels::gemm_nt(a, b, c), Contains("gemm_nt: A (2, 3) * B^T with B (4, 5) -> C (2, 5)"));
    REQUIRE_THROWS_WITH(kernels::gemm_tn(a, b, c), Contains("gemm_tn: A^T with A (2, 3) * B (4, 5) -> C (2, 5)"));
    using kernels::transpose;
    REQUIRE_THROWS_WITH(kernels::gemm(transpose::no, transpose::no, 2, 2, 3, 1.f, s.data(), 2, s.data(), 2, 0.f, s.data(), 2),
                        Contains("gemm: lda 2 < K 3"));
    REQUIRE_THROWS_WITH(kernels::gemm(transpose::no, transpose::yes, 2, 2, 3, 1.f, s.data(), 3, s.data(), 2, 0.f, s.data(), 2),
                        Contains("gemm: ldb 2 < K 3"));
    REQUIRE_THROWS_WITH(kernels::gemm(transpose::no, transpose::no, 2, 4, 3, 1.f, s.data(), 3, s.data(), 4, 0.f, s.data(), 3),
                        Contains("gemm: ldc 3 < N 4"));
    REQUIRE_THROWS_WITH(kernels::gemm(transpose::no, transpose::no, 2, 2, 2, 1.f, s.data(), 2, s.data(), 2, 0.f, nullptr, 2),
                        Contains("gemm: C is null for a (2, 2) result"));
    REQUIRE_THROWS_WITH(kernels::gemm(transpose::no, transpose::no, 2, 2, 2, 1.f, nullptr, 2, s.data(), 2, 0.f, s.data(), 2),
                        Contains("gemm: A or B is null with M 2, N 2, K 2"));
}

TEST_CASE("errors: softmax, norms, reductions, codebook", "[kernels][errors]") {
    std::vector<float> s(64), t(64);
    const dmatrix_view<const float> x(s.data(), 2, 4);
    REQUIRE_THROWS_WITH(kernels::softmax_rows(x, dmatrix_view<float>(t.data(), 2, 3)),
                        Contains("softmax_rows: x (2, 4) and y (2, 3) differ"));
    REQUIRE_THROWS_WITH(kernels::log_softmax_rows(x, dmatrix_view<float>(t.data(), 3, 4)),
                        Contains("log_softmax_rows: x (2, 4) and y (3, 4) differ"));
    std::vector<float> w(4, 1.f), bias(4), mean(2), rstd(2);
    REQUIRE_THROWS_WITH(kernels::layer_norm_forward(x, w.data(), bias.data(), 1e-5f, dmatrix_view<float>(t.data(), 1, 4), mean.data(), rstd.data()),
                        Contains("layer_norm_forward: x (2, 4) and y (1, 4) differ"));
    REQUIRE_THROWS_WITH(kernels::rms_norm_forward(x, w.data(), 1e-6f, dmatrix_view<float>(t.data(), 2, 2), rstd.data()),
                        Contains("rms_norm_forward: x (2, 4) and y (2, 2) differ"));
    std::int32_t idx[4];
    REQUIRE_THROWS_WITH(kernels::argmax_rows(dmatrix_view<const float>(s.data(), 2, 0), idx),
                        Contains("argmax_rows: x has 2 rows and 0 columns"));
    REQUIRE_THROWS_WITH(kernels::topk_row(s.data(), 3, 4, idx, t.data()), Contains("topk_row: k = 4 > n = 3"));
    REQUIRE_THROWS_WITH(kernels::add_row_bias(dmatrix_view<float>(t.data(), 2, 4), nullptr),
                        Contains("add_row_bias: bias (4) is null"));
    REQUIRE_THROWS_WITH(kernels::sum_rows_acc(x, nullptr), Contains("sum_rows_acc: db (4) is null"));
    const dmatrix_view<const float> codes(s.data(), 5, 3);
    REQUIRE_THROWS_WITH(kernels::codebook_sq_dist(x, codes, w.data(), dmatrix_view<float>(t.data(), 2, 5)),
                        Contains("codebook_sq_dist: x (2, 4) and codes (5, 3) have different D"));
    const dmatrix_view<const float> codes4(s.data(), 5, 4);
    REQUIRE_THROWS_WITH(kernels::codebook_sq_dist(x, codes4, w.data(), dmatrix_view<float>(t.data(), 2, 4)),
                        Contains("codebook_sq_dist: dist (2, 4) must be (N, K) = (2, 5)"));
    REQUIRE_THROWS_WITH(kernels::nearest_code(x, dmatrix_view<const float>(s.data(), 0, 4), w.data(),
                                              dmatrix_view<float>(t.data(), 2, 0), idx),
                        Contains("nearest_code: the codebook has no codes"));
}

TEST_CASE("errors: fused attention operands and masks", "[kernels][errors]") {
    using namespace kernels;
    std::vector<float> s(4 * 3 * 8), o(s.size()), lse(16);
    const auto hv = [](float* p) { return heads_view(p, 3, 4, 8); };
    attention_mask m;
    m.kind = mask_kind::prefix_lm;
    REQUIRE_THROWS_WITH(attention_forward({1, 2, 3, 4, 4}, hv(s.data()), hv(s.data()), hv(s.data()), hv(o.data()), lse.data(), m, 0.5f),
                        Contains("attention_forward: prefix_lm mask needs Tq == Tk, got Tq 3, Tk 4"));
    REQUIRE_THROWS_WITH(attention_forward({1, 2, 3, 3, 0}, hv(s.data()), hv(s.data()), hv(s.data()), hv(o.data()), lse.data(), {}, 0.5f),
                        Contains("attention_forward: Dh = 0 with B 1, H 2, Tq 3"));
    REQUIRE_THROWS_WITH(attention_forward({1, 2, 3, 3, 4}, hv(s.data()), hv(nullptr), hv(s.data()), hv(o.data()), lse.data(), {}, 0.5f),
                        Contains("attention_forward: q, k, v or o is null with B 1, H 2, Tq 3, Tk 3"));
    std::vector<std::int32_t> cum = {0, 1, 0};  // cumulative flags must not decrease
    attention_mask bad;
    bad.kind = mask_kind::prefix_lm;
    bad.cum = cum.data();
    REQUIRE_THROWS_WITH(attention_forward({1, 2, 3, 3, 4}, hv(s.data()), hv(s.data()), hv(s.data()), hv(o.data()), lse.data(), bad, 0.5f),
                        Contains("attention_forward: prefix_lm cum decreases at batch 0, token 2 (1 -> 0)"));
    REQUIRE_THROWS_WITH(attention_backward({1, 2, 3, 3, 4}, hv(s.data()), hv(s.data()), hv(s.data()), hv(o.data()), nullptr,
                                           hv(s.data()), hv(o.data()), hv(o.data()), hv(o.data()), {}, 0.5f),
                        Contains("attention_backward: lse (B, H, Tq) is null"));
}

TEST_CASE("errors: layer forward and backward row counts", "[layers][errors]") {
    rng r(1);
    workspace ws;
    std::vector<float> s(256), t(256);
    const auto in = [&](std::size_t rows) { return matrix_view<const float, 4>(s.data(), rows); };
    const auto out = [&](std::size_t rows) { return matrix_view<float, 4>(t.data(), rows); };

    linear<4, 4> lin;
    lin.init(r);
    linear<4, 4>::cache lc;
    REQUIRE_THROWS_WITH(lin.forward(in(3), out(2), lc, ws), Contains("linear::forward x vs y: row counts differ: 3 vs 2"));
    lin.forward(in(3), out(3), lc, ws);
    REQUIRE_THROWS_WITH(lin.backward(lc, in(2), out(2), ws), Contains("linear::backward cached x vs dy: row counts differ: 3 vs 2"));

    mlp<4, 8, 4> m;
    m.init(r);
    mlp<4, 8, 4>::cache mc;
    REQUIRE_THROWS_WITH(m.forward(in(3), out(2), mc, ws), Contains("mlp::forward x vs y: row counts differ: 3 vs 2"));
    m.forward(in(3), out(3), mc, ws);
    REQUIRE_THROWS_WITH(m.backward(mc, in(2), out(2), ws), Contains("mlp::backward cached activations vs dy: row counts differ: 3 vs 2"));
    gated_mlp<4, 8, 4> g;
    g.init(r);
    gated_mlp<4, 8, 4>::cache gc;
    REQUIRE_THROWS_WITH(g.forward(in(3), out(1), gc, ws), Contains("gated_mlp::forward x vs y: row counts differ: 3 vs 1"));
    g.forward(in(3), out(3), gc, ws);
    REQUIRE_THROWS_WITH(g.backward(gc, in(1), out(1), ws), Contains("gated_mlp::backward cached activations vs dy: row counts differ: 3 vs 1"));

    sequential<linear<4, 4>, activation_layer<4, gelu_erf>, linear<4, 4>> seq;
    seq.init(r);
    decltype(seq)::cache sc;
    REQUIRE_THROWS_WITH(seq.forward(in(3), out(2), sc, ws), Contains("sequential::forward x vs y: row counts differ: 3 vs 2"));
    activation_layer<4, gelu_erf> act;
    activation_layer<4, gelu_erf>::cache ac;
    act.forward(in(3), out(3), ac, ws);
    REQUIRE_THROWS_WITH(act.backward(ac, in(2), out(2), ws), Contains("activation_layer::backward cached x vs dy: row counts differ: 3 vs 2"));

    layer_norm<4> ln;
    layer_norm<4>::cache nc;
    REQUIRE_THROWS_WITH(ln.forward(in(3), out(2), nc, ws), Contains("layer_norm::forward x vs y: row counts differ: 3 vs 2"));
    rms_norm<4> rn;
    rms_norm<4>::cache rc;
    REQUIRE_THROWS_WITH(rn.forward(in(3), out(4), rc, ws), Contains("rms_norm::forward x vs y: row counts differ: 3 vs 4"));

    embedding<10, 4> emb;
    embedding<10, 4>::cache ec;
    const std::int32_t ids[] = {1, 12, 3};
    REQUIRE_THROWS_WITH(emb.forward(ids, out(2), ec, ws), Contains("embedding::forward: 3 ids but y has 2 rows"));
    REQUIRE_THROWS_WITH(emb.forward(ids, out(3), ec, ws), Contains("embedding::forward: id 12 at position 1 outside vocabulary [0, 10)"));

    lora_linear<4, 4, lora_config{.rank = 2, .alpha = 2}> lo;
    lo.init(r);
    lo.merge();
    REQUIRE_THROWS_WITH(lo.merge(), Contains("lora_linear::merge: already merged"));
}

TEST_CASE("errors: attention and conv layers name batch and rows", "[layers][errors]") {
    rng r(2);
    workspace ws;
    std::vector<float> s(512), t(512);
    multi_head_attention<8, 2> a;
    a.init(r);
    decltype(a)::cache c;
    const matrix_view<const float, 8> x(s.data(), 6);
    REQUIRE_THROWS_WITH(a.forward(x, 4, {}, matrix_view<float, 8>(t.data(), 6), c, ws),
                        Contains("multi_head_attention: query rows 6 and source rows 6 must both be multiples of batch 4"));
    REQUIRE_THROWS_WITH(a.forward(x, 2, {}, matrix_view<float, 8>(t.data(), 4), c, ws),
                        Contains("multi_head_attention x vs y: row counts differ: 6 vs 4"));
    a.forward(x, 2, {}, matrix_view<float, 8>(t.data(), 6), c, ws);
    REQUIRE_THROWS_WITH(a.backward(c, matrix_view<const float, 8>(s.data(), 4), matrix_view<float, 8>(t.data(), 4), ws),
                        Contains("multi_head_attention::backward cached queries vs dy: row counts differ: 6 vs 4"));
    decltype(a)::kv_cache kv;
    REQUIRE_THROWS_WITH(a.project_kv(x, 4, kv, ws),
                        Contains("multi_head_attention::project_kv: 6 source rows not divisible by batch 4"));
    REQUIRE_THROWS_WITH(a.forward_cached(x, kv, {}, matrix_view<float, 8>(t.data(), 6), ws),
                        Contains("multi_head_attention::forward_cached: kv cache is empty (call project_kv)"));

    conv1d<4, 4, 3> conv;
    conv.init(r);
    decltype(conv)::cache cc;
    REQUIRE_THROWS_WITH(conv.forward(matrix_view<const float, 4>(s.data(), 7), 2, matrix_view<float, 4>(t.data(), 5), cc, ws),
                        Contains("conv1d: 7 rows are not a multiple of batch 2"));
    REQUIRE_THROWS_WITH(conv.forward(matrix_view<const float, 4>(s.data(), 8), 2, matrix_view<float, 4>(t.data(), 8), cc, ws),
                        Contains("conv1d: y has 8 rows, expected 2 x 2"));
}

TEST_CASE("errors: heads name the chunk, batch, ids and labels", "[heads][errors]") {
    rng r(3);
    workspace ws;
    std::vector<float> s(1024), t(1024);
    heads::regression_head<8, 4, 7> h;
    h.init(r);
    decltype(h)::cache hc;
    REQUIRE_THROWS_WITH(h.loss(matrix_view<const float, 8>(s.data(), 6), matrix_view<const float, 7>(t.data(), 6), hc, ws, r),
                        Contains("regression_head::loss: chunk/target has 6 rows, not a positive multiple of the chunk length 4"));
    REQUIRE_THROWS_WITH(h.predict(matrix_view<const float, 8>(s.data(), 5), matrix_view<float, 7>(t.data(), 8), ws, r),
                        Contains("regression_head::predict: cond has 5 rows, not a positive multiple of the batch 2"));
    heads::vq_codebook<16, 4> vq;
    vq.init_uniform(r);
    const std::int32_t ids[] = {0, 16};
    REQUIRE_THROWS_WITH(vq.lookup(ids, matrix_view<float, 4>(t.data(), 2)), Contains("vq_codebook::lookup: id 16 at 1 outside [0, 16)"));
    REQUIRE_THROWS_WITH(vq.lookup(ids, matrix_view<float, 4>(t.data(), 3)), Contains("vq_codebook::lookup: 2 ids for 3 rows"));
    const std::int32_t labels[] = {0, 5};
    REQUIRE_THROWS_WITH(heads::cross_entropy_rows(dmatrix_view<const float>(s.data(), 2, 5), labels, {}, {}),
                        Contains("cross_entropy_rows: label 5 at row 1 outside [0, 5)"));
    REQUIRE_THROWS_WITH(heads::cross_entropy_rows(dmatrix_view<const float>(s.data(), 3, 5), labels, {}, {}),
                        Contains("cross_entropy_rows: logits have 3 rows, labels 2, weights 0"));
}
