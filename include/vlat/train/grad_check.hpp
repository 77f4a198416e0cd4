// vlat/train/grad_check.hpp -- analytic vs central-difference gradients, per named tensor.
//
// For every named parameter of a model (visit_params) and every declared input, perturbs sampled
// elements by +-eps, evaluates the scalar loss L (accumulated in double by the caller's closure)
// and compares the numeric derivative (L(v+h+) - L(v-h-)) / (h+ + h-) with the analytic one; h+-
// are the steps actually representable in float at v. The error of one element is
//     rel = |analytic - numeric| / max(|analytic|, |numeric|, abs_floor)
// so entries whose derivative is small are compared absolutely: an absolute error below
// tolerance * abs_floor always passes. The report gives the worst rel per name.
//
// Defaults (float32 layers): eps = 1e-2 balances truncation error (~eps^2 |L'''| / 6, ~1e-5 for the
// unit-scale smooth layers of vlat) against rounding (~1e-7 |L| / eps, ~1e-4 for |L| ~ 10);
// tolerance 1e-2 therefore leaves two orders of margin while still catching a wrong term (which
// shows as rel ~ 1). abs_floor = 1e-2: float32 forward passes through a few GEMMs and
// normalisations leave ~1e-5 of noise on each central difference, so derivatives below ~1e-2
// are judged on absolute error (<= 1e-4) rather than on a relative error the noise dominates. Non-smooth layers (relu) should keep inputs away from kinks or use smaller eps.
// Frozen parameters are skipped: backward does not accumulate into them.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"

namespace vlat {

struct grad_check_options {
    double eps = 1e-2;             // step on float values (see the header comment)
    double tolerance = 1e-2;       // pass if every rel <= tolerance
    double abs_floor = 1e-2;       // denominator floor of rel
    std::size_t max_entries = 48;  // elements checked per tensor (all when the tensor is smaller)
    std::uint64_t seed = 1;        // which elements are sampled
};

struct grad_check_result {
    std::string name;
    std::size_t checked = 0;     // elements compared
    double max_rel_error = 0;    // worst rel over them
    std::size_t worst_index = 0;  // flat index of the worst element
    double analytic = 0, numeric = 0;  // at the worst element
};

struct grad_check_report {
    std::vector<grad_check_result> results;  // inputs first, then parameters in visit order
    double tolerance = 0;

    bool passed() const {
        return std::all_of(results.begin(), results.end(),
                           [&](const grad_check_result& r) { return r.max_rel_error <= tolerance; });
    }
    const grad_check_result* find(std::string_view name) const {
        for (auto& r : results)
            if (r.name == name) return &r;
        return nullptr;
    }
    double worst() const {
        double w = 0;
        for (auto& r : results) w = std::max(w, r.max_rel_error);
        return w;
    }
    // One line per tensor: name, elements checked, worst rel error, where and the two values.
    std::string str() const {
        std::ostringstream os;
        for (auto& r : results)
            os << (r.max_rel_error <= tolerance ? "  ok   " : "  FAIL ") << r.name << ": checked " << r.checked
               << ", max rel err " << r.max_rel_error << " at [" << r.worst_index << "] (analytic " << r.analytic
               << ", numeric " << r.numeric << ")\n";
        return os.str();
    }
};

// An input tensor of the computation: its values (perturbed in place) and the gradient buffer
// the backward closure fills.
struct grad_input {
    std::string name;
    std::span<float> value;
    std::span<const float> grad;
    double eps = 0;  // step for this input; 0 = options.eps (inputs entering high-frequency terms need less)
};

namespace detail {
inline std::vector<std::size_t> sample_indices(std::size_t n, std::size_t max_entries, rng& r) {
    std::vector<std::size_t> idx;
    if (n <= max_entries) {
        idx.resize(n);
        for (std::size_t i = 0; i < n; ++i) idx[i] = i;
    } else {
        idx.resize(max_entries);
        for (auto& i : idx) i = static_cast<std::size_t>(r.below(n));
    }
    return idx;
}

template <class Loss>
grad_check_result compare_tensor(std::string name, float* value, const std::vector<float>& analytic, Loss& loss,
                                 const grad_check_options& o, double eps, rng& r) {
    grad_check_result res;
    res.name = std::move(name);
    for (std::size_t i : sample_indices(analytic.size(), o.max_entries, r)) {
        const float v = value[i];
        const float vp = static_cast<float>(v + eps), vm = static_cast<float>(v - eps);
        value[i] = vp;
        const double lp = loss();
        value[i] = vm;
        const double lm = loss();
        value[i] = v;
        const double numeric = (lp - lm) / (double(vp) - double(vm));
        const double a = analytic[i];
        const double rel = std::fabs(a - numeric) / std::max({std::fabs(a), std::fabs(numeric), o.abs_floor});
        ++res.checked;
        if (rel > res.max_rel_error || res.checked == 1) {
            res.max_rel_error = rel;
            res.worst_index = i;
            res.analytic = a;
            res.numeric = numeric;
        }
    }
    return res;
}
}  // namespace detail

// loss():     runs the forward pass from the current values and returns the scalar loss (double).
// backward(): runs forward + backward from the current values; parameter grads are zeroed before
//             the call and must be ACCUMULATED by it; input grads are written into inputs[k].grad.
template <parameterized M, class Loss, class Backward>
grad_check_report check_gradients(M& model, Loss&& loss, Backward&& backward, std::span<const grad_input> inputs,
                                  const grad_check_options& o = {}) {
    model.visit_params([](std::string_view, auto& p) { p.grad.fill(0.f); });
    backward();

    std::vector<std::vector<float>> input_grads;
    for (auto& in : inputs) {
        VLAT_CHECK(in.value.size() == in.grad.size(), "check_gradients: input '" << in.name << "' has " << in.value.size()
                                                                                 << " values but " << in.grad.size() << " grads");
        input_grads.emplace_back(in.grad.begin(), in.grad.end());
    }
    struct param_ref {
        std::string name;
        float* value;
        std::vector<float> grad;
    };
    std::vector<param_ref> params;
    model.visit_params([&](std::string_view name, auto& p) {
        if (p.frozen) return;
        params.push_back({std::string(name), p.value.data(), std::vector<float>(p.grad.begin(), p.grad.end())});
    });

    grad_check_report rep;
    rep.tolerance = o.tolerance;
    rng r(o.seed);
    for (std::size_t k = 0; k < inputs.size(); ++k)
        rep.results.push_back(detail::compare_tensor(inputs[k].name, inputs[k].value.data(), input_grads[k], loss, o,
                                                      inputs[k].eps > 0 ? inputs[k].eps : o.eps, r));
    for (auto& p : params) rep.results.push_back(detail::compare_tensor(p.name, p.value, p.grad, loss, o, o.eps, r));
    return rep;
}

// dlib's test_layer for any trainable layer: x ~ U(-1, 1) of n_rows rows, a fixed random
// projection dy ~ U(-1, 1), loss L = sum(dy * y(x)) so that dL/dx = backward(dy) exactly.
// The input is reported as "input".
template <trainable L>
grad_check_report check_layer_gradients(L& l, std::size_t n_rows, std::uint64_t seed, const grad_check_options& o = {}) {
    constexpr std::size_t In = L::in_dim, Out = L::out_dim;
    rng r(seed);
    std::vector<float> x(n_rows * In), dy(n_rows * Out), dx(n_rows * In), y(n_rows * Out);
    r.fill_uniform(x, -1.f, 1.f);
    r.fill_uniform(dy, -1.f, 1.f);
    workspace ws;
    auto loss = [&]() -> double {
        ws.reset();
        typename L::cache c;
        l.forward(matrix_view<const float, In>(x.data(), n_rows), matrix_view<float, Out>(y.data(), n_rows), c, ws);
        double s = 0;
        for (std::size_t i = 0; i < y.size(); ++i) s += double(dy[i]) * double(y[i]);
        return s;
    };
    auto backward = [&]() {
        ws.reset();
        typename L::cache c;
        l.forward(matrix_view<const float, In>(x.data(), n_rows), matrix_view<float, Out>(y.data(), n_rows), c, ws);
        l.backward(c, matrix_view<const float, Out>(dy.data(), n_rows), matrix_view<float, In>(dx.data(), n_rows), ws);
    };
    const grad_input in[] = {{"input", std::span<float>(x), std::span<const float>(dx)}};
    return check_gradients(l, loss, backward, std::span<const grad_input>(in), o);
}

}  // namespace vlat
