// vlat/kernels/simd/abi.hpp -- SIMD ABI tags and the native choice (compile time, from -m flags).
// No intrinsics here: arch/<isa>/vec.hpp specialise vec<float, Abi> for each tag.
// Define VLAT_NO_SIMD to force the scalar path everywhere.
#pragma once

namespace vlat::simd::abi {

struct scalar {};
struct avx2 {};    // AVX2 + FMA, 8 float lanes
struct avx512 {};  // AVX-512F, 16 float lanes
struct neon {};    // AArch64 Advanced SIMD, 4 float lanes

// The AVX-512 build also compiles the AVX2 ABI (tests and benches run both), whose fma needs
// -mfma: g++ -mavx512f alone implies AVX2 but not FMA, so FMA is required for both tags.
#if defined(__AVX512F__) && defined(__AVX2__) && defined(__FMA__) && !defined(VLAT_NO_SIMD)
using native = avx512;
#define VLAT_SIMD_AVX512 1
#define VLAT_SIMD_AVX2 1
#elif defined(__AVX2__) && defined(__FMA__) && !defined(VLAT_NO_SIMD)
using native = avx2;
#define VLAT_SIMD_AVX2 1
#elif (defined(__ARM_NEON) || defined(__ARM_NEON__)) && defined(__aarch64__) && !defined(VLAT_NO_SIMD)
using native = neon;
#define VLAT_SIMD_NEON 1
#else
using native = scalar;
#endif

inline constexpr const char* name(scalar) { return "scalar"; }
inline constexpr const char* name(avx2) { return "avx2"; }
inline constexpr const char* name(avx512) { return "avx512"; }
inline constexpr const char* name(neon) { return "neon"; }

}  // namespace vlat::simd::abi
