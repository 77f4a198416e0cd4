// Crash safety: a save killed with SIGKILL in the middle of writing never destroys the previous
// file. The child signals through a pipe after a fixed number of bytes and then blocks, so the
// kill always lands mid-write (deterministic, no sleeps).
#include <catch2/catch.hpp>

#include <csignal>
#include <filesystem>
#include <cstdio>
#include <string>
#include <vector>

#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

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
    int fds[2];
    REQUIRE(::pipe(fds) == 0);
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) {
        ::close(fds[0]);
        big_model m;
        m.w.reshape({rows, cols});
        vlat::io::safetensors_writer w;
        vlat::io::detail::add_params(w, m);
        vlat::io::atomic_write_options opt;
        opt.chunk_bytes = std::size_t(1) << 18;
        bool told = false;
        opt.progress = [&](std::size_t done, std::size_t) {
            if (!told && done >= signal_after) {
                told = true;
                const char c = 'k';
                (void)::write(fds[1], &c, 1);
                for (;;) ::pause();  // wait for SIGKILL with the file half-written
            }
        };
        try {
            w.write(path, opt);
        } catch (...) {
        }
        ::_exit(3);  // reaching here means the kill did not happen mid-write
    }
    ::close(fds[1]);
    char c = 0;
    REQUIRE(::read(fds[0], &c, 1) == 1);
    ::close(fds[0]);
    REQUIRE(::kill(child, SIGKILL) == 0);
    int status = 0;
    REQUIRE(::waitpid(child, &status, 0) == child);
    CHECK(WIFSIGNALED(status));
    CHECK(WTERMSIG(status) == SIGKILL);

    // The temporary holds the partial write; the target is untouched.
    // The child's temporary is "<path>.tmp.<child pid>.<n>" (io/file.hpp).
    std::string tmp;
    for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path()))
        if (e.path().string().rfind(path + ".tmp." + std::to_string(child) + ".", 0) == 0) tmp = e.path().string();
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
    std::size_t leftovers = 0;  // a completed save leaves no temporary behind
    for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path()))
        leftovers += e.path().string().rfind(path + ".tmp.", 0) == 0;
    CHECK(leftovers == 0);
    std::remove(path.c_str());
}
