// vlat/sim/png.hpp -- a minimal PNG encoder for 8-bit RGB images (no dependencies).
//
// Layout (PNG specification, ISO/IEC 15948, and RFC 1950/1951 for the zlib stream):
//   signature 89 50 4E 47 0D 0A 1A 0A
//   IHDR  width, height (big-endian u32), bit depth 8, colour type 2 (RGB), compression 0,
//         filter 0, interlace 0
//   IDAT  zlib stream: header 78 01, deflate "stored" blocks of <= 65535 bytes
//         (BFINAL bit, BTYPE 00, LEN, ~LEN, raw bytes), Adler-32 of the raw data (big-endian)
//         raw data = for each row: filter byte 0 (None) then W*3 bytes
//   IEND
// Every chunk is length (u32 BE), type, data, CRC-32 over type and data.
// CRC-32: reflected polynomial 0xEDB88320, init and final xor 0xFFFFFFFF (check value of
// "123456789" is 0xCBF43926). Adler-32: a = 1 + sum bytes, b = sum a, both mod 65521.
// Stored blocks make files about W*H*3 bytes: 12 KB for a 64x64 frame, which is what a test or an
// episode strip needs; a compressing encoder is not the point of this file.
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <span>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/sim/image.hpp"

namespace vlat::sim {

namespace detail {
inline constexpr std::array<std::uint32_t, 256> crc32_table = [] {
    std::array<std::uint32_t, 256> t{};
    for (std::uint32_t n = 0; n < 256; ++n) {
        std::uint32_t c = n;
        for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        t[n] = c;
    }
    return t;
}();
}  // namespace detail

// Running CRC-32: crc32(b, crc32(a)) == crc32(a ++ b); crc32({}) == 0.
constexpr std::uint32_t crc32(std::span<const std::uint8_t> data, std::uint32_t crc = 0) noexcept {
    std::uint32_t c = crc ^ 0xFFFFFFFFu;
    for (std::uint8_t b : data) c = detail::crc32_table[(c ^ b) & 0xFFu] ^ (c >> 8);
    return c ^ 0xFFFFFFFFu;
}

// Running Adler-32 (RFC 1950 §8.2); adler32({}) == 1.
constexpr std::uint32_t adler32(std::span<const std::uint8_t> data, std::uint32_t adler = 1) noexcept {
    constexpr std::uint32_t mod = 65521;
    std::uint32_t a = adler & 0xFFFFu, b = adler >> 16;
    // 5552 is the largest n with 255 n (n + 1) / 2 + (n + 1)(mod - 1) < 2^32: reduce once per block.
    std::size_t i = 0;
    while (i < data.size()) {
        const std::size_t end = std::min(data.size(), i + 5552);
        for (; i < end; ++i) {
            a += data[i];
            b += a;
        }
        a %= mod;
        b %= mod;
    }
    return (b << 16) | a;
}

namespace detail {
inline void put_u32_be(std::vector<std::uint8_t>& out, std::uint32_t v) {
    out.push_back(std::uint8_t(v >> 24));
    out.push_back(std::uint8_t(v >> 16));
    out.push_back(std::uint8_t(v >> 8));
    out.push_back(std::uint8_t(v));
}
// Appends one chunk; `data` must not alias `out`.
inline void put_chunk(std::vector<std::uint8_t>& out, const char (&type)[5], std::span<const std::uint8_t> data) {
    VLAT_CHECK(data.size() <= 0x7FFFFFFFu, "png: chunk " << type << " too large (" << data.size() << " bytes)");
    put_u32_be(out, static_cast<std::uint32_t>(data.size()));
    const std::size_t type_at = out.size();
    for (int k = 0; k < 4; ++k) out.push_back(static_cast<std::uint8_t>(type[k]));
    out.insert(out.end(), data.begin(), data.end());
    put_u32_be(out, crc32(std::span<const std::uint8_t>(out.data() + type_at, 4 + data.size())));
}
}  // namespace detail

// The PNG file bytes of `img`.
inline std::vector<std::uint8_t> encode_png(const rgb_image& img) {
    detail::check_image(img, "encode_png", 0);
    VLAT_CHECK(img.width > 0 && img.height > 0, "encode_png: empty image " << img.width << "x" << img.height);
    const std::size_t row = std::size_t(img.width) * 3;
    const std::size_t raw_size = (row + 1) * std::size_t(img.height);

    std::vector<std::uint8_t> raw;
    raw.reserve(raw_size);
    for (int y = 0; y < img.height; ++y) {
        raw.push_back(0);  // filter type None
        raw.insert(raw.end(), img.pixel(0, y), img.pixel(0, y) + row);
    }

    constexpr std::size_t max_block = 65535;
    std::vector<std::uint8_t> z;
    z.reserve(raw_size + 5 * (raw_size / max_block + 1) + 6);
    z.push_back(0x78);  // CMF: deflate, 32 KiB window
    z.push_back(0x01);  // FLG: no dictionary, fastest; (0x78 * 256 + 0x01) % 31 == 0
    std::size_t at = 0;
    do {
        const std::size_t len = std::min(max_block, raw_size - at);
        const bool final_block = at + len == raw_size;
        z.push_back(final_block ? 1 : 0);  // BFINAL, BTYPE = 00 (stored)
        z.push_back(std::uint8_t(len & 0xFF));
        z.push_back(std::uint8_t(len >> 8));
        z.push_back(std::uint8_t(~len & 0xFF));
        z.push_back(std::uint8_t((~len >> 8) & 0xFF));
        z.insert(z.end(), raw.begin() + std::ptrdiff_t(at), raw.begin() + std::ptrdiff_t(at + len));
        at += len;
    } while (at < raw_size);
    detail::put_u32_be(z, adler32(raw));

    std::vector<std::uint8_t> png = {0x89, 'P', 'N', 'G', 0x0D, 0x0A, 0x1A, 0x0A};
    std::vector<std::uint8_t> ihdr;
    detail::put_u32_be(ihdr, static_cast<std::uint32_t>(img.width));
    detail::put_u32_be(ihdr, static_cast<std::uint32_t>(img.height));
    ihdr.insert(ihdr.end(), {8, 2, 0, 0, 0});  // bit depth, colour type RGB, deflate, adaptive filters, no interlace
    png.reserve(8 + 25 + z.size() + 12 + 12);
    detail::put_chunk(png, "IHDR", ihdr);
    detail::put_chunk(png, "IDAT", z);
    detail::put_chunk(png, "IEND", {});
    return png;
}

// Writes `bytes` to `path` atomically through io::atomic_write_file (a unique O_EXCL temporary,
// fsync, rename, directory fsync), so a reader never sees a partial file and a crash leaves the
// old one. Throws vlat::error naming the path on any failure.
inline void write_file_atomic(const std::string& path, std::span<const std::uint8_t> bytes) {
    try {
        io::atomic_write_file(path, std::as_bytes(bytes));
    } catch (const vlat::error& e) {
        throw vlat::error("write_png: " + path + ": " + e.what());
    }
}

inline void write_png(const std::string& path, const rgb_image& img) { write_file_atomic(path, encode_png(img)); }

}  // namespace vlat::sim
