// vlat/io/lock.hpp -- one writer per directory: an exclusive flock(2) on "<dir>/run.lock".
//
// dir_lock(dir, who) opens (creating) the lock file and takes flock(LOCK_EX | LOCK_NB) on it; the
// holder writes its pid into the file. A second holder -- another process, or another dir_lock in
// the same process (flock locks belong to the open file description) -- is refused at once with
// the holder's pid. The kernel releases the lock when the holder's descriptor closes, so a killed
// process never leaves the directory locked; the file itself stays (removing it would let two
// processes lock two different inodes of one name).
#pragma once

#include <cerrno>
#include <cstring>
#include <string>
#include <string_view>
#include <utility>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include "vlat/core/assert.hpp"

namespace vlat::io {

class dir_lock {
public:
    static constexpr std::string_view file_name = "run.lock";

    dir_lock() = default;  // holds nothing
    // Takes the lock on dir or throws "<who> <dir> is in use by another process (pid N holds the
    // lock on <dir>/run.lock)".
    explicit dir_lock(const std::string& dir, std::string_view who = "dir_lock:") : path_(dir + "/" + std::string(file_name)) {
        fd_ = ::open(path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC | O_NOFOLLOW, 0644);
        VLAT_CHECK(fd_ >= 0, who << " " << path_ << ": cannot open the lock file: " << std::strerror(errno));
        int r;
        do {
            r = ::flock(fd_, LOCK_EX | LOCK_NB);
        } while (r != 0 && errno == EINTR);
        if (r != 0) {
            const int e = errno;
            const std::string holder = e == EWOULDBLOCK ? read_holder() : std::string();
            ::close(fd_);
            fd_ = -1;
            VLAT_CHECK(e != EWOULDBLOCK, who << " " << dir << " is in use by another process (pid "
                                             << (holder.empty() ? std::string("unknown") : holder) << " holds the lock on " << path_ << ")");
            VLAT_CHECK(false, who << " " << path_ << ": flock failed: " << std::strerror(e));
        }
        const std::string pid = std::to_string(::getpid()) + "\n";
        // The pid is for the refusal message only; the flock is the lock.
        if (::ftruncate(fd_, 0) == 0) (void)!::pwrite(fd_, pid.data(), pid.size(), 0);
    }
    dir_lock(const dir_lock&) = delete;
    dir_lock& operator=(const dir_lock&) = delete;
    dir_lock(dir_lock&& o) noexcept : fd_(std::exchange(o.fd_, -1)), path_(std::move(o.path_)) {}
    dir_lock& operator=(dir_lock&& o) noexcept {
        if (this != &o) {
            release();
            fd_ = std::exchange(o.fd_, -1);
            path_ = std::move(o.path_);
        }
        return *this;
    }
    ~dir_lock() { release(); }

    bool held() const noexcept { return fd_ >= 0; }
    const std::string& path() const noexcept { return path_; }
    void release() noexcept {
        if (fd_ >= 0) ::close(fd_);  // closing the descriptor drops the flock
        fd_ = -1;
    }

private:
    // The holder's pid as written in the file ("" when unreadable or not yet written).
    std::string read_holder() const {
        char buf[32] = {};
        const ssize_t n = ::pread(fd_, buf, sizeof buf - 1, 0);
        std::string s;
        for (ssize_t i = 0; i < n && buf[i] >= '0' && buf[i] <= '9'; ++i) s.push_back(buf[i]);
        return s;
    }

    int fd_ = -1;
    std::string path_;
};

}  // namespace vlat::io
