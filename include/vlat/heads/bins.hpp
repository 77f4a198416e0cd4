// vlat/heads/bins.hpp -- OpenVLA's uniform action bins over the normalized range [-1, 1].
//
// Source: openvla/openvla prismatic/vla/action_tokenizer.py.
//   edges   = linspace(-1, 1, 256)                 256 edges = 255 intervals
//   centers = (edges[:-1] + edges[1:]) / 2          255 centers
//   encode: d = digitize(clip(a, -1, 1), edges) in [1, 256]; class b = d - 1 in [0, 255]
//           (numpy digitize, right=False: edges[d-1] <= a < edges[d]; only a == 1 gives d = 256)
//   decode: centers[clip(b, 0, 254)]                 class 255 (a == 1 exactly) decodes as 254
//   vocab token id = vocab_size - d = vocab_size - 1 - b (the last 256 ids of the vocabulary)
// So there are 256 classes for cross-entropy but 255 distinct decoded values; the worst
// round-trip error inside [-1, 1] is half an interval, 1/255.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>

#include "vlat/core/assert.hpp"

namespace vlat::heads {

struct uniform_bins {
    static constexpr std::size_t num_edges = 256;
    static constexpr std::size_t num_classes = 256;           // digitize outcomes d - 1
    static constexpr std::size_t num_centers = num_edges - 1;  // 255 decodable values

    // edges[i] = -1 + 2 i / 255, computed as numpy's linspace does (start + i * step).
    static constexpr double edge(std::size_t i) noexcept { return -1.0 + double(i) * (2.0 / double(num_edges - 1)); }
    static constexpr double center(std::size_t i) noexcept { return 0.5 * (edge(i) + edge(i + 1)); }

    // Class b in [0, 255] of a value (clipped to [-1, 1]); NaN is rejected.
    static std::int32_t encode(float a) {
        VLAT_CHECK(!std::isnan(a), "uniform_bins::encode: NaN action value");
        const double x = a < -1.f ? -1.0 : (a > 1.f ? 1.0 : double(a));
        // digitize: d = number of edges <= x. The division gives the candidate; the two compares
        // make the result exact at the edges despite rounding in (x + 1) * 127.5.
        std::int64_t d = static_cast<std::int64_t>(std::floor((x + 1.0) * (double(num_edges - 1) / 2.0))) + 1;
        if (d < 1) d = 1;
        if (d > std::int64_t(num_edges)) d = num_edges;
        while (d < std::int64_t(num_edges) && edge(std::size_t(d)) <= x) ++d;
        while (d > 1 && edge(std::size_t(d - 1)) > x) --d;
        return static_cast<std::int32_t>(d - 1);
    }
    static float decode(std::int32_t b) noexcept {
        const std::int32_t i = b < 0 ? 0 : (b > std::int32_t(num_centers - 1) ? std::int32_t(num_centers - 1) : b);
        return static_cast<float>(center(std::size_t(i)));
    }
    // OpenVLA's vocabulary ids: token = vocab_size - 1 - b; decode uses the unpadded vocab size.
    static std::int64_t to_vocab(std::int32_t b, std::int64_t vocab_size) noexcept { return vocab_size - 1 - b; }
    static std::int32_t from_vocab(std::int64_t token, std::int64_t vocab_size) noexcept {
        return static_cast<std::int32_t>(vocab_size - 1 - token);
    }
};

// Quantization error of the bin round trip a -> encode -> decode over values (already
// normalized): mean and max of |a - decode(encode(a))|.
struct quantization_error {
    double mean_abs = 0;
    double max_abs = 0;
};
inline quantization_error bin_quantization_error(std::span<const float> values) {
    quantization_error e;
    for (float a : values) {
        const double d = std::fabs(double(a) - double(uniform_bins::decode(uniform_bins::encode(a))));
        e.mean_abs += d;
        if (d > e.max_abs) e.max_abs = d;
    }
    if (!values.empty()) e.mean_abs /= double(values.size());
    return e;
}

}  // namespace vlat::heads
