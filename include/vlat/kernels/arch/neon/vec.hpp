// vlat/kernels/arch/neon/vec.hpp -- vec<float, abi::neon>: 4 lanes of float32x4_t (AArch64).
// Included only by kernels/simd/vec.hpp.
#pragma once

#include <arm_neon.h>

#include <cstddef>

namespace vlat::simd {

template <>
struct vec<float, abi::neon> {
    using abi_type = abi::neon;
    static constexpr std::size_t lanes = 4;
    float32x4_t v;
    static vec load(const float* p) noexcept { return {vld1q_f32(p)}; }
    static vec loadu(const float* p) noexcept { return {vld1q_f32(p)}; }
    static vec loadu_reg(const float* p) noexcept { return {vld1q_f32(p)}; }  // NEON FMAs take no memory operand
    static vec broadcast(float x) noexcept { return {vdupq_n_f32(x)}; }
    static vec zero() noexcept { return {vdupq_n_f32(0.f)}; }
    static vec load_partial(const float* p, std::size_t n) noexcept {
        float t[4] = {0.f, 0.f, 0.f, 0.f};
        for (std::size_t i = 0; i < n && i < 4; ++i) t[i] = p[i];
        return {vld1q_f32(t)};
    }
    void store(float* p) const noexcept { vst1q_f32(p, v); }
    void storeu(float* p) const noexcept { vst1q_f32(p, v); }
    void store_partial(float* p, std::size_t n) const noexcept {
        float t[4];
        vst1q_f32(t, v);
        for (std::size_t i = 0; i < n && i < 4; ++i) p[i] = t[i];
    }
};
using vf4n = vec<float, abi::neon>;
inline vf4n operator+(vf4n a, vf4n b) noexcept { return {vaddq_f32(a.v, b.v)}; }
inline vf4n operator-(vf4n a, vf4n b) noexcept { return {vsubq_f32(a.v, b.v)}; }
inline vf4n operator*(vf4n a, vf4n b) noexcept { return {vmulq_f32(a.v, b.v)}; }
inline vf4n operator/(vf4n a, vf4n b) noexcept { return {vdivq_f32(a.v, b.v)}; }
inline vf4n sqrt(vf4n a) noexcept { return {vsqrtq_f32(a.v)}; }
inline vf4n fma(vf4n a, vf4n b, vf4n c) noexcept { return {vfmaq_f32(c.v, a.v, b.v)}; }
inline vf4n fnma(vf4n a, vf4n b, vf4n c) noexcept { return {vfmsq_f32(c.v, a.v, b.v)}; }
// max/min keep the x86 and scalar semantics, a > b ? a : b and a < b ? a : b: with a NaN in
// either operand the result is b. (vmaxq/vminq would return NaN for a NaN in either operand,
// so exp() would propagate NaN on NEON only, unlike its documented clamp.)
inline vf4n max(vf4n a, vf4n b) noexcept { return {vbslq_f32(vcgtq_f32(a.v, b.v), a.v, b.v)}; }
inline vf4n min(vf4n a, vf4n b) noexcept { return {vbslq_f32(vcltq_f32(a.v, b.v), a.v, b.v)}; }
inline vf4n abs(vf4n a) noexcept { return {vabsq_f32(a.v)}; }
inline vf4n neg(vf4n a) noexcept { return {vnegq_f32(a.v)}; }
inline float reduce_add(vf4n a) noexcept {
    const float32x2_t s = vadd_f32(vget_low_f32(a.v), vget_high_f32(a.v));
    return vget_lane_f32(vpadd_f32(s, s), 0);
}
inline float reduce_max(vf4n a) noexcept { return vmaxvq_f32(a.v); }
inline vf4n round_nearest(vf4n a) noexcept { return {vrndnq_f32(a.v)}; }
inline vf4n pow2i(vf4n n) noexcept {
    const int32x4_t e = vaddq_s32(vcvtnq_s32_f32(n.v), vdupq_n_s32(127));
    return {vreinterpretq_f32_s32(vshlq_n_s32(e, 23))};
}
inline vf4n select_gt(vf4n a, vf4n b, vf4n x, vf4n y) noexcept { return {vbslq_f32(vcgtq_f32(a.v, b.v), x.v, y.v)}; }
// x = m * 2^e with m in [0.5, 1) for finite normal x > 0 (bit fields of the IEEE encoding).
inline vf4n frexp(vf4n x, vf4n& e) noexcept {
    const uint32x4_t bits = vreinterpretq_u32_f32(x.v);
    const uint32x4_t be = vandq_u32(vshrq_n_u32(bits, 23), vdupq_n_u32(0xffu));
    e.v = vcvtq_f32_s32(vsubq_s32(vreinterpretq_s32_u32(be), vdupq_n_s32(126)));
    const uint32x4_t m = vorrq_u32(vandq_u32(bits, vdupq_n_u32(0x807fffffu)), vdupq_n_u32(0x3f000000u));
    return {vreinterpretq_f32_u32(m)};
}

}  // namespace vlat::simd

// ------------------------------------------------------------------------------------------------
// Block ops for GEMM packing and dot-product epilogues (see simd/vec.hpp for the contracts).
namespace vlat::simd {

// In-place 4 x 4 transpose: two 2 x 2 element transposes, then 64-bit halves.
inline void transpose_lanes(vf4n* r) noexcept {
    const float32x4x2_t p01 = vtrnq_f32(r[0].v, r[1].v), p23 = vtrnq_f32(r[2].v, r[3].v);
    r[0].v = vcombine_f32(vget_low_f32(p01.val[0]), vget_low_f32(p23.val[0]));
    r[1].v = vcombine_f32(vget_low_f32(p01.val[1]), vget_low_f32(p23.val[1]));
    r[2].v = vcombine_f32(vget_high_f32(p01.val[0]), vget_high_f32(p23.val[0]));
    r[3].v = vcombine_f32(vget_high_f32(p01.val[1]), vget_high_f32(p23.val[1]));
}

// Lane j of the result = reduce_add(v[j]), j < 4: two levels of pairwise adds.
inline vf4n reduce_add_lanes(const vf4n* v) noexcept {
    return {vpaddq_f32(vpaddq_f32(v[0].v, v[1].v), vpaddq_f32(v[2].v, v[3].v))};
}

}  // namespace vlat::simd
