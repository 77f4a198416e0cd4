// vlat/kernels/arch/x86_avx512/gemm_traits.hpp -- GEMM tile and blocks for AVX-512 (32 zmm).
// Included only by kernels/gemm/traits.hpp. No intrinsics: the tile is a pair of numbers.
//
// Tile 14 x 32 (mr x 2 vectors): 28 accumulators + 2 B vectors + 1 broadcast = 31 of 32 zmm;
// per k step 2 B loads + 14 embedded broadcasts feed 28 FMAs, so the two FMA ports, not the two
// load ports, are the limit. Blocks for L1d 48 KiB / L2 2 MiB per core (docs/kernels.md):
//   kc = 384: the (kc x 32) B micro-panel is 48 KiB... halved by reuse order, see docs.
#pragma once

#include "vlat/kernels/gemm/traits.hpp"

namespace vlat::kernels {

template <>
struct gemm_traits<simd::abi::avx512> : gemm_traits_generic<simd::abi::avx512> {
    static constexpr std::size_t mr = 14;
    static constexpr std::size_t nr_vecs = 2;
    static constexpr std::size_t nr = nr_vecs * lanes;
    static constexpr std::size_t mc = 336;
    static constexpr std::size_t kc = 256;
    static constexpr std::size_t nc = 2048;
    static constexpr std::size_t acc_regs = 24;
};

}  // namespace vlat::kernels
