// vlat/policies/normalizer.hpp -- per-dimension normalization of actions and proprio state.
//
// Two modes, both from dataset statistics (sim::action_stats / proprio_stats):
//   q01_q99   (OpenVLA BOUNDS_Q99)  x_n = clip(2 (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1)
//   mean_std  (LeRobot MEAN_STD)    x_n = (x - mean) / (std + 1e-8)
// on the masked dims; a dim whose mask is false passes through unchanged (the LIBERO gripper).
// unnormalize inverts both on their range (the q99 clip makes q01_q99 lossy outside [q01, q99]).
// Serialised as JSON {"mode": "q01_q99", "mean": [...], "std": [...], "q01": [...], "q99": [...],
// "mask": [true, ...]}, which a policy checkpoint stores under "vlat.normalization".
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/json.hpp"
#include "vlat/sim/dataset.hpp"

namespace vlat::policies {

enum class norm_mode { q01_q99, mean_std };

inline const char* norm_mode_name(norm_mode m) { return m == norm_mode::q01_q99 ? "q01_q99" : "mean_std"; }

struct normalizer {
    norm_mode mode = norm_mode::q01_q99;
    std::vector<float> mean, std, q01, q99;
    std::vector<bool> mask;  // true = normalized

    normalizer() = default;
    normalizer(const sim::dim_stats& s, norm_mode m) : mode(m), mean(s.mean), std(s.std), q01(s.q01), q99(s.q99), mask(s.mask) {
        check("normalizer");
    }
    // Identity over n dims (every dim passes through).
    static normalizer identity(std::size_t n) {
        normalizer z;
        z.mean.assign(n, 0.f);
        z.std.assign(n, 1.f);
        z.q01.assign(n, -1.f);
        z.q99.assign(n, 1.f);
        z.mask.assign(n, false);
        return z;
    }

    std::size_t dims() const noexcept { return mask.size(); }

    float normalize(float x, std::size_t k) const noexcept {
        if (!mask[k]) return x;
        if (mode == norm_mode::q01_q99) return std::clamp(2.f * (x - q01[k]) / (q99[k] - q01[k] + 1e-8f) - 1.f, -1.f, 1.f);
        return (x - mean[k]) / (std[k] + 1e-8f);
    }
    float unnormalize(float x, std::size_t k) const noexcept {
        if (!mask[k]) return x;
        if (mode == norm_mode::q01_q99) return 0.5f * (x + 1.f) * (q99[k] - q01[k] + 1e-8f) + q01[k];
        return x * (std[k] + 1e-8f) + mean[k];
    }
    // In place over rows of dims() values each.
    void normalize(std::span<float> x) const {
        VLAT_CHECK(dims() > 0 && x.size() % dims() == 0, "normalizer::normalize: " << x.size() << " values for " << dims() << " dims");
        for (std::size_t i = 0; i < x.size(); ++i) x[i] = normalize(x[i], i % dims());
    }
    void unnormalize(std::span<float> x) const {
        VLAT_CHECK(dims() > 0 && x.size() % dims() == 0, "normalizer::unnormalize: " << x.size() << " values for " << dims() << " dims");
        for (std::size_t i = 0; i < x.size(); ++i) x[i] = unnormalize(x[i], i % dims());
    }

    io::json::value to_json() const {
        using io::json::value;
        value o = value::make_object();
        o.set("mode", value::make_string(norm_mode_name(mode)));
        auto arr = [](const std::vector<float>& v) {
            value a = value::make_array();
            for (float f : v) a.push_back(value::make_number(double(f)));
            return a;
        };
        o.set("mean", arr(mean));
        o.set("std", arr(std));
        o.set("q01", arr(q01));
        o.set("q99", arr(q99));
        value m = value::make_array();
        for (bool b : mask) m.push_back(value::make_bool(b));
        o.set("mask", std::move(m));
        return o;
    }
    // who names the checkpoint entry in errors ("vlat.normalization.action").
    static normalizer from_json(const io::json::value& o, const std::string& who) {
        VLAT_CHECK(o.is_object(), who << ": expected a JSON object");
        normalizer z;
        const auto* mode = o.find("mode");
        VLAT_CHECK(mode && mode->is_string(), who << ": 'mode' missing or not a string");
        if (mode->as_string() == "q01_q99")
            z.mode = norm_mode::q01_q99;
        else if (mode->as_string() == "mean_std")
            z.mode = norm_mode::mean_std;
        else
            VLAT_CHECK(false, who << ": unknown mode '" << mode->as_string() << "' (q01_q99 or mean_std)");
        auto floats = [&](const char* key) {
            const auto* a = o.find(key);
            VLAT_CHECK(a && a->is_array(), who << ": '" << key << "' missing or not an array");
            std::vector<float> v;
            for (const auto& x : a->as_array()) {
                VLAT_CHECK(x.is_number(), who << ": '" << key << "' holds a non-number");
                // A double outside float's range has no float value (the conversion is undefined).
                const double d = x.as_double();
                VLAT_CHECK(std::fabs(d) <= double(std::numeric_limits<float>::max()),
                           who << ": '" << key << "' holds " << x.lexeme() << ", outside the float range");
                v.push_back(float(d));
            }
            return v;
        };
        z.mean = floats("mean");
        z.std = floats("std");
        z.q01 = floats("q01");
        z.q99 = floats("q99");
        const auto* m = o.find("mask");
        VLAT_CHECK(m && m->is_array(), who << ": 'mask' missing or not an array");
        for (const auto& x : m->as_array()) {
            VLAT_CHECK(x.is_bool(), who << ": 'mask' holds a non-boolean");
            z.mask.push_back(x.as_bool());
        }
        z.check(who);
        return z;
    }

private:
    void check(const std::string& who) const {
        const std::size_t n = mask.size();
        VLAT_CHECK(n > 0, who << ": no dims");
        VLAT_CHECK(mean.size() == n && std.size() == n && q01.size() == n && q99.size() == n,
                   who << ": mean/std/q01/q99/mask have " << mean.size() << "/" << std.size() << "/" << q01.size() << "/"
                       << q99.size() << "/" << n << " entries (must all match)");
        for (std::size_t k = 0; k < n; ++k)
            VLAT_CHECK(std::isfinite(mean[k]) && std::isfinite(std[k]) && std::isfinite(q01[k]) && std::isfinite(q99[k]) &&
                           std[k] >= 0 && q99[k] >= q01[k],
                       who << ": dim " << k << " has invalid statistics (mean " << mean[k] << ", std " << std[k] << ", q01 "
                           << q01[k] << ", q99 " << q99[k] << ")");
    }
};

}  // namespace vlat::policies
