// F16 and BF16 widening, checked exhaustively over all 65,536 bit patterns against the value
// formula of IEEE 754 evaluated in double with ldexp (independent of the bit-shuffling code).
#include <catch2/catch.hpp>

#include <bit>
#include <cmath>
#include <cstdint>
#include <vector>

#include "vlat/io/float16.hpp"
#include "vlat/io/safetensors.hpp"

namespace {

// (-1)^s * 2^(e - bias) * (1 + m / 2^mbits), subnormals 2^(1 - bias) * m / 2^mbits; e all-ones is Inf/NaN.
double ieee_value(std::uint32_t bits, int ebits, int mbits) {
    const std::uint32_t m = bits & ((1u << mbits) - 1);
    const std::uint32_t e = (bits >> mbits) & ((1u << ebits) - 1);
    const bool neg = (bits >> (ebits + mbits)) & 1u;
    const int bias = (1 << (ebits - 1)) - 1;
    double v;
    if (e == (1u << ebits) - 1) v = m ? std::nan("") : HUGE_VAL;
    else if (e == 0) v = std::ldexp(double(m), 1 - bias - mbits);
    else v = std::ldexp(double(m + (1u << mbits)), int(e) - bias - mbits);
    return neg ? -v : v;
}

void check_all(float (*convert)(std::uint16_t), int ebits, int mbits) {
    std::size_t nan_count = 0, subnormal_count = 0, mismatches = 0;
    for (std::uint32_t b = 0; b < 65536; ++b) {
        const float got = convert(std::uint16_t(b));
        const double want = ieee_value(b, ebits, mbits);
        const std::uint32_t gb = std::bit_cast<std::uint32_t>(got);
        bool ok;
        if (std::isnan(want)) {
            ++nan_count;
            // NaN stays NaN with the sign and the full payload (quiet bit included) shifted into place.
            const std::uint32_t payload = b & ((1u << mbits) - 1);
            ok = std::isnan(got) && (gb >> 31) == (b >> 15) && ((gb & 0x7FFFFFu) >> (23 - mbits)) == payload &&
                 (gb & ((1u << (23 - mbits)) - 1)) == 0;
        } else {
            if (want != 0 && std::fabs(want) < std::ldexp(1.0, 2 - (1 << (ebits - 1)))) ++subnormal_count;
            // Widening is exact, so the float must equal the double exactly, and zeros keep their sign.
            ok = double(got) == want && std::signbit(got) == std::signbit(want);
        }
        if (!ok && ++mismatches <= 5) {
            INFO("pattern 0x" << std::hex << b << " gave bits 0x" << gb << ", expected " << want);
            CHECK(ok);
        }
    }
    CHECK(mismatches == 0);
    CHECK(nan_count == 2 * ((1u << mbits) - 1));
    CHECK(subnormal_count == 2 * ((1u << mbits) - 1));
}

}  // namespace

TEST_CASE("float16: F16 -> F32 over all 65536 patterns (NaN payloads, Inf, subnormals, -0)", "[io]") {
    check_all(vlat::io::f16_to_f32, 5, 10);
    // Spot values from the IEEE 754 binary16 table.
    CHECK(vlat::io::f16_to_f32(0x3C00) == 1.f);
    CHECK(vlat::io::f16_to_f32(0x7BFF) == 65504.f);
    CHECK(vlat::io::f16_to_f32(0x0001) == std::ldexp(1.f, -24));
    CHECK(vlat::io::f16_to_f32(0x0400) == std::ldexp(1.f, -14));
    CHECK(std::isinf(vlat::io::f16_to_f32(0xFC00)));
}

TEST_CASE("float16: BF16 -> F32 over all 65536 patterns", "[io]") {
    check_all(vlat::io::bf16_to_f32, 8, 7);
    CHECK(vlat::io::bf16_to_f32(0x3F80) == 1.f);
    CHECK(vlat::io::bf16_to_f32(0xC049) == -3.140625f);
}

TEST_CASE("float16: to_f32 converts whole F16 / BF16 / F64 tensors from a file", "[io]") {
    std::vector<std::uint16_t> all(65536);
    for (std::uint32_t b = 0; b < 65536; ++b) all[b] = std::uint16_t(b);
    const double d[3] = {0.1, -1e300, 5e-324};
    vlat::io::safetensors_writer w;
    w.add_raw("h", vlat::io::dtype::F16, {256, 256}, all.data(), all.size() * 2);
    w.add_raw("b", vlat::io::dtype::BF16, {65536}, all.data(), all.size() * 2);
    w.add_raw("d", vlat::io::dtype::F64, {3}, d, sizeof d);
    const auto v = vlat::io::safetensors_view::parse(w.serialize());
    const auto h = v.to_f32("h"), b = v.to_f32("b"), f = v.to_f32("d");
    for (std::uint32_t i = 0; i < 65536; ++i) {
        const float eh = vlat::io::f16_to_f32(std::uint16_t(i)), eb = vlat::io::bf16_to_f32(std::uint16_t(i));
        REQUIRE(std::bit_cast<std::uint32_t>(h[i]) == std::bit_cast<std::uint32_t>(eh));
        REQUIRE(std::bit_cast<std::uint32_t>(b[i]) == std::bit_cast<std::uint32_t>(eb));
    }
    CHECK(f[0] == 0.1f);                 // rounded to nearest float
    CHECK(std::isinf(f[1]));             // overflows to -Inf, as torch's .float() does
    CHECK(f[1] < 0);
    CHECK(f[2] == 0.f);                  // below the smallest float subnormal
}
