// The attention trunk (heads/action_trunk.hpp): gradients of every slot head built on it, the
// parameter names, and a task that needs per-token reading, which the mean-pooled trunk cannot
// solve and the attention trunk must.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <numeric>
#include <type_traits>
#include <vector>

#include "head_test_util.hpp"
#include "vlat/heads/action_trunk.hpp"
#include "vlat/heads/bin_token.hpp"
#include "vlat/heads/expectation.hpp"
#include "vlat/heads/number.hpp"
#include "vlat/heads/regression.hpp"

using namespace vlat;
using namespace vlat::heads;

namespace {
constexpr std::size_t D = 8, C = 4, A = 3, W = 16;
using trunk = attention_trunk_of<2, 32, 2>;
using reg_att = regression_head<D, C, A, W, mlp<W, 2 * W, A, gelu_erf>, trunk>;
using bin_att = bin_token_head<D, C, A, W, mlp<W, 2 * W, uniform_bins::num_classes, gelu_erf>, trunk>;
using exp_att = expectation_head<D, C, A, 16, W, mlp<W, 2 * W, A * 16, gelu_erf>, trunk>;
using xval_att = xval_head<D, C, A, W, mlp<W, 2 * W, 1, gelu_erf>, trunk>;
using fone_att = fone_head<D, C, A, fone_digits<1, 2, 10>, W, mlp<W, 2 * W, fone_digits<1, 2, 10>::features, gelu_erf>, trunk>;
static_assert(action_head<reg_att> && action_head<bin_att> && action_head<exp_att> && action_head<xval_att> &&
              action_head<fone_att>);
static_assert(std::is_same_v<reg_att::network::trunk_t, attention_trunk<D, C, W, 2, 32, 2>>);
static_assert(std::is_same_v<bin_att::network::trunk_t, attention_trunk<D, C * A, W, 2, 32, 2>>);

// Token n of a sample carries the one-hot of a slot id p(n) in features 0..C-1 and three values
// in features C..C+2; the target of chunk step c is the values of the token whose id is c. The
// ids are a different permutation in every sample and the values are independent uniforms, so
// the mean over tokens holds the mean of the values and nothing about which belongs to which step.
struct lookup_task {
    static_assert(C + A <= D);
    std::size_t classes = 64;  // samples of the evaluation batch
    void fill(std::size_t B, std::size_t first, tensor<float, D>& cond, tensor<float, A>& target) const {
        cond.resize(B * C);
        target.resize(B * C);
        std::fill(cond.span().begin(), cond.span().end(), 0.f);
        for (std::size_t b = 0; b < B; ++b) {
            const std::size_t s = first + b;
            std::vector<std::size_t> perm(C);
            std::iota(perm.begin(), perm.end(), std::size_t{0});
            rng r(1000 + s);
            for (std::size_t i = C; i-- > 1;) std::swap(perm[i], perm[std::size_t(r.below(i + 1))]);
            for (std::size_t n = 0; n < C; ++n) {
                const std::size_t id = perm[n];
                cond(b * C + n, id) = 1.f;
                for (std::size_t j = 0; j < A; ++j) {
                    const float v = r.uniform(-0.8f, 0.8f);
                    cond(b * C + n, C + j) = v;
                    target(b * C + id, j) = v;
                }
            }
        }
    }
};

template <class H>
double mean_prediction_error(const H& h, const lookup_task& task, std::size_t first) {
    tensor<float, D> cond;
    tensor<float, A> target, chunk;
    task.fill(task.classes, first, cond, target);
    chunk.resize(target.rows());
    workspace ws;
    rng r(0);
    h.predict(cond.cview(), chunk.view(), ws, r);
    double s = 0;
    for (std::size_t i = 0; i < chunk.size(); ++i) s += std::fabs(double(chunk.span()[i]) - double(target.span()[i]));
    return s / double(chunk.size());
}
}  // namespace

TEMPLATE_TEST_CASE("attention trunk: every slot head on it passes the gradient check", "[heads]", reg_att, bin_att, exp_att,
                   xval_att, fone_att) {
    TestType h;
    rng r(31);
    h.init(r);
    tensor<float, D> cond;
    tensor<float, A> target;
    rng d(32);
    cond.resize(2 * 3);
    target.resize(2 * C);
    d.fill_uniform(cond.span(), -1.f, 1.f);
    d.fill_uniform(target.span(), -0.9f, 0.9f);
    if constexpr (std::is_same_v<TestType, reg_att>) h.loss_kind = regression_loss_kind::mse;
    // Same tolerance reasoning as the pooled heads (dense_heads_test.cpp): float losses up to
    // log(256), central differences with eps 1e-2.
    grad_check_options o;
    o.abs_floor = 1e-2;
    test::require_passed(test::check_head_gradients(h, cond, target, 1, o));
}

TEST_CASE("attention trunk: parameter names and a frozen trunk", "[heads]") {
    reg_att h;
    const auto names = test::param_names(h);
    CHECK(names.front() == "queries");
    CHECK(std::find(names.begin(), names.end(), "blocks.1.cross_attn.q_proj.weight") != names.end());
    CHECK(std::find(names.begin(), names.end(), "final_norm.weight") != names.end());
    CHECK(std::find(names.begin(), names.end(), "decoder.fc1.weight") != names.end());
    CHECK(std::find(names.begin(), names.end(), "cond_proj.weight") == names.end());

    // Frozen queries: backward leaves their gradient at zero, the conditioning still gets one.
    rng r(33);
    h.init(r);
    h.net.trunk.queries.frozen = true;
    tensor<float, D> cond, dcond;
    tensor<float, A> target;
    rng d(34);
    cond.resize(2 * 3);
    dcond.resize(2 * 3);
    target.resize(2 * C);
    d.fill_uniform(cond.span(), -1.f, 1.f);
    d.fill_uniform(target.span(), -0.9f, 0.9f);
    workspace ws;
    reg_att::cache c;
    h.loss(cond.cview(), target.cview(), c, ws, r);
    h.backward(c, dcond.view(), ws);
    const auto& qg = h.net.trunk.queries.grad;
    CHECK(std::all_of(qg.span().begin(), qg.span().end(), [](float g) { return g == 0.f; }));
    CHECK(std::any_of(dcond.span().begin(), dcond.span().end(), [](float g) { return g != 0.f; }));
}

TEST_CASE("attention trunk reads each token: a lookup the mean-pooled trunk cannot solve", "[heads]") {
    const lookup_task task;
    regression_head<D, C, A, W, mlp<W, 2 * W, A, gelu_erf>, attention_trunk_of<2, 32, 1>> att;
    regression_head<D, C, A, W> pooled;
    rng r(41);
    att.init(r);
    pooled.init(r);
    att.loss_kind = pooled.loss_kind = regression_loss_kind::mse;
    test::train_head(att, task, 16, 400, 3e-3f, 42);
    test::train_head(pooled, task, 16, 400, 3e-3f, 43);
    // Held-out samples (ids after the training ones).
    const double e_att = mean_prediction_error(att, task, 100000), e_pool = mean_prediction_error(pooled, task, 100000);
    INFO("mean |error|: attention trunk " << e_att << ", pooled trunk " << e_pool);
    CHECK(e_att < 0.1);
    CHECK(e_pool > 0.25);
}
