// The committed fuzz seed corpora double as tables of cases: every bad_* file must be rejected
// (a vlat::error) and every ok_* file accepted by `parse`, which takes the file's bytes.
#pragma once

#include <catch2/catch.hpp>

#include <cstddef>
#include <filesystem>
#include <string>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"

namespace vlat::test {

struct corpus_counts {
    std::size_t ok = 0, bad = 0;
};

// Checks every ok_* / bad_* seed of fuzz/corpus/<name>/ against its name; returns the counts.
template <class Parse>
corpus_counts check_corpus(const std::string& name, Parse&& parse) {
    const std::filesystem::path dir = std::filesystem::path(VLAT_TEST_DATA_DIR) / ".." / ".." / "fuzz" / "corpus" / name;
    REQUIRE(std::filesystem::is_directory(dir));
    corpus_counts n;
    for (const auto& e : std::filesystem::directory_iterator(dir)) {
        const std::string file = e.path().filename().string();
        const bool expect_ok = file.rfind("ok_", 0) == 0, expect_bad = file.rfind("bad_", 0) == 0;
        if (!expect_ok && !expect_bad) continue;
        INFO(file);
        std::vector<std::byte> bytes = io::read_file(e.path().string());
        if (expect_ok) {
            CHECK_NOTHROW(parse(std::move(bytes)));
            ++n.ok;
        } else {
            CHECK_THROWS_AS(parse(std::move(bytes)), vlat::error);
            ++n.bad;
        }
    }
    return n;
}

}  // namespace vlat::test
