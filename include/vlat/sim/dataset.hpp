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
// __metadata__ = {"format": "vlat.sim.dataset", "version": "1"}. The file is written by
// io::safetensors_writer (the reference layout: tensors by element size, then name) and read by
// io::safetensors_view, so a dataset obeys the rules of every other safetensors file here (header
// bounds, UTF-8 JSON with escapes, dtypes, shape products, contiguous offsets, total size); the
// reader adds the dataset's own (the tensors above with their dtypes and ranks, counts that
// agree, episode and language ends in range, instructions UTF-8) and throws vlat::error starting
// "load_dataset: " and naming the tensor and the byte offset.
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
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"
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
// The file: io::safetensors_writer / io::safetensors_view

namespace detail {

inline constexpr const char* dataset_format = "vlat.sim.dataset";
inline constexpr const char* dataset_version = "1";

template <class T>
void append_le(std::vector<std::byte>& out, const T& v) {
    static_assert(std::is_trivially_copyable_v<T>);
    const auto* p = reinterpret_cast<const std::byte*>(&v);
    out.insert(out.end(), p, p + sizeof(T));  // little-endian hosts only (io/safetensors.hpp asserts it)
}

// The dataset's tensors and metadata, ready to serialize (the byte buffers are moved in).
inline io::safetensors_writer dataset_writer(const dataset& d) {
    const std::size_t n = d.steps(), e = d.episodes.size();
    int h = 0, w = 0;
    // Images when any episode has frames (an episode of zero steps has none either way); the
    // first frame sets the size every frame must have.
    const auto with_frames = std::find_if(d.episodes.begin(), d.episodes.end(), [](const episode_record& ep) { return !ep.agentview.empty(); });
    const bool images = with_frames != d.episodes.end();
    if (images) {
        h = with_frames->agentview[0].height;
        w = with_frames->agentview[0].width;
    }
    std::vector<std::byte> act, pro, ends, task, init, succ, lang, lends;
    act.reserve(n * 28);
    pro.reserve(n * 32);
    std::int64_t cum = 0, lcum = 0;
    for (std::size_t k = 0; k < e; ++k) {
        const auto& ep = d.episodes[k];
        VLAT_CHECK(ep.proprio.size() == ep.actions.size(),
                   "save_dataset: episode " << k << " has " << ep.proprio.size() << " proprio states for " << ep.actions.size() << " actions");
        VLAT_CHECK(ep.agentview.size() == (images ? ep.actions.size() : 0) && ep.wrist.size() == ep.agentview.size(),
                   "save_dataset: episode " << k << " has " << ep.agentview.size() << " agentview and " << ep.wrist.size()
                                            << " wrist frames for " << ep.actions.size() << " steps");
        VLAT_CHECK(io::json::find_invalid_utf8(ep.language) == std::string_view::npos,
                   "save_dataset: episode " << k << "'s instruction is not valid UTF-8");
        for (const auto& a : ep.actions)
            for (float x : a) append_le(act, x);
        for (const auto& q : ep.proprio)
            for (float x : q) append_le(pro, x);
        cum += std::int64_t(ep.actions.size());
        append_le(ends, cum);
        append_le(task, std::int32_t(ep.suite));
        append_le(task, std::int32_t(ep.task));
        append_le(init, std::int32_t(ep.init_id));
        succ.push_back(std::byte(ep.success ? 1 : 0));
        const auto* l = reinterpret_cast<const std::byte*>(ep.language.data());
        lang.insert(lang.end(), l, l + ep.language.size());
        lcum += std::int64_t(ep.language.size());
        append_le(lends, lcum);
    }
    io::safetensors_writer wr;
    wr.set_metadata("format", dataset_format);
    wr.set_metadata("version", dataset_version);
    using io::dtype;
    wr.add_raw("actions", dtype::F32, {n, 7}, std::move(act));
    wr.add_raw("proprio", dtype::F32, {n, 8}, std::move(pro));
    wr.add_raw("episode_ends", dtype::I64, {e}, std::move(ends));
    wr.add_raw("episode_task", dtype::I32, {e, 2}, std::move(task));
    wr.add_raw("episode_init", dtype::I32, {e}, std::move(init));
    wr.add_raw("episode_success", dtype::U8, {e}, std::move(succ));
    const std::size_t nl = lang.size();
    wr.add_raw("language_bytes", dtype::U8, {nl}, std::move(lang));
    wr.add_raw("language_ends", dtype::I64, {e}, std::move(lends));
    if (images) {
        for (const char* cam : {"images.agentview", "images.wrist"}) {
            std::vector<std::byte> im;
            im.reserve(n * std::size_t(h) * std::size_t(w) * 3);
            for (const auto& ep : d.episodes)
                for (const auto& f : (cam[7] == 'a' ? ep.agentview : ep.wrist)) {
                    VLAT_CHECK(f.width == w && f.height == h && f.pixels.size() == std::size_t(h) * std::size_t(w) * 3,
                               "save_dataset: " << cam << " frame of " << f.width << "x" << f.height << " (" << f.pixels.size()
                                                << " bytes), the first frame is " << w << "x" << h);
                    const auto* px = reinterpret_cast<const std::byte*>(f.pixels.data());
                    im.insert(im.end(), px, px + f.pixels.size());
                }
            wr.add_raw(cam, dtype::U8, {n, std::size_t(h), std::size_t(w), 3}, std::move(im));
        }
    }
    return wr;
}

// The episodes of a validated safetensors file (io::safetensors_view holds the format's rules);
// here the dataset's own: the format metadata, each tensor's dtype and rank, the counts that must
// agree, episode and language ends in range, instructions UTF-8. Errors name the tensor and, for
// a bad value, its absolute file offset.
inline dataset dataset_from_view(const io::safetensors_view& f) {
    static_assert(sizeof(action) == 7 * sizeof(float) && sizeof(std::array<float, 8>) == 8 * sizeof(float));
    const auto& md = f.metadata();
    const auto fmt = md.find("format"), ver = md.find("version");
    VLAT_CHECK(fmt != md.end() && fmt->second == dataset_format && ver != md.end() && ver->second == dataset_version,
               "__metadata__ does not declare format " << dataset_format << " version " << dataset_version);
    auto need = [&](const char* name, io::dtype dt, std::size_t rank) -> const io::tensor_entry& {
        VLAT_CHECK(f.contains(name), "missing tensor '" << name << "'");
        const io::tensor_entry& t = f.entry(name);
        VLAT_CHECK(t.dt == dt && t.shape.size() == rank, "tensor '" << name << "' must be " << io::dtype_name(dt) << " of rank " << rank
                                                                   << ", is " << io::dtype_name(t.dt) << " " << io::shape_string(t.shape));
        return t;
    };
    const auto& act = need("actions", io::dtype::F32, 2);
    const auto& pro = need("proprio", io::dtype::F32, 2);
    const auto& ends = need("episode_ends", io::dtype::I64, 1);
    const auto& task = need("episode_task", io::dtype::I32, 2);
    const auto& init = need("episode_init", io::dtype::I32, 1);
    const auto& succ = need("episode_success", io::dtype::U8, 1);
    const auto& lb = need("language_bytes", io::dtype::U8, 1);
    const auto& le = need("language_ends", io::dtype::I64, 1);
    const std::size_t n = act.shape[0], e = ends.shape[0];
    VLAT_CHECK(act.shape[1] == 7 && pro.shape[0] == n && pro.shape[1] == 8,
               "actions " << io::shape_string(act.shape) << " and proprio " << io::shape_string(pro.shape) << " must be [N, 7] and [N, 8]");
    VLAT_CHECK(task.shape[0] == e && task.shape[1] == 2 && init.shape[0] == e && succ.shape[0] == e && le.shape[0] == e,
               "per-episode tensors disagree on the episode count " << e << " of episode_ends (episode_task "
                                                                   << io::shape_string(task.shape) << ", episode_init "
                                                                   << io::shape_string(init.shape) << ", episode_success "
                                                                   << io::shape_string(succ.shape) << ", language_ends "
                                                                   << io::shape_string(le.shape) << ")");
    const bool images = f.contains("images.agentview") || f.contains("images.wrist");
    std::size_t h = 0, w = 0;
    if (images) {
        const auto& ia = need("images.agentview", io::dtype::U8, 4);
        const auto& iw = need("images.wrist", io::dtype::U8, 4);
        VLAT_CHECK(ia.shape[0] == n && ia.shape[3] == 3 && io::same_shape(ia.shape, iw.shape),
                   "images.agentview " << io::shape_string(ia.shape) << " and images.wrist " << io::shape_string(iw.shape)
                                       << " must both be [N, H, W, 3] with N = " << n);
        h = ia.shape[1];
        w = ia.shape[2];
    }
    const std::byte* base = f.data("actions").data() - act.begin;  // the data section
    auto at = [&](const io::tensor_entry& t, std::size_t k, std::size_t sz) { return base + t.begin + k * sz; };
    auto offset = [&](const io::tensor_entry& t, std::size_t k, std::size_t sz) { return f.data_offset() + t.begin + k * sz; };
    auto i64 = [&](const io::tensor_entry& t, std::size_t k) {
        std::int64_t v;
        std::memcpy(&v, at(t, k, 8), 8);
        return v;
    };
    auto i32 = [&](const io::tensor_entry& t, std::size_t k) {
        std::int32_t v;
        std::memcpy(&v, at(t, k, 4), 4);
        return v;
    };
    const io::tensor_entry* cams[2] = {images ? &f.entry("images.agentview") : nullptr, images ? &f.entry("images.wrist") : nullptr};
    const std::size_t fb = h * w * 3;
    dataset d;
    d.episodes.reserve(e);
    std::int64_t prev = 0, lprev = 0;
    for (std::size_t k = 0; k < e; ++k) {
        const std::int64_t end = i64(ends, k), lend = i64(le, k);
        VLAT_CHECK(end >= prev && std::uint64_t(end) <= n, "episode_ends[" << k << "] = " << end << " at file offset " << offset(ends, k, 8)
                                                                           << " is not in [" << prev << ", " << n << "]");
        VLAT_CHECK(lend >= lprev && std::uint64_t(lend) <= lb.shape[0], "language_ends[" << k << "] = " << lend << " at file offset "
                                                                                          << offset(le, k, 8) << " is not in [" << lprev
                                                                                          << ", " << lb.shape[0] << "]");
        episode_record ep;
        ep.suite = i32(task, 2 * k);
        ep.task = i32(task, 2 * k + 1);
        ep.init_id = i32(init, k);
        ep.success = std::to_integer<unsigned>(*at(succ, k, 1)) != 0;
        ep.language.assign(reinterpret_cast<const char*>(at(lb, std::size_t(lprev), 1)), std::size_t(lend - lprev));
        if (const std::size_t bad = io::json::find_invalid_utf8(ep.language); bad != std::string_view::npos)
            VLAT_CHECK(false, "episode " << k << "'s instruction is not valid UTF-8 at file offset " << offset(lb, std::size_t(lprev) + bad, 1));
        VLAT_CHECK(!(ep.language.empty() && end > prev), "episode " << k << " has steps but no instruction");
        const std::size_t T = std::size_t(end - prev);
        ep.actions.resize(T);
        ep.proprio.resize(T);
        if (T) {
            std::memcpy(ep.actions.data(), at(act, std::size_t(prev), 28), T * 28);
            std::memcpy(ep.proprio.data(), at(pro, std::size_t(prev), 32), T * 32);
        }
        if (images) {
            for (int c = 0; c < 2; ++c) {
                auto& frames = c == 0 ? ep.agentview : ep.wrist;
                frames.resize(T);
                for (std::size_t t = 0; t < T; ++t) {
                    frames[t].width = int(w);
                    frames[t].height = int(h);
                    const auto* src = reinterpret_cast<const std::uint8_t*>(at(*cams[c], std::size_t(prev) + t, fb));
                    frames[t].pixels.assign(src, src + fb);
                }
            }
        }
        prev = end;
        lprev = lend;
        d.episodes.push_back(std::move(ep));
    }
    VLAT_CHECK(std::uint64_t(prev) == n, "episode_ends cover " << prev << " of the " << n << " steps of actions");
    return d;
}

// Errors of `f` rethrown with `who: ` in front.
template <class F>
auto prefixed(const std::string& who, F&& f) -> decltype(f()) {
    try {
        return f();
    } catch (const vlat::error& e) {
        throw vlat::error(who + ": " + e.what());
    }
}

}  // namespace detail

// The file's bytes (layout in the file comment).
inline std::vector<std::uint8_t> serialize_dataset(const dataset& d) {
    const std::vector<std::byte> b = detail::prefixed("save_dataset", [&] { return detail::dataset_writer(d).serialize(); });
    const auto* p = reinterpret_cast<const std::uint8_t*>(b.data());
    return std::vector<std::uint8_t>(p, p + b.size());
}

// Crash-safe: the bytes go to a temporary in the same directory, which is fsync'ed and renamed
// over `path` (io/file.hpp), so a writer killed at any point leaves the previous file intact.
inline void save_dataset(const dataset& d, const std::string& path, const io::atomic_write_options& opt = {}) {
    detail::prefixed("save_dataset", [&] { detail::dataset_writer(d).write(path, opt); });
}

// Parses a whole file's bytes (owned: no copy is made).
inline dataset parse_dataset(std::vector<std::byte> bytes) {
    return detail::prefixed("load_dataset", [&] { return detail::dataset_from_view(io::safetensors_view::parse(std::move(bytes))); });
}
inline dataset parse_dataset(std::span<const std::uint8_t> bytes) {
    const auto* p = reinterpret_cast<const std::byte*>(bytes.data());
    return parse_dataset(std::vector<std::byte>(p, p + bytes.size()));
}
inline dataset parse_dataset(const std::vector<std::uint8_t>& bytes) { return parse_dataset(std::span<const std::uint8_t>(bytes)); }

// Reads the file once; errors name the path.
inline dataset load_dataset(const std::string& path) {
    return detail::prefixed("load_dataset", [&] {
        std::vector<std::byte> bytes = io::read_file(path);
        return detail::prefixed(path, [&] { return detail::dataset_from_view(io::safetensors_view::parse(std::move(bytes))); });
    });
}

}  // namespace vlat::sim
