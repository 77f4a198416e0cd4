// vlat/kernels/gemm/traits.hpp -- GEMM register tile and cache blocking per SIMD ABI.
//
// gemm_traits_generic<Abi> holds the portable defaults; arch/<isa>/gemm_traits.hpp specialises
// gemm_traits<Abi> by inheriting it and overriding the tile (mr x nr) and the blocks (mc, kc, nc).
// The generic micro-kernel (gemm/micro_kernel.hpp) is written once against these numbers.
//   mr        rows of the packed micro-tile (broadcast operand, op(A))
//   nr_vecs   vectors per micro-tile row, nr = nr_vecs * lanes columns (streamed operand, op(B))
//   mc, kc, nc  cache blocks: a packed (mc x kc) block of op(A) lives in L2, a packed (kc x nr)
//               micro-panel of op(B) in L1, a packed (kc x nc) block of op(B) in L2/L3.
//   a_resident  inner loop order: A micro-panel held in L1 (true) or B micro-panel (false).
//   acc_regs  vector registers the small-M and dot tiles may spend on accumulators.
//   small_m   M at or below which op(A) is read in place (no packing): batch-1 inference shapes.
//   dot_m     rows per dot-product tile of the M <= small_m, y = x W^T path.
#pragma once

#include <cstddef>

#include "vlat/kernels/simd/vec.hpp"

namespace vlat::kernels {

template <class Abi>
struct gemm_traits_generic {
    using abi_type = Abi;
    using vec_type = simd::vec<float, Abi>;
    static constexpr std::size_t lanes = vec_type::lanes;
    static constexpr std::size_t mr = 4;
    static constexpr std::size_t nr_vecs = 4 / lanes > 0 ? 4 / lanes : 1;
    static constexpr std::size_t nr = nr_vecs * lanes;
    static constexpr std::size_t mc = 64;
    static constexpr std::size_t kc = 256;
    static constexpr std::size_t nc = 1024;
    static constexpr std::size_t acc_regs = 8;
    static constexpr std::size_t small_m = 16;
    static constexpr std::size_t dot_m = 4;
    static constexpr bool a_resident = false;  // inner loop order, see gemm/driver.hpp
};

// Specialised in arch/<isa>/gemm_traits.hpp; the scalar ABI keeps the generic numbers.
template <class Abi>
struct gemm_traits : gemm_traits_generic<Abi> {};

}  // namespace vlat::kernels

#if defined(VLAT_SIMD_AVX2)
#include "vlat/kernels/arch/x86_avx2/gemm_traits.hpp"
#endif
#if defined(VLAT_SIMD_AVX512)
#include "vlat/kernels/arch/x86_avx512/gemm_traits.hpp"
#endif
#if defined(VLAT_SIMD_NEON)
#include "vlat/kernels/arch/neon/gemm_traits.hpp"
#endif
