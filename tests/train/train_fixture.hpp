// Shared helpers for the training tests: a two-parameter model with the layout of the PyTorch
// golden script (scripts/golden/make_optim_goldens.py) and fixture access.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/param.hpp"
#include "vlat/io/safetensors.hpp"

namespace vlat::test {

struct two_param_model {
    vlat::param<float, 3, 4> p;
    vlat::param<float, 5> b;
    template <class F>
    void visit_params(F&& f) {
        f("p", p);
        f("b", b);
    }
};

inline vlat::io::safetensors_view fixture(const char* file) {
    return vlat::io::safetensors_view::load(std::string(VLAT_TEST_DATA_DIR) + "/" + file);
}

template <class P>
void assign(P& param, const std::vector<float>& v, std::size_t offset = 0) {
    for (std::size_t i = 0; i < param.size(); ++i) param.value[i] = v.at(offset + i);
}
template <class P>
void assign_grad(P& param, const std::vector<float>& v, std::size_t offset = 0) {
    for (std::size_t i = 0; i < param.size(); ++i) param.grad[i] = v.at(offset + i);
}
template <class P>
double max_diff(const P& param, const std::vector<float>& v, std::size_t offset = 0) {
    double m = 0;
    for (std::size_t i = 0; i < param.size(); ++i) {
        const double d = double(param.value[i]) - double(v.at(offset + i));
        m = d > m ? d : (-d > m ? -d : m);
    }
    return m;
}

}  // namespace vlat::test
