// vlat/kernels/arch/x86_avx512/gemm_traits.hpp -- GEMM tile and blocks for AVX-512 (32 zmm).
// Included only by kernels/gemm/traits.hpp. No intrinsics: the tile is a pair of numbers.
//
// Tile 6 x 64 (mr x 4 vectors): 24 accumulators + 4 B vectors + 1 broadcast = 29 of 32 zmm; per
// k step 4 B loads + 6 broadcasts feed 24 FMAs (12 cycles on two FMA ports, 5 on two load
// ports). In bench_gemm's tile study (same driver, docs/kernels.md) 6 x 64 beat 14 x 32,
// 12 x 32 and 8 x 48 by 4-14% at 256^3 on this Xeon.
// Blocks for L1d 48 KiB and L2 2 MiB per core: the (kc x 64) B panel (64 KiB at kc = 256) does
// not fit L1, so the A panel is the L1-resident one (6 x 256 x 4 B = 6 KiB, a_resident) and the
// packed (kc x nc) B block streams from L2: 256 x 1024 x 4 B = 1 MiB, half of L2, leaving room
// for the (mc x kc) A block (240 x 256 x 4 B = 240 KiB) and C.
// Dot tiles (M <= 16, y = x W^T) of 8 rows x 2 weight rows: 16 accumulators, 10 vector loads per
// 16 FMAs, and the weights read once per 8 rows instead of once per 4. In two interleaved
// bench_gemm rounds 4 x 4 tiles were 0-19% slower at M = 8 (N, K in {256, 1024}) and within
// +-6% either way at M = 16.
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
    static constexpr std::size_t dot_m = 8;  // 8 x 2 dot tiles: each weight row is read once for 8 rows
};

}  // namespace vlat::kernels
