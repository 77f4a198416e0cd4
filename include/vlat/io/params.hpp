// vlat/io/params.hpp -- save and load any model's parameters by their visit_params names.
//
// A model is anything with visit_params(f) calling f(std::string_view name, param&) (see
// core/concepts.hpp). The file's tensor names are the model's names, optionally behind a prefix,
// so a PyTorch state_dict saved as safetensors loads directly when the layer names match.
//
// Loading is transactional: every tensor is looked up, shape-checked and checked for finite values
// first; the model is written only once the whole load has validated. A failed load leaves every
// parameter unchanged. F32 tensors are read in place from the mapped file (twice: the check, then
// the copy into the parameter), other dtypes converted into staging buffers, so the peak memory
// of a load is the file's pages plus the non-F32 tensors as floats.
//   strict (default): a missing, unexpected, mis-shaped or unconvertible tensor is an error
//                     listing every problem with both shapes.
//   strict = false:   loads what matches; the report lists loaded, missing (model names with no
//                     tensor), unexpected (file tensors under the prefix that no parameter
//                     claims) and skipped (present but mis-shaped or of an unconvertible dtype,
//                     or holding a NaN / Inf).
// Values are stored as F32; F16/BF16/F64/integer files are converted on load (io/safetensors.hpp).
// Every loaded value must be finite: a tensor holding NaN or +-Inf is a problem like a wrong shape
// ("'w': element 5 of [2, 3] is NaN", the first bad flat index in row-major order), unless
// load_options::allow_non_finite is set.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstring>
#include <cstddef>
#include <functional>
#include <map>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"

namespace vlat::io {

struct load_options {
    bool strict = true;
    std::string prefix;  // prepended to model names when looking up ("model." loads a sub-module)
    // File tensors under these prefixes are never reported as unexpected (e.g. "optimizer.").
    std::vector<std::string> ignore_prefixes;
    // Load NaN / +-Inf values as they are (default: a tensor holding one is a problem).
    bool allow_non_finite = false;
};

struct load_report {
    std::vector<std::string> loaded, missing, unexpected, skipped;
    // One line per problem (mis-shaped / unconvertible / missing / unexpected), with both shapes.
    std::vector<std::string> problems;
};

namespace detail {

// Calls f(name, const param&) on a model whose visit_params may exist only as a non-const member;
// the parameters are only read.
template <class Model, class F>
void visit_params_readonly(const Model& m, F&& f) {
    if constexpr (requires { m.visit_params([](std::string_view, const auto&) {}); }) {
        m.visit_params([&](std::string_view name, const auto& p) { f(name, p); });
    } else {
        const_cast<Model&>(m).visit_params([&](std::string_view name, auto& p) { f(name, std::as_const(p)); });
    }
}

// One destination tensor of a load: its file name, expected shape and how to store the values.
struct load_slot {
    std::string file_name;
    std::vector<std::size_t> shape;
    // Stores values [at, at + chunk.size()) of the tensor (row-major); must not throw.
    std::function<void(std::span<const float> chunk, std::size_t at)> store;
};

// One validated tensor. F32 values stay in the file's bytes and are read in place by commit()
// (no staging copy: a load costs the file's pages, not a second copy of the model); other dtypes
// are converted here.
struct staged_value {
    std::size_t slot = 0;
    std::span<const std::byte> f32_bytes;  // F32: the tensor's little-endian bytes in the file
    std::vector<float> converted;          // other dtypes
};

// Validated values for a set of slots; commit() writes them. Refers into the files it was staged
// from, which must outlive the commit.
struct staged_load {
    std::vector<staged_value> values;
    load_report report;
};

// Calls f(chunk, at) over the F32 values held in `bytes` (possibly unaligned), 4096 at a time
// through an aligned buffer.
template <class F>
void for_f32_chunks(std::span<const std::byte> bytes, F&& f) {
    constexpr std::size_t chunk = 4096;
    float buf[chunk];
    const std::size_t n = bytes.size() / 4;
    for (std::size_t at = 0; at < n; at += chunk) {
        const std::size_t m = std::min(chunk, n - at);
        std::memcpy(buf, bytes.data() + 4 * at, 4 * m);
        f(std::span<const float>(buf, m), at);
    }
}

inline bool starts_with(std::string_view s, std::string_view p) { return s.substr(0, p.size()) == p; }

// Flat (row-major) index of the first NaN or +-Inf in v, or v.size() when all are finite.
inline std::size_t first_non_finite(std::span<const float> v) noexcept {
    for (std::size_t k = 0; k < v.size(); ++k)
        if (!std::isfinite(v[k])) return k;
    return v.size();
}

// Validates `slots` against `file` and converts every matching tensor; throws in strict mode on
// any problem. Nothing is stored.
// `files` are the shards of one checkpoint (one file for an unsharded one); a name must not appear
// in two of them.
inline staged_load stage(std::span<const safetensors_view* const> files, const std::vector<load_slot>& slots,
                         const load_options& opt, const char* what = "load") {
    staged_load st;
    if (files.size() > 1) {
        std::set<std::string> listed;
        for (const safetensors_view* f : files)
            for (const tensor_entry& e : f->entries())
                VLAT_CHECK(listed.insert(std::string(e.name)).second, what << ": tensor '" << e.name << "' appears in two shards");
    }
    // The file tensors claimed so far (a flag per entry of each file) and the names of missing
    // slots: two slots of one name are an error either way.
    std::vector<std::vector<char>> claimed(files.size());
    for (std::size_t k = 0; k < files.size(); ++k) claimed[k].assign(files[k]->entries().size(), 0);
    std::set<std::string, std::less<>> missing_names;
    for (std::size_t i = 0; i < slots.size(); ++i) {
        const load_slot& s = slots[i];
        std::size_t fk = 0, idx = safetensors_view::npos;
        for (; fk < files.size(); ++fk)
            if ((idx = files[fk]->index_of(s.file_name)) != safetensors_view::npos) break;
        const bool found = fk < files.size();
        VLAT_CHECK(found ? !claimed[fk][idx] : missing_names.insert(s.file_name).second,
                   what << ": two parameters map to the same name '" << s.file_name << "'");
        if (!found) {
            st.report.missing.push_back(s.file_name);
            st.report.problems.push_back("'" + s.file_name + "' missing from file (model expects " + shape_string(s.shape) + ")");
            continue;
        }
        claimed[fk][idx] = 1;
        const safetensors_view& file = *files[fk];
        const tensor_entry& e = file.entries()[idx];
        if (!same_shape(e.shape, s.shape) || !safetensors_view::convertible_to_f32(e.dt)) {
            st.report.skipped.push_back(s.file_name);
            st.report.problems.push_back("'" + s.file_name + "': file has " + dtype_name(e.dt) + " " + shape_string(e.shape) +
                                         ", model expects F32 " + shape_string(s.shape) +
                                         (same_shape(e.shape, s.shape) ? " (dtype cannot be converted)" : ""));
            continue;
        }
        staged_value sv;
        sv.slot = i;
        if (e.dt == dtype::F32) sv.f32_bytes = file.data(e);
        else sv.converted = file.to_f32(s.file_name);
        if (!opt.allow_non_finite) {
            std::size_t bad = e.numel();
            float bad_value = 0;
            auto scan = [&](std::span<const float> c, std::size_t at) {
                if (bad != e.numel()) return;
                if (const std::size_t k = first_non_finite(c); k < c.size()) {
                    bad = at + k;
                    bad_value = c[k];
                }
            };
            if (e.dt == dtype::F32) for_f32_chunks(sv.f32_bytes, scan);
            else scan(sv.converted, 0);
            if (bad != e.numel()) {
                st.report.skipped.push_back(s.file_name);
                st.report.problems.push_back("'" + s.file_name + "': element " + std::to_string(bad) + " of " + shape_string(e.shape) +
                                             " is " + (std::isnan(bad_value) ? "NaN" : bad_value > 0 ? "+Inf" : "-Inf") +
                                             " (load_options::allow_non_finite loads it anyway)");
                continue;
            }
        }
        st.values.push_back(std::move(sv));
        st.report.loaded.push_back(s.file_name);
    }
    for (std::size_t k = 0; k < files.size(); ++k) {
        for (std::size_t j = 0; j < files[k]->entries().size(); ++j) {
            const tensor_entry& e = files[k]->entries()[j];
            if (!starts_with(e.name, opt.prefix) || claimed[k][j]) continue;
            bool ignored = false;
            for (const auto& p : opt.ignore_prefixes) ignored = ignored || starts_with(e.name, p);
            if (ignored) continue;
            st.report.unexpected.emplace_back(e.name);
            st.report.problems.push_back("unexpected tensor '" + std::string(e.name) + "' " + dtype_name(e.dt) + " " + shape_string(e.shape) +
                                         " (no parameter of that name)");
        }
    }
    if (opt.strict && !st.report.problems.empty()) {
        std::ostringstream os;
        os << what << ": " << st.report.problems.size() << " problem(s), nothing was changed:";
        for (const auto& p : st.report.problems) os << "\n  " << p;
        throw vlat::error(os.str());
    }
    return st;
}

inline staged_load stage(const safetensors_view& file, const std::vector<load_slot>& slots, const load_options& opt,
                         const char* what = "load") {
    const safetensors_view* one[1] = {&file};
    return stage(std::span<const safetensors_view* const>(one, 1), slots, opt, what);
}

inline void commit(const std::vector<load_slot>& slots, const staged_load& st) {
    for (const staged_value& v : st.values) {
        if (!v.f32_bytes.empty()) for_f32_chunks(v.f32_bytes, slots[v.slot].store);
        else slots[v.slot].store(v.converted, 0);
    }
}

template <class Model>
std::vector<load_slot> model_slots(Model& m, const std::string& prefix) {
    std::vector<load_slot> slots;
    m.visit_params([&](std::string_view name, auto& p) {
        load_slot s;
        s.file_name = prefix + std::string(name);
        const auto sh = p.shape();
        s.shape.assign(sh.begin(), sh.end());
        auto* dst = p.value.data();
        s.store = [dst](std::span<const float> c, std::size_t at) {
            using T = std::remove_cvref_t<decltype(*dst)>;
            for (std::size_t k = 0; k < c.size(); ++k) dst[at + k] = static_cast<T>(c[k]);
        };
        slots.push_back(std::move(s));
    });
    return slots;
}

// Adds every parameter of m as an F32 tensor named prefix + name.
template <class Model>
void add_params(safetensors_writer& w, const Model& m, const std::string& prefix = {}) {
    visit_params_readonly(m, [&](std::string_view name, const auto& p) {
        const auto sh = p.shape();
        std::vector<std::size_t> shape(sh.begin(), sh.end());
        using T = std::remove_cvref_t<decltype(*p.value.data())>;
        if constexpr (std::is_same_v<T, float>) {
            w.add(prefix + std::string(name), std::move(shape), p.value.data());
        } else {
            std::vector<float> tmp(p.size());
            for (std::size_t k = 0; k < tmp.size(); ++k) tmp[k] = static_cast<float>(p.value.data()[k]);
            w.add(prefix + std::string(name), std::move(shape), tmp.data());
        }
    });
}

}  // namespace detail

// Loads from an already parsed file.
template <class Model>
load_report load_params(const safetensors_view& file, Model& m, const load_options& opt = {}) {
    const auto slots = detail::model_slots(m, opt.prefix);
    detail::staged_load st = detail::stage(file, slots, opt);
    detail::commit(slots, st);
    return std::move(st.report);
}

template <class Model>
load_report load_params(const std::string& path, Model& m, const load_options& opt = {}) {
    const safetensors_view file = safetensors_view::load(path);
    try {
        return load_params(file, m, opt);
    } catch (const vlat::error& e) {
        throw vlat::error(path + ": " + e.what());
    }
}

// Loads a checkpoint sharded the Hugging Face way: `index_path` is a JSON file
//   {"metadata": {...}, "weight_map": {"tensor.name": "model-00001-of-00002.safetensors", ...}}
// whose shard names are plain file names in the index's directory. Every shard is parsed and the
// index checked against them (each listed tensor is in its shard, each shard tensor is listed)
// before the usual transactional load over all shards.
template <class Model>
load_report load_sharded_params(const std::string& index_path, Model& m, const load_options& opt = {}) {
    try {
        const std::vector<std::byte> raw = read_file(index_path);
        json::parse_options po;
        po.what = "JSON in shard index";
        po.max_depth = 8;
        const json::value index = json::parse(std::string_view(reinterpret_cast<const char*>(raw.data()), raw.size()), po);
        VLAT_CHECK(index.is_object() && index.find("weight_map") && index.at("weight_map").is_object(),
                   "shard index: expected an object with a \"weight_map\" object");
        std::vector<std::string> shard_names;
        std::map<std::string, std::string, std::less<>> owner;  // tensor -> shard
        for (const auto& [tensor, shard] : index.at("weight_map").as_object()) {
            VLAT_CHECK(shard.is_string(), "shard index: weight_map['" << tensor << "'] must be a string");
            const std::string& f = shard.as_string();
            VLAT_CHECK(!f.empty() && f != "." && f != ".." && f.find('/') == std::string::npos && f.find('\\') == std::string::npos,
                       "shard index: weight_map['" << tensor << "'] = '" << f << "' is not a plain file name");
            owner.emplace(tensor, f);
            if (std::find(shard_names.begin(), shard_names.end(), f) == shard_names.end()) shard_names.push_back(f);
        }
        const std::string dir = detail::parent_directory(index_path);
        std::vector<safetensors_view> shards;
        for (const auto& f : shard_names) shards.push_back(safetensors_view::load(dir + "/" + f));
        std::vector<const safetensors_view*> ptrs;
        for (std::size_t k = 0; k < shards.size(); ++k) {
            ptrs.push_back(&shards[k]);
            for (const tensor_entry& e : shards[k].entries()) {
                const auto it = owner.find(e.name);
                VLAT_CHECK(it != owner.end() && it->second == shard_names[k],
                           "shard index: tensor '" << e.name << "' of " << shard_names[k] << " is "
                                                   << (it == owner.end() ? "not listed" : "listed under " + it->second));
            }
        }
        for (const auto& [tensor, f] : owner) {
            const std::size_t k = std::size_t(std::find(shard_names.begin(), shard_names.end(), f) - shard_names.begin());
            VLAT_CHECK(shards[k].contains(tensor), "shard index: tensor '" << tensor << "' is listed under " << f << ", which does not contain it");
        }
        const auto slots = detail::model_slots(m, opt.prefix);
        detail::staged_load st = detail::stage(std::span<const safetensors_view* const>(ptrs), slots, opt);
        detail::commit(slots, st);
        return std::move(st.report);
    } catch (const vlat::error& e) {
        throw vlat::error(index_path + ": " + e.what());
    }
}

// Writes every parameter as F32 under its visit_params name; atomic (see io/file.hpp).
template <class Model>
void save_params(const std::string& path, const Model& m, const std::map<std::string, std::string>& metadata = {}) {
    safetensors_writer w;
    detail::add_params(w, m);
    for (const auto& [k, v] : metadata) w.set_metadata(k, v);
    w.write(path);
}

}  // namespace vlat::io
