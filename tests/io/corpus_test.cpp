// The committed fuzz seed corpus doubles as a table of cases: every bad_* file is rejected and
// every ok_* file is accepted by the reader.
#include <catch2/catch.hpp>

#include <vector>

#include "support/corpus.hpp"
#include "vlat/io/safetensors.hpp"

TEST_CASE("fuzz corpus: bad_* rejected, ok_* accepted", "[io]") {
    const auto n = vlat::test::check_corpus("safetensors", [](std::vector<std::byte> b) { (void)vlat::io::safetensors_view::parse(std::move(b)); });
    CHECK(n.bad >= 45);  // every malformed case of the format reference (some in several variants)
    CHECK(n.ok >= 10);
}
