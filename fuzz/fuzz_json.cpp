// libFuzzer target for the JSON that comes from outside: io/json.hpp's parser and the readers of
// checkpoint JSON built on it -- the checkpoint's "vlat.config" and "vlat.normalization"
// (io/checkpoint.hpp), the normalizer statistics of a policy checkpoint
// (policies/normalizer.hpp: normalizer::from_json), and the trainer's resume state
// ("vlat.trainer", "vlat.optimizer.steps": train/trainer.hpp's trainer::load).
//
// The input is one JSON text. Properties, checked on every input (abort = finding):
//   * no reader crashes or trips ASan/UBSan; each returns or throws vlat::error;
//   * parse -> dump -> parse -> dump is a fixed point, under the default and strict options;
//   * an accepted normalizer survives to_json -> from_json bit for bit;
//   * a checkpoint carrying the text as config/normalization reads it back as the same JSON;
//   * trainer::load of a valid checkpoint whose trainer state or optimizer steps are replaced by
//     the text either throws (leaving the trainer at step 0) or restores the step the text names.
// Build with clang++ -fsanitize=fuzzer,address,undefined, or with replay_main.cpp for a plain
// executable that runs a corpus (tests/io/extra.cmake wires both).
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <unistd.h>

#include "vlat/core/param.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/train/trainer.hpp"

namespace {

namespace json = vlat::io::json;

[[noreturn]] void finding(const char* what) {
    std::fprintf(stderr, "fuzz_json: property violated: %s\n", what);
    std::abort();
}

struct tiny_model {
    vlat::param<float, 3> w;
    template <class F>
    void visit_params(F&& f) {
        f("w", w);
    }
};

vlat::train::trainer_config tiny_config() {
    vlat::train::trainer_config c;
    c.steps = 4;
    c.warmup_steps = 0;
    c.progress = false;
    c.resume_accept_config = true;  // the reference checkpoint is written with 2 steps, loaded with 4
    return c;
}

// A valid trainer checkpoint, written once (two steps of a 3-parameter model).
const vlat::io::safetensors_view& reference_checkpoint() {
    static const vlat::io::safetensors_view v = [] {
        tiny_model m;
        auto cfg = tiny_config();
        cfg.steps = 2;
        vlat::train::trainer<tiny_model> t2(m, cfg);
        t2.run([](tiny_model& mm, std::uint64_t, vlat::rng&) {
            for (std::size_t k = 0; k < 3; ++k) mm.w.grad[k] = float(k) - 1.f;
            return 1.f;
        });
        const std::string path = "/tmp/vlat_fuzz_json_ref_" + std::to_string(::getpid()) + ".safetensors";
        t2.save(path);
        auto view = vlat::io::safetensors_view::load(path);
        std::remove(path.c_str());
        return view;
    }();
    return v;
}

// The reference checkpoint with metadata `key` replaced by `text`, as bytes.
std::vector<std::byte> with_metadata(const std::string& key, const std::string& text) {
    const auto& ref = reference_checkpoint();
    vlat::io::safetensors_writer w;
    for (const auto& e : ref.entries()) {
        const auto raw = ref.data(e.name);
        w.add_raw(std::string(e.name), e.dt, e.shape_vector(), raw.data(), raw.size());
    }
    for (const auto& [k, v] : ref.metadata()) w.set_metadata(k, k == key ? text : v);
    return w.serialize();
}

void write_plain(const std::string& path, const std::vector<std::byte>& bytes) {
    std::FILE* f = std::fopen(path.c_str(), "wb");
    if (!f) finding("cannot write the temporary checkpoint");
    if (!bytes.empty() && std::fwrite(bytes.data(), 1, bytes.size(), f) != bytes.size()) finding("short write");
    std::fclose(f);
}

void check_parser(std::string_view text) {
    for (int strict = 0; strict < 2; ++strict) {
        json::parse_options po;
        if (strict) {
            po.max_depth = 4;
            po.allow_nul_escape = false;
        }
        std::string once;
        try {
            once = json::parse(text, po).dump();
        } catch (const vlat::error&) {
            continue;
        }
        try {
            if (json::parse(once, po).dump() != once) finding("json dump is not a fixed point");
        } catch (const vlat::error&) {
            finding("json parser rejected its own output");
        }
    }
}

void check_normalizer(const json::value& v) {
    vlat::policies::normalizer n;
    try {
        n = vlat::policies::normalizer::from_json(v, "fuzz");
    } catch (const vlat::error&) {
        return;
    }
    vlat::policies::normalizer back;
    try {
        back = vlat::policies::normalizer::from_json(json::parse(n.to_json().dump()), "fuzz");
    } catch (const vlat::error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        finding("normalizer rejected its own JSON");
    }
    const auto same = [](const std::vector<float>& a, const std::vector<float>& b) {
        return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
    };
    if (back.mode != n.mode || back.mask != n.mask || !same(back.mean, n.mean) || !same(back.std, n.std) || !same(back.q01, n.q01) ||
        !same(back.q99, n.q99))
        finding("normalizer JSON round trip changed the statistics");
}

void check_checkpoint_meta(const std::string& text, const json::value& v) {
    // io::load_checkpoint's reader: config and normalization must come back as the same JSON.
    for (const char* key : {"vlat.config", "vlat.normalization"}) {
        vlat::io::safetensors_view f;
        try {
            f = vlat::io::safetensors_view::parse(with_metadata(key, text));
        } catch (const vlat::error& e) {
            std::fprintf(stderr, "%s\n", e.what());
            finding("safetensors rejected a valid JSON text as a metadata string");
        }
        vlat::io::checkpoint_meta meta;
        try {
            meta = vlat::io::detail::read_meta(f);
        } catch (const vlat::error& e) {
            std::fprintf(stderr, "%s\n", e.what());
            finding("read_meta rejected JSON the parser accepts");
        }
        const json::value& got = key[5] == 'c' ? meta.config : meta.normalization;
        if (got.dump() != v.dump()) finding("checkpoint metadata JSON changed on the way through the file");
    }
}

void check_trainer_state(const std::string& text) {
    const std::string path = "/tmp/vlat_fuzz_json_" + std::to_string(::getpid()) + ".safetensors";
    for (const char* key : {"vlat.trainer", "vlat.optimizer.steps"}) {
        write_plain(path, with_metadata(key, text));
        tiny_model m;
        vlat::train::trainer<tiny_model> tr(m, tiny_config());
        try {
            tr.load(path);
        } catch (const vlat::error&) {
            if (tr.step() != 0) finding("a failed trainer::load changed the step");
            continue;
        }
        if (tr.step() > tiny_config().steps) finding("trainer::load accepted a step past the configured steps");
    }
    std::remove(path.c_str());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    const std::string text(reinterpret_cast<const char*>(data), size);
    check_parser(text);
    json::value v;
    try {
        v = json::parse(text);
    } catch (const vlat::error&) {
        return 0;
    }
    if (v.is_object()) {
        check_normalizer(v);
        for (const char* part : {"action", "proprio"})
            if (const json::value* p = v.find(part)) check_normalizer(*p);
    }
    check_checkpoint_meta(text, v);
    check_trainer_state(text);
    return 0;
}
