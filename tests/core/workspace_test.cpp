#include <catch2/catch.hpp>

#include <cstdint>
#include <vector>

#include "vlat/core/workspace.hpp"

using Catch::Matchers::Contains;

TEST_CASE("workspace: a fixed arena fills exactly and then names the shortfall", "[core][errors]") {
    // Requests round up to 64 bytes, so four 64-byte requests fill 256 bytes exactly.
    vlat::workspace ws(256, vlat::workspace::growth::fixed);
    for (int i = 0; i < 4; ++i) REQUIRE_NOTHROW(ws.alloc<float>(16));
    CHECK(ws.used() == 256);
    REQUIRE_THROWS_WITH(ws.alloc<char>(1), Contains("requested 1 bytes with 0 of 256 bytes free"));
    // A failed request leaves the arena usable.
    ws.reset();
    CHECK(ws.used() == 0);
    CHECK_NOTHROW(ws.alloc<float>(64));
}

TEST_CASE("workspace: an empty fixed arena and an oversized element count raise vlat::error", "[core][errors]") {
    vlat::workspace empty(0, vlat::workspace::growth::fixed);
    REQUIRE_THROWS_WITH(empty.alloc<float>(1), Contains("requested 4 bytes") && Contains("of 0 bytes"));
    vlat::workspace ws;
    REQUIRE_THROWS_WITH(ws.alloc<double>(std::size_t(-1) / 4), Contains("overflows"));
}

TEST_CASE("workspace: growable allocations are aligned and never overlap across blocks", "[core]") {
    vlat::workspace ws(128);
    std::vector<std::pair<std::uint32_t*, std::size_t>> blocks;
    // Sizes that force several chained blocks; each allocation is filled with its own index and
    // checked afterwards, so any overlap would overwrite an earlier pattern.
    for (std::uint32_t i = 0; i < 40; ++i) {
        const std::size_t n = 1 + (i * 37) % 300;
        std::uint32_t* p = ws.alloc<std::uint32_t>(n);
        REQUIRE(reinterpret_cast<std::uintptr_t>(p) % vlat::alignment == 0);
        for (std::size_t k = 0; k < n; ++k) p[k] = i;
        blocks.emplace_back(p, n);
    }
    CHECK(ws.block_allocations() > 1);
    for (std::uint32_t i = 0; i < blocks.size(); ++i)
        for (std::size_t k = 0; k < blocks[i].second; ++k) REQUIRE(blocks[i].first[k] == i);
    // After the coalescing reset the same sequence fits in one block.
    ws.reset();
    const auto n_allocs = ws.block_allocations();
    for (std::uint32_t i = 0; i < 40; ++i) (void)ws.alloc<std::uint32_t>(1 + (i * 37) % 300);
    CHECK(ws.block_allocations() == n_allocs);
}

TEST_CASE("workspace: scopes release, markers are validated, empty matrices are valid", "[core][errors]") {
    vlat::workspace ws(4096, vlat::workspace::growth::fixed);
    (void)ws.alloc<float>(10);
    const std::size_t before = ws.used();
    {
        vlat::workspace_scope s(ws);
        auto m = ws.alloc_matrix<float, 7>(5);  // (5, 7)
        CHECK(m.rows() == 5);
        CHECK(m.ld() == 7);
        auto d = ws.alloc_dmatrix<float>(3, 9);
        CHECK(d.cols() == 9);
        CHECK(ws.used() > before);
    }
    CHECK(ws.used() == before);
    auto z = ws.alloc_matrix<float, 4>(0);
    CHECK(z.rows() == 0);
    CHECK(z.data() != nullptr);
    vlat::workspace::marker bad{3, 0};
    REQUIRE_THROWS_WITH(ws.reset(bad), Contains("marker block 3 of 1"));
}
