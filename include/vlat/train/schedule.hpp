// vlat/train/schedule.hpp -- learning-rate schedules, as functions of the 0-based step.
//
// warmup_cosine is optax.warmup_cosine_decay_schedule, which openpi uses with
// init = peak / (warmup + 1) and the other defaults in reference/upstream-defaults.md:
//   s <  warmup:            lr = init + (peak - init) s / warmup
//   s >= warmup:            lr = floor + (peak - floor) (1 + cos(pi min(s - warmup, D) / D)) / 2,
//                           D = decay_steps - warmup   (decay_steps counts the warmup, as optax)
// so lr(warmup) = peak and lr(s) = floor for s >= decay_steps.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>

#include "vlat/core/assert.hpp"

namespace vlat::train {

struct constant_schedule {
    double lr = 1e-3;
    double operator()(std::uint64_t) const noexcept { return lr; }
};

struct warmup_cosine_schedule {
    double peak_lr;
    std::uint64_t warmup_steps;
    std::uint64_t decay_steps;  // total schedule length including warmup
    double floor_lr = 0;
    double init_lr = -1;        // < 0: peak / (warmup + 1), openpi's choice

    warmup_cosine_schedule(double peak, std::uint64_t warmup, std::uint64_t decay, double floor = 0, double init = -1)
        : peak_lr(peak), warmup_steps(warmup), decay_steps(decay), floor_lr(floor), init_lr(init) {
        VLAT_CHECK(decay > warmup, "warmup_cosine_schedule: decay_steps (" << decay << ") must exceed warmup_steps (" << warmup << ")");
        VLAT_CHECK(peak >= 0 && floor >= 0, "warmup_cosine_schedule: learning rates must be >= 0");
    }
    double initial() const noexcept { return init_lr >= 0 ? init_lr : peak_lr / double(warmup_steps + 1); }
    double operator()(std::uint64_t step) const noexcept {
        if (step < warmup_steps) return initial() + (peak_lr - initial()) * double(step) / double(warmup_steps);
        const double d = double(decay_steps - warmup_steps);
        const double t = std::min(double(step - warmup_steps), d) / d;
        return floor_lr + (peak_lr - floor_lr) * 0.5 * (1 + std::cos(std::numbers::pi * t));
    }
};

}  // namespace vlat::train
