// Accuracy of the vector math functions (exp, exp2, log, tanh, erf, sigmoid) in simd/vec.hpp against double-precision libm, on dense
// grids, for every ABI this build runs. The measured errors are printed (-s) and documented in
// docs/kernels_attention.md; the bounds below are the documented ones.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <limits>
#include <type_traits>

#include "vlat/kernels/simd/vec.hpp"

namespace {

// Units in the last place of the float nearest to `exact`.
double ulp_of(double exact) {
    const float f = static_cast<float>(std::fabs(exact));
    if (f < std::numeric_limits<float>::min()) return std::ldexp(1.0, -149);
    return double(std::nextafter(f, std::numeric_limits<float>::infinity())) - double(f);
}

struct error_stats {
    double max_ulp = 0, max_abs = 0, max_rel = 0;
};

// Evaluates f lane-wise on [lo, hi] (n points, geometric spacing when geometric) against g.
template <class V, class F, class G>
error_stats measure(F f, G g, double lo, double hi, std::size_t n, bool geometric = false) {
    error_stats e;
    alignas(64) float xs[V::lanes], ys[V::lanes];
    for (std::size_t i = 0; i < n; i += V::lanes) {
        for (std::size_t l = 0; l < V::lanes; ++l) {
            const double t = double(i + l) / double(n - 1);
            xs[l] = static_cast<float>(geometric ? lo * std::pow(hi / lo, t) : lo + (hi - lo) * t);
            if (i + l >= n) xs[l] = static_cast<float>(hi);
        }
        f(V::loadu(xs)).storeu(ys);
        for (std::size_t l = 0; l < V::lanes; ++l) {
            const double exact = g(double(xs[l]));
            const double err = std::fabs(double(ys[l]) - exact);
            e.max_abs = std::fmax(e.max_abs, err);
            e.max_ulp = std::fmax(e.max_ulp, err / ulp_of(exact));
            if (exact != 0) e.max_rel = std::fmax(e.max_rel, err / std::fabs(exact));
        }
    }
    return e;
}

template <class Abi>
void check_abi() {
    using V = vlat::simd::vec<float, Abi>;
    const char* abi = vlat::simd::abi::name(Abi{});
    INFO("abi " << abi);
    const std::size_t n = 200000;
    const auto report = [&](const char* fn, const char* range, const error_stats& e) {
        std::printf("vecmath %-7s %-8s %-22s max %.2f ulp, max abs %.3g, max rel %.3g\n", abi, fn, range, e.max_ulp,
                    e.max_abs, e.max_rel);
    };
    const auto ex = measure<V>([](V x) { return vlat::simd::exp(x); }, [](double x) { return std::exp(x); }, -87.0, 88.0, n);
    report("exp", "[-87, 88]", ex);
    CHECK(ex.max_ulp <= 2.0);
    const auto e2 = measure<V>([](V x) { return vlat::simd::exp2(x); }, [](double x) { return std::exp2(x); }, -126.0, 127.0, n);
    report("exp2", "[-126, 127]", e2);
    CHECK(e2.max_ulp <= 2.0);
    const auto lg = measure<V>([](V x) { return vlat::simd::log(x); }, [](double x) { return std::log(x); }, 1e-37, 1e38,
                               n, true);
    report("log", "[1e-37, 1e38]", lg);
    CHECK(lg.max_ulp <= 2.0);
    const auto lg1 = measure<V>([](V x) { return vlat::simd::log(x); }, [](double x) { return std::log(x); }, 0.5, 2.0, n);
    report("log", "[0.5, 2]", lg1);
    CHECK(lg1.max_abs <= 1.2e-7);  // near x = 1 log -> 0, so ulp is the wrong measure: absolute error
    const auto th = measure<V>([](V x) { return vlat::simd::tanh(x); }, [](double x) { return std::tanh(x); }, -10.0, 10.0, n);
    report("tanh", "[-10, 10]", th);
    // The scalar ABI's fma is a*b + c: fused only where the compiler contracts it (g++ -O2
    // -march with FMA), unfused at -O0 / -Og or without FMA, which costs tanh and erf an ulp.
    constexpr bool maybe_unfused = std::is_same_v<Abi, vlat::simd::abi::scalar>;
    CHECK(th.max_ulp <= (maybe_unfused ? 6.0 : 5.0));
    const auto ef = measure<V>([](V x) { return vlat::simd::erf(x); }, [](double x) { return std::erf(x); }, -6.0, 6.0, n);
    report("erf", "[-6, 6]", ef);
    CHECK(ef.max_abs <= 4e-7);
    CHECK(ef.max_ulp <= (maybe_unfused ? 7.0 : 6.0));
    const auto sg = measure<V>([](V x) { return vlat::simd::sigmoid(x); },
                               [](double x) { return 1.0 / (1.0 + std::exp(-x)); }, -80.0, 80.0, n);
    report("sigmoid", "[-80, 80]", sg);
    CHECK(sg.max_ulp <= 4.0);

    // Special values the kernels rely on.
    alignas(64) float out[V::lanes];
    vlat::simd::exp(V::broadcast(-std::numeric_limits<float>::infinity())).storeu(out);
    CHECK(out[0] == 0.f);  // masked attention scores vanish exactly
    vlat::simd::exp(V::broadcast(-100.f)).storeu(out);
    CHECK(out[0] == 0.f);
    vlat::simd::exp2(V::broadcast(-std::numeric_limits<float>::infinity())).storeu(out);
    CHECK(out[0] == 0.f);
    vlat::simd::log(V::broadcast(0.f)).storeu(out);
    CHECK(out[0] == -std::numeric_limits<float>::infinity());
    vlat::simd::tanh(V::broadcast(1e-5f)).storeu(out);
    CHECK(out[0] == 1e-5f);
    vlat::simd::tanh(V::broadcast(50.f)).storeu(out);
    CHECK(out[0] == 1.f);
}

template <class... A>
void check_all(vlat::simd::abi_list<A...>) {
    (check_abi<A>(), ...);
}

}  // namespace

TEST_CASE("vector exp, log, tanh, erf, sigmoid: accuracy against double libm", "[kernels][simd]") {
    check_all(vlat::simd::available_abis{});
}
