// Tests for patch_embedding, conv1d, the time embeddings, FoNE and xVal.
#include <catch2/catch.hpp>

#include <cmath>

#include "layer_test_util.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/number_embedding.hpp"
#include "vlat/layers/time_embedding.hpp"

using namespace vlat;
using vlat::test::param_names;

TEST_CASE("patch_embedding: Conv2d(kernel = stride = P) value, gradients, names", "[layers][conv][grad]") {
    constexpr std::size_t C = 2, H = 4, W = 6, P = 2, D = 3, B = 2, T = (H / P) * (W / P);
    patch_embedding<C, H, W, P, D> pe;
    rng r(300);
    pe.init(r);
    auto img = test::random_vector(B * C * H * W, 301);
    std::vector<float> y(B * T * D), dy = test::random_vector(B * T * D, 302), dimg(img.size());
    {
        workspace ws;
        decltype(pe)::cache c;
        pe.forward(matrix_view<const float, C * H * W>(img.data(), B), matrix_view<float, D>(y.data(), B * T), c, ws);
        // Direct convolution in double (torch Conv2d semantics, CHW).
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t py = 0; py < H / P; ++py)
                for (std::size_t px = 0; px < W / P; ++px)
                    for (std::size_t d = 0; d < D; ++d) {
                        double s = pe.proj.bias.value[d];
                        for (std::size_t ch = 0; ch < C; ++ch)
                            for (std::size_t ky = 0; ky < P; ++ky)
                                for (std::size_t kx = 0; kx < P; ++kx)
                                    s += double(pe.proj.weight.value[((d * C + ch) * P + ky) * P + kx]) *
                                         img[b * C * H * W + (ch * H + py * P + ky) * W + px * P + kx];
                        CHECK(y[(b * T + py * (W / P) + px) * D + d] == Approx(s).margin(1e-6));
                    }
    }
    auto rep = test::check_with<decltype(pe)::cache>(
        pe, y, dy,
        [&](auto& c, workspace& ws) {
            pe.forward(matrix_view<const float, C * H * W>(img.data(), B), matrix_view<float, D>(y.data(), B * T), c, ws);
        },
        [&](const auto& c, workspace& ws) {
            pe.backward(c, matrix_view<const float, D>(dy.data(), B * T), matrix_view<float, C * H * W>(dimg.data(), B), ws);
        },
        {{"image", img, dimg}});
    test::require_passed(rep);
    CHECK(param_names(pe) == std::vector<std::string>{"proj.weight", "proj.bias"});
    CHECK(test::param_shapes(pe)["proj.weight"] == std::vector<std::size_t>{D, C, P, P});
    STATIC_REQUIRE(patch_embedding<3, 64, 64, 8, 256>::n_patches == 64);
    decltype(pe) copy;
    test::check_round_trip(pe, copy);
}

TEST_CASE("patch_embedding: HWC images give the same tokens as CHW", "[layers][conv]") {
    constexpr std::size_t C = 3, H = 4, W = 4, P = 2, D = 5;
    patch_embedding<C, H, W, P, D> a;
    patch_embedding<C, H, W, P, D, image_layout::hwc> b;
    rng r(310);
    a.init(r);
    b.proj = {};
    test::load_state_dict(b, test::state_dict(a));
    auto chw = test::random_vector(C * H * W, 311);
    std::vector<float> hwc(chw.size());
    for (std::size_t ch = 0; ch < C; ++ch)
        for (std::size_t y = 0; y < H; ++y)
            for (std::size_t x = 0; x < W; ++x) hwc[(y * W + x) * C + ch] = chw[(ch * H + y) * W + x];
    std::vector<float> ya(4 * D), yb(4 * D);
    workspace ws;
    decltype(a)::cache ca;
    decltype(b)::cache cb;
    a.forward(matrix_view<const float, C * H * W>(chw.data(), 1), matrix_view<float, D>(ya.data(), 4), ca, ws);
    b.forward(matrix_view<const float, C * H * W>(hwc.data(), 1), matrix_view<float, D>(yb.data(), 4), cb, ws);
    CHECK(ya == yb);
}

template <class Conv>
void conv1d_case(std::size_t B, std::size_t T, std::uint64_t seed) {
    constexpr std::size_t In = Conv::in_dim, Out = Conv::out_dim, K = Conv::kernel_size, S = Conv::stride;
    Conv cv;
    rng r(seed);
    cv.init(r);
    const std::size_t To = Conv::out_tokens(T);
    auto x = test::random_vector(B * T * In, seed + 1), dy = test::random_vector(B * To * Out, seed + 2);
    std::vector<float> y(B * To * Out), dx(x.size());
    auto fwd = [&](typename Conv::cache& c, workspace& ws) {
        cv.forward(matrix_view<const float, In>(x.data(), B * T), B, matrix_view<float, Out>(y.data(), B * To), c, ws);
    };
    {
        workspace ws;
        typename Conv::cache c;
        fwd(c, ws);
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t t = 0; t < To; ++t)
                for (std::size_t o = 0; o < Out; ++o) {
                    double s = cv.bias.value[o];
                    for (std::size_t i = 0; i < In; ++i)
                        for (std::size_t k = 0; k < K; ++k) {
                            const long src = long(t * S + k) - long(Conv::pad_left);
                            if (src >= 0 && src < long(T)) s += double(cv.weight.value[(o * In + i) * K + k]) * x[(b * T + std::size_t(src)) * In + i];
                        }
                    CHECK(y[(b * To + t) * Out + o] == Approx(s).margin(1e-6));
                }
    }
    auto rep = test::check_with<typename Conv::cache>(
        cv, y, dy, fwd,
        [&](const auto& c, workspace& ws) {
            cv.backward(c, matrix_view<const float, Out>(dy.data(), B * To), matrix_view<float, In>(dx.data(), B * T), ws);
        },
        {{"x", x, dx}});
    test::require_passed(rep);
}

TEST_CASE("conv1d: torch.nn.Conv1d semantics for stride, padding and causal, gradients", "[layers][conv][grad]") {
    conv1d_case<conv1d<3, 4, 3>>(2, 7, 320);
    conv1d_case<conv1d<3, 4, 3, 2, 1>>(2, 8, 330);
    conv1d_case<conv1d<2, 5, 4, 1, 0, true>>(2, 6, 340);
    STATIC_REQUIRE(conv1d<2, 5, 4, 1, 0, true>::pad_left == 3);
    CHECK(conv1d<3, 4, 3, 2, 1>::out_tokens(8) == 4);  // (8 + 2 - 3) / 2 + 1
    CHECK(conv1d<2, 5, 4, 1, 0, true>::out_tokens(6) == 6);
    conv1d<3, 4, 3> cv;
    CHECK(param_names(cv) == std::vector<std::string>{"weight", "bias"});
    CHECK(test::param_shapes(cv)["weight"] == std::vector<std::size_t>{4, 3, 3});
    using small = conv1d<3, 4, 3>;
    REQUIRE_THROWS_WITH(small::out_tokens(2), Catch::Contains("shorter than the kernel 3"));
}

TEST_CASE("conv1d: causal output does not see the future", "[layers][conv]") {
    conv1d<1, 1, 3, 1, 0, true> cv;
    rng r(350);
    cv.init(r);
    std::vector<float> x{1, 2, 3, 4, 5}, y1(5), y2(5);
    workspace ws;
    decltype(cv)::cache c;
    cv.forward(matrix_view<const float, 1>(x.data(), 5), 1, matrix_view<float, 1>(y1.data(), 5), c, ws);
    x[4] = -100.f;
    cv.forward(matrix_view<const float, 1>(x.data(), 5), 1, matrix_view<float, 1>(y2.data(), 5), c, ws);
    for (int t = 0; t < 4; ++t) CHECK(y1[t] == y2[t]);
    CHECK(y1[4] != y2[4]);
}

TEST_CASE("sinusoidal_time_embedding: openpi posemb_sincos values and dt", "[layers][time][grad]") {
    sinusoidal_time_embedding<8> te;
    const float t[] = {0.f, 0.3f, 1.f};
    float y[24];
    workspace ws;
    decltype(te)::cache c;
    te.forward(t, matrix_view<float, 8>(y, 3), c, ws);
    // period_j = 4e-3 * 1000^(j/3): 4e-3, 4e-2, 0.4, 4.0
    const double periods[] = {4e-3, 4e-2, 0.4, 4.0};
    for (int n = 0; n < 3; ++n)
        for (int j = 0; j < 4; ++j) {
            CHECK(y[n * 8 + j] == Approx(std::sin(2 * M_PI * t[n] / periods[j])).margin(2e-6));
            CHECK(y[n * 8 + 4 + j] == Approx(std::cos(2 * M_PI * t[n] / periods[j])).margin(2e-6));
        }
    time_embedding_mlp<8, 6> tm;
    rng r(360);
    tm.init(r);
    std::vector<float> tv{0.1f, 0.55f, 0.9f}, ym(18), dt(3);
    auto dy = test::random_vector(18, 361);
    // The 4e-3 period gives w = 2 pi / 4e-3 ~ 1571 rad per unit t: the step on t must keep w eps
    // small (truncation ~ (w eps)^2 / 6 = 1e-3 at eps = 5e-5) while float rounding of the loss
    // over the step stays ~1e-3 relative. Parameters use the default step.
    auto rep = test::check_with<decltype(tm)::cache>(
        tm, ym, dy, [&](auto& cc, workspace& w) { tm.forward(tv, matrix_view<float, 6>(ym.data(), 3), cc, w); },
        [&](const auto& cc, workspace& w) { tm.backward(cc, matrix_view<const float, 6>(dy.data(), 3), dt, w); },
        {{"t", tv, dt, 5e-5}});
    test::require_passed(rep);
    CHECK(param_names(tm) == std::vector<std::string>{"time_mlp_in.weight", "time_mlp_in.bias", "time_mlp_out.weight",
                                                      "time_mlp_out.bias"});
}

TEST_CASE("fourier_number_embedding: periods, interleaved encoding, exact decoding", "[layers][fone]") {
    fourier_number_embedding<32> f(fone_config{.bases = {10}, .int_digits = 3, .frac_digits = 2});
    REQUIRE(f.periods().size() == 5);
    CHECK(f.periods()[0] == Approx(0.1));   // digit 10^-2
    CHECK(f.periods()[4] == Approx(1000));  // digit 10^2
    float e[32];
    f.encode(12.34, e);
    CHECK(e[0] == Approx(std::cos(2 * M_PI * 12.34 / 0.1)).margin(1e-6));
    CHECK(e[1] == Approx(std::sin(2 * M_PI * 12.34 / 0.1)).margin(1e-6));
    CHECK(e[31] == 0.f);  // padding
    for (double v : {0.0, 12.34, 999.99, 1.7, 504.05, 0.01}) {
        f.encode(v, e);
        CHECK(f.decode(e) == Approx(v).margin(1e-9));
    }
    fourier_number_embedding<40> f25(fone_config{.bases = {2, 5}, .int_digits = 2, .frac_digits = 3});
    float e2[40];
    for (double v : {3.141, 97.009, 0.5, 42.0}) {
        f25.encode(v, e2);
        CHECK(f25.decode(e2) == Approx(v).margin(1e-9));
    }
    // Upstream's decoding matrix scores the true digit highest when the lower digits are zero.
    f.encode(30.0, e);
    double logits[10];
    f.digit_logits(e, 3, logits);
    CHECK(std::max_element(logits, logits + 10) - logits == 3);
    REQUIRE_THROWS_WITH(fourier_number_embedding<8>(fone_config{}), Catch::Contains("10 periods need 20 dims, width is 8"));
    fourier_number_embedding<32> pad(fone_config{.bases = {10}, .int_digits = 3, .frac_digits = 2, .zero_is_padding = true});
    pad.encode(0.0, e);
    CHECK(std::all_of(e, e + 32, [](float v) { return v == 0.f; }));
}

TEST_CASE("fourier_number_embedding: gradient with respect to the value", "[layers][fone][grad]") {
    fourier_number_embedding<8> f(fone_config{.bases = {10}, .int_digits = 2, .frac_digits = 1});
    std::vector<float> x{0.37f, 5.2f, 41.f}, y(24), dx(3);
    auto dy = test::random_vector(24, 370);
    grad_check_options o;
    o.eps = 1e-3;  // period 1 (digit 10^-1): third derivative ~ (2 pi)^3
    auto rep = test::check_with<decltype(f)::cache>(
        f, y, dy, [&](auto& c, workspace& ws) { f.forward(x, matrix_view<float, 8>(y.data(), 3), c, ws); },
        [&](const auto& c, workspace& ws) { f.backward(c, matrix_view<const float, 8>(dy.data(), 3), dx, ws); },
        {{"x", x, dx}}, o);
    test::require_passed(rep);
}

TEST_CASE("xval_embedding: value-scaled embedding, gradients, number head", "[layers][xval][grad]") {
    xval_embedding<6, 4> xv;
    rng r(380);
    xv.init(r);
    const std::int32_t ids[] = {2, 5, 2};
    std::vector<float> vals{1.f, -0.75f, 2.5f}, y(12), dv(3);
    auto dy = test::random_vector(12, 381);
    {
        workspace ws;
        decltype(xv)::cache c;
        xv.forward(ids, vals, matrix_view<float, 4>(y.data(), 3), c, ws);
        for (int j = 0; j < 4; ++j) CHECK(y[8 + j] == xv.token.weight.value[2 * 4 + j] * 2.5f);
    }
    auto rep = test::check_with<decltype(xv)::cache>(
        xv, y, dy, [&](auto& c, workspace& ws) { xv.forward(ids, vals, matrix_view<float, 4>(y.data(), 3), c, ws); },
        [&](const auto& c, workspace& ws) { xv.backward(c, matrix_view<const float, 4>(dy.data(), 3), dv, ws); },
        {{"values", vals, dv}});
    test::require_passed(rep);
    CHECK(param_names(xv) == std::vector<std::string>{"weight"});
    xval_number_head<4, 8> head;
    head.init(r);
    test::require_passed(check_layer_gradients(head, 3, 382));
    for (double v : {-3.0, 0.0, 0.5, 120.0}) CHECK(xval_log_decode(xval_log_encode(v, 1000), 1000) == Approx(v).margin(1e-12));
}
