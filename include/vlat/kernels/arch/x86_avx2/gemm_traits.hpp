// vlat/kernels/arch/x86_avx2/gemm_traits.hpp -- GEMM tile and blocks for AVX2 + FMA (16 ymm).
// Included only by kernels/gemm/traits.hpp.
//
// Tile 6 x 16 (mr x 2 vectors): 12 accumulators + 2 B vectors + 1 broadcast = 15 of 16 ymm,
// the classic Haswell-to-Zen shape (BLIS, OpenBLAS): 2 loads + 6 broadcasts per 12 FMAs.
#pragma once

#include "vlat/kernels/gemm/traits.hpp"

namespace vlat::kernels {

template <>
struct gemm_traits<simd::abi::avx2> : gemm_traits_generic<simd::abi::avx2> {
    static constexpr std::size_t mr = 6;
    static constexpr std::size_t nr_vecs = 2;
    static constexpr std::size_t nr = nr_vecs * lanes;
    static constexpr std::size_t mc = 144;
    static constexpr std::size_t kc = 256;
    static constexpr std::size_t nc = 2048;
    static constexpr std::size_t acc_regs = 12;
};

}  // namespace vlat::kernels
