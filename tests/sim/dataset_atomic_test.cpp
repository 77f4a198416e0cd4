// Crash safety of save_dataset: a writer killed with SIGKILL in the middle of writing leaves the
// previous dataset file loadable and bitwise unchanged. As in tests/io/atomic_test.cpp, the child
// signals through a pipe after a fixed number of bytes and then blocks, so the kill always lands
// mid-write (deterministic, no sleeps; support/kill_child.hpp).
#include <catch2/catch.hpp>

#include <cstdint>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include <sys/stat.h>
#include <unistd.h>

#include "support/kill_child.hpp"
#include "vlat/sim/dataset.hpp"

using namespace vlat::sim;

namespace {

// E episodes of T steps; images of side px when px > 0. Values depend on `salt`.
dataset synthetic(int episodes, int steps, int px, int salt) {
    dataset d;
    for (int e = 0; e < episodes; ++e) {
        episode_record ep;
        ep.suite = e % 4;
        ep.task = e + salt;
        ep.init_id = 50 + e;
        ep.success = e % 2 == 0;
        ep.language = "put the bowl on the plate " + std::to_string(e + salt);
        for (int t = 0; t < steps; ++t) {
            action a{};
            for (int k = 0; k < 7; ++k) a[std::size_t(k)] = float(salt + e * 1000 + t * 7 + k) * 0.001f;
            ep.actions.push_back(a);
            std::array<float, 8> p{};
            for (int k = 0; k < 8; ++k) p[std::size_t(k)] = float(salt - t - k);
            ep.proprio.push_back(p);
            if (px > 0) {
                for (int c = 0; c < 2; ++c) {
                    rgb_image im;
                    im.width = im.height = px;
                    im.pixels.resize(std::size_t(px) * std::size_t(px) * 3);
                    for (std::size_t i = 0; i < im.pixels.size(); ++i) im.pixels[i] = std::uint8_t(i * 31 + std::size_t(t + c + salt));
                    (c == 0 ? ep.agentview : ep.wrist).push_back(std::move(im));
                }
            }
        }
        d.episodes.push_back(std::move(ep));
    }
    return d;
}

std::vector<std::uint8_t> read_all(const std::string& p) {
    std::ifstream f(p, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}

}  // namespace

TEST_CASE("dataset: a save killed mid-write leaves the previous file loadable and bitwise unchanged", "[sim][dataset]") {
    const std::string path = "/tmp/vlat_sim_dataset_atomic_" + std::to_string(::getpid()) + ".safetensors";
    const dataset old_d = synthetic(3, 5, 8, 1);
    save_dataset(old_d, path);
    const std::vector<std::uint8_t> old_bytes = read_all(path);
    REQUIRE(old_bytes == serialize_dataset(old_d));

    // About 7 MiB of new episodes (2 x 300 frames of 64 x 64 x 3 bytes per camera): a completed
    // save would change what loads, so a surviving old file is visible.
    const dataset new_d = synthetic(2, 300, 64, 2);
    const std::size_t new_size = serialize_dataset(new_d).size();
    constexpr std::size_t signal_after = std::size_t(1) << 20;
    REQUIRE(new_size > 4 * signal_after);
    const pid_t child = vlat::test::kill_mid_write(
        signal_after, [&](const vlat::io::atomic_write_options& opt) { save_dataset(new_d, path, opt); });

    // The child's partial temporary "<path>.tmp.<child pid>.<n>" (io/file.hpp) is rejected by the
    // reader; the target is byte for byte the old file and loads to the old episodes.
    const std::string tmp = vlat::test::child_temporary(path, child);
    REQUIRE(!tmp.empty());
    struct stat st {};
    REQUIRE(::stat(tmp.c_str(), &st) == 0);
    CHECK(std::size_t(st.st_size) >= signal_after);
    CHECK(std::size_t(st.st_size) < new_size);
    CHECK_THROWS_WITH(load_dataset(tmp), Catch::Contains("load_dataset"));
    std::remove(tmp.c_str());

    CHECK(read_all(path) == old_bytes);
    const dataset back = load_dataset(path);
    REQUIRE(back.episodes.size() == old_d.episodes.size());
    for (std::size_t e = 0; e < back.episodes.size(); ++e) {
        CHECK(back.episodes[e].language == old_d.episodes[e].language);
        CHECK(back.episodes[e].actions == old_d.episodes[e].actions);
        CHECK(back.episodes[e].proprio == old_d.episodes[e].proprio);
        REQUIRE(back.episodes[e].agentview.size() == old_d.episodes[e].agentview.size());
        CHECK(back.episodes[e].agentview.back().pixels == old_d.episodes[e].agentview.back().pixels);
    }

    // An uninterrupted save replaces the file and leaves no temporary behind.
    save_dataset(new_d, path);
    CHECK(load_dataset(path).episodes.size() == 2);
    CHECK(vlat::test::temporaries_left(path) == 0);
    std::remove(path.c_str());
}

TEST_CASE("dataset: images round-trip when the first episode has no steps", "[sim][dataset]") {
    dataset d = synthetic(3, 2, 8, 5);
    d.episodes[0].actions.clear();
    d.episodes[0].proprio.clear();
    d.episodes[0].agentview.clear();
    d.episodes[0].wrist.clear();
    const dataset back = parse_dataset(serialize_dataset(d));
    REQUIRE(back.episodes.size() == 3);
    CHECK(back.episodes[0].actions.empty());
    REQUIRE(back.episodes[1].agentview.size() == 2);
    CHECK(back.episodes[1].agentview[1].pixels == d.episodes[1].agentview[1].pixels);
    CHECK(back.episodes[2].wrist[0].pixels == d.episodes[2].wrist[0].pixels);
}
