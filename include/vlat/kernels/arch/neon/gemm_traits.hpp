// vlat/kernels/arch/neon/gemm_traits.hpp -- GEMM tile and blocks for AArch64 NEON (32 q regs).
// Included only by kernels/gemm/traits.hpp.
//
// Tile 8 x 12 (mr x 3 vectors): 24 accumulators + 3 B vectors + 2 A vectors fit in 32 q
// registers (the shape of Eigen's and OpenBLAS's NEON sgemm kernels).
#pragma once

#include "vlat/kernels/gemm/traits.hpp"

namespace vlat::kernels {

template <>
struct gemm_traits<simd::abi::neon> : gemm_traits_generic<simd::abi::neon> {
    static constexpr std::size_t mr = 8;
    static constexpr std::size_t nr_vecs = 3;
    static constexpr std::size_t nr = nr_vecs * lanes;
    static constexpr std::size_t mc = 128;
    static constexpr std::size_t kc = 256;
    static constexpr std::size_t nc = 1536;
    static constexpr std::size_t acc_regs = 24;
};

}  // namespace vlat::kernels
