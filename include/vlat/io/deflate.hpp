// vlat/io/deflate.hpp -- a zlib (RFC 1950) stream of deflate (RFC 1951) blocks, no dependencies.
//
//   zlib_compress(bytes) -> header 78 9C, deflate blocks, Adler-32 of the input (big-endian)
//   adler32(bytes, a)    -> running Adler-32 (RFC 1950 §8.2); adler32({}) == 1
//
// The compressor: LZ77 over a 32 KiB window (hash chains of 3-byte prefixes, at most 128
// candidates per position, one step of lazy evaluation as in zlib), then every 16384 symbols a
// block in the cheapest of the three encodings, each sized exactly before one is written:
// dynamic Huffman codes (lengths limited to 15 bits, 7 for the code-length code; the lengths
// run-length coded with symbols 16, 17, 18), the fixed codes of RFC 1951 §3.2.6, or stored raw
// bytes. A block covers at least 16384 input bytes, so incompressible input grows by at most
// 5 bytes per 16384 plus 6 (the zlib header and the checksum).
// Deterministic: the same input gives the same bytes.
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <queue>
#include <span>
#include <utility>
#include <vector>

namespace vlat::io {

// Running Adler-32: adler32(b, adler32(a)) == adler32(a ++ b).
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

namespace deflate_detail {

// RFC 1951 §3.2.5: length codes 257..285 and distance codes 0..29, their bases and extra bits.
inline constexpr std::array<std::uint16_t, 29> len_base = {3,  4,  5,  6,  7,  8,  9,  10, 11,  13,  15,  17,  19,  23, 27,
                                                           31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258};
inline constexpr std::array<std::uint8_t, 29> len_extra = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2,
                                                           2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0};
inline constexpr std::array<std::uint16_t, 30> dist_base = {1,   2,   3,   4,   5,   7,    9,    13,   17,   25,
                                                            33,  49,  65,  97,  129, 193,  257,  385,  513,  769,
                                                            1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577};
inline constexpr std::array<std::uint8_t, 30> dist_extra = {0, 0, 0, 0, 1, 1, 2, 2,  3,  3,  4,  4,  5,  5,  6,
                                                            6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13};
// The order in which the code-length code's lengths are sent (§3.2.7).
inline constexpr std::array<std::uint8_t, 19> cl_order = {16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15};

// Length 3..258 -> its code index 0..28 (code 257 + index).
inline constexpr std::array<std::uint8_t, 259> len_index = [] {
    std::array<std::uint8_t, 259> t{};
    for (int i = 0; i < 29; ++i)
        for (int l = len_base[std::size_t(i)]; l < (i + 1 < 29 ? len_base[std::size_t(i + 1)] : 259); ++l) t[std::size_t(l)] = std::uint8_t(i);
    t[258] = 28;  // 258 has its own code (285), not 227 + 31
    return t;
}();

inline int dist_index(int d) {
    int i = 29;
    while (dist_base[std::size_t(i)] > d) --i;
    return i;
}

// LSB-first bit packing (§3.1.1); Huffman codes go most significant bit first, so they are
// reversed before packing.
struct bit_writer {
    std::vector<std::uint8_t>& out;
    std::uint64_t acc = 0;
    int n = 0;
    void put(std::uint32_t bits, int count) {
        acc |= std::uint64_t(bits) << n;
        n += count;
        while (n >= 8) {
            out.push_back(std::uint8_t(acc));
            acc >>= 8;
            n -= 8;
        }
    }
    void put_code(std::uint32_t code, int len) {
        std::uint32_t r = 0;
        for (int k = 0; k < len; ++k) r |= ((code >> k) & 1u) << (len - 1 - k);
        put(r, len);
    }
    void align() {
        if (n > 0) put(0, 8 - n);
    }
};

// Code lengths of a Huffman code for `freq`, none longer than `limit`. At least two symbols get a
// code (inflaters expect a complete or two-code tree; zlib does the same). Too deep a tree halves
// the counts (rounding up, so no used symbol drops out) and is rebuilt: all counts equal give a
// balanced tree, which fits the limits used here (286 symbols in 15 bits, 19 in 7).
inline std::vector<std::uint8_t> huffman_lengths(std::vector<std::uint32_t> f, int limit) {
    const std::size_t n = f.size();
    std::size_t used = 0;
    for (auto x : f) used += x != 0;
    for (std::size_t i = 0; used < 2 && i < n; ++i)
        if (!f[i]) {
            f[i] = 1;
            ++used;
        }
    std::vector<std::uint8_t> len(n, 0);
    for (;;) {
        // Nodes 0..n-1 are the leaves; internal nodes follow in order of creation.
        using item = std::pair<std::uint64_t, std::size_t>;  // (weight, node): ties broken by node id
        std::priority_queue<item, std::vector<item>, std::greater<item>> q;
        for (std::size_t i = 0; i < n; ++i)
            if (f[i]) q.push({f[i], i});
        std::vector<std::size_t> parent(n + used, 0);
        std::size_t next = n;
        while (q.size() > 1) {
            const item a = q.top();
            q.pop();
            const item b = q.top();
            q.pop();
            parent[a.second] = parent[b.second] = next;
            q.push({a.first + b.first, next++});
        }
        // Depths from the root (the last node) down: a parent is always created after its children.
        std::vector<int> depth(next, 0);
        for (std::size_t v = next - 1; v > n;) {  // the root, node next - 1, has depth 0
            --v;
            depth[v] = depth[parent[v]] + 1;
        }
        int deepest = 0;
        for (std::size_t i = 0; i < n; ++i)
            if (f[i]) {
                depth[i] = depth[parent[i]] + 1;
                deepest = std::max(deepest, depth[i]);
            }
        if (deepest <= limit) {
            for (std::size_t i = 0; i < n; ++i) len[i] = f[i] ? std::uint8_t(depth[i]) : 0;
            return len;
        }
        for (auto& x : f)
            if (x) x = (x + 1) / 2;
    }
}

// Canonical codes from lengths (§3.2.2).
inline std::vector<std::uint16_t> canonical_codes(const std::vector<std::uint8_t>& len) {
    std::array<std::uint16_t, 16> count{}, next{};
    for (auto l : len)
        if (l) ++count[l];
    std::uint16_t code = 0;
    for (int bits = 1; bits < 16; ++bits) {
        code = std::uint16_t((code + count[std::size_t(bits - 1)]) << 1);
        next[std::size_t(bits)] = code;
    }
    std::vector<std::uint16_t> codes(len.size(), 0);
    for (std::size_t i = 0; i < len.size(); ++i)
        if (len[i]) codes[i] = next[len[i]]++;
    return codes;
}

// One LZ77 symbol: a literal (dist == 0, value in len) or a match of len bytes at distance dist.
struct symbol {
    std::uint16_t len;
    std::uint16_t dist;
};

// The code lengths of the literal/length and distance alphabets, run-length coded (§3.2.7):
// 16 = repeat the previous length 3..6 times, 17 = 3..10 zeros, 18 = 11..138 zeros.
struct rle_code {
    std::uint8_t sym, extra_bits, extra;
};
inline std::vector<rle_code> rle_lengths(const std::vector<std::uint8_t>& l) {
    std::vector<rle_code> out;
    for (std::size_t i = 0; i < l.size();) {
        std::size_t run = 1;
        while (i + run < l.size() && l[i + run] == l[i]) ++run;
        if (l[i] == 0) {
            std::size_t left = run;
            while (left >= 11) {
                const std::size_t k = std::min<std::size_t>(left, 138);
                out.push_back({18, 7, std::uint8_t(k - 11)});
                left -= k;
            }
            if (left >= 3) {
                out.push_back({17, 3, std::uint8_t(left - 3)});
                left = 0;
            }
            for (; left; --left) out.push_back({0, 0, 0});
        } else {
            out.push_back({l[i], 0, 0});
            std::size_t left = run - 1;
            while (left >= 3) {
                const std::size_t k = std::min<std::size_t>(left, 6);
                out.push_back({16, 2, std::uint8_t(k - 3)});
                left -= k;
            }
            for (; left; --left) out.push_back({l[i], 0, 0});
        }
        i += run;
    }
    return out;
}

// The fixed literal/length code lengths (§3.2.6); every fixed distance code is 5 bits.
inline std::vector<std::uint8_t> fixed_litlen_lengths() {
    std::vector<std::uint8_t> l(288);
    for (std::size_t i = 0; i < 288; ++i) l[i] = i < 144 ? 8 : i < 256 ? 9 : i < 280 ? 7 : 8;
    return l;
}

// Writes one block of `syms` (the LZ77 form of `raw`) in the cheapest encoding.
inline void write_block(bit_writer& w, std::span<const symbol> syms, std::span<const std::uint8_t> raw, bool final_block) {
    std::vector<std::uint32_t> lf(286, 0), df(30, 0);
    std::uint64_t extra_bits = 0;
    for (const symbol& s : syms) {
        if (s.dist == 0) {
            ++lf[s.len];
        } else {
            const int li = len_index[s.len], di = dist_index(s.dist);
            ++lf[std::size_t(257 + li)];
            ++df[std::size_t(di)];
            extra_bits += std::uint64_t(len_extra[std::size_t(li)]) + dist_extra[std::size_t(di)];
        }
    }
    ++lf[256];  // end of block

    // Dynamic codes and the exact size of the block written with them.
    const auto ll = huffman_lengths(lf, 15), dl = huffman_lengths(df, 15);
    std::size_t hlit = 286, hdist = 30;
    while (hlit > 257 && ll[hlit - 1] == 0) --hlit;
    while (hdist > 1 && dl[hdist - 1] == 0) --hdist;
    std::vector<std::uint8_t> all(ll.begin(), ll.begin() + std::ptrdiff_t(hlit));
    all.insert(all.end(), dl.begin(), dl.begin() + std::ptrdiff_t(hdist));
    const auto rle = rle_lengths(all);
    std::vector<std::uint32_t> cf(19, 0);
    for (const auto& r : rle) ++cf[r.sym];
    const auto cl = huffman_lengths(cf, 7);
    std::size_t hclen = 19;
    while (hclen > 4 && cl[cl_order[hclen - 1]] == 0) --hclen;
    std::uint64_t dyn = 3 + 5 + 5 + 4 + 3 * hclen + extra_bits;
    for (const auto& r : rle) dyn += std::uint64_t(cl[r.sym]) + r.extra_bits;
    for (std::size_t i = 0; i < 286; ++i) dyn += std::uint64_t(lf[i]) * ll[i];
    for (std::size_t i = 0; i < 30; ++i) dyn += std::uint64_t(df[i]) * dl[i];

    const auto fl = fixed_litlen_lengths();
    std::uint64_t fix = 3 + extra_bits;
    for (std::size_t i = 0; i < 286; ++i) fix += std::uint64_t(lf[i]) * fl[i];
    for (std::size_t i = 0; i < 30; ++i) fix += std::uint64_t(df[i]) * 5;

    const std::size_t pieces = std::max<std::size_t>(1, (raw.size() + 65534) / 65535);
    const std::uint64_t stored = 8 * (std::uint64_t(raw.size()) + 5 * pieces) + 7;

    if (stored < dyn && stored < fix) {
        for (std::size_t p = 0, at = 0; p < pieces; ++p) {
            const std::size_t len = std::min<std::size_t>(65535, raw.size() - at);
            w.put((final_block && p + 1 == pieces) ? 1u : 0u, 1);
            w.put(0, 2);  // BTYPE 00
            w.align();
            w.put(std::uint32_t(len), 16);
            w.put(std::uint32_t(~len & 0xFFFFu), 16);
            w.out.insert(w.out.end(), raw.begin() + std::ptrdiff_t(at), raw.begin() + std::ptrdiff_t(at + len));
            at += len;
        }
        return;
    }
    const bool dynamic = dyn <= fix;
    std::vector<std::uint8_t> dist_l = dynamic ? dl : std::vector<std::uint8_t>(30, 5);
    const std::vector<std::uint8_t>& lit_l = dynamic ? ll : fl;
    const auto lc = canonical_codes(lit_l), dc = canonical_codes(dist_l);
    w.put(final_block ? 1u : 0u, 1);
    w.put(dynamic ? 2u : 1u, 2);
    if (dynamic) {
        w.put(std::uint32_t(hlit - 257), 5);
        w.put(std::uint32_t(hdist - 1), 5);
        w.put(std::uint32_t(hclen - 4), 4);
        for (std::size_t i = 0; i < hclen; ++i) w.put(cl[cl_order[i]], 3);
        const auto cc = canonical_codes(cl);
        for (const auto& r : rle) {
            w.put_code(cc[r.sym], cl[r.sym]);
            if (r.extra_bits) w.put(r.extra, r.extra_bits);
        }
    }
    for (const symbol& s : syms) {
        if (s.dist == 0) {
            w.put_code(lc[s.len], lit_l[s.len]);
            continue;
        }
        const int li = len_index[s.len], di = dist_index(s.dist);
        w.put_code(lc[std::size_t(257 + li)], lit_l[std::size_t(257 + li)]);
        if (len_extra[std::size_t(li)]) w.put(std::uint32_t(s.len - len_base[std::size_t(li)]), len_extra[std::size_t(li)]);
        w.put_code(dc[std::size_t(di)], dist_l[std::size_t(di)]);
        if (dist_extra[std::size_t(di)]) w.put(std::uint32_t(s.dist - dist_base[std::size_t(di)]), dist_extra[std::size_t(di)]);
    }
    w.put_code(lc[256], lit_l[256]);
}

}  // namespace deflate_detail

// The deflate blocks of `data` (RFC 1951), appended to `out`.
inline void deflate_compress(std::span<const std::uint8_t> data, std::vector<std::uint8_t>& out) {
    using namespace deflate_detail;
    constexpr std::size_t window = 1u << 15, max_chain = 128, block_symbols = 16384, lazy_below = 32;
    constexpr int hash_bits = 15;
    const std::size_t n = data.size();
    const std::uint8_t* d = data.data();
    std::vector<std::int64_t> head(std::size_t(1) << hash_bits, -1), prev(window, -1);
    auto hash = [d](std::size_t i) {
        const std::uint32_t v = std::uint32_t(d[i]) | std::uint32_t(d[i + 1]) << 8 | std::uint32_t(d[i + 2]) << 16;
        return std::size_t((v * 2654435761u) >> (32 - hash_bits));
    };
    std::size_t inserted = 0;  // positions < inserted are in the chains
    auto insert_upto = [&](std::size_t end) {
        for (; inserted < end; ++inserted)
            if (inserted + 2 < n) {
                const std::size_t h = hash(inserted);
                prev[inserted & (window - 1)] = head[h];
                head[h] = std::int64_t(inserted);
            }
    };
    // The longest match for position i among the earlier positions in the window.
    auto longest = [&](std::size_t i) -> std::pair<std::size_t, std::size_t> {
        std::size_t best = 0, dist = 0;
        if (i + 2 >= n) return {0, 0};
        const std::size_t max_len = std::min<std::size_t>(258, n - i);
        std::int64_t c = head[hash(i)];
        for (std::size_t chain = 0; c >= 0 && chain < max_chain; ++chain) {
            const std::size_t cand = std::size_t(c);
            if (cand >= i || i - cand > window) break;
            if (d[cand + best] == d[i + best]) {
                std::size_t l = 0;
                while (l < max_len && d[cand + l] == d[i + l]) ++l;
                if (l > best) {
                    best = l;
                    dist = i - cand;
                    if (l == max_len) break;
                }
            }
            const std::int64_t nx = prev[cand & (window - 1)];
            if (nx >= c) break;  // the slot was reused by a newer position: the chain ends here
            c = nx;
        }
        return {best >= 3 ? best : 0, dist};
    };

    bit_writer w{out};
    std::vector<symbol> syms;
    syms.reserve(block_symbols);
    std::size_t block_start = 0, i = 0;
    auto flush = [&](bool final_block) {
        write_block(w, syms, data.subspan(block_start, i - block_start), final_block);
        syms.clear();
        block_start = i;
    };
    while (i < n) {
        insert_upto(i);
        auto [len, dist] = longest(i);
        if (len && len < lazy_below && i + 1 < n) {
            insert_upto(i + 1);
            const auto [len2, dist2] = longest(i + 1);
            (void)dist2;
            if (len2 > len) len = 0;  // a literal now, the longer match from the next position
        }
        if (len) {
            syms.push_back({std::uint16_t(len), std::uint16_t(dist)});
            i += len;
        } else {
            syms.push_back({d[i], 0});
            i += 1;
        }
        if (syms.size() >= block_symbols && i < n) flush(false);
    }
    flush(true);  // also writes the one empty final block of an empty input
    w.align();
}

// The zlib stream of `data`: 78 9C (deflate, 32 KiB window, default level), the deflate blocks,
// the Adler-32 of `data` big-endian.
inline std::vector<std::uint8_t> zlib_compress(std::span<const std::uint8_t> data) {
    std::vector<std::uint8_t> out = {0x78, 0x9C};  // (0x78 * 256 + 0x9C) % 31 == 0
    out.reserve(data.size() / 2 + 64);
    deflate_compress(data, out);
    const std::uint32_t a = adler32(data);
    for (int s = 24; s >= 0; s -= 8) out.push_back(std::uint8_t(a >> s));
    return out;
}

}  // namespace vlat::io
