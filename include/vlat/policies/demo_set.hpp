// vlat/policies/demo_set.hpp -- demonstrations as training samples for a policy.
//
// demo_set<Policy> turns a sim::dataset of expert episodes into (observation, target chunk)
// samples in model units: every step t of every episode is a sample; images are random-shifted
// (DrQ) when asked; proprio and actions go through the policy's normalizers.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/dataset.hpp"

namespace vlat::policies {

// ---------------------------------------------------------------------------------------------
// Demonstrations as training samples

struct demo_set_options {
    int shift = 4;  // random-shift augmentation (DrQ): pad by `shift` (edge replicate), random crop back
};

// Every step t of every episode is a sample: observation at t, target chunk a[t .. t+C) (past the
// episode's end the chunk holds still: zero motion, the last gripper command), normalized.
// The set refers to the dataset's frames without copying them: the dataset must outlive it.
template <class Policy>
class demo_set {
public:
    static constexpr std::size_t C = Policy::C, A = Policy::A, L = Policy::L, P = Policy::P;
    static constexpr std::size_t S = Policy::backbone_t::image_size;

    demo_set(const sim::dataset& d, const Policy& p, demo_set_options opt = {}) : data_(&d), opt_(opt) {
        VLAT_CHECK(A == libero_action_dim, "demo_set: the policy's action dim must be " << libero_action_dim);
        VLAT_CHECK(opt.shift >= 0 && std::size_t(opt.shift) < S, "demo_set: shift " << opt.shift << " outside [0, " << S << ")");
        std::size_t e = 0;
        for (const auto& ep : d.episodes) {
            VLAT_CHECK(!ep.actions.empty(), "demo_set: episode " << e << " has no steps");
            VLAT_CHECK(ep.agentview.size() == ep.actions.size(), "demo_set: episode " << e << " has " << ep.agentview.size()
                                                                   << " agentview frames for " << ep.actions.size()
                                                                   << " steps (record with images)");
            if constexpr (Policy::backbone_t::has_wrist)
                VLAT_CHECK(ep.wrist.size() == ep.actions.size(), "demo_set: episode " << e << " has " << ep.wrist.size()
                                                                   << " wrist frames for " << ep.actions.size() << " steps");
            std::vector<std::int32_t> ids(L);
            std::vector<std::uint8_t> valid(L);
            encode_text_slot(p.tokenizer, ep.language, ids, valid);
            text_.insert(text_.end(), ids.begin(), ids.end());
            valid_.insert(valid_.end(), valid.begin(), valid.end());
            for (std::size_t t = 0; t < ep.actions.size(); ++t) samples_.push_back({std::uint32_t(e), std::uint32_t(t)});
            ++e;
        }
        VLAT_CHECK(!samples_.empty(), "demo_set: the dataset has no steps");
        anorm_ = p.action_norm;
        pnorm_ = p.proprio_norm;
    }

    std::size_t size() const noexcept { return samples_.size(); }
    std::size_t episodes() const noexcept { return data_->episodes.size(); }

    // Slot b of bt <- sample i (augmented with r when shift > 0).
    template <class Batch>
    void fill(Batch& bt, std::size_t b, std::size_t i, rng& r) const {
        const auto [e, t] = samples_[i];
        const sim::episode_record& ep = data_->episodes[e];
        int dx = 0, dy = 0;
        if (opt_.shift > 0) {
            dx = int(r.below(std::uint64_t(2 * opt_.shift + 1))) - opt_.shift;
            dy = int(r.below(std::uint64_t(2 * opt_.shift + 1))) - opt_.shift;
        }
        shifted(ep.agentview[t], dx, dy, bt.image.data() + b * Policy::image_dim);
        if constexpr (Policy::backbone_t::has_wrist) shifted(ep.wrist[t], dx, dy, bt.wrist.data() + b * Policy::image_dim);
        if constexpr (Policy::backbone_t::has_proprio)
            for (std::size_t k = 0; k < P; ++k) bt.proprio[b * P + k] = pnorm_.normalize(ep.proprio[t][k], k);
        std::memcpy(bt.text.data() + b * L, text_.data() + std::size_t(e) * L, L * sizeof(std::int32_t));
        std::memcpy(bt.text_valid.data() + b * L, valid_.data() + std::size_t(e) * L, L);
        const std::size_t n = ep.actions.size();
        for (std::size_t c = 0; c < C; ++c) {
            float* dst = bt.actions.data() + (b * C + c) * A;
            if (t + c < n) {
                for (std::size_t k = 0; k < A; ++k) dst[k] = anorm_.normalize(ep.actions[t + c][k], k);
            } else {
                const auto& last = ep.actions[n - 1];
                for (std::size_t k = 0; k < A; ++k) dst[k] = anorm_.normalize(k + 1 == A ? last[k] : 0.f, k);
            }
        }
    }
    // A minibatch of B samples drawn uniformly with replacement.
    template <class Batch>
    void sample(Batch& bt, std::size_t B, rng& r) const {
        if (bt.size != B) bt.resize(B);
        for (std::size_t b = 0; b < B; ++b) fill(bt, b, std::size_t(r.below(samples_.size())), r);
    }

private:
    struct ref {
        std::uint32_t episode, step;
    };
    // img shifted by (dx, dy) with edge replication -> floats in [0, 1].
    static void shifted(const sim::rgb_image& img, int dx, int dy, float* dst) {
        const int s = int(S);
        for (int y = 0; y < s; ++y) {
            const int sy = std::clamp(y + dy, 0, s - 1);
            for (int x = 0; x < s; ++x) {
                const int sx = std::clamp(x + dx, 0, s - 1);
                const std::uint8_t* px = img.pixel(sx, sy);
                float* o = dst + 3 * (std::size_t(y) * S + std::size_t(x));
                o[0] = float(px[0]) * (1.f / 255.f);
                o[1] = float(px[1]) * (1.f / 255.f);
                o[2] = float(px[2]) * (1.f / 255.f);
            }
        }
    }

    const sim::dataset* data_;
    demo_set_options opt_;
    std::vector<ref> samples_;
    std::vector<std::int32_t> text_;
    std::vector<std::uint8_t> valid_;
    normalizer anorm_, pnorm_;
};

}  // namespace vlat::policies
