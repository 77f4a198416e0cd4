// vlat/train/ema.hpp -- exponential moving average of a model's weights.
//
// shadow = decay shadow + (1 - decay) value after each update() (openpi: decay 0.99 / 0.999),
// for every parameter including frozen ones (a frozen value is constant, so its average stays
// equal to it). The shadow is built by the model's visitor; swap(model) exchanges shadow and
// live weights, so evaluation with the averaged weights is swap, evaluate, swap back.
#pragma once

#include <cstddef>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"

namespace vlat::train {

class ema {
public:
    template <class Model>
    ema(Model& m, double decay) : decay_(decay) {
        VLAT_CHECK(decay >= 0 && decay <= 1, "ema: decay " << decay << " outside [0, 1]");
        m.visit_params([&](std::string_view name, auto& p) {
            names_.emplace_back(name);
            aligned_buffer<float> b(p.size());
            for (std::size_t i = 0; i < p.size(); ++i) b[i] = float(p.value[i]);
            shadow_.push_back(std::move(b));
        });
    }
    template <class Model>
    void update(Model& m) {
        const float d = float(decay_), one_minus_d = float(1 - decay_);
        visit(m, "ema::update", [&](aligned_buffer<float>& s, auto& p) {
            for (std::size_t i = 0; i < p.size(); ++i) s[i] = d * s[i] + one_minus_d * float(p.value[i]);
        });
    }
    // Exchanges the averaged and the live weights; call again to restore.
    template <class Model>
    void swap(Model& m) {
        visit(m, "ema::swap", [&](aligned_buffer<float>& s, auto& p) {
            for (std::size_t i = 0; i < p.size(); ++i) {
                const float live = float(p.value[i]);
                p.value[i] = static_cast<std::remove_cvref_t<decltype(p.value[i])>>(s[i]);
                s[i] = live;
            }
        });
    }
    // Overwrites the model's weights with the averages.
    template <class Model>
    void copy_to(Model& m) const {
        std::size_t i = 0;
        m.visit_params([&](std::string_view name, auto& p) {
            VLAT_CHECK(i < names_.size() && names_[i] == name, "ema::copy_to: model parameter '" << name << "' does not match the shadow");
            for (std::size_t k = 0; k < p.size(); ++k) p.value[k] = static_cast<std::remove_cvref_t<decltype(p.value[k])>>(shadow_[i][k]);
            ++i;
        });
    }
    double decay() const noexcept { return decay_; }
    const aligned_buffer<float>& shadow(std::size_t i) const { return shadow_.at(i); }

private:
    template <class Model, class F>
    void visit(Model& m, const char* who, F&& f) {
        std::size_t i = 0;
        m.visit_params([&](std::string_view name, auto& p) {
            VLAT_CHECK(i < names_.size() && names_[i] == name && shadow_[i].size() == p.size(),
                       who << ": model parameter '" << name << "' (" << p.size() << " elements) does not match the shadow built for "
                           << (i < names_.size() ? names_[i] : std::string("<none>")));
            f(shadow_[i++], p);
        });
        VLAT_CHECK(i == names_.size(), who << ": model has " << i << " parameters, shadow has " << names_.size());
    }
    double decay_;
    std::vector<std::string> names_;
    std::vector<aligned_buffer<float>> shadow_;
};

}  // namespace vlat::train
