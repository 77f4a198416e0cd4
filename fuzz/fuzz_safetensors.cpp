// libFuzzer target for the safetensors reader and its JSON parser.
//
// Properties, checked on every input (abort = finding):
//   * parsing never crashes or trips ASan/UBSan; it returns or throws vlat::error;
//   * an accepted file re-serialises through safetensors_writer (same tensors, dtypes, shapes,
//     bytes and metadata) into a file that parses to the same content;
//   * every convertible tensor converts (to_f32 never reads out of bounds);
//   * load_params into a model of one parameter per convertible tensor (strict = false) loads
//     exactly the tensors whose values are all finite, bit for bit their to_f32 values;
//   * the bytes as a JSON document: parse -> dump -> parse -> dump is a fixed point.
// Build with clang++ -fsanitize=fuzzer,address,undefined, or with replay_main.cpp for a plain
// executable that runs a corpus (tests/io/extra.cmake wires both).
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <cstring>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/param.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/params.hpp"
#include "vlat/io/safetensors.hpp"

namespace {

[[noreturn]] void finding(const char* what) {
    std::fprintf(stderr, "fuzz_safetensors: property violated: %s\n", what);
    std::abort();
}

// One parameter per tensor, named and shaped as in the file.
struct mirror_model {
    std::vector<std::string> names;
    std::vector<vlat::dparam<float>> p;
    template <class F>
    void visit_params(F&& f) {
        for (std::size_t i = 0; i < p.size(); ++i) f(names[i], p[i]);
    }
};

void check_load(const vlat::io::safetensors_view& v) {
    mirror_model m;
    for (const auto& e : v.entries()) {
        if (!vlat::io::safetensors_view::convertible_to_f32(e.dt)) continue;
        m.names.emplace_back(e.name);
        m.p.emplace_back(e.shape_vector());
    }
    vlat::io::load_options lo;
    lo.strict = false;
    vlat::io::load_report rep;
    try {
        rep = vlat::io::load_params(v, m, lo);
    } catch (const vlat::error&) {
        finding("load_params threw with strict = false");
    }
    const std::set<std::string> loaded(rep.loaded.begin(), rep.loaded.end());
    for (std::size_t i = 0; i < m.names.size(); ++i) {
        const auto f = v.to_f32(m.names[i]);
        bool finite = true;
        for (float x : f) finite = finite && std::isfinite(x);
        if (finite != (loaded.count(m.names[i]) == 1)) finding("load_params: the loaded tensors are not the finite ones");
        if (finite && !f.empty() && std::memcmp(m.p[i].value.data(), f.data(), 4 * f.size()) != 0)
            finding("load_params: loaded values differ from to_f32");
    }
}

void check_safetensors(const std::uint8_t* data, std::size_t size) {
    std::vector<std::byte> bytes(size);
    if (size) std::memcpy(bytes.data(), data, size);
    vlat::io::safetensors_view v;
    try {
        v = vlat::io::safetensors_view::parse(std::move(bytes));
    } catch (const vlat::error&) {
        return;
    }
    check_load(v);
    vlat::io::safetensors_writer w;
    for (const auto& e : v.entries()) {
        const auto raw = v.data(e.name);
        if (vlat::io::safetensors_view::convertible_to_f32(e.dt)) {
            const auto f = v.to_f32(e.name);
            if (f.size() != e.numel()) finding("to_f32 size != numel");
        }
        try {
            w.add_raw(std::string(e.name), e.dt, e.shape_vector(), raw.data(), raw.size());
        } catch (const vlat::error&) {
            finding("writer rejected a tensor the reader accepted");
        }
    }
    for (const auto& [k, val] : v.metadata()) w.set_metadata(k, val);
    vlat::io::safetensors_view r;
    try {
        r = vlat::io::safetensors_view::parse(w.serialize());
    } catch (const vlat::error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        finding("reader rejected the writer's output");
    }
    if (r.entries().size() != v.entries().size() || r.metadata() != v.metadata()) finding("round trip changed the tensor set or metadata");
    for (const auto& e : v.entries()) {
        if (!r.contains(e.name)) finding("round trip lost a tensor");
        const auto& f = r.entry(e.name);
        const auto a = v.data(e.name), b = r.data(e.name);
        if (f.dt != e.dt || !vlat::io::same_shape(f.shape, e.shape) || a.size() != b.size() || (a.size() && std::memcmp(a.data(), b.data(), a.size()) != 0))
            finding("round trip changed a tensor");
    }
}

void check_json(const std::uint8_t* data, std::size_t size) {
    const std::string_view text(reinterpret_cast<const char*>(data), size);
    std::string once;
    try {
        vlat::io::json::parse_options po;
        po.max_depth = 32;
        once = vlat::io::json::parse(text, po).dump();
    } catch (const vlat::error&) {
        return;
    }
    try {
        if (vlat::io::json::parse(once).dump() != once) finding("json dump is not a fixed point");
    } catch (const vlat::error&) {
        finding("json parser rejected its own output");
    }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    check_safetensors(data, size);
    check_json(data, size);
    return 0;
}
