// vlat/io/safetensors.hpp -- strict safetensors reader and writer.
//
// Format (huggingface/safetensors README and src/tensor.rs):
//   bytes [0, 8)        u64 little-endian N, the header length
//   bytes [8, 8+N)      UTF-8 JSON object {"name": {"dtype", "shape", "data_offsets": [b, e]}, ...,
//                       "__metadata__": {"key": "value", ...}}
//   bytes [8+N, end)    data section; [b, e) is relative to its start, row-major, little-endian.
// The reader validates everything the Rust reference validates (header cap 100,000,000 bytes,
// UTF-8, offsets contiguous from 0 with no holes or overlaps, byte counts equal to
// prod(shape) * bits / 8 with overflow checks, data section fully covered) and, stricter than the
// reference, rejects duplicate keys, NUL bytes in the header and "\u0000" in names. It accepts
// what the reference accepts: leading/trailing JSON whitespace, unaligned headers, shape [],
// zero-size dims (several empty tensors may share one offset), tensors in any order, unknown extra
// fields in a tensor entry, and "{}". Every error is a vlat::error naming the tensor and the
// absolute byte offset in the file.
// The writer follows the reference layout: tensors sorted by element size (largest first) then
// name, packed back to back, header padded with spaces to a multiple of 8, so every tensor is
// aligned to its element size within the file.
#pragma once

#include <algorithm>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <map>
#include <memory>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/float16.hpp"
#include "vlat/io/json.hpp"

namespace vlat::io {

static_assert(std::endian::native == std::endian::little,
              "vlat::io: safetensors data is little-endian; big-endian hosts need byte swapping (not implemented)");

// All dtypes of the reference enum (safetensors src/tensor.rs, Dtype).
enum class dtype : std::uint8_t {
    F64, F32, F16, BF16, I64, I32, I16, I8, U64, U32, U16, U8, BOOL,
    F8_E4M3, F8_E5M2, F8_E4M3FNUZ, F8_E5M2FNUZ, F8_E8M0, F6_E2M3, F6_E3M2, F4, C64
};

struct dtype_info {
    dtype dt;
    const char* name;
    unsigned bits;
};

inline constexpr dtype_info dtype_table[] = {
    {dtype::F64, "F64", 64},          {dtype::F32, "F32", 32},         {dtype::F16, "F16", 16},
    {dtype::BF16, "BF16", 16},        {dtype::I64, "I64", 64},         {dtype::I32, "I32", 32},
    {dtype::I16, "I16", 16},          {dtype::I8, "I8", 8},            {dtype::U64, "U64", 64},
    {dtype::U32, "U32", 32},          {dtype::U16, "U16", 16},         {dtype::U8, "U8", 8},
    {dtype::BOOL, "BOOL", 8},         {dtype::F8_E4M3, "F8_E4M3", 8},  {dtype::F8_E5M2, "F8_E5M2", 8},
    {dtype::F8_E4M3FNUZ, "F8_E4M3FNUZ", 8}, {dtype::F8_E5M2FNUZ, "F8_E5M2FNUZ", 8},
    {dtype::F8_E8M0, "F8_E8M0", 8},   {dtype::F6_E2M3, "F6_E2M3", 6},  {dtype::F6_E3M2, "F6_E3M2", 6},
    {dtype::F4, "F4", 4},             {dtype::C64, "C64", 64},
};

inline const dtype_info& info(dtype dt) {
    for (const auto& d : dtype_table)
        if (d.dt == dt) return d;
    VLAT_CHECK(false, "safetensors: invalid dtype value " << int(dt));
    return dtype_table[0];
}
inline const char* dtype_name(dtype dt) { return info(dt).name; }
inline unsigned dtype_bits(dtype dt) { return info(dt).bits; }
// Case-sensitive exact match, as serde's enum deserialisation; false for unknown names.
inline bool dtype_from_name(std::string_view s, dtype& out) noexcept {
    for (const auto& d : dtype_table)
        if (s == d.name) {
            out = d.dt;
            return true;
        }
    return false;
}

inline std::string shape_string(std::span<const std::size_t> shape) {
    std::string s = "[";
    for (std::size_t i = 0; i < shape.size(); ++i) {
        if (i) s += ", ";
        s += std::to_string(shape[i]);
    }
    return s + "]";
}

// Element count of `shape` (1 for []), false on overflow.
inline bool checked_numel(std::span<const std::size_t> shape, std::size_t& n) noexcept {
    n = 1;
    for (std::size_t d : shape)
        if (__builtin_mul_overflow(n, d, &n)) return false;
    return true;
}

// One tensor of a parsed file. `name` and `shape` point into the safetensors_view that owns the
// entry and live as long as it does.
struct tensor_entry {
    std::string_view name;
    dtype dt = dtype::F32;
    std::span<const std::size_t> shape;
    std::size_t begin = 0, end = 0;  // byte offsets into the data section
    std::size_t numel() const noexcept {
        std::size_t n = 1;
        for (std::size_t d : shape) n *= d;  // validated not to overflow at parse time
        return n;
    }
    std::vector<std::size_t> shape_vector() const { return {shape.begin(), shape.end()}; }
};

inline bool same_shape(std::span<const std::size_t> a, std::span<const std::size_t> b) noexcept {
    return std::equal(a.begin(), a.end(), b.begin(), b.end());
}

inline constexpr std::uint64_t max_header_bytes = 100'000'000;  // the reference's MAX_HEADER_SIZE

namespace detail {

// Append-only storage for names and shapes: blocks never move, so views into them stay valid
// (also when the owner is moved).
class arena {
public:
    template <class T>
    T* copy(std::span<const T> src) {
        static_assert(std::is_trivially_copyable_v<T>);
        const std::size_t bytes = src.size() * sizeof(T);
        std::size_t at = (used_ + alignof(T) - 1) / alignof(T) * alignof(T);
        if (blocks_.empty() || at + bytes > cap_) {
            cap_ = std::max<std::size_t>(block_bytes, bytes);
            blocks_.push_back(std::make_unique<std::byte[]>(cap_));  // new[] is aligned for any scalar
            at = 0;
        }
        std::byte* p = blocks_.back().get() + at;
        if (bytes) std::memcpy(p, src.data(), bytes);
        used_ = at + bytes;
        return reinterpret_cast<T*>(p);
    }

private:
    static constexpr std::size_t block_bytes = 64 * 1024;
    std::vector<std::unique_ptr<std::byte[]>> blocks_;
    std::size_t used_ = 0, cap_ = 0;
};

// Open-addressing index from names to entry positions: 4 bytes a slot, at most half full.
class name_index {
public:
    void build(const std::vector<tensor_entry>& entries) {
        std::size_t cap = 16;
        while (cap < 2 * entries.size()) cap *= 2;
        slots_.assign(cap, 0);
        for (std::size_t i = 0; i < entries.size(); ++i) {
            std::size_t h = hash(entries[i].name) & (cap - 1);
            while (slots_[h] != 0) h = (h + 1) & (cap - 1);
            slots_[h] = static_cast<std::uint32_t>(i + 1);
        }
    }
    // Position of `name`, or npos.
    std::size_t find(const std::vector<tensor_entry>& entries, std::string_view name) const noexcept {
        if (slots_.empty()) return npos;
        const std::size_t mask = slots_.size() - 1;
        for (std::size_t h = hash(name) & mask;; h = (h + 1) & mask) {
            const std::uint32_t s = slots_[h];
            if (s == 0) return npos;
            if (entries[s - 1].name == name) return s - 1;
        }
    }
    static constexpr std::size_t npos = std::size_t(-1);

private:
    static std::size_t hash(std::string_view s) noexcept { return std::hash<std::string_view>{}(s); }
    std::vector<std::uint32_t> slots_;
};

}  // namespace detail

// A parsed, fully validated file. load() maps the file read-only (io::mapped_file), so a load
// costs the pages it reads, not a copy; parse() takes over bytes already in memory. The header
// is walked once without building a JSON tree: the parsed form is the entries (names and
// shapes in one arena), an index of 4 bytes a slot and the metadata strings, about the header's
// own size for a header of many small tensors.
class safetensors_view {
public:
    safetensors_view() = default;
    safetensors_view(safetensors_view&&) noexcept = default;
    safetensors_view& operator=(safetensors_view&&) noexcept = default;

    static safetensors_view parse(std::vector<std::byte> bytes) {
        safetensors_view v;
        v.owned_ = std::move(bytes);
        v.bytes_ = v.owned_;
        v.validate();
        return v;
    }
    static safetensors_view load(const std::string& path) {
        safetensors_view v;
        v.map_ = mapped_file::open(path);  // its errors name the path
        v.bytes_ = v.map_.bytes();
        try {
            v.validate();
        } catch (const vlat::error& e) {
            throw vlat::error(path + ": " + e.what());
        }
        return v;
    }

    static constexpr std::size_t npos = detail::name_index::npos;
    // Position of the tensor in entries(), or npos.
    std::size_t index_of(std::string_view name) const noexcept { return index_.find(entries_, name); }
    bool contains(std::string_view name) const noexcept { return index_of(name) != npos; }
    const tensor_entry& entry(std::string_view name) const {
        const std::size_t i = index_.find(entries_, name);
        VLAT_CHECK(i != detail::name_index::npos, "safetensors: tensor '" << name << "' not found (file has " << entries_.size() << " tensors)");
        return entries_[i];
    }
    // In header order.
    const std::vector<tensor_entry>& entries() const { return entries_; }
    const std::map<std::string, std::string>& metadata() const { return metadata_; }
    std::size_t header_bytes() const noexcept { return header_len_; }
    std::size_t data_offset() const noexcept { return 8 + header_len_; }
    std::size_t file_bytes() const noexcept { return bytes_.size(); }

    // The tensor's raw little-endian bytes (not necessarily aligned).
    std::span<const std::byte> data(std::string_view name) const { return data(entry(name)); }
    std::span<const std::byte> data(const tensor_entry& e) const { return bytes_.subspan(data_offset() + e.begin, e.end - e.begin); }

    // Values widened or narrowed to float: F32 as is; F16, BF16 exactly; F64 rounded to nearest;
    // integer and BOOL types converted by value. Other dtypes (F8, F6, F4, C64) are rejected.
    std::vector<float> to_f32(std::string_view name) const {
        const tensor_entry& e = entry(name);
        std::vector<float> out(e.numel());
        convert(e, out.data());
        return out;
    }
    // As to_f32 into caller storage of exactly numel elements.
    void to_f32(std::string_view name, std::span<float> out) const {
        const tensor_entry& e = entry(name);
        VLAT_CHECK(out.size() == e.numel(), "safetensors: tensor '" << name << "' has " << e.numel()
                                                                   << " elements, destination holds " << out.size());
        convert(e, out.data());
    }
    static bool convertible_to_f32(dtype dt) noexcept {
        switch (dt) {
            case dtype::F64: case dtype::F32: case dtype::F16: case dtype::BF16: case dtype::I64: case dtype::I32:
            case dtype::I16: case dtype::I8: case dtype::U64: case dtype::U32: case dtype::U16: case dtype::U8:
            case dtype::BOOL: return true;
            default: return false;
        }
    }

private:
    template <class T>
    static void widen(const std::byte* p, std::size_t n, float* out) noexcept {
        for (std::size_t i = 0; i < n; ++i) {
            T t;
            std::memcpy(&t, p + i * sizeof(T), sizeof(T));  // data may be unaligned
            out[i] = static_cast<float>(t);
        }
    }
    void convert(const tensor_entry& e, float* out) const {
        const std::byte* p = data(e).data();
        const std::size_t n = e.numel();
        switch (e.dt) {
            case dtype::F32: if (n) std::memcpy(out, p, n * 4); return;
            case dtype::F64: widen<double>(p, n, out); return;
            case dtype::F16:
            case dtype::BF16:
                for (std::size_t i = 0; i < n; ++i) {
                    std::uint16_t h;
                    std::memcpy(&h, p + 2 * i, 2);
                    out[i] = e.dt == dtype::F16 ? f16_to_f32(h) : bf16_to_f32(h);
                }
                return;
            case dtype::I64: widen<std::int64_t>(p, n, out); return;
            case dtype::I32: widen<std::int32_t>(p, n, out); return;
            case dtype::I16: widen<std::int16_t>(p, n, out); return;
            case dtype::I8: widen<std::int8_t>(p, n, out); return;
            case dtype::U64: widen<std::uint64_t>(p, n, out); return;
            case dtype::U32: widen<std::uint32_t>(p, n, out); return;
            case dtype::U16: widen<std::uint16_t>(p, n, out); return;
            case dtype::U8: widen<std::uint8_t>(p, n, out); return;
            case dtype::BOOL:
                for (std::size_t i = 0; i < n; ++i) out[i] = std::to_integer<unsigned>(p[i]) != 0 ? 1.f : 0.f;
                return;
            default: break;
        }
        VLAT_CHECK(false, "safetensors: tensor '" << e.name << "': dtype " << dtype_name(e.dt)
                                                  << " not supported by to_f32 (F64, F32, F16, BF16 and integer types are)");
    }

    [[noreturn]] static void fail(const std::string& msg) { throw vlat::error("safetensors: " + msg); }

    // Walks the header's JSON events (json::parser::walk) into entries and metadata. The JSON is
    // checked to its end before any other error is raised, and the other errors come in header
    // order, each tensor's checks in a fixed order: the first one found is kept and thrown after
    // the walk (json::parse then entry checks, the order of a tree-building reader).
    class header_reader {
    public:
        explicit header_reader(safetensors_view& v, std::size_t size_hint) : v_(v) { v_.entries_.reserve(size_hint); }

        void begin_object(std::size_t at) { open(json::kind::object, at); }
        void begin_array(std::size_t at) { open(json::kind::array, at); }
        void end_object() { close(); }
        void end_array() { close(); }
        void key(std::string_view k, std::size_t) {
            if (depth_ == 1) name_.assign(k);
            else if (depth_ == 2) member_.assign(k);
        }
        void scalar(json::kind k, std::string_view text, std::size_t at) {
            if (depth_ == 0) return root(k, at);
            if (depth_ == 1) return top_value(k, at, text);
            if (depth_ == 2) return member_value(k, at, text);
            if (depth_ == 3) return item(k, text);
        }
        // After a successful walk: the first problem found, if any.
        void finish() const {
            if (!error_.empty()) fail(error_);
        }

    private:
        enum class slot : std::uint8_t { none, metadata, entry, dtype, shape, offsets };
        void problem(std::string msg) {
            if (error_.empty()) error_ = std::move(msg);
        }
        std::string where() const { return "tensor '" + name_ + "' (header byte " + std::to_string(entry_at_) + ")"; }

        void open(json::kind k, std::size_t at) {
            if (depth_ == 0) root(k, at);
            else if (depth_ == 1) top_value(k, at, {});
            else if (depth_ == 2) member_value(k, at, {});
            else item(k, {});
            ++depth_;
        }
        void close() {
            --depth_;
            if (depth_ == 1 && top_ == slot::entry) end_entry();
        }
        void root(json::kind k, std::size_t at) {
            if (k != json::kind::object)
                problem(std::string("header must be a JSON object, got ") + json::kind_name(k) + " at byte " + std::to_string(at));
        }
        void top_value(json::kind k, std::size_t at, std::string_view) {
            entry_at_ = at;
            if (name_ == "__metadata__") {
                top_ = slot::metadata;
                if (k != json::kind::object) problem("__metadata__ (header byte " + std::to_string(at) + ") must be an object of strings");
                return;
            }
            top_ = slot::none;
            if (k != json::kind::object) return problem(where() + ": entry must be an object, got " + json::kind_name(k));
            top_ = slot::entry;
            dt_kind_ = shape_kind_ = offs_kind_ = json::kind::null;
            has_dt_ = has_shape_ = has_offs_ = false;
            dims_.clear();
            bad_dim_ = std::size_t(-1);
            n_offs_ = 0;
            offs_ok_ = true;
        }
        void member_value(json::kind k, std::size_t at, std::string_view text) {
            cur_ = slot::none;
            if (top_ == slot::metadata) {
                if (k != json::kind::string)
                    return problem("__metadata__['" + member_ + "'] (header byte " + std::to_string(at) + ") must be a string, got " +
                                   json::kind_name(k));
                if (error_.empty()) v_.metadata_.emplace(member_, std::string(text));
                return;
            }
            if (top_ != slot::entry) return;
            if (member_ == "dtype") {
                has_dt_ = true;
                dt_kind_ = k;
                dt_text_.assign(text);
            } else if (member_ == "shape") {
                has_shape_ = true;
                shape_kind_ = k;
                cur_ = slot::shape;
            } else if (member_ == "data_offsets") {
                has_offs_ = true;
                offs_kind_ = k;
                cur_ = slot::offsets;
            }
        }
        // An item of the array open at depth 3 (only scalars fit under the depth limit).
        void item(json::kind k, std::string_view text) {
            if (top_ != slot::entry) return;
            if (cur_ == slot::shape && shape_kind_ == json::kind::array) {
                std::uint64_t u = 0;
                if (bad_dim_ != std::size_t(-1)) return;
                if (k == json::kind::number && json::parse_u64(text, u)) {
                    dims_.push_back(static_cast<std::size_t>(u));
                } else {
                    bad_dim_ = dims_.size();
                    bad_dim_desc_ = k == json::kind::number ? std::string(text) : std::string(json::kind_name(k));
                }
            } else if (cur_ == slot::offsets && offs_kind_ == json::kind::array) {
                std::uint64_t u = 0;
                const bool ok = k == json::kind::number && json::parse_u64(text, u);
                if (n_offs_ < 2) {
                    offs_[n_offs_] = u;
                    offs_ok_ = offs_ok_ && ok;
                }
                ++n_offs_;
            }
        }
        void end_entry() {
            top_ = slot::none;
            if (!error_.empty()) return;
            const std::string w = where();
            tensor_entry e;
            if (!has_dt_) return problem(w + ": missing \"dtype\"");
            if (!has_shape_) return problem(w + ": missing \"shape\"");
            if (!has_offs_) return problem(w + ": missing \"data_offsets\"");
            if (dt_kind_ != json::kind::string) return problem(w + ": dtype must be a string, got " + json::kind_name(dt_kind_));
            if (!dtype_from_name(dt_text_, e.dt)) return problem(w + ": unknown dtype '" + dt_text_ + "'");
            if (shape_kind_ != json::kind::array) return problem(w + ": shape must be an array, got " + json::kind_name(shape_kind_));
            if (bad_dim_ != std::size_t(-1))
                return problem(w + ": shape[" + std::to_string(bad_dim_) + "] must be a non-negative integer, got " + bad_dim_desc_);
            if (offs_kind_ != json::kind::array || n_offs_ != 2 || !offs_ok_)
                return problem(w + ": data_offsets must be [begin, end] of non-negative integers");
            e.begin = static_cast<std::size_t>(offs_[0]);
            e.end = static_cast<std::size_t>(offs_[1]);
            if (e.end < e.begin) return problem(w + ": data_offsets end " + std::to_string(e.end) + " < begin " + std::to_string(e.begin));
            std::size_t numel = 0, nbits = 0;
            if (!checked_numel(dims_, numel) || __builtin_mul_overflow(numel, std::size_t(dtype_bits(e.dt)), &nbits))
                return problem(w + ": element count of shape " + shape_string(dims_) + " x " + dtype_name(e.dt) + " overflows");
            if (nbits % 8 != 0)
                return problem(w + ": " + dtype_name(e.dt) + " x " + std::to_string(numel) + " elements is not a whole number of bytes");
            if (e.end - e.begin != nbits / 8)
                return problem(w + ": shape " + shape_string(dims_) + " " + dtype_name(e.dt) + " needs " + std::to_string(nbits / 8) +
                               " bytes, data_offsets [" + std::to_string(e.begin) + ", " + std::to_string(e.end) + "] give " +
                               std::to_string(e.end - e.begin));
            const char* nm = v_.arena_.copy(std::span<const char>(name_.data(), name_.size()));
            e.name = std::string_view(nm, name_.size());
            e.shape = std::span<const std::size_t>(v_.arena_.copy(std::span<const std::size_t>(dims_)), dims_.size());
            v_.entries_.push_back(e);
        }

        safetensors_view& v_;
        std::size_t depth_ = 0;
        slot top_ = slot::none, cur_ = slot::none;
        std::string name_, member_, error_;
        std::size_t entry_at_ = 0;
        bool has_dt_ = false, has_shape_ = false, has_offs_ = false;
        json::kind dt_kind_ = json::kind::null, shape_kind_ = json::kind::null, offs_kind_ = json::kind::null;
        std::string dt_text_, bad_dim_desc_;
        std::vector<std::size_t> dims_;
        std::size_t bad_dim_ = std::size_t(-1);
        std::size_t n_offs_ = 0;
        std::uint64_t offs_[2] = {0, 0};
        bool offs_ok_ = true;
    };

    void validate() {
        const std::size_t size = bytes_.size();
        if (size < 8) fail("file too small: " + std::to_string(size) + " bytes, need at least 8");
        std::uint64_t n = 0;
        for (int i = 7; i >= 0; --i) n = (n << 8) | std::to_integer<std::uint64_t>(bytes_[std::size_t(i)]);
        if (n > max_header_bytes) fail("header length " + std::to_string(n) + " exceeds limit " + std::to_string(max_header_bytes));
        if (n > size - 8) fail("header length " + std::to_string(n) + " exceeds file size " + std::to_string(size));
        if (n == 0) fail("empty header (length 0 at byte 0)");
        header_len_ = static_cast<std::size_t>(n);
        const std::string_view text(reinterpret_cast<const char*>(bytes_.data()) + 8, header_len_);
        if (const std::size_t bad = json::find_invalid_utf8(text); bad != std::string_view::npos)
            fail("header is not valid UTF-8 at byte " + std::to_string(8 + bad));
        if (const std::size_t nul = text.find('\0'); nul != std::string_view::npos)
            fail("NUL byte in header at byte " + std::to_string(8 + nul));

        json::parse_options po;
        po.max_depth = 3;  // header object -> tensor object -> shape / data_offsets arrays
        po.base_offset = 8;
        po.what = "JSON in safetensors header";
        po.allow_nul_escape = false;
        // Every well-formed entry holds "data_offsets" once; the count (capped by the smallest
        // entry's ~50 bytes) reserves the entries without regrowth.
        std::size_t hint = 0;
        for (std::size_t at = text.find("data_offsets"); at != std::string_view::npos; at = text.find("data_offsets", at + 12)) ++hint;
        header_reader r(*this, std::min(hint, header_len_ / 50 + 1));
        try {
            json::parser(text, po).walk(r);
        } catch (const vlat::error& e) {
            throw vlat::error(std::string("safetensors: ") + e.what());
        }
        r.finish();
        index_.build(entries_);

        // Contiguity walk over the entries sorted by offsets (Metadata::validate).
        std::vector<std::uint32_t> order(entries_.size());
        for (std::size_t i = 0; i < order.size(); ++i) order[i] = static_cast<std::uint32_t>(i);
        std::stable_sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) {
            return entries_[a].begin != entries_[b].begin ? entries_[a].begin < entries_[b].begin : entries_[a].end < entries_[b].end;
        });
        std::size_t covered = 0;
        for (std::uint32_t i : order) {
            const tensor_entry& e = entries_[i];
            if (e.begin != covered) {
                fail("tensor '" + std::string(e.name) + "': data_offsets begin " + std::to_string(e.begin) + ", expected " + std::to_string(covered) +
                     (e.begin < covered ? " (overlaps the previous tensor)" : " (hole in the data section)"));
            }
            covered = e.end;
        }
        const std::size_t data_size = size - 8 - header_len_;
        if (covered > data_size)
            fail("file truncated: tensors need " + std::to_string(covered) + " data bytes, data section (from byte " +
                 std::to_string(8 + header_len_) + ") has " + std::to_string(data_size));
        if (covered < data_size)
            fail("data section is " + std::to_string(data_size) + " bytes but tensors cover " + std::to_string(covered) +
                 " (trailing data from byte " + std::to_string(8 + header_len_ + covered) + ")");
    }

    std::vector<std::byte> owned_;  // parse(): the bytes handed over
    mapped_file map_;               // load(): the mapping
    std::span<const std::byte> bytes_;
    std::size_t header_len_ = 0;
    detail::arena arena_;
    std::vector<tensor_entry> entries_;
    detail::name_index index_;
    std::map<std::string, std::string> metadata_;
};

class safetensors_writer {
public:
    // F32 tensor; `data` holds prod(shape) floats (may be null when that is 0).
    void add(std::string name, std::vector<std::size_t> shape, const float* data) {
        std::size_t n = 0;
        VLAT_CHECK(checked_numel(shape, n) && n <= std::size_t(-1) / 4,
                   "safetensors_writer: tensor '" << name << "': shape " << shape_string(shape) << " overflows");
        add_raw(std::move(name), dtype::F32, std::move(shape), data, n * 4);
    }
    // Any dtype from raw little-endian bytes; nbytes must equal prod(shape) * bits / 8.
    void add_raw(std::string name, dtype dt, std::vector<std::size_t> shape, const void* data, std::size_t nbytes) {
        check_new(name, dt, shape, nbytes);
        VLAT_CHECK(data != nullptr || nbytes == 0, "safetensors_writer: tensor '" << name << "': null data");
        std::vector<std::byte> bytes(nbytes);
        if (nbytes) std::memcpy(bytes.data(), data, nbytes);
        tensors_.push_back(pending{name, dt, std::move(shape), std::move(bytes)});
        names_.insert(std::move(name));  // after every check: a refused tensor does not reserve its name
    }
    // The same, taking over a buffer of exactly prod(shape) * bits / 8 bytes (no copy).
    void add_raw(std::string name, dtype dt, std::vector<std::size_t> shape, std::vector<std::byte>&& bytes) {
        check_new(name, dt, shape, bytes.size());
        tensors_.push_back(pending{name, dt, std::move(shape), std::move(bytes)});
        names_.insert(std::move(name));
    }
    void set_metadata(std::string key, std::string value) {
        VLAT_CHECK(json::find_invalid_utf8(key) == std::string_view::npos && json::find_invalid_utf8(value) == std::string_view::npos,
                   "safetensors_writer: metadata '" << key << "' is not valid UTF-8");
        VLAT_CHECK(key.find('\0') == std::string::npos && value.find('\0') == std::string::npos,
                   "safetensors_writer: metadata '" << key << "' contains a NUL byte");
        metadata_[std::move(key)] = std::move(value);
    }
    std::size_t size() const noexcept { return tensors_.size(); }

    // The complete file image.
    std::vector<std::byte> serialize() const {
        std::vector<const pending*> order;
        for (const auto& t : tensors_) order.push_back(&t);
        std::stable_sort(order.begin(), order.end(), [](const pending* a, const pending* b) {
            const unsigned ba = dtype_bits(a->dt), bb = dtype_bits(b->dt);
            return ba != bb ? ba > bb : a->name < b->name;
        });
        std::string header = "{";
        bool first = true;
        if (!metadata_.empty()) {
            header += "\"__metadata__\":{";
            bool mfirst = true;
            for (const auto& [k, v] : metadata_) {
                if (!mfirst) header += ',';
                mfirst = false;
                json::value::append_quoted(header, k);
                header += ':';
                json::value::append_quoted(header, v);
            }
            header += '}';
            first = false;
        }
        std::size_t offset = 0;
        for (const pending* t : order) {
            if (!first) header += ',';
            first = false;
            json::value::append_quoted(header, t->name);
            header += ":{\"dtype\":\"";
            header += dtype_name(t->dt);
            header += "\",\"shape\":[";
            for (std::size_t i = 0; i < t->shape.size(); ++i) {
                if (i) header += ',';
                header += std::to_string(t->shape[i]);
            }
            header += "],\"data_offsets\":[" + std::to_string(offset) + "," + std::to_string(offset + t->bytes.size()) + "]}";
            offset += t->bytes.size();
        }
        header += '}';
        while (header.size() % 8 != 0) header += ' ';
        VLAT_CHECK(header.size() <= max_header_bytes, "safetensors_writer: header of " << header.size() << " bytes exceeds limit " << max_header_bytes);
        std::vector<std::byte> out(8 + header.size() + offset);
        std::uint64_t n = header.size();
        for (int i = 0; i < 8; ++i) out[std::size_t(i)] = std::byte((n >> (8 * i)) & 0xFF);
        std::memcpy(out.data() + 8, header.data(), header.size());
        std::size_t at = 8 + header.size();
        for (const pending* t : order) {
            if (!t->bytes.empty()) std::memcpy(out.data() + at, t->bytes.data(), t->bytes.size());
            at += t->bytes.size();
        }
        return out;
    }

    // Atomic: temporary file in the same directory, fsync, rename, fsync directory.
    void write(const std::string& path) const { write(path, atomic_write_options{}); }
    void write(const std::string& path, const atomic_write_options& opt) const {
        const std::vector<std::byte> bytes = serialize();
        atomic_write_file(path, bytes, opt);
    }

private:
    void check_new(const std::string& name, dtype dt, const std::vector<std::size_t>& shape, std::size_t nbytes) const {
        VLAT_CHECK(name != "__metadata__", "safetensors_writer: '__metadata__' is reserved and cannot name a tensor");
        VLAT_CHECK(json::find_invalid_utf8(name) == std::string_view::npos, "safetensors_writer: tensor name '" << name << "' is not valid UTF-8");
        VLAT_CHECK(name.find('\0') == std::string::npos, "safetensors_writer: tensor name contains a NUL byte");
        VLAT_CHECK(!names_.contains(name), "safetensors_writer: duplicate tensor '" << name << "'");
        std::size_t n = 0, bits = 0;
        VLAT_CHECK(checked_numel(shape, n) && !__builtin_mul_overflow(n, std::size_t(dtype_bits(dt)), &bits) && bits % 8 == 0,
                   "safetensors_writer: tensor '" << name << "': shape " << shape_string(shape) << " x " << dtype_name(dt)
                                                  << " is not a whole number of bytes or overflows");
        VLAT_CHECK(bits / 8 == nbytes, "safetensors_writer: tensor '" << name << "': shape " << shape_string(shape) << " "
                                                                      << dtype_name(dt) << " needs " << bits / 8 << " bytes, got " << nbytes);
    }
    struct pending {
        std::string name;
        dtype dt;
        std::vector<std::size_t> shape;
        std::vector<std::byte> bytes;
    };
    std::vector<pending> tensors_;
    std::set<std::string, std::less<>> names_;  // of tensors_: the duplicate check is O(log n) per add
    std::map<std::string, std::string> metadata_;
};

}  // namespace vlat::io
