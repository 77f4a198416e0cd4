// Crash safety: a save killed with SIGKILL in the middle of writing never destroys the previous
// file. The child signals through a pipe after a fixed number of bytes and then blocks, so the
// kill always lands mid-write (deterministic, no sleeps; support/kill_child.hpp).
#include <catch2/catch.hpp>

#include <cstdio>
#include <string>
#include <vector>

#include <sys/stat.h>
#include <unistd.h>

#include "support/kill_child.hpp"
#include "vlat/core/param.hpp"
#include "vlat/io/params.hpp"

namespace {

struct big_model {
    vlat::dparam<float> w;
    template <class F>
    void visit_params(F&& f) { f("w", w); }
};

}  // namespace

TEST_CASE("atomic save: a writer killed mid-write leaves the old file loadable", "[io]") {
    const std::string path = "/tmp/vlat_io_atomic_" + std::to_string(::getpid()) + ".safetensors";
    big_model old_m;
    old_m.w.reshape({4, 4});
    for (std::size_t i = 0; i < old_m.w.size(); ++i) old_m.w.value[i] = float(i);
    vlat::io::save_params(path, old_m);

    // 8 MiB of parameters with the same name and a different shape: a successful save would
    // change what loads, so a surviving old file is visible.
    constexpr std::size_t rows = 2048, cols = 1024;
    constexpr std::size_t signal_after = std::size_t(1) << 20;
    const pid_t child = vlat::test::kill_mid_write(signal_after, [&](const vlat::io::atomic_write_options& opt) {
        big_model m;
        m.w.reshape({rows, cols});
        vlat::io::safetensors_writer w;
        vlat::io::detail::add_params(w, m);
        w.write(path, opt);
    });

    // The temporary holds the partial write; the target is untouched.
    const std::string tmp = vlat::test::child_temporary(path, child);
    REQUIRE(!tmp.empty());
    struct stat st {};
    REQUIRE(::stat(tmp.c_str(), &st) == 0);
    CHECK(std::size_t(st.st_size) >= signal_after);
    CHECK(std::size_t(st.st_size) < rows * cols * 4);
    CHECK_THROWS(vlat::io::safetensors_view::load(tmp));  // truncated: rejected, not misread
    std::remove(tmp.c_str());

    big_model loaded;
    loaded.w.reshape({4, 4});
    const auto r = vlat::io::load_params(path, loaded);
    CHECK(r.loaded.size() == 1);
    for (std::size_t i = 0; i < 16; ++i) CHECK(loaded.w.value[i] == float(i));

    // An uninterrupted save replaces the file.
    big_model big;
    big.w.reshape({8, 2});
    big.w.value[15] = 42.f;
    vlat::io::save_params(path, big);
    CHECK(vlat::io::safetensors_view::load(path).entry("w").shape == std::vector<std::size_t>{8, 2});
    CHECK(vlat::test::temporaries_left(path) == 0);  // a completed save leaves no temporary behind
    std::remove(path.c_str());
}
