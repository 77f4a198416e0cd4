// dir_lock: one holder per directory; two locks in one process conflict (flock locks belong to the
// open file description), the refusal names the holder's pid, and the kernel releases the lock of
// a process killed with SIGKILL.
#include <catch2/catch.hpp>

#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>
#include <system_error>

#include <sys/wait.h>
#include <unistd.h>

#include "vlat/io/lock.hpp"

using Catch::Contains;

namespace {

struct temp_dir {
    std::string path;
    temp_dir() {
        std::string t = (std::filesystem::temp_directory_path() / "vlat_lock_XXXXXX").string();
        REQUIRE(::mkdtemp(t.data()) != nullptr);
        path = t;
    }
    ~temp_dir() {
        std::error_code ec;
        std::filesystem::remove_all(path, ec);
    }
};

}  // namespace

TEST_CASE("dir_lock: a second lock on the same directory is refused naming the holder", "[io]") {
    temp_dir dir;
    std::optional<vlat::io::dir_lock> first;
    first.emplace(dir.path, "run:");
    CHECK(first->held());
    CHECK(first->path() == dir.path + "/run.lock");
    REQUIRE_THROWS_WITH(vlat::io::dir_lock(dir.path, "run:"),
                        Contains("run: " + dir.path + " is in use by another process (pid " + std::to_string(::getpid()) +
                                 " holds the lock on " + dir.path + "/run.lock)"));
    vlat::io::dir_lock moved = std::move(*first);
    CHECK(moved.held());
    CHECK_FALSE(first->held());
    first.reset();
    CHECK_THROWS_AS(vlat::io::dir_lock(dir.path), vlat::error);  // the moved-to object still holds it
    moved.release();
    CHECK_NOTHROW(vlat::io::dir_lock(dir.path));
}

TEST_CASE("dir_lock: the lock of a killed process is released by the kernel", "[io]") {
    temp_dir dir;
    int fds[2];
    REQUIRE(::pipe(fds) == 0);
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) {
        ::close(fds[0]);
        try {
            vlat::io::dir_lock held(dir.path);
            const char c = 'k';
            (void)!::write(fds[1], &c, 1);
            for (;;) ::pause();  // hold the lock until SIGKILL
        } catch (...) {
        }
        ::_exit(3);
    }
    ::close(fds[1]);
    char c = 0;
    REQUIRE(::read(fds[0], &c, 1) == 1);
    ::close(fds[0]);
    CHECK_THROWS_WITH(vlat::io::dir_lock(dir.path), Contains("(pid " + std::to_string(child) + " holds the lock on"));
    REQUIRE(::kill(child, SIGKILL) == 0);
    int status = 0;
    REQUIRE(::waitpid(child, &status, 0) == child);
    REQUIRE(WIFSIGNALED(status));
    CHECK_NOTHROW(vlat::io::dir_lock(dir.path));
}
