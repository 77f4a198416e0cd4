// vlat/io/file.hpp -- whole-file reads, read-only mappings and crash-safe (atomic) whole-file writes, POSIX.
//
// atomic_write_file(path, bytes) never leaves `path` half-written: the bytes go to a sibling
// temporary "<path>.tmp.<pid>.<n>" in the same directory (so rename(2) cannot cross file
// systems), which is fsync'ed and renamed over `path` (atomic replacement on POSIX); then the
// directory is fsync'ed so the new name itself survives a power loss. A process killed at any
// point leaves either the old file or the new one at `path`, at worst plus a stale temporary.
// The temporary is created with O_CREAT | O_EXCL | O_NOFOLLOW: a name that already exists (a
// planted symlink, another writer's file) is never opened, the next n is tried instead. The new
// file gets the permission bits of the file it replaces (0644 minus the umask for a new path).
// Each save first removes the stale temporaries of `path` left by dead processes: names
// "<path>.tmp.<pid>.<n>" whose pid no longer exists (kill(pid, 0) fails with ESRCH).
#pragma once

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstddef>
#include <cstring>
#include <functional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include "vlat/core/assert.hpp"

namespace vlat::io {

namespace detail {
// Opens a regular file for reading; returns the descriptor and sets `size`.
inline int open_regular_file(const std::string& path, std::size_t& size) {
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    VLAT_CHECK(fd >= 0, path << ": cannot open for reading: " << std::strerror(errno));
    struct stat st {};
    if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        const int e = errno;
        ::close(fd);
        VLAT_CHECK(false, path << ": not a regular file" << (e ? std::string(": ") + std::strerror(e) : std::string()));
    }
    size = static_cast<std::size_t>(st.st_size);
    return fd;
}
}  // namespace detail

inline std::vector<std::byte> read_file(const std::string& path) {
    std::size_t size = 0;
    const int fd = detail::open_regular_file(path, size);
    std::vector<std::byte> out(size);
    std::size_t got = 0;
    while (got < out.size()) {
        const ssize_t r = ::read(fd, out.data() + got, out.size() - got);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) {
            const int e = errno;
            ::close(fd);
            VLAT_CHECK(false, path << ": read failed at byte " << got << " of " << out.size() << ": "
                                   << (r == 0 ? "unexpected end of file" : std::strerror(e)));
        }
        got += static_cast<std::size_t>(r);
    }
    ::close(fd);
    return out;
}

// A read-only private mapping of a whole regular file; an empty file maps to an empty span.
// Pages are read on first touch, so only what is read counts in the resident set. The file must
// not be truncated while mapped (reading a page past the new end raises SIGBUS); vlat's own
// writers never truncate: they replace files by rename (atomic_write_file).
class mapped_file {
public:
    mapped_file() = default;
    static mapped_file open(const std::string& path) {
        mapped_file m;
        const int fd = detail::open_regular_file(path, m.size_);
        if (m.size_ > 0) {
            void* p = ::mmap(nullptr, m.size_, PROT_READ, MAP_PRIVATE, fd, 0);
            if (p == MAP_FAILED) {
                const int e = errno;
                ::close(fd);
                VLAT_CHECK(false, path << ": cannot map " << m.size_ << " bytes: " << std::strerror(e));
            }
            m.addr_ = p;
        }
        ::close(fd);  // the mapping keeps the file open
        return m;
    }
    mapped_file(mapped_file&& o) noexcept : addr_(std::exchange(o.addr_, nullptr)), size_(std::exchange(o.size_, 0)) {}
    mapped_file& operator=(mapped_file&& o) noexcept {
        if (this != &o) {
            unmap();
            addr_ = std::exchange(o.addr_, nullptr);
            size_ = std::exchange(o.size_, 0);
        }
        return *this;
    }
    mapped_file(const mapped_file&) = delete;
    mapped_file& operator=(const mapped_file&) = delete;
    ~mapped_file() { unmap(); }

    std::span<const std::byte> bytes() const noexcept { return {static_cast<const std::byte*>(addr_), size_}; }

private:
    void unmap() noexcept {
        if (addr_) ::munmap(addr_, size_);
        addr_ = nullptr;
        size_ = 0;
    }
    void* addr_ = nullptr;
    std::size_t size_ = 0;
};

struct atomic_write_options {
    std::size_t chunk_bytes = std::size_t(1) << 20;
    // Called after every chunk with (bytes written so far, total); lets callers report progress.
    std::function<void(std::size_t, std::size_t)> progress;
};

namespace detail {
inline std::string parent_directory(const std::string& path) {
    const auto slash = path.find_last_of('/');
    if (slash == std::string::npos) return ".";
    if (slash == 0) return "/";
    return path.substr(0, slash);
}

inline std::string file_name_of(const std::string& path) {
    const auto slash = path.find_last_of('/');
    return slash == std::string::npos ? path : path.substr(slash + 1);
}

// The pid of a temporary "<name>.tmp.<pid>.<n>" of `name`, or 0 when `entry` is not one.
inline pid_t temporary_pid(std::string_view entry, std::string_view name) noexcept {
    const std::string_view mark = ".tmp.";
    if (entry.size() <= name.size() + mark.size() || entry.substr(0, name.size()) != name ||
        entry.substr(name.size(), mark.size()) != mark)
        return 0;
    std::string_view rest = entry.substr(name.size() + mark.size());
    const auto dot = rest.find('.');
    if (dot == 0 || dot == std::string_view::npos || dot + 1 == rest.size() || dot > 9) return 0;
    long pid = 0;
    for (std::size_t i = 0; i < rest.size(); ++i) {
        if (i == dot) continue;
        if (rest[i] < '0' || rest[i] > '9') return 0;
        if (i < dot) pid = pid * 10 + (rest[i] - '0');
    }
    return static_cast<pid_t>(pid);
}

// Unlinks the temporaries of `path` whose writer process no longer exists. Best effort: an entry
// that cannot be removed is left alone.
inline void remove_stale_temporaries(const std::string& path) {
    const std::string dir = parent_directory(path), name = file_name_of(path);
    DIR* d = ::opendir(dir.c_str());
    if (!d) return;
    while (const dirent* e = ::readdir(d)) {
        const pid_t pid = temporary_pid(e->d_name, name);
        if (pid <= 0 || pid == ::getpid()) continue;
        if (::kill(pid, 0) != 0 && errno == ESRCH) (void)::unlinkat(::dirfd(d), e->d_name, 0);
    }
    ::closedir(d);
}
}  // namespace detail

inline void atomic_write_file(const std::string& path, std::span<const std::byte> bytes, const atomic_write_options& opt = {}) {
    VLAT_CHECK(!path.empty(), "atomic_write_file: empty path");
    VLAT_CHECK(opt.chunk_bytes > 0, "atomic_write_file: chunk_bytes must be > 0");
    detail::remove_stale_temporaries(path);
    struct stat old {};
    const bool replaces = ::stat(path.c_str(), &old) == 0 && S_ISREG(old.st_mode);
    // pid + a per-process counter: concurrent saves from several threads or processes to the
    // same path never share a temporary; O_EXCL skips a name that exists already.
    static std::atomic<unsigned long> counter{0};
    std::string tmp;
    int fd = -1;
    for (int attempt = 0; fd < 0; ++attempt) {
        tmp = path + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter.fetch_add(1));
        fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0644);
        VLAT_CHECK(fd >= 0 || (errno == EEXIST && attempt < 100000), tmp << ": cannot create temporary file: " << std::strerror(errno));
    }
    auto fail = [&](const char* what, std::size_t at) {
        const int e = errno;
        ::close(fd);
        ::unlink(tmp.c_str());
        VLAT_CHECK(false, tmp << ": " << what << " at byte " << at << " of " << bytes.size() << ": " << std::strerror(e));
    };
    if (replaces && ::fchmod(fd, old.st_mode & 07777) != 0) fail("fchmod failed", 0);
    std::size_t done = 0;
    while (done < bytes.size()) {
        const std::size_t want = std::min(opt.chunk_bytes, bytes.size() - done);
        const ssize_t w = ::write(fd, bytes.data() + done, want);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) fail("write failed", done);
        done += static_cast<std::size_t>(w);
        if (opt.progress) opt.progress(done, bytes.size());
    }
    if (::fsync(fd) != 0) fail("fsync failed", done);
    if (::close(fd) != 0) {
        const int e = errno;
        ::unlink(tmp.c_str());
        VLAT_CHECK(false, tmp << ": close failed: " << std::strerror(e));
    }
    if (::rename(tmp.c_str(), path.c_str()) != 0) {
        const int e = errno;
        ::unlink(tmp.c_str());
        VLAT_CHECK(false, "cannot rename " << tmp << " to " << path << ": " << std::strerror(e));
    }
    // Persist the directory entry; failure here leaves a complete file, so it is not an error
    // on file systems that refuse fsync on directories.
    const int dfd = ::open(detail::parent_directory(path).c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        (void)::fsync(dfd);
        ::close(dfd);
    }
}

}  // namespace vlat::io
