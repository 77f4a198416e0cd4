// libFuzzer target for the demonstration dataset reader (sim/dataset.hpp: parse_dataset, its
// header JSON parser, the offset and consistency checks).
//
// Properties, checked on every input (abort = finding):
//   * parsing never crashes or trips ASan/UBSan; it returns or throws vlat::error;
//   * an accepted file re-serialises (serialize_dataset) into bytes that parse to the same
//     episodes (bitwise: NaN payloads included), and serialising those again gives the same bytes.
// Build with clang++ -fsanitize=fuzzer,address,undefined, or with replay_main.cpp for a plain
// executable that runs a corpus (tests/sim/extra.cmake wires both).
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "vlat/sim/dataset.hpp"

namespace {

[[noreturn]] void finding(const char* what) {
    std::fprintf(stderr, "fuzz_dataset: property violated: %s\n", what);
    std::abort();
}

template <class T>
bool same_bits(const std::vector<T>& a, const std::vector<T>& b) {
    return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0);
}

bool same_frames(const std::vector<vlat::sim::rgb_image>& a, const std::vector<vlat::sim::rgb_image>& b) {
    if (a.size() != b.size()) return false;
    for (std::size_t i = 0; i < a.size(); ++i)
        if (a[i].width != b[i].width || a[i].height != b[i].height || a[i].pixels != b[i].pixels) return false;
    return true;
}

bool same(const vlat::sim::dataset& a, const vlat::sim::dataset& b) {
    if (a.episodes.size() != b.episodes.size()) return false;
    for (std::size_t e = 0; e < a.episodes.size(); ++e) {
        const auto& x = a.episodes[e];
        const auto& y = b.episodes[e];
        if (x.suite != y.suite || x.task != y.task || x.init_id != y.init_id || x.success != y.success || x.language != y.language)
            return false;
        if (!same_bits(x.actions, y.actions) || !same_bits(x.proprio, y.proprio)) return false;
        // A file may declare images for a dataset of zero steps; there are no frames to keep.
        if (!same_frames(x.agentview, y.agentview) || !same_frames(x.wrist, y.wrist)) return false;
    }
    return true;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    const std::vector<std::uint8_t> bytes(data, data + size);
    vlat::sim::dataset d;
    try {
        d = vlat::sim::parse_dataset(bytes);
    } catch (const vlat::error&) {
        return 0;
    }
    std::vector<std::uint8_t> once;
    try {
        once = vlat::sim::serialize_dataset(d);
    } catch (const vlat::error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        finding("the writer rejected a dataset the reader accepted");
    }
    vlat::sim::dataset r;
    try {
        r = vlat::sim::parse_dataset(once);
    } catch (const vlat::error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        finding("the reader rejected the writer's output");
    }
    if (!same(d, r)) finding("round trip changed the episodes");
    if (vlat::sim::serialize_dataset(r) != once) finding("serialisation is not a fixed point");
    return 0;
}
