// Loading a policy or a pretrained backbone from a hostile or damaged file: the vocabulary is
// checked against the header before anything is sized from it (peak memory stays bounded), NaN /
// Inf weights are refused naming file, tensor and index, and the file is opened once.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstddef>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <sys/inotify.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include "vlat/heads/regression.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/sim.hpp"

using namespace vlat;
using Catch::Contains;

namespace {

// The small configuration of errors_test.cpp: 64x64 frames in 16x16 patches, D = 16, untied LM head.
using bb_cfg = policies::backbone_config<16, 2, 32, 1, 20, 1, 1, true, false, gelu_erf, 64, 16, 8>;
using bb_t = policies::backbone<bb_cfg>;
using head_t = heads::regression_head<16, 4, 7, 16>;
using policy_t = policies::policy<bb_t, head_t>;

policies::word_tokenizer small_tokenizer() {
    std::vector<std::string> corpus;
    for (int k = 0; k < sim::tasks_per_suite; ++k) corpus.push_back(sim::get_task(sim::suite::spatial, k).language);
    return policies::word_tokenizer(corpus);
}

policy_t make_policy() {
    policy_t p{small_tokenizer()};
    rng r(5);
    p.init(r);
    return p;
}

std::string temp_path(const std::string& name) {
    const auto dir = std::filesystem::temp_directory_path() / "vlat_policies_checkpoint";
    std::filesystem::create_directories(dir);
    return (dir / name).string();
}

// A vocabulary of <pad>, <unk> and n distinct words, one per line (about 9 bytes a word).
std::string many_words(std::size_t n) {
    std::string s = "<pad>\n<unk>\n";
    s.reserve(s.size() + 9 * n);
    for (std::size_t i = 0; i < n; ++i) s.append("w").append(std::to_string(i)).push_back('\n');
    return s;
}

// Copies the checkpoint src to dst with its tensors byte for byte, the metadata entry `key`
// replaced by `value` (when key is non-empty) and element `at` of tensor `poison` set to `bad`.
void rewrite(const std::string& src, const std::string& dst, const std::string& key, const std::string& value,
             const std::string& poison = {}, std::size_t at = 0, float bad = 0) {
    const io::safetensors_view f = io::safetensors_view::load(src);
    io::safetensors_writer w;
    for (const auto& e : f.entries()) {
        const auto d = f.data(e.name);
        std::vector<std::byte> bytes(d.begin(), d.end());
        if (e.name == poison) {
            REQUIRE(e.dt == io::dtype::F32);
            REQUIRE(at < e.numel());
            std::memcpy(bytes.data() + 4 * at, &bad, 4);
        }
        w.add_raw(std::string(e.name), e.dt, e.shape_vector(), bytes.data(), bytes.size());
    }
    for (const auto& [k, v] : f.metadata()) w.set_metadata(k, k == key ? value : v);
    w.write(dst);
}

// Runs f in a forked child, so that the memory it takes does not raise this process's peak RSS.
template <class F>
void in_child(F&& f) {
    const pid_t child = ::fork();
    REQUIRE(child >= 0);
    if (child == 0) {
        int rc = 0;
        try {
            f();
        } catch (...) {
            rc = 1;
        }
        ::_exit(rc);
    }
    int status = 0;
    REQUIRE(::waitpid(child, &status, 0) == child);
    REQUIRE(WIFEXITED(status));
    REQUIRE(WEXITSTATUS(status) == 0);
}

long peak_rss_kib() {
    rusage u{};
    REQUIRE(::getrusage(RUSAGE_SELF, &u) == 0);
    return u.ru_maxrss;  // KiB on Linux
}

// How many times `path` is opened while f runs (inotify IN_OPEN on the file itself; the events
// are queued at open time, so they are all there when f returns).
template <class F>
int opens_of(const std::string& path, F&& f) {
    const int fd = ::inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
    REQUIRE(fd >= 0);
    REQUIRE(::inotify_add_watch(fd, path.c_str(), IN_OPEN) >= 0);
    f();
    int opens = 0;
    alignas(inotify_event) char buf[4096];
    for (ssize_t n; (n = ::read(fd, buf, sizeof buf)) > 0;) {
        for (const char* p = buf; p < buf + n;) {
            inotify_event ev;
            std::memcpy(&ev, p, sizeof ev);
            if (ev.mask & IN_OPEN) ++opens;
            p += sizeof(inotify_event) + ev.len;
        }
    }
    ::close(fd);
    return opens;
}

std::vector<float> values(policy_t& q) {
    std::vector<float> v;
    q.visit_params([&](std::string_view, auto& prm) { v.insert(v.end(), prm.value.begin(), prm.value.end()); });
    return v;
}

float value_of(policy_t& q, std::string_view name, std::size_t at) {
    float v = 0;
    q.visit_params([&](std::string_view n, auto& prm) {
        if (n == name) v = prm.value[at];
    });
    return v;
}

// The bomb files are written by a child process, and ctest runs every TEST_CASE in its own process,
// so ru_maxrss before the load is this test's own baseline. (Run after other test cases in one
// process, an earlier peak can hide growth, never invent it.)
constexpr long rss_bound_kib = 64 * 1024;

}  // namespace

TEST_CASE("load_policy: a vocabulary that does not fit the embedding is refused before anything is sized", "[policies][io]") {
    const std::string good = temp_path("vocab_good.safetensors");
    auto p = make_policy();
    policies::save_policy(good, p);
    const auto before = values(p);

    // 1000 words for an embedding of the small vocabulary: the shapes are compared first.
    const std::string mismatched = temp_path("vocab_mismatched.safetensors");
    rewrite(good, mismatched, "vocabulary", many_words(1000));
    const std::string rows = std::to_string(p.tokenizer.size());
    REQUIRE_THROWS_WITH(policies::load_policy(mismatched, p),
                        Contains(mismatched + ": vocabulary has 1002 words but tensor 'backbone.text_embed.weight' is [" + rows +
                                 ", 16] (expected [1002, 16])"));

    // One million words (a 9 MB file): over the cap, refused with the peak RSS barely moving. Before
    // the check the load built the tokenizer and resized embedding and LM head (> 200 MB).
    const std::string bomb = temp_path("vocab_bomb.safetensors");
    in_child([&] { rewrite(good, bomb, "vocabulary", many_words(1'000'000)); });
    const long rss0 = peak_rss_kib();
    REQUIRE_THROWS_WITH(policies::load_policy(bomb, p),
                        Contains(bomb + ": vocabulary has 1000002 words, more than the limit of 65536 (max_vocabulary_words)"));
    const long grown = peak_rss_kib() - rss0;
    INFO("peak RSS grew by " << grown << " KiB");
    CHECK(grown < rss_bound_kib);
    CHECK(values(p) == before);
    CHECK(p.tokenizer.size() == small_tokenizer().size());
}

TEST_CASE("word_tokenizer::from_string: at most max_vocabulary_words words", "[policies][io]") {
    CHECK(policies::word_tokenizer::count_words("") == 0);
    CHECK(policies::word_tokenizer::count_words("<pad>\n<unk>") == 2);
    CHECK(policies::word_tokenizer::count_words("<pad>\n<unk>\n") == 2);
    CHECK(policies::word_tokenizer::from_string(many_words(policies::max_vocabulary_words - 2)).size() == policies::max_vocabulary_words);
    REQUIRE_THROWS_WITH(policies::word_tokenizer::from_string(many_words(69998)),
                        Contains("word_tokenizer::from_string: vocabulary has 70000 words, more than the limit of 65536 (max_vocabulary_words)"));
}

TEST_CASE("load_pretrained_backbone: a vocabulary over the cap is refused in bounded memory", "[policies][io]") {
    const auto tok = small_tokenizer();
    bb_t bb(tok.size());
    rng r(3);
    bb.init(r);
    const std::string good = temp_path("backbone_good.safetensors");
    policies::save_pretrained_backbone(good, bb, tok);

    const std::string mismatched = temp_path("backbone_mismatched.safetensors");
    rewrite(good, mismatched, "vocabulary", many_words(1000));
    REQUIRE_THROWS_WITH(policies::load_pretrained_backbone<bb_cfg>(mismatched),
                        Contains("load_pretrained_backbone: " + mismatched + ": vocabulary has 1002 words but tensor 'text_embed.weight' is [" +
                                 std::to_string(tok.size()) + ", 16] (expected [1002, 16])"));

    const std::string bomb = temp_path("backbone_bomb.safetensors");
    in_child([&] { rewrite(good, bomb, "vocabulary", many_words(1'000'000)); });
    const long rss0 = peak_rss_kib();
    REQUIRE_THROWS_WITH(policies::load_pretrained_backbone<bb_cfg>(bomb),
                        Contains("load_pretrained_backbone: " + bomb + ": vocabulary has 1000002 words, more than the limit of 65536"));
    const long grown = peak_rss_kib() - rss0;
    INFO("peak RSS grew by " << grown << " KiB");
    CHECK(grown < rss_bound_kib);
    CHECK_NOTHROW(policies::load_pretrained_backbone<bb_cfg>(good));
}

TEST_CASE("load_policy, load_pretrained_backbone: NaN / Inf weights are refused unless allowed", "[policies][io]") {
    const std::string good = temp_path("finite_good.safetensors");
    auto p = make_policy();
    policies::save_policy(good, p);
    const auto before = values(p);

    const std::string poisoned = temp_path("finite_nan.safetensors");
    rewrite(good, poisoned, "", "", "head.decoder.fc2.weight", 37, std::numeric_limits<float>::quiet_NaN());
    REQUIRE_THROWS_WITH(policies::load_policy(poisoned, p),
                        Contains(poisoned + ": checkpoint: 1 problem(s), nothing was changed:") &&
                            Contains("'head.decoder.fc2.weight': element 37 of [7, 32] is NaN"));
    CHECK(values(p) == before);
    // The explicit opt-out loads the value as it is.
    policies::checkpoint_options allow;
    allow.allow_non_finite = true;
    policies::load_policy(poisoned, p, allow);
    CHECK(std::isnan(value_of(p, "head.decoder.fc2.weight", 37)));

    const auto tok = small_tokenizer();
    bb_t bb(tok.size());
    rng r(3);
    bb.init(r);
    const std::string bgood = temp_path("finite_backbone.safetensors");
    policies::save_pretrained_backbone(bgood, bb, tok);
    const std::string binf = temp_path("finite_backbone_inf.safetensors");
    rewrite(bgood, binf, "", "", "final_norm.weight", 3, -std::numeric_limits<float>::infinity());
    REQUIRE_THROWS_WITH(policies::load_pretrained_backbone<bb_cfg>(binf),
                        Contains(binf + ": checkpoint: 1 problem(s)") && Contains("'final_norm.weight': element 3 of [16] is -Inf"));
    const auto back = policies::load_pretrained_backbone<bb_cfg>(binf, allow);
    CHECK(std::isinf(back.model.final_norm.weight.value[3]));
}

TEST_CASE("load_policy, load_pretrained_backbone: the file is opened once", "[policies][io]") {
    // The checks and the load read one mapping of the file, so it cannot change between them.
    const auto tok = small_tokenizer();
    policy_t p{tok};
    rng r(2);
    p.init(r);
    const std::string path = temp_path("read_once.safetensors");
    policies::save_policy(path, p);

    policy_t q;
    CHECK(opens_of(path, [&] { policies::load_policy(path, q); }) == 1);
    CHECK(q.tokenizer.size() == tok.size());
    CHECK(values(q) == values(p));

    bb_t bb(tok.size());
    bb.init(r);
    const std::string bpath = temp_path("read_once_backbone.safetensors");
    policies::save_pretrained_backbone(bpath, bb, tok);
    CHECK(opens_of(bpath, [&] { (void)policies::load_pretrained_backbone<bb_cfg>(bpath); }) == 1);
    // Only this case's files: the other cases of this file share the directory and run beside it.
    std::filesystem::remove(path);
    std::filesystem::remove(bpath);
}
