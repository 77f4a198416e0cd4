// The committed fuzz seed corpus doubles as a table of cases: every bad_* file is rejected and
// every ok_* file is accepted by the reader.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "vlat/io/safetensors.hpp"

TEST_CASE("fuzz corpus: bad_* rejected, ok_* accepted", "[io]") {
    const std::filesystem::path dir = std::filesystem::path(VLAT_TEST_DATA_DIR) / ".." / ".." / "fuzz" / "corpus" / "safetensors";
    REQUIRE(std::filesystem::is_directory(dir));
    std::size_t bad = 0, ok = 0;
    for (const auto& e : std::filesystem::directory_iterator(dir)) {
        const std::string name = e.path().filename().string();
        const bool expect_ok = name.rfind("ok_", 0) == 0, expect_bad = name.rfind("bad_", 0) == 0;
        if (!expect_ok && !expect_bad) continue;
        std::ifstream in(e.path(), std::ios::binary);
        const std::vector<char> c((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        std::vector<std::byte> bytes(c.size());
        for (std::size_t i = 0; i < c.size(); ++i) bytes[i] = std::byte(c[i]);
        INFO(name);
        if (expect_ok) {
            CHECK_NOTHROW(vlat::io::safetensors_view::parse(bytes));
            ++ok;
        } else {
            CHECK_THROWS_AS(vlat::io::safetensors_view::parse(bytes), vlat::error);
            ++bad;
        }
    }
    CHECK(bad >= 45);  // every malformed case of the format reference (some in several variants)
    CHECK(ok >= 10);
}
