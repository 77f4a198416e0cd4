// Crash safety: a save killed with SIGKILL in the middle of writing never destroys the previous
// file. The child signals through a pipe after a fixed number of bytes and then blocks, so the
// kill always lands mid-write (deterministic, no sleeps; support/kill_child.hpp).
#include <catch2/catch.hpp>

#include <cstdio>
#include <span>
#include <string>
#include <vector>

#include <sys/stat.h>
#include <sys/wait.h>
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
    CHECK(vlat::io::safetensors_view::load(path).entry("w").shape_vector() == std::vector<std::size_t>{8, 2});
    CHECK(vlat::test::temporaries_left(path) == 0);  // a completed save leaves no temporary behind
    std::remove(path.c_str());
}

namespace {

std::string slurp(const std::string& path) {
    const auto b = vlat::io::read_file(path);
    return std::string(reinterpret_cast<const char*>(b.data()), b.size());
}

void put(const std::string& path, const std::string& text) {
    vlat::io::atomic_write_file(path, std::as_bytes(std::span<const char>(text.data(), text.size())));
}

}  // namespace

TEST_CASE("atomic_write_file: the replaced file's permission bits are kept", "[io]") {
    const std::string path = "/tmp/vlat_io_mode_" + std::to_string(::getpid());
    put(path, "old");
    for (const mode_t mode : {mode_t(0600), mode_t(0640), mode_t(0604)}) {
        REQUIRE(::chmod(path.c_str(), mode) == 0);
        put(path, "new");
        struct stat st {};
        REQUIRE(::stat(path.c_str(), &st) == 0);
        CHECK((st.st_mode & 07777) == mode);
        CHECK(slurp(path) == "new");
    }
    std::remove(path.c_str());
}

TEST_CASE("atomic_write_file: a planted symlink at a temporary name is never written through", "[io]") {
    const std::string path = "/tmp/vlat_io_planted_" + std::to_string(::getpid());
    const std::string victim = path + ".victim";
    put(victim, "precious");
    put(path, "old");
    // Symlinks at the next temporary names this process would use (its counter is small: ctest
    // runs each test case in its own process).
    std::vector<std::string> planted;
    for (int n = 0; n < 1024; ++n) {
        planted.push_back(path + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(n));
        ::unlink(planted.back().c_str());
        REQUIRE(::symlink(victim.c_str(), planted.back().c_str()) == 0);
    }
    put(path, "new");
    CHECK(slurp(victim) == "precious");
    struct stat st {};
    REQUIRE(::lstat(path.c_str(), &st) == 0);
    CHECK(S_ISREG(st.st_mode));
    CHECK(slurp(path) == "new");
    std::size_t left = 0;
    for (const auto& p : planted) left += ::lstat(p.c_str(), &st) == 0 && S_ISLNK(st.st_mode);
    CHECK(left == planted.size());  // a live process's names are not touched
    for (const auto& p : planted) ::unlink(p.c_str());
    std::remove(path.c_str());
    std::remove(victim.c_str());
}

TEST_CASE("atomic_write_file: stale temporaries of dead processes are removed on the next save", "[io]") {
    const std::string path = "/tmp/vlat_io_stale_" + std::to_string(::getpid()) + ".safetensors";
    // A pid that is certainly dead: a child that exited and was reaped.
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) ::_exit(0);
    int status = 0;
    REQUIRE(::waitpid(child, &status, 0) == child);
    const std::string dead = path + ".tmp." + std::to_string(child) + ".3";
    const std::string live = path + ".tmp." + std::to_string(::getppid()) + ".0";  // our parent is alive
    const std::string other = path + ".other.tmp." + std::to_string(child) + ".3";   // not a temporary of path
    for (const auto& p : {dead, live, other}) put(p, "partial");
    put(path, "saved");
    struct stat st {};
    CHECK(::stat(dead.c_str(), &st) != 0);
    CHECK(::stat(live.c_str(), &st) == 0);
    CHECK(::stat(other.c_str(), &st) == 0);
    CHECK(slurp(path) == "saved");
    for (const auto& p : {dead, live, other, path}) std::remove(p.c_str());
}

TEST_CASE("atomic_write_file: temporary names are parsed strictly", "[io]") {
    using vlat::io::detail::temporary_pid;
    CHECK(temporary_pid("a.safetensors.tmp.123.4", "a.safetensors") == 123);
    CHECK(temporary_pid("a.safetensors.tmp.123.", "a.safetensors") == 0);
    CHECK(temporary_pid("a.safetensors.tmp..4", "a.safetensors") == 0);
    CHECK(temporary_pid("a.safetensors.tmp.12x.4", "a.safetensors") == 0);
    CHECK(temporary_pid("a.safetensors.tmp.12.4.5", "a.safetensors") == 0);
    CHECK(temporary_pid("b.safetensors.tmp.123.4", "a.safetensors") == 0);
    CHECK(temporary_pid("a.safetensors", "a.safetensors") == 0);
}
