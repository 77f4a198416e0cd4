// vlat/io/float16.hpp -- IEEE 754 binary16 (F16) and bfloat16 (BF16) to binary32 conversion.
//
// Both widen exactly (every F16/BF16 value is a float). Bit layouts:
//   F16:  s | e:5 (bias 15)  | m:10   value = (-1)^s 2^(e-15) (1 + m/2^10), subnormal 2^-14 m/2^10
//   BF16: s | e:8 (bias 127) | m:7    the upper half of a float
//   F32:  s | e:8 (bias 127) | m:23
// NaN payloads (including the quiet bit) are kept by shifting the mantissa, as F16C's
// vcvtph2ps and torch's .float() do.
#pragma once

#include <bit>
#include <cstdint>

namespace vlat::io {

inline float f16_to_f32(std::uint16_t h) noexcept {
    const std::uint32_t sign = std::uint32_t(h & 0x8000u) << 16;
    const std::uint32_t exp = (h >> 10) & 0x1Fu;
    std::uint32_t mant = h & 0x3FFu;
    std::uint32_t bits;
    if (exp == 0x1F) {
        bits = sign | 0x7F800000u | (mant << 13);  // Inf or NaN
    } else if (exp != 0) {
        bits = sign | ((exp + (127 - 15)) << 23) | (mant << 13);
    } else if (mant == 0) {
        bits = sign;  // +-0
    } else {
        // Subnormal m * 2^-24: shift the leading 1 to bit 10; each shift lowers the exponent.
        std::uint32_t shift = 0;
        while ((mant & 0x400u) == 0) {
            mant <<= 1;
            ++shift;
        }
        bits = sign | ((127 - 14 - shift) << 23) | ((mant & 0x3FFu) << 13);
    }
    return std::bit_cast<float>(bits);
}

inline float bf16_to_f32(std::uint16_t b) noexcept { return std::bit_cast<float>(std::uint32_t(b) << 16); }

}  // namespace vlat::io
