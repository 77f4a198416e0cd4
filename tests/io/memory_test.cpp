// Peak memory of parsing and loading, measured with getrusage in forked children: the child
// starts with its parent's resident set as its high-water mark, so the growth it reports is its
// own. Files are written by a separate child, so writing them does not raise the peak either.
#include <catch2/catch.hpp>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "vlat/core/param.hpp"
#include "vlat/io/params.hpp"
#include "vlat/io/safetensors.hpp"

namespace {

// AddressSanitizer's allocator (redzones, quarantine) and shadow memory inflate the resident set,
// so its builds run the loads but do not compare their memory with the bounds.
#if defined(__SANITIZE_ADDRESS__)
constexpr bool rss_is_the_program = false;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr bool rss_is_the_program = false;
#else
constexpr bool rss_is_the_program = true;
#endif
#else
constexpr bool rss_is_the_program = true;
#endif

// CHECK(grown <= bound), or a warning under AddressSanitizer.
void check_bound(long grown, long bound) {
    if (rss_is_the_program) {
        CHECK(grown <= bound);
    } else {
        WARN("AddressSanitizer build: peak RSS growth " << grown << " KiB not compared with the bound " << bound << " KiB");
    }
}

long peak_rss_kib() {
    rusage u{};
    ::getrusage(RUSAGE_SELF, &u);
    return u.ru_maxrss;  // KiB on Linux
}

// Runs setup() then measured() in a child; returns how far measured() raised the child's peak RSS
// (KiB), or -1 when the child failed.
template <class S, class M>
long child_peak_growth_kib(S&& setup, M&& measured) {
    int fds[2];
    REQUIRE(::pipe(fds) == 0);
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) {
        ::close(fds[0]);
        long grown = -1;
        try {
            setup();
            const long r0 = peak_rss_kib();
            measured();
            grown = peak_rss_kib() - r0;
        } catch (...) {
            grown = -1;
        }
        const ssize_t w = ::write(fds[1], &grown, sizeof grown);
        ::_exit(w == sizeof grown ? 0 : 1);
    }
    ::close(fds[1]);
    long grown = -1;
    const ssize_t r = ::read(fds[0], &grown, sizeof grown);
    ::close(fds[0]);
    int status = 0;
    REQUIRE(::waitpid(child, &status, 0) == child);
    REQUIRE(WIFEXITED(status));
    REQUIRE(WEXITSTATUS(status) == 0);
    REQUIRE(r == sizeof grown);
    return grown;
}

template <class F>
void in_child(F&& f) {
    REQUIRE(child_peak_growth_kib([] {}, f) >= 0);
}

std::string temp_path(const char* tag) {
    return std::string("/tmp/vlat_io_mem_") + tag + "_" + std::to_string(::getpid()) + ".safetensors";
}

std::string tensor_name(std::size_t i) { return "model.layers." + std::to_string(i) + ".self_attn.q_proj.weight"; }

// Many parameters of 2 x 3 floats, named like a checkpoint's.
struct many_model {
    std::vector<vlat::dparam<float>> p;
    explicit many_model(std::size_t n) {
        p.reserve(n);
        for (std::size_t i = 0; i < n; ++i) p.emplace_back(std::vector<std::size_t>{2, 3});
    }
    template <class F>
    void visit_params(F&& f) {
        for (std::size_t i = 0; i < p.size(); ++i) f(tensor_name(i), p[i]);
    }
};

// A few large parameters: 48 MiB in all.
struct big_model {
    vlat::dparam<float> a{std::vector<std::size_t>{2048, 4096}};
    vlat::dparam<float> b{std::vector<std::size_t>{1024, 4096}};
    template <class F>
    void visit_params(F&& f) {
        f("a", a);
        f("b", b);
    }
};

}  // namespace

TEST_CASE("safetensors: a header of 300k tensors parses in at most 4x its bytes", "[io]") {
    const std::string path = temp_path("many");
    in_child([&] {
        vlat::io::safetensors_writer w;
        const float v = 1.f;
        for (std::size_t i = 0; i < 300'000; ++i) w.add_raw(tensor_name(i), vlat::io::dtype::F32, {1}, &v, 4);
        w.write(path);
    });
    std::vector<std::byte> bytes;
    const long grown = child_peak_growth_kib([&] { bytes = vlat::io::read_file(path); },
                                             [&] {
                                                 const auto v = vlat::io::safetensors_view::parse(std::move(bytes));
                                                 if (v.header_bytes() != 31'433'344 || v.entries().size() != 300'000 || v.entry(tensor_name(123'456)).end - v.entry(tensor_name(123'456)).begin != 4)
                                                     throw vlat::error("wrong parse");
                                             });
    // The header of this file is ~31 MB (105 bytes a tensor). A tree-building parse took 13.3x.
    const long header_kib = long(31'433'344 / 1024);
    INFO("parse of a " << header_kib << " KiB header raised the peak RSS by " << grown << " KiB");
    REQUIRE(grown >= 0);
    check_bound(grown, 4 * header_kib);
    std::remove(path.c_str());
}

TEST_CASE("load_params: the peak RSS of a load is the file pages and no staging copy of F32 tensors", "[io]") {
    const std::string path = temp_path("big");
    in_child([&] {
        big_model m;
        for (std::size_t k = 0; k < m.a.size(); ++k) m.a.value[k] = float(k % 1000) * 0.5f;
        for (std::size_t k = 0; k < m.b.size(); ++k) m.b.value[k] = -float(k % 777);
        vlat::io::save_params(path, m);
    });
    const long file_kib = long((2048 + 1024) * 4096 * 4 / 1024);
    std::unique_ptr<big_model> m;
    const long grown = child_peak_growth_kib([&] { m = std::make_unique<big_model>(); },  // the model's pages are touched here
                                             [&] {
                                                 vlat::io::load_params(path, *m);
                                                 if (m->a.value[1999] != 999 * 0.5f || m->b.value[778] != -1.f) throw vlat::error("wrong values");
                                             });
    // Bound: the file plus 16 MiB (staging the 48 MiB model, as before, would exceed it).
    INFO("load of a " << file_kib << " KiB file raised the peak RSS by " << grown << " KiB");
    REQUIRE(grown >= 0);
    check_bound(grown, file_kib + 16 * 1024);

    // Loading 300,000 small tensors: the file's pages, the parsed header and the per-tensor
    // bookkeeping of the load (slot names, the report), within the file's size plus 5x its header.
    const std::string many = temp_path("many_load");
    in_child([&] {
        many_model mm(300'000);
        vlat::io::save_params(many, mm);
    });
    std::unique_ptr<many_model> mm;
    const long grown_many = child_peak_growth_kib([&] { mm = std::make_unique<many_model>(300'000); },
                                                  [&] { vlat::io::load_params(many, *mm); });
    struct stat st {};
    REQUIRE(::stat(many.c_str(), &st) == 0);
    const long many_kib = long(st.st_size / 1024), many_header_kib = long((st.st_size - 8 - 300'000 * 24) / 1024);
    INFO("load of 300,000 tensors (file " << many_kib << " KiB, header " << many_header_kib << " KiB) raised the peak RSS by "
                                          << grown_many << " KiB");
    REQUIRE(grown_many >= 0);
    // 152,512 KiB when ctest runs this case in its own process, up to ~169,000 KiB after the other
    // cases of the binary (a used heap); the old reader and staging load took 444,396 KiB.
    check_bound(grown_many, many_kib + 5 * many_header_kib);
    std::remove(path.c_str());
    std::remove(many.c_str());
}
