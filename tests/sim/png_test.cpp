#include <catch2/catch.hpp>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/sim/png.hpp"

namespace {

std::span<const std::uint8_t> bytes_of(const char* s) { return {reinterpret_cast<const std::uint8_t*>(s), std::strlen(s)}; }

std::uint32_t be32(const std::uint8_t* p) { return std::uint32_t(p[0]) << 24 | std::uint32_t(p[1]) << 16 | std::uint32_t(p[2]) << 8 | p[3]; }

// A decoder for what encode_png writes: any chunk sequence with valid CRCs, an 8-bit RGB IHDR, a
// zlib stream of stored deflate blocks and filter type 0 rows. Written from the specifications, it
// shares no code with the encoder except the CRC-32 and Adler-32 functions checked separately below.
vlat::sim::rgb_image decode_stored_png(const std::vector<std::uint8_t>& f) {
    const std::uint8_t sig[8] = {0x89, 'P', 'N', 'G', 0x0D, 0x0A, 0x1A, 0x0A};
    REQUIRE(f.size() >= 8);
    REQUIRE(std::memcmp(f.data(), sig, 8) == 0);
    std::size_t at = 8;
    vlat::sim::rgb_image img;
    std::vector<std::uint8_t> z;
    bool seen_end = false;
    while (at < f.size()) {
        REQUIRE(at + 12 <= f.size());
        const std::uint32_t len = be32(&f[at]);
        REQUIRE(at + 12 + len <= f.size());
        const std::string type(reinterpret_cast<const char*>(&f[at + 4]), 4);
        const std::uint8_t* data = &f[at + 8];
        CHECK(be32(data + len) == vlat::sim::crc32({&f[at + 4], len + 4}));
        if (type == "IHDR") {
            REQUIRE(len == 13);
            img.width = int(be32(data));
            img.height = int(be32(data + 4));
            CHECK(data[8] == 8);   // bit depth
            CHECK(data[9] == 2);   // truecolour
            CHECK(data[10] == 0);  // deflate
            CHECK(data[11] == 0);  // filter method
            CHECK(data[12] == 0);  // no interlace
        } else if (type == "IDAT") {
            z.insert(z.end(), data, data + len);
        } else if (type == "IEND") {
            CHECK(len == 0);
            seen_end = true;
        }
        at += 12 + len;
    }
    CHECK(seen_end);
    REQUIRE(z.size() >= 6);
    CHECK((z[0] & 0x0F) == 8);              // CM = deflate
    CHECK((z[0] * 256 + z[1]) % 31 == 0);   // FCHECK
    CHECK((z[1] & 0x20) == 0);              // no preset dictionary
    std::vector<std::uint8_t> raw;
    std::size_t p = 2;
    for (bool final_block = false; !final_block;) {
        REQUIRE(p + 5 <= z.size());
        final_block = z[p] & 1;
        REQUIRE(((z[p] >> 1) & 3) == 0);  // BTYPE stored
        const std::uint16_t n = std::uint16_t(z[p + 1] | z[p + 2] << 8), nn = std::uint16_t(z[p + 3] | z[p + 4] << 8);
        REQUIRE(std::uint16_t(~n) == nn);
        p += 5;
        REQUIRE(p + n <= z.size());
        raw.insert(raw.end(), z.begin() + std::ptrdiff_t(p), z.begin() + std::ptrdiff_t(p + n));
        p += n;
    }
    REQUIRE(p + 4 == z.size());
    CHECK(be32(&z[p]) == vlat::sim::adler32(raw));
    const std::size_t row = std::size_t(img.width) * 3;
    REQUIRE(raw.size() == (row + 1) * std::size_t(img.height));
    for (int y = 0; y < img.height; ++y) {
        const std::uint8_t* r = &raw[std::size_t(y) * (row + 1)];
        REQUIRE(r[0] == 0);  // filter None
        img.pixels.insert(img.pixels.end(), r + 1, r + 1 + row);
    }
    return img;
}

vlat::sim::rgb_image random_image(int w, int h, std::uint64_t seed) {
    vlat::rng r(seed);
    vlat::sim::rgb_image img = vlat::sim::make_image(w, h);
    for (auto& v : img.pixels) v = std::uint8_t(r.below(256));
    return img;
}

std::vector<std::uint8_t> read_all(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

}  // namespace

TEST_CASE("crc32 and adler32: published check values", "[sim][png]") {
    CHECK(vlat::sim::crc32(bytes_of("123456789")) == 0xCBF43926u);  // the CRC-32/ISO-HDLC check value
    CHECK(vlat::sim::crc32(bytes_of("IEND")) == 0xAE426082u);       // every PNG ends with these 4 bytes
    CHECK(vlat::sim::crc32({}) == 0u);
    CHECK(vlat::sim::adler32(bytes_of("Wikipedia")) == 0x11E60398u);  // RFC 1950's worked example value
    CHECK(vlat::sim::adler32({}) == 1u);
    // Running forms compose, including across Adler-32's 5552-byte reduction blocks.
    std::vector<std::uint8_t> big(20000, 0xFF);
    const std::span<const std::uint8_t> all(big), head = all.first(7000), tail = all.subspan(7000);
    CHECK(vlat::sim::crc32(tail, vlat::sim::crc32(head)) == vlat::sim::crc32(all));
    CHECK(vlat::sim::adler32(tail, vlat::sim::adler32(head)) == vlat::sim::adler32(all));
    // Adler-32 of n bytes of 0xFF from its definition, mod 65521 done in 64 bits.
    std::uint64_t a = 1, b = 0;
    for (int i = 0; i < 20000; ++i) {
        a = (a + 0xFF) % 65521;
        b = (b + a) % 65521;
    }
    CHECK(vlat::sim::adler32(all) == std::uint32_t(b << 16 | a));
}

TEST_CASE("encode_png: decodes back to the same pixels, one and several stored blocks", "[sim][png]") {
    // 37x23: odd row length; 160x140: 67340 raw bytes, more than one 65535-byte stored block.
    for (auto [w, h] : {std::pair{1, 1}, std::pair{37, 23}, std::pair{160, 140}}) {
        const vlat::sim::rgb_image img = random_image(w, h, vlat::test::test_seed(std::uint64_t(w)));
        const std::vector<std::uint8_t> png = vlat::sim::encode_png(img);
        const vlat::sim::rgb_image back = decode_stored_png(png);
        INFO(w << "x" << h);
        CHECK(back.width == w);
        CHECK(back.height == h);
        CHECK(back.pixels == img.pixels);
    }
}

TEST_CASE("encode_png: rejects inconsistent and empty images", "[sim][png]") {
    vlat::sim::rgb_image img = vlat::sim::make_image(4, 4);
    img.pixels.pop_back();
    CHECK_THROWS_WITH(vlat::sim::encode_png(img), Catch::Contains("expected W*H*3 = 48"));
    CHECK_THROWS_AS(vlat::sim::encode_png(vlat::sim::rgb_image{}), vlat::error);
}

TEST_CASE("write_png: atomic write, overwrite, and an error naming the path", "[sim][png]") {
    const std::filesystem::path dir = std::filesystem::temp_directory_path() / ("vlat_png_test_" + std::to_string(vlat::test::test_seed(3)));
    std::filesystem::create_directories(dir);
    const std::string path = (dir / "frame.png").string();
    const vlat::sim::rgb_image a = random_image(8, 5, 1), b = random_image(5, 8, 2);
    vlat::sim::write_png(path, a);
    CHECK(read_all(path) == vlat::sim::encode_png(a));
    vlat::sim::write_png(path, b);  // replaces the file
    CHECK(decode_stored_png(read_all(path)).pixels == b.pixels);
    int entries = 0;  // only frame.png: no temporary left behind
    for ([[maybe_unused]] const auto& e : std::filesystem::directory_iterator(dir)) ++entries;
    CHECK(entries == 1);

    const std::string bad = (dir / "no_such_dir" / "frame.png").string();
    CHECK_THROWS_WITH(vlat::sim::write_png(bad, a), Catch::Contains(bad));
    CHECK_FALSE(std::filesystem::exists(bad));

    // Concurrent writers to one path: every write is whole, the last rename wins.
    std::vector<std::thread> writers;
    for (int k = 0; k < 4; ++k) writers.emplace_back([&, k] { vlat::sim::write_png(path, k % 2 ? a : b); });
    for (auto& w : writers) w.join();
    const std::vector<std::uint8_t> final_bytes = read_all(path);
    CHECK((final_bytes == vlat::sim::encode_png(a) || final_bytes == vlat::sim::encode_png(b)));
    std::filesystem::remove_all(dir);
}
