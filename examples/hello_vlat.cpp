// hello_vlat -- the smallest program: tensors, the RNG and a SIMD dot product.
#include <cstdio>

#include <vlat/vlat.hpp>

#include "common/cli.hpp"

int main(int argc, char** argv) {
    vlat::examples::positional_args(argc, argv, 0, "hello_vlat", "usage: hello_vlat  (no arguments: prints the SIMD ABI and a dot product)\n");
    vlat::rng r(7);
    vlat::tensor<float, 64> a(2), b(2);
    for (auto& x : a.span()) x = r.normal();
    for (auto& x : b.span()) x = r.normal();
    const float d = vlat::kernels::dot(a.data(), b.data(), a.size());
    std::printf("simd abi: %s, dot of two 2x64 normal tensors: %.6f\n", vlat::simd::abi::name(vlat::simd::abi::native{}), d);
    return 0;
}
