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
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <unordered_map>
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

struct tensor_entry {
    std::string name;
    dtype dt = dtype::F32;
    std::vector<std::size_t> shape;
    std::size_t begin = 0, end = 0;  // byte offsets into the data section
    std::size_t numel() const noexcept {
        std::size_t n = 1;
        for (std::size_t d : shape) n *= d;  // validated not to overflow at parse time
        return n;
    }
};

inline constexpr std::uint64_t max_header_bytes = 100'000'000;  // the reference's MAX_HEADER_SIZE

class safetensors_view {
public:
    static safetensors_view parse(std::vector<std::byte> bytes) {
        safetensors_view v;
        v.bytes_ = std::move(bytes);
        v.validate();
        return v;
    }
    static safetensors_view load(const std::string& path) {
        std::vector<std::byte> bytes = read_file(path);
        try {
            return parse(std::move(bytes));
        } catch (const vlat::error& e) {
            throw vlat::error(path + ": " + e.what());
        }
    }

    bool contains(std::string_view name) const { return index_.find(std::string(name)) != index_.end(); }
    const tensor_entry& entry(std::string_view name) const {
        const auto it = index_.find(std::string(name));
        VLAT_CHECK(it != index_.end(), "safetensors: tensor '" << name << "' not found (file has " << entries_.size() << " tensors)");
        return entries_[it->second];
    }
    // In header order.
    const std::vector<tensor_entry>& entries() const { return entries_; }
    const std::map<std::string, std::string>& metadata() const { return metadata_; }
    std::size_t header_bytes() const noexcept { return header_len_; }
    std::size_t data_offset() const noexcept { return 8 + header_len_; }
    std::size_t file_bytes() const noexcept { return bytes_.size(); }

    // The tensor's raw little-endian bytes (not necessarily aligned).
    std::span<const std::byte> data(std::string_view name) const {
        const tensor_entry& e = entry(name);
        return {bytes_.data() + data_offset() + e.begin, e.end - e.begin};
    }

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
        const std::byte* p = bytes_.data() + data_offset() + e.begin;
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
    static std::string tensor_at(const std::string& name, std::size_t offset) {
        return "tensor '" + name + "' (header byte " + std::to_string(offset) + ")";
    }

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
        json::value root;
        try {
            root = json::parse(text, po);
        } catch (const vlat::error& e) {
            throw vlat::error(std::string("safetensors: ") + e.what());
        }
        if (!root.is_object()) fail(std::string("header must be a JSON object, got ") + json::kind_name(root.type()) + " at byte " + std::to_string(root.offset()));

        for (const auto& [key, val] : root.as_object()) {
            if (key == "__metadata__") {
                if (!val.is_object()) fail("__metadata__ (header byte " + std::to_string(val.offset()) + ") must be an object of strings");
                for (const auto& [mk, mv] : val.as_object()) {
                    if (!mv.is_string())
                        fail("__metadata__['" + mk + "'] (header byte " + std::to_string(mv.offset()) + ") must be a string, got " + json::kind_name(mv.type()));
                    metadata_.emplace(mk, mv.as_string());
                }
                continue;
            }
            entries_.push_back(parse_entry(key, val));
        }
        for (std::size_t i = 0; i < entries_.size(); ++i) index_.emplace(entries_[i].name, i);

        // Contiguity walk over the entries sorted by offsets (Metadata::validate).
        std::vector<std::size_t> order(entries_.size());
        for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
        std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
            return entries_[a].begin != entries_[b].begin ? entries_[a].begin < entries_[b].begin : entries_[a].end < entries_[b].end;
        });
        std::size_t covered = 0;
        for (std::size_t i : order) {
            const tensor_entry& e = entries_[i];
            if (e.begin != covered) {
                fail("tensor '" + e.name + "': data_offsets begin " + std::to_string(e.begin) + ", expected " + std::to_string(covered) +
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

    static tensor_entry parse_entry(const std::string& name, const json::value& val) {
        const std::string where = tensor_at(name, val.offset());
        if (!val.is_object()) fail(where + ": entry must be an object, got " + json::kind_name(val.type()));
        tensor_entry e;
        e.name = name;
        const json::value* dt = val.find("dtype");
        const json::value* shape = val.find("shape");
        const json::value* offs = val.find("data_offsets");
        if (!dt) fail(where + ": missing \"dtype\"");
        if (!shape) fail(where + ": missing \"shape\"");
        if (!offs) fail(where + ": missing \"data_offsets\"");
        if (!dt->is_string()) fail(where + ": dtype must be a string, got " + json::kind_name(dt->type()));
        if (!dtype_from_name(dt->as_string(), e.dt)) fail(where + ": unknown dtype '" + dt->as_string() + "'");
        if (!shape->is_array()) fail(where + ": shape must be an array, got " + json::kind_name(shape->type()));
        for (std::size_t i = 0; i < shape->as_array().size(); ++i) {
            const json::value& d = shape->as_array()[i];
            if (!d.is_u64())
                fail(where + ": shape[" + std::to_string(i) + "] must be a non-negative integer, got " +
                     (d.is_number() ? d.lexeme() : std::string(json::kind_name(d.type()))));
            e.shape.push_back(static_cast<std::size_t>(d.as_u64()));
        }
        if (!offs->is_array() || offs->as_array().size() != 2 || !offs->as_array()[0].is_u64() || !offs->as_array()[1].is_u64())
            fail(where + ": data_offsets must be [begin, end] of non-negative integers");
        e.begin = static_cast<std::size_t>(offs->as_array()[0].as_u64());
        e.end = static_cast<std::size_t>(offs->as_array()[1].as_u64());
        if (e.end < e.begin) fail(where + ": data_offsets end " + std::to_string(e.end) + " < begin " + std::to_string(e.begin));
        std::size_t numel = 0, nbits = 0;
        if (!checked_numel(e.shape, numel) || __builtin_mul_overflow(numel, std::size_t(dtype_bits(e.dt)), &nbits))
            fail(where + ": element count of shape " + shape_string(e.shape) + " x " + dtype_name(e.dt) + " overflows");
        if (nbits % 8 != 0)
            fail(where + ": " + dtype_name(e.dt) + " x " + std::to_string(numel) + " elements is not a whole number of bytes");
        if (e.end - e.begin != nbits / 8)
            fail(where + ": shape " + shape_string(e.shape) + " " + dtype_name(e.dt) + " needs " + std::to_string(nbits / 8) +
                 " bytes, data_offsets [" + std::to_string(e.begin) + ", " + std::to_string(e.end) + "] give " +
                 std::to_string(e.end - e.begin));
        return e;
    }

    std::vector<std::byte> bytes_;
    std::size_t header_len_ = 0;
    std::vector<tensor_entry> entries_;
    std::unordered_map<std::string, std::size_t> index_;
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
