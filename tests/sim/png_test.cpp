#include <catch2/catch.hpp>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/io/deflate.hpp"
#include "vlat/sim/png.hpp"

namespace {

std::span<const std::uint8_t> bytes_of(const char* s) { return {reinterpret_cast<const std::uint8_t*>(s), std::strlen(s)}; }

std::uint32_t be32(const std::uint8_t* p) { return std::uint32_t(p[0]) << 24 | std::uint32_t(p[1]) << 16 | std::uint32_t(p[2]) << 8 | p[3]; }

// An inflater (RFC 1951) and PNG decoder written from the specifications for this test. It shares
// no code with the encoder except the CRC-32 and Adler-32 functions checked separately below, and
// it is itself checked on streams and a PNG written by Python's zlib (tests/data/png,
// scripts/golden/make_png_fixtures.py).
struct bit_reader {
    const std::vector<std::uint8_t>& z;
    std::size_t at;  // byte position
    int bit = 0;
    std::uint32_t get(int n) {
        std::uint32_t v = 0;
        for (int k = 0; k < n; ++k) {
            REQUIRE(at < z.size());
            v |= std::uint32_t((z[at] >> bit) & 1) << k;
            if (++bit == 8) {
                bit = 0;
                ++at;
            }
        }
        return v;
    }
};

// A canonical Huffman code from its lengths, decoded bit by bit (slow and plain).
struct huffman {
    std::vector<int> count = std::vector<int>(16, 0), symbols;
    explicit huffman(const std::vector<int>& len) {
        for (int l : len) ++count[std::size_t(l)];
        count[0] = 0;
        for (int l = 1; l < 16; ++l)
            for (std::size_t s = 0; s < len.size(); ++s)
                if (len[s] == l) symbols.push_back(int(s));
    }
    int decode(bit_reader& r) const {
        int code = 0, first = 0, index = 0;
        for (int l = 1; l < 16; ++l) {
            code |= int(r.get(1));
            const int c = count[std::size_t(l)];
            if (code - first < c) return symbols[std::size_t(index + code - first)];
            index += c;
            first = (first + c) << 1;
            code <<= 1;
        }
        FAIL("invalid Huffman code");
        return -1;
    }
};

std::vector<std::uint8_t> inflate_zlib(const std::vector<std::uint8_t>& z) {
    REQUIRE(z.size() >= 6);
    CHECK((z[0] & 0x0F) == 8);             // CM = deflate
    CHECK((z[0] >> 4) <= 7);               // window <= 32 KiB
    CHECK((z[0] * 256 + z[1]) % 31 == 0);  // FCHECK
    CHECK((z[1] & 0x20) == 0);             // no preset dictionary
    static const int lbase[29] = {3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258};
    static const int lext[29] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0};
    static const int dbase[30] = {1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577};
    static const int dext[30] = {0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13};
    static const int order[19] = {16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15};
    std::vector<std::uint8_t> out;
    bit_reader r{z, 2};
    for (bool last = false; !last;) {
        last = r.get(1);
        const std::uint32_t type = r.get(2);
        REQUIRE(type != 3);
        if (type == 0) {
            if (r.bit) {
                r.bit = 0;
                ++r.at;
            }
            const std::uint32_t n = r.get(16), nn = r.get(16);
            REQUIRE((n ^ 0xFFFFu) == nn);
            REQUIRE(r.at + n <= z.size());
            out.insert(out.end(), z.begin() + std::ptrdiff_t(r.at), z.begin() + std::ptrdiff_t(r.at + n));
            r.at += n;
            continue;
        }
        std::vector<int> ll(288, 0), dl(30, 5);
        if (type == 1) {
            for (int i = 0; i < 288; ++i) ll[std::size_t(i)] = i < 144 ? 8 : i < 256 ? 9 : i < 280 ? 7 : 8;
        } else {
            const int hlit = int(r.get(5)) + 257, hdist = int(r.get(5)) + 1, hclen = int(r.get(4)) + 4;
            std::vector<int> cl(19, 0);
            for (int i = 0; i < hclen; ++i) cl[std::size_t(order[i])] = int(r.get(3));
            const huffman ch(cl);
            std::vector<int> lens;
            while (int(lens.size()) < hlit + hdist) {
                const int s = ch.decode(r);
                if (s < 16) {
                    lens.push_back(s);
                } else if (s == 16) {
                    REQUIRE(!lens.empty());
                    const int k = 3 + int(r.get(2));
                    for (int i = 0; i < k; ++i) lens.push_back(lens.back());
                } else {
                    const int k = s == 17 ? 3 + int(r.get(3)) : 11 + int(r.get(7));
                    lens.insert(lens.end(), std::size_t(k), 0);
                }
            }
            REQUIRE(int(lens.size()) == hlit + hdist);
            ll.assign(lens.begin(), lens.begin() + hlit);
            dl.assign(lens.begin() + hlit, lens.end());
            REQUIRE(ll[256] > 0);
        }
        const huffman lh(ll), dh(dl);
        for (;;) {
            const int s = lh.decode(r);
            if (s < 256) {
                out.push_back(std::uint8_t(s));
                continue;
            }
            if (s == 256) break;
            REQUIRE(s <= 285);
            const int len = lbase[s - 257] + int(r.get(lext[s - 257]));
            const int dc = dh.decode(r);
            REQUIRE(dc < 30);
            const std::size_t dist = std::size_t(dbase[dc] + int(r.get(dext[dc])));
            REQUIRE(dist <= 32768);
            REQUIRE(dist <= out.size());
            for (int i = 0; i < len; ++i) out.push_back(out[out.size() - dist]);
        }
    }
    if (r.bit) ++r.at;
    REQUIRE(r.at + 4 == z.size());
    CHECK(be32(&z[r.at]) == vlat::sim::adler32(out));
    return out;
}

int paeth_of(int a, int b, int c) {
    const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
    return pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
}

// Any chunk sequence with valid CRCs, an 8-bit RGB IHDR, the IDAT chunks' zlib stream, rows under
// any of the five filter types. `filters` (optional) receives each row's filter type.
vlat::sim::rgb_image decode_png(const std::vector<std::uint8_t>& f, std::vector<int>* filters = nullptr) {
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
    const std::vector<std::uint8_t> raw = inflate_zlib(z);
    const std::size_t row = std::size_t(img.width) * 3;
    REQUIRE(raw.size() == (row + 1) * std::size_t(img.height));
    img.pixels.assign(row * std::size_t(img.height), 0);
    for (std::size_t y = 0; y < std::size_t(img.height); ++y) {
        const std::uint8_t* r = &raw[y * (row + 1)];
        const int ft = r[0];
        REQUIRE(ft <= 4);
        if (filters) filters->push_back(ft);
        std::uint8_t* cur = &img.pixels[y * row];
        const std::uint8_t* up = y ? &img.pixels[(y - 1) * row] : nullptr;
        for (std::size_t i = 0; i < row; ++i) {
            const int a = i >= 3 ? cur[i - 3] : 0, b = up ? up[i] : 0, c = up && i >= 3 ? up[i - 3] : 0;
            const int pred = ft == 0 ? 0 : ft == 1 ? a : ft == 2 ? b : ft == 3 ? (a + b) / 2 : paeth_of(a, b, c);
            cur[i] = std::uint8_t(r[1 + i] + pred);
        }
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

TEST_CASE("encode_png: decodes back to the same pixels, small and multi-block images", "[sim][png]") {
    // 37x23: odd row length; 160x140: 67340 raw bytes, more than one 65535-byte stored block.
    for (auto [w, h] : {std::pair{1, 1}, std::pair{37, 23}, std::pair{160, 140}}) {
        const vlat::sim::rgb_image img = random_image(w, h, vlat::test::test_seed(std::uint64_t(w)));
        const std::vector<std::uint8_t> png = vlat::sim::encode_png(img);
        const vlat::sim::rgb_image back = decode_png(png);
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
    CHECK(decode_png(read_all(path)).pixels == b.pixels);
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

namespace {
std::vector<std::uint8_t> fixture(const std::string& name) {
    const std::string path = std::string(VLAT_TEST_DATA_DIR) + "/png/" + name;
    std::vector<std::uint8_t> b = read_all(path);
    INFO(path);
    REQUIRE(!b.empty());
    return b;
}
}  // namespace

TEST_CASE("the test's inflater and PNG decoder read what Python's zlib wrote", "[sim][png]") {
    // Stored, fixed-Huffman and dynamic-Huffman blocks (zlib levels 0, Z_FIXED, 9).
    const std::vector<std::uint8_t> raw = fixture("data.raw");
    REQUIRE(raw.size() == 12000);
    for (const char* name : {"data.z0", "data.zfixed", "data.z9"}) {
        INFO(name);
        CHECK(inflate_zlib(fixture(name)) == raw);
    }
    // Every row filter type, the rows deflated by zlib.
    std::vector<int> filters;
    const vlat::sim::rgb_image img = decode_png(fixture("image_24x16.png"), &filters);
    CHECK(img.width == 24);
    CHECK(img.height == 16);
    CHECK(img.pixels == fixture("image_24x16.rgb"));
    REQUIRE(filters.size() == 16);
    for (std::size_t y = 0; y < 16; ++y) CHECK(filters[y] == int(y % 5));
}

TEST_CASE("zlib_compress: inflates back on empty, tiny, repetitive, random and mixed data", "[io][png]") {
    std::vector<std::vector<std::uint8_t>> cases;
    cases.push_back({});
    cases.push_back({42});
    cases.push_back({1, 2});
    cases.push_back(std::vector<std::uint8_t>(100000, 7));  // one long run: matches of 258 at distance 1
    {
        vlat::rng r(vlat::test::test_seed(5));
        std::vector<std::uint8_t> v(70000);
        for (auto& x : v) x = std::uint8_t(r.below(256));
        cases.push_back(v);  // incompressible: stored blocks, more than one of 65535 bytes
        std::vector<std::uint8_t> periodic;
        for (int k = 0; k < 3000; ++k) periodic.insert(periodic.end(), v.begin(), v.begin() + 40000 % (97 + k % 13));
        cases.push_back(periodic);  // matches at many distances, past the 32 KiB window
    }
    cases.push_back(fixture("data.raw"));
    for (std::size_t k = 0; k < cases.size(); ++k) {
        INFO("case " << k << ", " << cases[k].size() << " bytes");
        const std::vector<std::uint8_t> z = vlat::io::zlib_compress(cases[k]);
        CHECK(inflate_zlib(z) == cases[k]);
        CHECK(z.size() <= cases[k].size() + 5 * (cases[k].size() / 16384 + 1) + 6);  // the stated bound
        CHECK(z == vlat::io::zlib_compress(cases[k]));  // deterministic
    }
    // Compressible data is compressed: the run to a few hundred bytes, the mixed fixture about
    // as well as zlib's level 9 (3457 bytes).
    CHECK(vlat::io::zlib_compress(cases[3]).size() < 400);
    CHECK(vlat::io::zlib_compress(fixture("data.raw")).size() < 3457 * 11 / 10);
}

TEST_CASE("encode_png: a rendered frame compresses to a fraction of its raw size", "[sim][png]") {
    for (const char* name : {"agentview_64.rgb", "wrist_64.rgb"}) {
        vlat::sim::rgb_image img = vlat::sim::make_image(64, 64);
        const std::string path = std::string(VLAT_TEST_DATA_DIR) + "/render/" + name;
        img.pixels = read_all(path);
        INFO(path);
        REQUIRE(img.pixels.size() == 64u * 64u * 3u);
        std::vector<int> filters;
        const std::vector<std::uint8_t> png = vlat::sim::encode_png(img);
        CHECK(decode_png(png, &filters).pixels == img.pixels);
        CHECK(png.size() < img.pixels.size() / 2);  // stored blocks made 12 kB + 100 bytes
        UNSCOPED_INFO(name << ": " << png.size() << " bytes of PNG for " << img.pixels.size() << " of pixels");
    }
}
