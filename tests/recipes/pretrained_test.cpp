// The pretrained mini-VLM cache: key, reuse, and rejection of stale, corrupt and truncated files.
#include <catch2/catch.hpp>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "vlat/policies/presets.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/pretrained.hpp"

using namespace vlat;
namespace fs = std::filesystem;

namespace {

// A few steps on one init state per task: enough to produce and check a cache file.
recipes::mini_vlm_recipe tiny_recipe() {
    recipes::mini_vlm_recipe r;
    r.steps = 20;
    r.batch = 4;
    r.train_inits = 1;
    r.mid_states = 0;
    r.heldout_inits = 1;
    return r;
}

fs::path fresh_dir(const std::string& name) {
    const fs::path d = fs::temp_directory_path() / ("vlat_pretrained_test_" + name);
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

std::vector<char> read_bytes(const fs::path& p) {
    std::ifstream f(p, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}
void write_bytes(const fs::path& p, const std::vector<char>& b) {
    std::ofstream f(p, std::ios::binary | std::ios::trunc);
    f.write(b.data(), std::streamsize(b.size()));
}

}  // namespace

TEST_CASE("mini_vlm_key: 16 hex digits, a function of every recipe field") {
    const auto tok = policies::world_tokenizer();
    const recipes::mini_vlm_recipe base;
    const std::string k = recipes::mini_vlm_key(base, tok);
    CHECK(k.size() == 16);
    CHECK(k.find_first_not_of("0123456789abcdef") == std::string::npos);
    CHECK(recipes::mini_vlm_key(base, tok) == k);
    std::set<std::string> keys{k};
    auto with = [&](auto edit) {
        recipes::mini_vlm_recipe r = base;
        edit(r);
        keys.insert(recipes::mini_vlm_key(r, tok));
    };
    with([](auto& r) { r.steps += 1; });
    with([](auto& r) { r.batch += 1; });
    with([](auto& r) { r.lr *= 2; });
    with([](auto& r) { r.seed += 1; });
    with([](auto& r) { r.train_inits += 1; });
    with([](auto& r) { r.mid_states += 1; });
    with([](auto& r) { r.heldout_inits += 1; });
    CHECK(keys.size() == 8);
    // Another vocabulary is another key.
    const auto other = policies::word_tokenizer::from_string(tok.to_string() + "zebra\n");
    CHECK(recipes::mini_vlm_key(base, other) != k);
    CHECK_THROWS_WITH(recipes::mini_vlm_recipe{.steps = 5}.validate(), Catch::Contains("mini_vlm_recipe"));
}

TEST_CASE("pretrained_mini_vlm: pretrains once, reuses the file, rejects a corrupt, truncated or stale one by name") {
    const fs::path dir = fresh_dir("cache");
    const auto rec = tiny_recipe();
    std::vector<std::string> log;
    const auto say = [&](const std::string& s) { log.push_back(s); };

    const auto first = recipes::pretrained_mini_vlm(dir.string(), rec, say);
    REQUIRE(first.built);
    const std::string path = recipes::mini_vlm_cache_path(dir.string(), rec);
    CHECK(first.path == path);
    REQUIRE(fs::exists(path));
    const std::string fp = recipes::weights_fingerprint(first.pre.model);
    CHECK(first.scores.questions > 0);

    // A valid file is read, not retrained, with the scores it was stored with.
    log.clear();
    const auto hit = recipes::pretrained_mini_vlm(dir.string(), rec, say);
    CHECK_FALSE(hit.built);
    CHECK(hit.rejected.empty());
    CHECK(recipes::weights_fingerprint(hit.pre.model) == fp);
    CHECK(hit.scores.heldout_all == Approx(first.scores.heldout_all).margin(1e-6));
    REQUIRE(log.size() == 1);
    CHECK_THAT(log[0], Catch::Contains("(cached)"));

    const std::vector<char> good = read_bytes(path);
    auto expect_rebuilt = [&](const std::string& why) {
        log.clear();
        const auto again = recipes::pretrained_mini_vlm(dir.string(), rec, say);
        CHECK(again.built);
        CHECK_THAT(again.rejected, Catch::Contains(path) && Catch::Contains(why));
        REQUIRE_FALSE(log.empty());
        CHECK_THAT(log.front(), Catch::Contains("rejected the cache file") && Catch::Contains(path));
        // The rebuilt file is valid and the same pretraining (deterministic from the seed).
        CHECK(recipes::weights_fingerprint(again.pre.model) == fp);
        CHECK(read_bytes(path) == good);
    };

    // Each damage in turn (one pretraining per case, no SECTIONs re-running the first one).
    {
        INFO("a flipped bit in the tensor data");
        std::vector<char> bad = good;
        bad[bad.size() - 5] = char(bad[bad.size() - 5] ^ 0x10);
        write_bytes(path, bad);
        expect_rebuilt("corrupt");
    }
    {
        INFO("a truncated file");
        write_bytes(path, std::vector<char>(good.begin(), good.begin() + std::ptrdiff_t(good.size() / 2)));
        expect_rebuilt("truncated");
    }
    {
        INFO("a file of another recipe under this name (stale)");
        recipes::mini_vlm_recipe other = rec;
        other.seed = rec.seed + 1;
        const auto o = recipes::pretrained_mini_vlm(dir.string(), other);
        fs::copy_file(o.path, path, fs::copy_options::overwrite_existing);
        expect_rebuilt("stale");
    }
    {
        INFO("a plain backbone checkpoint without the cache metadata");
        policies::save_pretrained_backbone(path, first.pre.model, first.pre.tokenizer);
        expect_rebuilt("cache.key");
    }
    fs::remove_all(dir);
}

TEST_CASE("load_backbone_weights: the pretrained weights into a policy's backbone") {
    const fs::path dir = fresh_dir("load");
    const auto vlm = recipes::pretrained_mini_vlm(dir.string(), tiny_recipe());
    policies::tiny_vlm bb(vlm.pre.tokenizer.size());
    rng r(3);
    bb.init(r);
    struct holder {
        policies::tiny_vlm backbone;
    } h{bb};
    CHECK(recipes::weights_fingerprint(h.backbone) != recipes::weights_fingerprint(vlm.pre.model));
    recipes::load_backbone_weights(h, vlm.pre);
    CHECK(recipes::weights_fingerprint(h.backbone) == recipes::weights_fingerprint(vlm.pre.model));
    holder wrong{policies::tiny_vlm(vlm.pre.tokenizer.size() + 1)};
    CHECK_THROWS_WITH(recipes::load_backbone_weights(wrong, vlm.pre), Catch::Contains("vocabulary"));
    fs::remove_all(dir);
}
