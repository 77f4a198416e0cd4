// hello_vlat -- the smallest program: tensors, the RNG and a SIMD dot product.
#include <cstdio>

#include <vlat/vlat.hpp>

int main() {
    vlat::rng r(7);
    vlat::tensor<float, 64> a(2), b(2);
    for (auto& x : a.span()) x = r.normal();
    for (auto& x : b.span()) x = r.normal();
    const float d = vlat::kernels::dot(a.data(), b.data(), a.size());
    std::printf("simd abi: %s, dot of two 2x64 normal tensors: %.6f\n", vlat::simd::abi::name(vlat::simd::abi::native{}), d);
    return 0;
}
