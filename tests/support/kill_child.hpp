// tests/support/kill_child.hpp -- a writer killed with SIGKILL in the middle of writing.
//
// kill_mid_write(signal_after, write) forks a child that runs write(opt); opt writes in 256 KiB
// chunks and its progress callback, once signal_after bytes are written, tells the parent through
// a pipe and blocks. The parent then sends SIGKILL, so the kill always lands mid-write
// (deterministic, no sleeps), and checks that the child died of it.
#pragma once

#include <catch2/catch.hpp>

#include <csignal>
#include <cstddef>
#include <filesystem>
#include <string>

#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include "vlat/io/file.hpp"

namespace vlat::test {

// Returns the killed child's pid.
template <class Write>
pid_t kill_mid_write(std::size_t signal_after, Write&& write) {
    int fds[2];
    REQUIRE(::pipe(fds) == 0);
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) {
        ::close(fds[0]);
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
            write(opt);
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
    return child;
}

// The temporary "<path>.tmp.<child pid>.<n>" (io/file.hpp) a writer left; empty when none.
inline std::string child_temporary(const std::string& path, pid_t child) {
    std::string tmp;
    for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path()))
        if (e.path().string().rfind(path + ".tmp." + std::to_string(child) + ".", 0) == 0) tmp = e.path().string();
    return tmp;
}

// How many temporaries "<path>.tmp.*" are in path's directory.
inline std::size_t temporaries_left(const std::string& path) {
    std::size_t n = 0;
    for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path()))
        n += e.path().string().rfind(path + ".tmp.", 0) == 0;
    return n;
}

}  // namespace vlat::test
