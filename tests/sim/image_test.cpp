#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/image.hpp"

namespace {

using vlat::sim::make_image;
using vlat::sim::rgb_image;

rgb_image random_image(int w, int h, std::uint64_t seed) {
    vlat::rng r(seed);
    rgb_image img = make_image(w, h);
    for (auto& v : img.pixels) v = std::uint8_t(r.below(256));
    return img;
}

}  // namespace

TEST_CASE("hstack and vstack place frames side by side and on top of each other", "[sim][image]") {
    const std::vector<rgb_image> frames = {make_image(2, 3, {10, 20, 30}), make_image(4, 3, {40, 50, 60}), make_image(1, 3, {70, 80, 90})};
    const rgb_image strip = vlat::sim::hstack(frames);
    REQUIRE(strip.width == 7);
    REQUIRE(strip.height == 3);
    for (int y = 0; y < 3; ++y)
        for (int x = 0; x < 7; ++x) {
            const std::uint8_t expect = x < 2 ? 10 : x < 6 ? 40 : 70;
            CHECK(strip.pixel(x, y)[0] == expect);
            CHECK(strip.pixel(x, y)[2] == expect + 20);
        }
    const std::vector<rgb_image> tall = {make_image(3, 1, {1, 2, 3}), make_image(3, 2, {4, 5, 6})};
    const rgb_image stack = vlat::sim::vstack(tall);
    REQUIRE(stack.width == 3);
    REQUIRE(stack.height == 3);
    CHECK(stack.pixel(2, 0)[1] == 2);
    CHECK(stack.pixel(0, 1)[1] == 5);
    CHECK(stack.pixel(1, 2)[2] == 6);

    const std::vector<rgb_image> bad = {make_image(2, 3), make_image(2, 4)};
    CHECK_THROWS_WITH(vlat::sim::hstack(bad), Catch::Contains("frame 1 has height 4, frame 0 has 3"));
    CHECK_THROWS_WITH(vlat::sim::hstack(std::span<const rgb_image>{}), Catch::Contains("no frames"));
    const std::vector<rgb_image> bad_w = {make_image(2, 3), make_image(3, 3)};
    CHECK_THROWS_WITH(vlat::sim::vstack(bad_w), Catch::Contains("frame 1 has width 3"));
}

TEST_CASE("rotate_180 maps (x, y) to (W-1-x, H-1-y)", "[sim][image]") {
    for (auto [w, h] : {std::pair{5, 3}, std::pair{4, 4}, std::pair{1, 1}}) {
        const rgb_image a = random_image(w, h, 5);
        rgb_image b = a;
        vlat::sim::rotate_180(b);
        for (int y = 0; y < h; ++y)
            for (int x = 0; x < w; ++x)
                for (int k = 0; k < 3; ++k) REQUIRE(b.pixel(x, y)[k] == a.pixel(w - 1 - x, h - 1 - y)[k]);
        vlat::sim::rotate_180(b);
        CHECK(b.pixels == a.pixels);
    }
}

TEST_CASE("upscale_nearest repeats each pixel as a k x k block", "[sim][image]") {
    const rgb_image a = random_image(3, 2, 9);
    const rgb_image b = vlat::sim::upscale_nearest(a, 4);
    REQUIRE(b.width == 12);
    REQUIRE(b.height == 8);
    for (int y = 0; y < 8; ++y)
        for (int x = 0; x < 12; ++x)
            for (int k = 0; k < 3; ++k) REQUIRE(b.pixel(x, y)[k] == a.pixel(x / 4, y / 4)[k]);
    CHECK(vlat::sim::upscale_nearest(a, 1).pixels == a.pixels);
    CHECK_THROWS_WITH(vlat::sim::upscale_nearest(a, 0), Catch::Contains("factor must be >= 1"));
}

TEST_CASE("normal quantile table: symmetric, unit variance to 1e-3", "[sim][image]") {
    const auto& t = vlat::sim::detail::normal_quantile_table();
    double s2 = 0.0;
    for (std::size_t k = 0; k < t.size(); ++k) {
        REQUIRE(t[k] == Approx(-t[t.size() - 1 - k]).margin(1e-6));
        s2 += double(t[k]) * t[k];
    }
    // Variance of the 4096-point discretisation: 1 minus the clipped tails, about 0.9996.
    CHECK(s2 / double(t.size()) == Approx(1.0).margin(1e-3));
    // Acklam's approximation at known quantiles: Phi^-1(0.975) = 1.959964, Phi^-1(0.001) = -3.090232.
    CHECK(vlat::sim::detail::inverse_normal_cdf(0.975) == Approx(1.959963985).margin(1e-8));
    CHECK(vlat::sim::detail::inverse_normal_cdf(0.001) == Approx(-3.090232306).margin(1e-8));
}

TEST_CASE("add_gaussian_noise: mean 0, requested sigma, Gaussian mass, seeded", "[sim][image]") {
    const std::uint64_t seed = vlat::test::test_seed(21);
    INFO("seed " << seed);
    const float sigma = 8.f;
    rgb_image img = make_image(64, 64, {128, 128, 128});
    vlat::rng r(seed);
    vlat::sim::add_gaussian_noise(img, sigma, r);
    const double n = double(img.pixels.size());  // 12288 samples
    double sum = 0.0, sum2 = 0.0;
    int within = 0;
    for (std::uint8_t v : img.pixels) {
        const double d = double(v) - 128.0;
        sum += d;
        sum2 += d * d;
        within += std::abs(d) <= 8.0;
    }
    const double mean = sum / n, sd = std::sqrt(sum2 / n - mean * mean);
    // Standard errors: mean 8/sqrt(n) = 0.072, sd 8/sqrt(2n) = 0.051; bounds are about 4-5 SE.
    CHECK(std::abs(mean) < 0.3);
    CHECK(sd == Approx(std::sqrt(64.0 + 1.0 / 12.0)).margin(0.25));  // rounding to levels adds 1/12
    // |round(8 z)| <= 8 iff |z| < 8.5/8: P = erf(8.5/8/sqrt 2) = 0.712; SE 0.0041, bound 0.015.
    CHECK(within / n == Approx(std::erf(8.5 / 8.0 / std::sqrt(2.0))).margin(0.015));

    rgb_image again = make_image(64, 64, {128, 128, 128}), other = again;
    vlat::rng r2(seed), r3(seed + 1);
    vlat::sim::add_gaussian_noise(again, sigma, r2);
    vlat::sim::add_gaussian_noise(other, sigma, r3);
    CHECK(again.pixels == img.pixels);
    CHECK(other.pixels != img.pixels);

    rgb_image bright = make_image(16, 16, {250, 3, 128});
    vlat::rng r4(seed);
    vlat::sim::add_gaussian_noise(bright, 32.f, r4);
    int hit_top = 0, hit_bottom = 0;
    for (int i = 0; i < 256; ++i) {
        hit_top += bright.pixels[3 * std::size_t(i)] == 255;
        hit_bottom += bright.pixels[3 * std::size_t(i) + 1] == 0;
    }
    CHECK(hit_top > 100);  // P(5 + 32 z > 255 - 250 - 0.5) ~ 0.44; clamps rather than wraps
    CHECK(hit_bottom > 100);

    rgb_image same = make_image(4, 4, {7, 8, 9});
    vlat::sim::add_gaussian_noise(same, 0.f, r4);
    CHECK(same.pixels == make_image(4, 4, {7, 8, 9}).pixels);
    CHECK_THROWS_WITH(vlat::sim::add_gaussian_noise(same, -1.f, r4), Catch::Contains("sigma"));
}

TEST_CASE("apply_color_jitter: torchvision's brightness, contrast, saturation formulas", "[sim][image]") {
    const rgb_image src = random_image(19, 11, vlat::test::test_seed(22));
    const vlat::sim::color_jitter j{1.3f, 0.6f, 1.7f};
    rgb_image img = src;
    vlat::sim::apply_color_jitter(img, j);
    // Reference in double, straight from the documented formulas.
    const std::size_t n = std::size_t(src.width * src.height);
    std::vector<double> x(3 * n);
    for (std::size_t i = 0; i < 3 * n; ++i) x[i] = std::min(1.0, 1.3 * src.pixels[i] / 255.0);
    auto gray = [&](std::size_t i) { return 0.299 * x[3 * i] + 0.587 * x[3 * i + 1] + 0.114 * x[3 * i + 2]; };
    double m = 0.0;
    for (std::size_t i = 0; i < n; ++i) m += gray(i);
    m /= double(n);
    for (double& v : x) v = std::clamp(0.6 * v + 0.4 * m, 0.0, 1.0);
    int worst = 0;
    for (std::size_t i = 0; i < n; ++i) {
        const double g = gray(i);
        for (int k = 0; k < 3; ++k) {
            const double v = std::clamp(1.7 * x[3 * i + std::size_t(k)] - 0.7 * g, 0.0, 1.0);
            worst = std::max(worst, std::abs(int(std::lround(255.0 * v)) - int(img.pixels[3 * i + std::size_t(k)])));
        }
    }
    // float vs double rounding can move a value sitting on a .5 boundary by one level.
    CHECK(worst <= 1);

    rgb_image same = src;
    vlat::sim::apply_color_jitter(same, {});
    CHECK(same.pixels == src.pixels);

    vlat::rng r(3);
    const vlat::sim::color_jitter s = vlat::sim::sample_color_jitter(r, 0.4f, 0.2f, 1.5f);
    CHECK(s.brightness >= 0.6f);
    CHECK(s.brightness <= 1.4f);
    CHECK(s.contrast >= 0.8f);
    CHECK(s.contrast <= 1.2f);
    CHECK(s.saturation >= 0.f);
    CHECK(s.saturation <= 2.5f);
    CHECK_THROWS_AS(vlat::sim::apply_color_jitter(same, {-1.f, 1.f, 1.f}), vlat::error);
}
