// vlat/sim/image.hpp -- 8-bit RGB images, episode strips and seeded sensor effects.
//
// rgb_image stores H*W*3 bytes, row 0 = top, channels R, G, B; pixel (x, y) starts at byte
// 3*(y*W + x). The image operations here are what the world applies to camera frames:
//   hstack / vstack        concatenate frames into an episode strip or a camera stack
//   add_gaussian_noise     v' = clamp(round(v + sigma * n)), n ~ N(0, 1) per channel
//   apply_color_jitter     brightness, contrast and saturation factors (torchvision's formulas,
//                          computed in float and rounded once)
//   rotate_180             the "upside-down" convention of MuJoCo offscreen renders
//   upscale_nearest        k x k pixel blocks, for viewing small frames
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"

namespace vlat::sim {

struct rgb_image {
    int width = 0, height = 0;
    std::vector<std::uint8_t> pixels;  // H*W*3, row 0 = top, RGB

    std::uint8_t* pixel(int x, int y) noexcept { return pixels.data() + 3 * (std::size_t(y) * std::size_t(width) + std::size_t(x)); }
    const std::uint8_t* pixel(int x, int y) const noexcept { return pixels.data() + 3 * (std::size_t(y) * std::size_t(width) + std::size_t(x)); }
    bool empty() const noexcept { return width == 0 || height == 0; }
};

// A W x H image filled with one colour (values in [0, 255]).
inline rgb_image make_image(int width, int height, std::array<std::uint8_t, 3> fill = {0, 0, 0}) {
    VLAT_CHECK(width >= 0 && height >= 0, "make_image: negative size " << width << "x" << height);
    rgb_image img;
    img.width = width;
    img.height = height;
    img.pixels.resize(std::size_t(width) * std::size_t(height) * 3);
    for (std::size_t i = 0; i < img.pixels.size(); i += 3) {
        img.pixels[i] = fill[0];
        img.pixels[i + 1] = fill[1];
        img.pixels[i + 2] = fill[2];
    }
    return img;
}

namespace detail {
inline void check_image(const rgb_image& img, const char* what, std::size_t index) {
    VLAT_CHECK(img.width >= 0 && img.height >= 0, what << ": frame " << index << " has negative size " << img.width << "x" << img.height);
    VLAT_CHECK(img.pixels.size() == std::size_t(img.width) * std::size_t(img.height) * 3,
               what << ": frame " << index << " (" << img.width << "x" << img.height << ") holds " << img.pixels.size()
                    << " bytes, expected W*H*3 = " << std::size_t(img.width) * std::size_t(img.height) * 3);
}
}  // namespace detail

// Frames side by side, left to right; all frames must have the same height.
inline rgb_image hstack(std::span<const rgb_image> frames) {
    VLAT_CHECK(!frames.empty(), "hstack: no frames");
    const int h = frames[0].height;
    int w = 0;
    for (std::size_t k = 0; k < frames.size(); ++k) {
        detail::check_image(frames[k], "hstack", k);
        VLAT_CHECK(frames[k].height == h, "hstack: frame " << k << " has height " << frames[k].height << ", frame 0 has " << h);
        w += frames[k].width;
    }
    rgb_image out;
    out.width = w;
    out.height = h;
    out.pixels.resize(std::size_t(w) * std::size_t(h) * 3);
    for (int y = 0; y < h; ++y) {
        std::uint8_t* dst = out.pixel(0, y);
        for (const rgb_image& f : frames) {
            const std::size_t row = std::size_t(f.width) * 3;
            std::copy_n(f.pixel(0, y), row, dst);
            dst += row;
        }
    }
    return out;
}

// Frames top to bottom; all frames must have the same width.
inline rgb_image vstack(std::span<const rgb_image> frames) {
    VLAT_CHECK(!frames.empty(), "vstack: no frames");
    const int w = frames[0].width;
    int h = 0;
    for (std::size_t k = 0; k < frames.size(); ++k) {
        detail::check_image(frames[k], "vstack", k);
        VLAT_CHECK(frames[k].width == w, "vstack: frame " << k << " has width " << frames[k].width << ", frame 0 has " << w);
        h += frames[k].height;
    }
    rgb_image out;
    out.width = w;
    out.height = h;
    out.pixels.reserve(std::size_t(w) * std::size_t(h) * 3);
    for (const rgb_image& f : frames) out.pixels.insert(out.pixels.end(), f.pixels.begin(), f.pixels.end());
    return out;
}

// Each pixel repeated as a k x k block (nearest neighbour), for looking at 64 x 64 frames.
inline rgb_image upscale_nearest(const rgb_image& img, int k) {
    detail::check_image(img, "upscale_nearest", 0);
    VLAT_CHECK(k >= 1, "upscale_nearest: factor must be >= 1, got " << k);
    rgb_image out;
    out.width = img.width * k;
    out.height = img.height * k;
    out.pixels.resize(std::size_t(out.width) * std::size_t(out.height) * 3);
    for (int y = 0; y < out.height; ++y)
        for (int x = 0; x < out.width; ++x) std::copy_n(img.pixel(x / k, y / k), 3, out.pixel(x, y));
    return out;
}

// In place: pixel (x, y) <- pixel (W-1-x, H-1-y).
inline void rotate_180(rgb_image& img) {
    detail::check_image(img, "rotate_180", 0);
    const std::size_t n = std::size_t(img.width) * std::size_t(img.height);
    std::uint8_t* p = img.pixels.data();
    for (std::size_t i = 0; i < n / 2; ++i) std::swap_ranges(p + 3 * i, p + 3 * i + 3, p + 3 * (n - 1 - i));
}

namespace detail {
// Inverse of the standard normal CDF, Acklam's rational approximation (relative error < 1.2e-9
// on (0, 1)); built on vlat's deterministic log so the table below is the same on every platform.
inline double inverse_normal_cdf(double p) noexcept {
    constexpr double a[] = {-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
                            1.383577518672690e+02,  -3.066479806614716e+01, 2.506628277459239e+00};
    constexpr double b[] = {-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
                            6.680131188771972e+01,  -1.328068155288572e+01};
    constexpr double c[] = {-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
                            -2.549732539343734e+00, 4.374664141464968e+00,  2.938163982698783e+00};
    constexpr double d[] = {7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00};
    constexpr double p_low = 0.02425;
    if (p < p_low) {
        const double q = std::sqrt(-2.0 * vlat::detail::det_log(p));
        return (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) /
               ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0);
    }
    if (p > 1.0 - p_low) return -inverse_normal_cdf(1.0 - p);
    const double q = p - 0.5, r = q * q;
    return (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q /
           (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0);
}

// N(0, 1) at the 4096 equiprobable quantiles (k + 1/2)/4096. Indexing it with 12 uniform random
// bits draws a discretised standard normal (std 0.9998, tails cut at +-3.67): for 8-bit pixels
// this is indistinguishable from exact sampling and costs a table load instead of a log and sqrt.
inline constexpr int normal_table_bits = 12;
inline const std::array<float, 1u << normal_table_bits>& normal_quantile_table() {
    static const auto table = [] {
        std::array<float, 1u << normal_table_bits> t{};
        for (std::size_t k = 0; k < t.size(); ++k) t[k] = static_cast<float>(inverse_normal_cdf((double(k) + 0.5) / double(t.size())));
        return t;
    }();
    return table;
}

inline float clamp01(float v) noexcept { return std::min(std::max(v, 0.f), 1.f); }  // branch-free min/max
inline std::uint8_t clamp_round_u8(float v) noexcept { return static_cast<std::uint8_t>(std::min(std::max(v, 0.f), 255.f) + 0.5f); }
}  // namespace detail

// Additive Gaussian sensor noise with standard deviation `sigma` in 8-bit levels (LIBERO-Plus
// levels are sigma = 4..32 at 64 px). Five 12-bit draws per rng output, consumed in pixel order, so
// the result depends only on the image and the rng state.
inline void add_gaussian_noise(rgb_image& img, float sigma, vlat::rng& r) {
    detail::check_image(img, "add_gaussian_noise", 0);
    VLAT_CHECK(std::isfinite(sigma) && sigma >= 0.f, "add_gaussian_noise: sigma must be finite and >= 0, got " << sigma);
    if (sigma == 0.f) return;
    const auto& table = detail::normal_quantile_table();
    constexpr int per_draw = 64 / detail::normal_table_bits;
    constexpr std::uint64_t mask = (1u << detail::normal_table_bits) - 1;
    std::uint64_t bits = 0;
    int left = 0;
    for (std::uint8_t& v : img.pixels) {
        if (left == 0) {
            bits = r.next();
            left = per_draw;
        }
        const float n = table[bits & mask];
        bits >>= detail::normal_table_bits;
        --left;
        v = detail::clamp_round_u8(float(v) + sigma * n);
    }
}

// Colour jitter factors; 1 = identity. Applied in the order brightness, contrast, saturation with
// torchvision's definitions, clamping to [0, 1] after each (pixel values x in [0, 1]):
//   brightness b:  x' = b x
//   contrast c:    x' = c x + (1 - c) m,  m = mean over the image of gray(x)
//   saturation s:  x' = s x + (1 - s) gray(x),  gray = 0.299 R + 0.587 G + 0.114 B
// The result is rounded to 8 bits once, at the end.
struct color_jitter {
    float brightness = 1.f, contrast = 1.f, saturation = 1.f;
};

// torchvision.transforms.ColorJitter's sampling: each factor uniform in [max(0, 1 - x), 1 + x].
inline color_jitter sample_color_jitter(vlat::rng& r, float brightness, float contrast, float saturation) {
    VLAT_CHECK(brightness >= 0.f && contrast >= 0.f && saturation >= 0.f,
               "sample_color_jitter: ranges must be >= 0, got " << brightness << ", " << contrast << ", " << saturation);
    auto factor = [&](float x) { return r.uniform(std::max(0.f, 1.f - x), 1.f + x); };
    color_jitter j;
    j.brightness = factor(brightness);
    j.contrast = factor(contrast);
    j.saturation = factor(saturation);
    return j;
}

inline void apply_color_jitter(rgb_image& img, const color_jitter& j) {
    detail::check_image(img, "apply_color_jitter", 0);
    VLAT_CHECK(j.brightness >= 0.f && j.contrast >= 0.f && j.saturation >= 0.f,
               "apply_color_jitter: factors must be >= 0, got " << j.brightness << ", " << j.contrast << ", " << j.saturation);
    const std::size_t n = std::size_t(img.width) * std::size_t(img.height);
    if (n == 0) return;
    // Brightness and contrast act on each channel value alone and the contrast mean is linear in the
    // channels, so both reduce to 256-entry tables built from per-channel histograms (exact
    // integer counts: the mean does not depend on the pixel order).
    // Four interleaved copies, so that runs of one colour (the renderer's flat faces) do not chain
    // every increment on the previous one.
    std::uint8_t* const px = img.pixels.data();  // hoisted: byte stores may alias the vector's members
    std::array<std::uint32_t, 4 * 3 * 256> hist4{};
    for (std::size_t i = 0; i < n; ++i) {
        const std::uint8_t* p = px + 3 * i;
        std::uint32_t* h = hist4.data() + 768 * (i & 3);
        ++h[p[0]];
        ++h[256 + p[1]];
        ++h[512 + p[2]];
    }
    std::array<std::uint32_t, 3 * 256> hist{};
    for (std::size_t k = 0; k < hist.size(); ++k) hist[k] = hist4[k] + hist4[768 + k] + hist4[1536 + k] + hist4[2304 + k];
    std::array<float, 256> bright;
    for (int v = 0; v < 256; ++v) bright[std::size_t(v)] = std::min(1.f, j.brightness * (float(v) / 255.f));
    const double weight[3] = {0.299, 0.587, 0.114};
    double mean = 0.0;
    for (int k = 0; k < 3; ++k)
        for (std::size_t v = 0; v < 256; ++v) mean += weight[k] * double(hist[256 * std::size_t(k) + v]) * double(bright[v]);
    const float m = static_cast<float>(mean / double(n));
    std::array<float, 256> contrasted;
    for (std::size_t v = 0; v < 256; ++v) contrasted[v] = detail::clamp01(j.contrast * bright[v] + (1.f - j.contrast) * m);
    const float s = j.saturation, one_minus_s = 1.f - j.saturation;
    for (std::size_t i = 0; i < n; ++i) {
        std::uint8_t* p = px + 3 * i;
        const float c0 = contrasted[p[0]], c1 = contrasted[p[1]], c2 = contrasted[p[2]];
        const float gr = one_minus_s * (0.299f * c0 + 0.587f * c1 + 0.114f * c2);
        p[0] = detail::clamp_round_u8(255.f * detail::clamp01(s * c0 + gr));
        p[1] = detail::clamp_round_u8(255.f * detail::clamp01(s * c1 + gr));
        p[2] = detail::clamp_round_u8(255.f * detail::clamp01(s * c2 + gr));
    }
}

}  // namespace vlat::sim
