// vlat/kernels/activation.hpp -- GELU (tanh, erf), SiLU, ReLU over n contiguous values, over simd::vec.
//   <name>_forward(x, y, n): y = f(x)          <name>_backward(x, dy, dx, n): dx = dy * f'(x) (overwrites)
//   gelu_tanh (torch approximate='tanh'): f = x/2 (1 + tanh(u)), u = k (x + 0.044715 x^3), k = sqrt(2/pi)
//     f' = (1 + t)/2 + x/2 (1 - t^2) k (1 + 3 * 0.044715 x^2), t = tanh(u)
//   gelu_erf (torch default): f = x/2 (1 + erf(x / sqrt 2)),  f' = (1 + erf(x / sqrt 2))/2 + x phi(x)
//   silu: f = x s(x), s = sigmoid,  f' = s (1 + x (1 - s))
//   relu: f = max(x, 0),  f' = [x > 0]
// y may alias x and dx may alias dy. Accuracy follows simd::tanh / erf / exp (vecmath_test.cpp);
// oracle: ref/elementwise_ref.hpp (double).
#pragma once

#include <cstddef>

#include "vlat/kernels/ref/elementwise_ref.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/softmax.hpp"  // detail:: vector loop helpers

namespace vlat::kernels {

namespace detail {
// y[i] = f(x[i]) lane-wise, then a partial vector for the tail.
template <class V, class F>
inline void map1(const float* x, float* y, std::size_t n, F f) {
    for_vectors<V>(n, [&](std::size_t i, std::size_t m) { store_n(f(load_n<V>(x + i, m)), y + i, m); });
}
// dx[i] = dy[i] * g(x[i]).
template <class V, class G>
inline void map_grad(const float* x, const float* dy, float* dx, std::size_t n, G g) {
    for_vectors<V>(n, [&](std::size_t i, std::size_t m) {
        store_n(load_n<V>(dy + i, m) * g(load_n<V>(x + i, m)), dx + i, m);
    });
}
}  // namespace detail

template <class Abi = simd::abi::native>
void gelu_tanh_forward(const float* x, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map1<V>(x, y, n, [](V v) {
        const V u = V::broadcast(0.7978845608028654f) * fma(V::broadcast(0.044715f) * v, v * v, v);
        const V h = V::broadcast(0.5f) * v;
        return fma(h, simd::tanh(u), h);
    });
}
template <class Abi = simd::abi::native>
void gelu_tanh_backward(const float* x, const float* dy, float* dx, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map_grad<V>(x, dy, dx, n, [](V v) {
        const V k = V::broadcast(0.7978845608028654f), half = V::broadcast(0.5f), one = V::broadcast(1.f);
        const V v2 = v * v;
        const V t = simd::tanh(k * fma(V::broadcast(0.044715f) * v, v2, v));
        const V du = k * fma(V::broadcast(3.f * 0.044715f), v2, one);
        return fma(half * v * fnma(t, t, one), du, half * (one + t));
    });
}

template <class Abi = simd::abi::native>
void gelu_erf_forward(const float* x, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map1<V>(x, y, n, [](V v) {
        const V h = V::broadcast(0.5f) * v;
        return fma(h, simd::erf(v * V::broadcast(0.7071067811865476f)), h);
    });
}
template <class Abi = simd::abi::native>
void gelu_erf_backward(const float* x, const float* dy, float* dx, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map_grad<V>(x, dy, dx, n, [](V v) {
        const V half = V::broadcast(0.5f);
        const V cdf = fma(half, simd::erf(v * V::broadcast(0.7071067811865476f)), half);
        const V pdf = V::broadcast(0.3989422804014327f) * simd::exp(V::broadcast(-0.5f) * v * v);
        return fma(v, pdf, cdf);
    });
}

template <class Abi = simd::abi::native>
void silu_forward(const float* x, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map1<V>(x, y, n, [](V v) { return v * simd::sigmoid(v); });
}
template <class Abi = simd::abi::native>
void silu_backward(const float* x, const float* dy, float* dx, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map_grad<V>(x, dy, dx, n, [](V v) {
        const V one = V::broadcast(1.f);
        const V s = simd::sigmoid(v);
        return s * fma(v, one - s, one);
    });
}

template <class Abi = simd::abi::native>
void relu_forward(const float* x, float* y, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::map1<V>(x, y, n, [](V v) { return max(v, V::zero()); });
}
template <class Abi = simd::abi::native>
void relu_backward(const float* x, const float* dy, float* dx, std::size_t n) {
    using V = simd::vec<float, Abi>;
    detail::for_vectors<V>(n, [&](std::size_t i, std::size_t m) {
        const V g = detail::load_n<V>(dy + i, m);
        detail::store_n(select_gt(detail::load_n<V>(x + i, m), V::zero(), g, V::zero()), dx + i, m);
    });
}

}  // namespace vlat::kernels
