// vlat/sim/png.hpp -- a PNG encoder for 8-bit RGB images (no dependencies).
//
// Layout (PNG specification, ISO/IEC 15948, and RFC 1950/1951 for the zlib stream):
//   signature 89 50 4E 47 0D 0A 1A 0A
//   IHDR  width, height (big-endian u32), bit depth 8, colour type 2 (RGB), compression 0,
//         filter 0, interlace 0
//   IDAT  the zlib stream of the filtered rows (io::zlib_compress: LZ77 and Huffman-coded
//         deflate blocks, stored blocks where they are smaller)
//   IEND
// Every chunk is length (u32 BE), type, data, CRC-32 over type and data.
// CRC-32: reflected polynomial 0xEDB88320, init and final xor 0xFFFFFFFF (check value of
// "123456789" is 0xCBF43926).
// Filtering (specification §9): each row is stored as its filter type byte and the residuals of
// one of None, Sub, Up, Average or Paeth (3 bytes per pixel), the one with the smallest sum of
// absolute residuals (as signed bytes), libpng's default heuristic. A rendered 64x64 frame is
// then a few kB instead of 12 kB.
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <span>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/deflate.hpp"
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

// Adler-32 (RFC 1950 §8.2) lives with the zlib compressor.
using io::adler32;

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

namespace detail {
inline std::uint8_t paeth(int a, int b, int c) {
    const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
    return std::uint8_t(pa <= pb && pa <= pc ? a : pb <= pc ? b : c);
}

// Appends the filter type byte and the residuals of the row at `cur` (`prior` = the row above,
// zeros for the first row) under the filter with the smallest sum of absolute residuals.
inline void filter_row(const std::uint8_t* cur, const std::uint8_t* prior, std::size_t len, std::vector<std::uint8_t>& out,
                       std::vector<std::uint8_t>& scratch) {
    constexpr std::size_t bpp = 3;
    scratch.resize(5 * len);
    std::size_t best = 0;
    std::uint64_t best_cost = ~std::uint64_t(0);
    for (std::size_t f = 0; f < 5; ++f) {
        std::uint8_t* r = scratch.data() + f * len;
        std::uint64_t cost = 0;
        for (std::size_t i = 0; i < len; ++i) {
            const int a = i >= bpp ? cur[i - bpp] : 0, b = prior[i], c = i >= bpp ? prior[i - bpp] : 0;
            const int pred = f == 0 ? 0 : f == 1 ? a : f == 2 ? b : f == 3 ? (a + b) / 2 : paeth(a, b, c);
            r[i] = std::uint8_t(cur[i] - pred);
            cost += r[i] < 128 ? r[i] : 256 - r[i];
        }
        if (cost < best_cost) {
            best_cost = cost;
            best = f;
        }
    }
    out.push_back(std::uint8_t(best));
    out.insert(out.end(), scratch.begin() + std::ptrdiff_t(best * len), scratch.begin() + std::ptrdiff_t((best + 1) * len));
}
}  // namespace detail

// The PNG file bytes of `img`.
inline std::vector<std::uint8_t> encode_png(const rgb_image& img) {
    detail::check_image(img, "encode_png", 0);
    VLAT_CHECK(img.width > 0 && img.height > 0, "encode_png: empty image " << img.width << "x" << img.height);
    const std::size_t row = std::size_t(img.width) * 3;
    const std::size_t raw_size = (row + 1) * std::size_t(img.height);

    std::vector<std::uint8_t> raw, scratch;
    raw.reserve(raw_size);
    const std::vector<std::uint8_t> zeros(row, 0);
    for (int y = 0; y < img.height; ++y)
        detail::filter_row(img.pixel(0, y), y ? img.pixel(0, y - 1) : zeros.data(), row, raw, scratch);
    const std::vector<std::uint8_t> z = io::zlib_compress(raw);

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
