// vlat/kernels/arch/x86_avx512/gemm_traits.hpp -- GEMM tile and blocks for AVX-512 (32 zmm).
// Included only by kernels/gemm/traits.hpp. No intrinsics: the tile is a pair of numbers.
//
// Tile 6 x 64 (mr x 4 vectors): 24 accumulators + 4 B vectors + 1 broadcast = 29 of 32 zmm; per
// k step 4 B loads + 6 broadcasts feed 24 FMAs (12 cycles on two FMA ports, 5 on two load
// ports). Measured against 14 x 32, 12 x 32, 8 x 48 on this Xeon (docs/kernels.md): 6 x 64 was
// 5-8% faster at 256^3-512^3 with the same driver.
// Blocks for L1d 48 KiB and L2 2 MiB per core: the (kc x 64) B panel (64 KiB at kc = 256) does
// not fit L1, so the A panel is the L1-resident one (6 x 256 x 4 B = 6 KiB, a_resident) and the
// packed (kc x nc) B block streams from L2: 256 x 1024 x 4 B = 1 MiB, half of L2, leaving room
// for the (mc x kc) A block (240 x 256 x 4 B = 240 KiB) and C.
#pragma once

#include "vlat/kernels/gemm/traits.hpp"

namespace vlat::kernels {

template <>
struct gemm_traits<simd::abi::avx512> : gemm_traits_generic<simd::abi::avx512> {
    static constexpr std::size_t mr = 6;
    static constexpr std::size_t nr_vecs = 4;
    static constexpr std::size_t nr = nr_vecs * lanes;
    static constexpr std::size_t mc = 240;
    static constexpr std::size_t kc = 256;
    static constexpr std::size_t nc = 1024;
    static constexpr bool a_resident = true;
    static constexpr std::size_t acc_regs = 24;
};

}  // namespace vlat::kernels
