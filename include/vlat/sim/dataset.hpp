// vlat/sim/dataset.hpp -- demonstration episodes, their on-disk format, normalization statistics.
//
// On disk: safetensors bytes (8-byte little-endian header length N, N bytes of JSON header padded
// with spaces to a multiple of 8, then the data; offsets relative to the data start, back to back,
// no holes). Tensors, for E episodes of T_e steps, N = sum T_e steps, images H x W x 3:
//   actions            F32 [N, 7]     LIBERO actions as executed
//   proprio            F32 [N, 8]     OpenVLA-OFT state before each action
//   episode_ends       I64 [E]        cumulative step counts (episode e = [ends[e-1], ends[e]))
//   episode_task       I32 [E, 2]     (suite, task index)
//   episode_init       I32 [E]        init-state id
//   episode_success    U8  [E]
//   language_bytes     U8  [L]        UTF-8 instructions, concatenated
//   language_ends      I64 [E]        cumulative byte counts
//   images.agentview   U8  [N, H, W, 3]   (only when the episodes carry images)
//   images.wrist       U8  [N, H, W, 3]
// __metadata__ = {"format": "vlat.sim.dataset", "version": "1"}.
// The reader checks everything a strict safetensors reader checks (header bounds, JSON syntax,
// dtypes, shape products, contiguous offsets, total size) plus the dataset's own consistency, and
// throws vlat::error naming the tensor and the byte offset.
// save_dataset replaces the file atomically (io/file.hpp: temporary, fsync, rename): a writer
// killed mid-write leaves the previous file as it was.
//
// Normalization (OpenVLA BOUNDS_Q99, tabletop-world.md §7): a_n = clip(2 (a - q01)/(q99 - q01 + 1e-8)
// - 1, -1, 1) on the masked dims; the LIBERO mask leaves the gripper (action dim 6) unnormalized.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/sim/control.hpp"
#include "vlat/sim/image.hpp"

namespace vlat::sim {

struct episode_record {
    int suite = 0, task = 0, init_id = 0;
    std::string language;
    bool success = false;
    std::vector<action> actions;                   // [T]
    std::vector<std::array<float, 8>> proprio;     // [T]
    std::vector<rgb_image> agentview, wrist;       // [T] each, or empty
};

struct dataset {
    std::vector<episode_record> episodes;
    std::size_t steps() const {
        std::size_t n = 0;
        for (const auto& e : episodes) n += e.actions.size();
        return n;
    }
};

// OpenVLA's no-op filter: |a[:6]| < 1e-4 and the gripper command equal to the previous step's.
inline bool is_noop(const action& a, const action* prev) {
    double n = 0;
    for (int i = 0; i < 6; ++i) n += double(a[i]) * a[i];
    if (std::sqrt(n) >= 1e-4) return false;
    return prev == nullptr || (a[6] > 0) == ((*prev)[6] > 0);
}

// ---------------------------------------------------------------------------------------------
// Normalization statistics

struct dim_stats {
    std::vector<float> mean, std, q01, q99;
    std::vector<bool> mask;  // true = normalized
};

namespace detail {
inline float quantile(std::vector<float> v, double q) {  // linear interpolation (numpy's default)
    if (v.empty()) return 0.f;
    std::sort(v.begin(), v.end());
    const double pos = q * double(v.size() - 1);
    const std::size_t i = static_cast<std::size_t>(pos);
    const double f = pos - double(i);
    return i + 1 < v.size() ? static_cast<float>(v[i] * (1 - f) + v[i + 1] * f) : v[i];
}
template <std::size_t D, class Get>
dim_stats compute_stats(const dataset& d, Get get, std::vector<bool> mask) {
    dim_stats s;
    s.mask = std::move(mask);
    std::vector<std::vector<float>> cols(D);
    for (const auto& e : d.episodes)
        for (std::size_t t = 0; t < e.actions.size(); ++t) {
            const std::array<float, D> v = get(e, t);
            for (std::size_t k = 0; k < D; ++k) cols[k].push_back(v[k]);
        }
    for (std::size_t k = 0; k < D; ++k) {
        double m = 0, m2 = 0;
        for (float x : cols[k]) m += x;
        m /= std::max<std::size_t>(1, cols[k].size());
        for (float x : cols[k]) m2 += (x - m) * (x - m);
        s.mean.push_back(static_cast<float>(m));
        s.std.push_back(static_cast<float>(std::sqrt(m2 / std::max<std::size_t>(1, cols[k].size()))));
        s.q01.push_back(quantile(cols[k], 0.01));
        s.q99.push_back(quantile(cols[k], 0.99));
    }
    return s;
}
}  // namespace detail

inline dim_stats action_stats(const dataset& d) {
    return detail::compute_stats<7>(d, [](const episode_record& e, std::size_t t) { return e.actions[t]; },
                                    {true, true, true, true, true, true, false});
}
inline dim_stats proprio_stats(const dataset& d) {
    return detail::compute_stats<8>(d, [](const episode_record& e, std::size_t t) { return e.proprio[t]; },
                                    std::vector<bool>(8, true));
}
inline float normalize_q99(float x, const dim_stats& s, std::size_t k) {
    if (!s.mask[k]) return x;
    return std::clamp(2.f * (x - s.q01[k]) / (s.q99[k] - s.q01[k] + 1e-8f) - 1.f, -1.f, 1.f);
}
inline float unnormalize_q99(float x, const dim_stats& s, std::size_t k) {
    if (!s.mask[k]) return x;
    return 0.5f * (x + 1.f) * (s.q99[k] - s.q01[k]) + s.q01[k];
}

// ---------------------------------------------------------------------------------------------
// safetensors writer / reader

namespace detail {
struct tensor_blob {
    std::string name, dtype;
    std::vector<std::uint64_t> shape;
    std::vector<std::uint8_t> bytes;
};
template <class T>
void append_le(std::vector<std::uint8_t>& out, const T& v) {
    static_assert(std::is_trivially_copyable_v<T>);
    const auto* p = reinterpret_cast<const std::uint8_t*>(&v);
    out.insert(out.end(), p, p + sizeof(T));  // little-endian hosts only (checked below)
}
inline bool little_endian() {
    const std::uint16_t x = 1;
    std::uint8_t b;
    std::memcpy(&b, &x, 1);
    return b == 1;
}

// Minimal JSON for the header: objects, arrays, strings (no escapes beyond \" and \\), integers.
struct json {
    enum kind_t { object, array, string, integer } kind = object;
    std::map<std::string, json> obj;
    std::vector<json> arr;
    std::string str;
    std::uint64_t num = 0;
};
class json_parser {
public:
    json_parser(std::string_view s, std::size_t base) : s_(s), base_(base) {}
    json parse() {
        json v = value(0);
        ws();
        VLAT_CHECK(i_ == s_.size(), "dataset: trailing characters in the header at file offset " << base_ + i_);
        return v;
    }

private:
    void ws() {
        while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\r' || s_[i_] == '\t')) ++i_;
    }
    [[noreturn]] void fail(const char* what) { VLAT_CHECK(false, "dataset: header JSON " << what << " at file offset " << base_ + i_); throw; }
    char peek() {
        ws();
        if (i_ >= s_.size()) fail("ends early");
        return s_[i_];
    }
    json value(int depth) {
        if (depth > 8) fail("nests too deep");
        const char c = peek();
        json v;
        if (c == '{') {
            ++i_;
            if (peek() == '}') { ++i_; return v; }
            for (;;) {
                if (peek() != '"') fail("expects a string key");
                const std::string k = string_lit();
                if (peek() != ':') fail("expects ':'");
                ++i_;
                if (v.obj.count(k)) fail("repeats a key");
                v.obj[k] = value(depth + 1);
                const char d = peek();
                ++i_;
                if (d == '}') return v;
                if (d != ',') fail("expects ',' or '}'");
            }
        }
        if (c == '[') {
            ++i_;
            v.kind = json::array;
            if (peek() == ']') { ++i_; return v; }
            for (;;) {
                v.arr.push_back(value(depth + 1));
                const char d = peek();
                ++i_;
                if (d == ']') return v;
                if (d != ',') fail("expects ',' or ']'");
            }
        }
        if (c == '"') {
            v.kind = json::string;
            v.str = string_lit();
            return v;
        }
        if (c >= '0' && c <= '9') {
            v.kind = json::integer;
            std::uint64_t n = 0;
            int digits = 0;
            while (i_ < s_.size() && s_[i_] >= '0' && s_[i_] <= '9') {
                if (++digits > 15) fail("has an integer above 2^48");
                n = n * 10 + static_cast<std::uint64_t>(s_[i_++] - '0');
            }
            v.num = n;
            return v;
        }
        fail("has an unexpected character");
    }
    std::string string_lit() {
        ++i_;  // opening quote
        std::string out;
        while (i_ < s_.size() && s_[i_] != '"') {
            if (s_[i_] == '\\') {
                ++i_;
                if (i_ >= s_.size() || (s_[i_] != '"' && s_[i_] != '\\')) fail("has an unsupported escape");
            }
            out += s_[i_++];
        }
        if (i_ >= s_.size()) fail("has an unterminated string");
        ++i_;
        return out;
    }
    std::string_view s_;
    std::size_t base_;
    std::size_t i_ = 0;
};
inline std::size_t dtype_size(const std::string& d) {
    if (d == "F32" || d == "I32") return 4;
    if (d == "I64") return 8;
    if (d == "U8") return 1;
    return 0;
}
}  // namespace detail

// The file's bytes (layout in the file comment).
inline std::vector<std::uint8_t> serialize_dataset(const dataset& d) {
    VLAT_CHECK(detail::little_endian(), "save_dataset: big-endian hosts are not supported");
    using detail::tensor_blob;
    const std::size_t n = d.steps(), e = d.episodes.size();
    int h = 0, w = 0;
    // Images when any episode has frames (an episode of zero steps has none either way); the
    // first frame sets the size every frame must have.
    const auto with_frames = std::find_if(d.episodes.begin(), d.episodes.end(), [](const episode_record& ep) { return !ep.agentview.empty(); });
    const bool images = with_frames != d.episodes.end();
    if (images) { h = with_frames->agentview[0].height; w = with_frames->agentview[0].width; }
    std::vector<tensor_blob> t;
    t.reserve(16);  // blob() hands out references into t: no reallocation allowed
    auto blob = [&](std::string name, std::string dtype, std::vector<std::uint64_t> shape) -> std::vector<std::uint8_t>& {
        t.push_back({std::move(name), std::move(dtype), std::move(shape), {}});
        return t.back().bytes;
    };
    auto& act = blob("actions", "F32", {n, 7});
    auto& pro = blob("proprio", "F32", {n, 8});
    auto& ends = blob("episode_ends", "I64", {e});
    auto& task = blob("episode_task", "I32", {e, 2});
    auto& init = blob("episode_init", "I32", {e});
    auto& succ = blob("episode_success", "U8", {e});
    std::uint64_t cum = 0, lcum = 0;
    std::vector<std::uint8_t> lang;
    std::vector<std::uint8_t> lends;
    for (const auto& ep : d.episodes) {
        VLAT_CHECK(ep.proprio.size() == ep.actions.size(), "save_dataset: episode proprio length " << ep.proprio.size() << " != actions " << ep.actions.size());
        VLAT_CHECK(ep.agentview.size() == (images ? ep.actions.size() : 0) && ep.wrist.size() == ep.agentview.size(),
                   "save_dataset: image count does not match the step count (" << ep.agentview.size() << " vs " << ep.actions.size() << ")");
        for (const auto& a : ep.actions) for (float x : a) detail::append_le(act, x);
        for (const auto& p : ep.proprio) for (float x : p) detail::append_le(pro, x);
        cum += ep.actions.size();
        detail::append_le(ends, static_cast<std::int64_t>(cum));
        detail::append_le(task, static_cast<std::int32_t>(ep.suite));
        detail::append_le(task, static_cast<std::int32_t>(ep.task));
        detail::append_le(init, static_cast<std::int32_t>(ep.init_id));
        succ.push_back(ep.success ? 1 : 0);
        lang.insert(lang.end(), ep.language.begin(), ep.language.end());
        lcum += ep.language.size();
        detail::append_le(lends, static_cast<std::int64_t>(lcum));
    }
    blob("language_bytes", "U8", {lang.size()}) = lang;
    blob("language_ends", "I64", {e}) = lends;
    if (images) {
        for (const char* cam : {"images.agentview", "images.wrist"}) {
            auto& im = blob(cam, "U8", {n, std::uint64_t(h), std::uint64_t(w), 3});
            im.reserve(n * std::size_t(h) * std::size_t(w) * 3);
            for (const auto& ep : d.episodes)
                for (const auto& f : (cam[7] == 'a' ? ep.agentview : ep.wrist)) {
                    VLAT_CHECK(f.width == w && f.height == h, "save_dataset: frame " << f.width << "x" << f.height << " != " << w << "x" << h);
                    im.insert(im.end(), f.pixels.begin(), f.pixels.end());
                }
        }
    }
    std::sort(t.begin(), t.end(), [](const tensor_blob& a, const tensor_blob& b) { return a.name < b.name; });
    std::string header = "{\"__metadata__\":{\"format\":\"vlat.sim.dataset\",\"version\":\"1\"}";
    std::uint64_t off = 0;
    for (const auto& b : t) {
        header += ",\"" + b.name + "\":{\"dtype\":\"" + b.dtype + "\",\"shape\":[";
        for (std::size_t k = 0; k < b.shape.size(); ++k) header += (k ? "," : "") + std::to_string(b.shape[k]);
        header += "],\"data_offsets\":[" + std::to_string(off) + "," + std::to_string(off + b.bytes.size()) + "]}";
        off += b.bytes.size();
    }
    header += "}";
    while (header.size() % 8) header += ' ';
    std::vector<std::uint8_t> out;
    out.reserve(8 + header.size() + off);
    detail::append_le(out, static_cast<std::uint64_t>(header.size()));
    out.insert(out.end(), header.begin(), header.end());
    for (const auto& b : t) out.insert(out.end(), b.bytes.begin(), b.bytes.end());
    return out;
}

// Crash-safe: the bytes go to a temporary in the same directory, which is fsync'ed and renamed
// over `path` (io/file.hpp), so a writer killed at any point leaves the previous file intact.
inline void save_dataset(const dataset& d, const std::string& path, const io::atomic_write_options& opt = {}) {
    const std::vector<std::uint8_t> bytes = serialize_dataset(d);
    try {
        io::atomic_write_file(path, std::as_bytes(std::span<const std::uint8_t>(bytes)), opt);
    } catch (const vlat::error& e) {
        throw vlat::error(std::string("save_dataset: ") + e.what());
    }
}

// Parses dataset bytes (the whole file).
inline dataset parse_dataset(const std::vector<std::uint8_t>& buf) {
    VLAT_CHECK(detail::little_endian(), "load_dataset: big-endian hosts are not supported");
    VLAT_CHECK(buf.size() >= 8, "load_dataset: file of " << buf.size() << " bytes is shorter than the 8-byte header length at offset 0");
    std::uint64_t hl = 0;
    std::memcpy(&hl, buf.data(), 8);
    VLAT_CHECK(hl <= 100000000ull, "load_dataset: header length " << hl << " at offset 0 exceeds 100000000");
    VLAT_CHECK(hl <= buf.size() - 8, "load_dataset: header length " << hl << " at offset 0 runs past the end of the file (" << buf.size() << " bytes)");
    const std::string_view hs(reinterpret_cast<const char*>(buf.data() + 8), hl);
    const detail::json root = detail::json_parser(hs, 8).parse();
    VLAT_CHECK(root.kind == detail::json::object, "load_dataset: header at offset 8 is not a JSON object");
    const std::size_t data0 = 8 + hl;
    struct info { std::string dtype; std::vector<std::uint64_t> shape; std::uint64_t b, e; };
    std::map<std::string, info> ts;
    bool meta_ok = false;
    for (const auto& [k, v] : root.obj) {
        if (k == "__metadata__") {
            VLAT_CHECK(v.kind == detail::json::object, "load_dataset: __metadata__ is not an object");
            for (const auto& [mk, mv] : v.obj) VLAT_CHECK(mv.kind == detail::json::string, "load_dataset: __metadata__ value '" << mk << "' is not a string");
            meta_ok = v.obj.count("format") && v.obj.at("format").str == "vlat.sim.dataset" && v.obj.count("version") && v.obj.at("version").str == "1";
            continue;
        }
        VLAT_CHECK(v.kind == detail::json::object && v.obj.count("dtype") && v.obj.count("shape") && v.obj.count("data_offsets"),
                   "load_dataset: tensor '" << k << "' needs dtype, shape and data_offsets");
        info in;
        in.dtype = v.obj.at("dtype").str;
        VLAT_CHECK(detail::dtype_size(in.dtype) > 0, "load_dataset: tensor '" << k << "' has unsupported dtype '" << in.dtype << "'");
        for (const auto& s : v.obj.at("shape").arr) {
            VLAT_CHECK(s.kind == detail::json::integer, "load_dataset: tensor '" << k << "' shape entry is not an integer");
            in.shape.push_back(s.num);
        }
        const auto& off = v.obj.at("data_offsets");
        VLAT_CHECK(off.kind == detail::json::array && off.arr.size() == 2 && off.arr[0].kind == detail::json::integer && off.arr[1].kind == detail::json::integer,
                   "load_dataset: tensor '" << k << "' data_offsets is not [begin, end]");
        in.b = off.arr[0].num;
        in.e = off.arr[1].num;
        ts[k] = in;
    }
    VLAT_CHECK(meta_ok, "load_dataset: __metadata__ does not declare format vlat.sim.dataset version 1");
    // Offsets: sorted, contiguous from 0, sizes matching the shapes, ending at the file's end.
    std::vector<std::pair<std::uint64_t, std::string>> order;
    for (const auto& [k, in] : ts) order.push_back({in.b, k});
    std::sort(order.begin(), order.end());
    std::uint64_t cur = 0;
    for (const auto& [b, k] : order) {
        const info& in = ts[k];
        VLAT_CHECK(in.b == cur && in.e >= in.b, "load_dataset: tensor '" << k << "' data_offsets [" << in.b << ", " << in.e << "] leave a hole or overlap at file offset " << data0 + cur);
        std::uint64_t ne = 1;
        for (auto s : in.shape) {
            VLAT_CHECK(s == 0 || ne <= (1ull << 48) / s, "load_dataset: tensor '" << k << "' shape product overflows");
            ne *= s;
        }
        VLAT_CHECK(ne * detail::dtype_size(in.dtype) == in.e - in.b,
                   "load_dataset: tensor '" << k << "' has " << in.e - in.b << " bytes at file offset " << data0 + in.b << ", its shape needs " << ne * detail::dtype_size(in.dtype));
        cur = in.e;
    }
    VLAT_CHECK(data0 + cur == buf.size(), "load_dataset: data ends at file offset " << data0 + cur << " but the file has " << buf.size() << " bytes");
    auto need = [&](const char* name, const char* dtype, std::size_t rank) -> const info& {
        VLAT_CHECK(ts.count(name), "load_dataset: missing tensor '" << name << "'");
        const info& in = ts.at(name);
        VLAT_CHECK(in.dtype == dtype && in.shape.size() == rank, "load_dataset: tensor '" << name << "' must be " << dtype << " of rank " << rank);
        return in;
    };
    const info& act = need("actions", "F32", 2);
    const info& pro = need("proprio", "F32", 2);
    const info& ends = need("episode_ends", "I64", 1);
    const info& task = need("episode_task", "I32", 2);
    const info& init = need("episode_init", "I32", 1);
    const info& succ = need("episode_success", "U8", 1);
    const info& lb = need("language_bytes", "U8", 1);
    const info& le = need("language_ends", "I64", 1);
    const std::uint64_t n = act.shape[0], e = ends.shape[0];
    VLAT_CHECK(act.shape[1] == 7 && pro.shape[0] == n && pro.shape[1] == 8, "load_dataset: actions/proprio must be [N, 7]/[N, 8] with the same N");
    VLAT_CHECK(task.shape[0] == e && task.shape[1] == 2 && init.shape[0] == e && succ.shape[0] == e && le.shape[0] == e,
               "load_dataset: per-episode tensors disagree on the episode count " << e);
    const bool images = ts.count("images.agentview") > 0;
    std::uint64_t h = 0, w = 0;
    if (images) {
        const info& ia = need("images.agentview", "U8", 4);
        const info& iw = need("images.wrist", "U8", 4);
        VLAT_CHECK(ia.shape[0] == n && ia.shape[3] == 3 && ia.shape == iw.shape, "load_dataset: image tensors must be [N, H, W, 3] with N = " << n);
        h = ia.shape[1];
        w = ia.shape[2];
    }
    auto at = [&](const info& in, std::uint64_t k, std::size_t sz) { return buf.data() + data0 + in.b + k * sz; };
    auto i64 = [&](const info& in, std::uint64_t k) { std::int64_t v; std::memcpy(&v, at(in, k, 8), 8); return v; };
    auto i32 = [&](const info& in, std::uint64_t k) { std::int32_t v; std::memcpy(&v, at(in, k, 4), 4); return v; };
    dataset d;
    std::int64_t prev = 0, lprev = 0;
    for (std::uint64_t k = 0; k < e; ++k) {
        const std::int64_t end = i64(ends, k), lend = i64(le, k);
        VLAT_CHECK(end >= prev && std::uint64_t(end) <= n, "load_dataset: episode_ends[" << k << "] = " << end << " at file offset " << data0 + ends.b + 8 * k << " is not in [" << prev << ", " << n << "]");
        VLAT_CHECK(lend >= lprev && std::uint64_t(lend) <= lb.shape[0], "load_dataset: language_ends[" << k << "] = " << lend << " at file offset " << data0 + le.b + 8 * k << " out of range");
        episode_record ep;
        ep.suite = i32(task, 2 * k);
        ep.task = i32(task, 2 * k + 1);
        ep.init_id = i32(init, k);
        ep.success = *at(succ, k, 1) != 0;
        ep.language.assign(reinterpret_cast<const char*>(at(lb, std::uint64_t(lprev), 1)), std::size_t(lend - lprev));
        for (std::int64_t t = prev; t < end; ++t) {
            action a;
            std::memcpy(a.data(), at(act, std::uint64_t(t), 28), 28);
            std::array<float, 8> p;
            std::memcpy(p.data(), at(pro, std::uint64_t(t), 32), 32);
            ep.actions.push_back(a);
            ep.proprio.push_back(p);
            if (images) {
                for (int c = 0; c < 2; ++c) {
                    const info& im = ts.at(c == 0 ? "images.agentview" : "images.wrist");
                    rgb_image f;
                    f.width = static_cast<int>(w);
                    f.height = static_cast<int>(h);
                    const std::size_t fb = std::size_t(h * w * 3);
                    const std::uint8_t* src = at(im, std::uint64_t(t), fb);
                    f.pixels.assign(src, src + fb);
                    (c == 0 ? ep.agentview : ep.wrist).push_back(std::move(f));
                }
            }
        }
        VLAT_CHECK(!(ep.language.empty() && end > prev), "load_dataset: episode " << k << " has steps but no instruction");
        prev = end;
        lprev = lend;
        d.episodes.push_back(std::move(ep));
    }
    VLAT_CHECK(std::uint64_t(prev) == n, "load_dataset: episode_ends cover " << prev << " of " << n << " steps");
    return d;
}

inline dataset load_dataset(const std::string& path) {
    std::ifstream f(path, std::ios::binary);
    VLAT_CHECK(f.good(), "load_dataset: cannot open '" << path << "'");
    std::vector<std::uint8_t> buf((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    VLAT_CHECK(!f.bad(), "load_dataset: read error on '" << path << "'");
    return parse_dataset(buf);
}

}  // namespace vlat::sim
