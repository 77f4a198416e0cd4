// tests/layers/layer_test_util.hpp -- helpers for the layer test trio: parameter names, a
// save/load round trip through visit_params, random initialisation of every parameter.
#pragma once

#include <catch2/catch.hpp>

#include <cstddef>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/train/grad_check.hpp"

namespace vlat::test {

template <class M>
std::vector<std::string> param_names(M& m) {
    std::vector<std::string> names;
    m.visit_params([&](std::string_view n, auto&) { names.emplace_back(n); });
    return names;
}

template <class M>
std::map<std::string, std::vector<std::size_t>> param_shapes(M& m) {
    std::map<std::string, std::vector<std::size_t>> s;
    m.visit_params([&](std::string_view n, auto& p) {
        auto sh = p.shape();
        s[std::string(n)] = std::vector<std::size_t>(sh.begin(), sh.end());
    });
    return s;
}

// Every parameter value ~ U(lo, hi).
template <class M>
void randomize_params(M& m, std::uint64_t seed, float lo = -0.5f, float hi = 0.5f) {
    vlat::rng r(seed);
    m.visit_params([&](std::string_view, auto& p) { r.fill_uniform(p.value.span(), lo, hi); });
}

// The state of a model as name -> values (what a checkpoint holds).
template <class M>
std::map<std::string, std::vector<float>> state_dict(M& m) {
    std::map<std::string, std::vector<float>> s;
    m.visit_params([&](std::string_view n, auto& p) { s[std::string(n)] = std::vector<float>(p.value.begin(), p.value.end()); });
    return s;
}

// Loads a state into m by name; every name must be present with the right size.
template <class M>
void load_state_dict(M& m, const std::map<std::string, std::vector<float>>& s) {
    m.visit_params([&](std::string_view n, auto& p) {
        auto it = s.find(std::string(n));
        VLAT_CHECK(it != s.end(), "load_state_dict: missing " << n);
        VLAT_CHECK(it->second.size() == p.size(), "load_state_dict: " << n << " size " << it->second.size() << " vs " << p.size());
        std::copy(it->second.begin(), it->second.end(), p.value.begin());
    });
}

// Round trip: randomize a, copy its state into a fresh b, compare states and return b.
template <class M>
void check_round_trip(M& a, M& b) {
    auto s = state_dict(a);
    load_state_dict(b, s);
    CHECK(state_dict(b) == s);
}

// Gradient check of an arbitrary forward/backward pair with loss L = <dy, y>:
// fwd(cache&, ws) writes y; bwd(const cache&, ws) writes the input grads named in `in`.
template <class Cache, class M, class Fwd, class Bwd>
vlat::grad_check_report check_with(M& m, std::vector<float>& y, const std::vector<float>& dy, Fwd fwd, Bwd bwd,
                                   const std::vector<vlat::grad_input>& in, const vlat::grad_check_options& o = {}) {
    vlat::workspace ws;
    auto loss = [&] {
        ws.reset();
        Cache c;
        fwd(c, ws);
        double s = 0;
        for (std::size_t i = 0; i < y.size(); ++i) s += double(dy[i]) * y[i];
        return s;
    };
    auto backward = [&] {
        ws.reset();
        Cache c;
        fwd(c, ws);
        bwd(c, ws);
    };
    return vlat::check_gradients(m, loss, backward, std::span<const vlat::grad_input>(in), o);
}

inline void require_passed(const vlat::grad_check_report& rep) {
    INFO(rep.str());
    REQUIRE(!rep.results.empty());
    REQUIRE(rep.passed());
}

}  // namespace vlat::test
