// vlat/recipes/pretrained.hpp -- the shared pretrained mini-VLM: policies::tiny_vlm pretrained by
// visual question answering (recipes/vqa.hpp) on one fixed recipe, produced once and cached.
//
// mini_vlm_recipe    what the pretraining does: steps x batch, peak lr, seed, the scenes (init ids
//                    demo_pool_begin .. + train_inits of every task of the four suites, mid_states
//                    rollout states each) and the held-out scenes (init ids 0 .. heldout_inits - 1).
// mini_vlm_vqa_options(recipe, heldout, text_tokens)
//                    the VQA scenes of the recipe: its training set, or its held-out set (what a
//                    recipe that measures the pretrained knowledge later asks again).
// pretrain_mini_vlm  runs it: builds both VQA sets, trains from a fresh initialisation, scores the
//                    held-out set per question type beside the per-type majority answers.
// pretrained_mini_vlm(cache_dir, recipe)
//                    the cached result: cache_dir/mini_vlm-<key>.safetensors, where key is 16 hex
//                    digits of FNV-1a 64 over the JSON of {the recipe, the backbone config, the
//                    vocabulary, the library version, mini_vlm_code_version}; a change of any of
//                    them names another file. A file is used only when it loads strictly
//                    (load_pretrained_backbone: header, shapes, config, finite weights) AND its
//                    metadata "cache.key" equals the key AND "cache.weights" equals the
//                    FNV-1a 64 of the weights as loaded (a flipped bit anywhere in the tensor data
//                    is caught). A file that fails is reported through the log callback with its
//                    path and the reason, then pretrained again and replaced atomically; it is
//                    never used. The held-out scores travel in the metadata ("vqa.heldout.<type>",
//                    "vqa.majority.<type>"), so a cache hit reports what the pretraining reached.
// load_backbone_weights(policy, mini_vlm)
//                    copies the pretrained backbone into a policy whose backbone has the same
//                    config and vocabulary (checked), leaving the head as initialised. A policy
//                    whose backbone differs only in the proprio input (the xval twin,
//                    policies::with_proprio_input) gets every other weight by name and the
//                    pretrained positions per token range (policies::copy_backbone_weights); its
//                    proprio parameters stay as initialised, since the mini-VLM has none of
//                    that kind (its proprio_proj, trained in the VQA pretraining on raw proprio,
//                    is not used). A policy whose CLS query is repeated once per chunk step
//                    gets the pretrained query and, on each copy, the pretrained CLS position
//                    added to its own initial one; one with fewer blocks gets the first blocks
//                    and the final norm (ActAlign's, both; policies::backbone_carries_over).
#pragma once

#include <algorithm>
#include <array>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <string_view>
#include <type_traits>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/version.hpp"
#include "vlat/io/json.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/vqa.hpp"
#include "vlat/sim/tasks.hpp"

namespace vlat::recipes {

// Bump when a change of the pretraining code changes what a recipe computes: caches of another
// version are not used.
inline constexpr std::string_view mini_vlm_code_version = "mini_vlm/1";

struct mini_vlm_recipe {
    std::size_t steps = 6000;
    std::size_t batch = 32;
    double lr = 2e-3;         // peak; warmup 5 % of the steps, cosine to 1e-5
    std::uint64_t seed = 1;   // scenes, initialisation, minibatches
    int train_inits = 12;     // init ids demo_pool_begin .. + train_inits - 1 of every task
    int mid_states = 3;       // rollout states per training episode, besides the final one
    int heldout_inits = 2;    // held-out scenes: init ids 0 .. heldout_inits - 1 (seed + 1000)

    // The --quick runs' mini-VLM: a smoke run of the same code, not a pretraining.
    static mini_vlm_recipe quick() {
        mini_vlm_recipe r;
        r.steps = 60;
        r.train_inits = 1;
        r.mid_states = 1;
        r.heldout_inits = 1;
        return r;
    }

    io::json::value to_json() const {
        using io::json::value;
        value v = value::make_object();
        v.set("steps", value::make_number(std::uint64_t(steps)));
        v.set("batch", value::make_number(std::uint64_t(batch)));
        v.set("lr", value::make_number(lr));
        v.set("seed", value::make_number(seed));
        v.set("train_inits", value::make_number(std::int64_t(train_inits)));
        v.set("mid_states", value::make_number(std::int64_t(mid_states)));
        v.set("heldout_inits", value::make_number(std::int64_t(heldout_inits)));
        return v;
    }
    void validate() const {
        VLAT_CHECK(steps >= 20 && batch >= 1 && lr > 0 && train_inits >= 1 && mid_states >= 0 && heldout_inits >= 1 &&
                       sim::demo_pool_begin + train_inits <= sim::demo_pool_end && heldout_inits <= sim::demo_pool_begin,
                   "mini_vlm_recipe: steps " << steps << " (>= 20), batch " << batch << ", lr " << lr << ", train_inits "
                                             << train_inits << " (1.." << sim::demo_pool_end - sim::demo_pool_begin
                                             << "), mid_states " << mid_states << ", heldout_inits " << heldout_inits
                                             << " (1.." << sim::demo_pool_begin << ") out of range");
    }
};

namespace detail {

inline std::uint64_t fnv1a64(const void* data, std::size_t n, std::uint64_t h = 0xcbf29ce484222325ull) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (std::size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
    return h;
}

inline std::string hex16(std::uint64_t h) {
    char buf[17];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
    return buf;
}

}  // namespace detail

// FNV-1a 64 over every parameter's name and values, in visit order (16 hex digits).
template <class Model>
std::string weights_fingerprint(const Model& m) {
    std::uint64_t h = 0xcbf29ce484222325ull;
    m.visit_params([&](std::string_view name, const auto& p) {
        h = detail::fnv1a64(name.data(), name.size(), h);
        h = detail::fnv1a64(p.value.data(), p.size() * sizeof(float), h);
    });
    return detail::hex16(h);
}

// The cache key of a recipe for backbone config Cfg and vocabulary tok (16 hex digits).
template <class Cfg = policies::tiny_vlm_config>
std::string mini_vlm_key(const mini_vlm_recipe& r, const policies::word_tokenizer& tok) {
    using io::json::value;
    value v = value::make_object();
    v.set("recipe", r.to_json());
    v.set("backbone", policies::backbone_config_json<Cfg>(tok.size()));
    v.set("vocabulary", value::make_string(tok.to_string()));
    v.set("library", value::make_string(version_string()));
    v.set("code", value::make_string(std::string(mini_vlm_code_version)));
    const std::string s = v.dump();
    return detail::hex16(detail::fnv1a64(s.data(), s.size()));
}

// Held-out accuracy per question type and the per-type majority answers' share.
struct mini_vlm_scores {
    std::array<double, n_vqa_types> heldout{}, majority{};
    double heldout_all = 0, majority_all = 0;
    std::size_t questions = 0;
};

template <class Cfg = policies::tiny_vlm_config>
struct mini_vlm {
    policies::pretrained_backbone<Cfg> pre;  // model, tokenizer, meta
    mini_vlm_scores scores;
    std::string path;                        // the cache file ("" when not cached)
    std::string key;
    bool built = false;                      // pretrained in this call (else read from the cache)
    double seconds = 0;                      // pretraining time when built
    std::string rejected;                    // why an existing cache file was not used
};

using mini_vlm_log = std::function<void(const std::string&)>;

// The VQA scenes of a recipe: its training set (heldout = false) or its held-out set.
inline vqa_options mini_vlm_vqa_options(const mini_vlm_recipe& rec, bool heldout, std::size_t text_tokens) {
    vqa_options o;
    o.seed = heldout ? rec.seed + 1000 : rec.seed;
    o.init_begin = heldout ? 0 : sim::demo_pool_begin;
    o.init_count = heldout ? rec.heldout_inits : rec.train_inits;
    o.mid_states = rec.mid_states;
    o.text_tokens = text_tokens;
    return o;
}

// Pretrains a fresh backbone on the recipe (no cache). on_step (may be empty) sees every step.
template <class Cfg = policies::tiny_vlm_config>
mini_vlm<Cfg> pretrain_mini_vlm(const mini_vlm_recipe& rec, const std::function<void(const vqa_step_log&)>& on_step = {}) {
    rec.validate();
    mini_vlm<Cfg> out;
    out.pre.tokenizer = policies::world_tokenizer();
    const auto& tok = out.pre.tokenizer;
    const vqa_set train_set = make_vqa_set(tok, mini_vlm_vqa_options(rec, false, Cfg::text_tokens));
    const vqa_set eval_set = make_vqa_set(tok, mini_vlm_vqa_options(rec, true, Cfg::text_tokens));

    out.pre.model.set_vocab(tok.size());
    rng r(rec.seed);
    out.pre.model.init(r);
    vqa_train_options o;
    o.steps = rec.steps;
    o.batch = rec.batch;
    o.lr = rec.lr;
    o.warmup = std::max<std::size_t>(1, rec.steps / 20);
    o.seed = rec.seed;
    const auto t0 = std::chrono::steady_clock::now();
    train_vqa(out.pre.model, train_set, o, on_step);
    out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

    const vqa_scores held = vqa_accuracy(out.pre.model, eval_set);
    const vqa_majority maj = vqa_majority_baseline(eval_set);
    for (vqa_type t : all_vqa_types) {
        const auto k = static_cast<std::size_t>(t);
        out.scores.heldout[k] = held.accuracy(t);
        out.scores.majority[k] = maj.share[k];
    }
    out.scores.heldout_all = held.accuracy();
    out.scores.majority_all = maj.overall;
    out.scores.questions = held.total;
    out.built = true;
    return out;
}

namespace detail {

inline std::string fixed6(double x) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.6f", x);
    return buf;
}

inline std::map<std::string, std::string> scores_metadata(const mini_vlm_scores& s) {
    std::map<std::string, std::string> m;
    for (vqa_type t : all_vqa_types) {
        const auto k = static_cast<std::size_t>(t);
        m["vqa.heldout." + std::string(vqa_type_name(t))] = fixed6(s.heldout[k]);
        m["vqa.majority." + std::string(vqa_type_name(t))] = fixed6(s.majority[k]);
    }
    m["vqa.heldout.all"] = fixed6(s.heldout_all);
    m["vqa.majority.all"] = fixed6(s.majority_all);
    m["vqa.heldout.questions"] = std::to_string(s.questions);
    return m;
}

inline double meta_number(const std::map<std::string, std::string>& m, const std::string& key, const std::string& where) {
    const auto it = m.find(key);
    VLAT_CHECK(it != m.end(), where << ": metadata '" << key << "' missing");
    char* end = nullptr;
    const double x = std::strtod(it->second.c_str(), &end);
    VLAT_CHECK(end != it->second.c_str() && *end == '\0', where << ": metadata '" << key << "' is '" << it->second << "', not a number");
    return x;
}

inline mini_vlm_scores scores_from_metadata(const std::map<std::string, std::string>& m, const std::string& where) {
    mini_vlm_scores s;
    for (vqa_type t : all_vqa_types) {
        const auto k = static_cast<std::size_t>(t);
        s.heldout[k] = meta_number(m, "vqa.heldout." + std::string(vqa_type_name(t)), where);
        s.majority[k] = meta_number(m, "vqa.majority." + std::string(vqa_type_name(t)), where);
    }
    s.heldout_all = meta_number(m, "vqa.heldout.all", where);
    s.majority_all = meta_number(m, "vqa.majority.all", where);
    s.questions = static_cast<std::size_t>(meta_number(m, "vqa.heldout.questions", where));
    return s;
}

}  // namespace detail

// The cache file of a recipe in cache_dir.
template <class Cfg = policies::tiny_vlm_config>
std::string mini_vlm_cache_path(const std::string& cache_dir, const mini_vlm_recipe& rec) {
    return (std::filesystem::path(cache_dir) / ("mini_vlm-" + mini_vlm_key<Cfg>(rec, policies::world_tokenizer()) + ".safetensors"))
        .string();
}

// Reads a cache file and checks it against the key (throws vlat::error naming the file).
template <class Cfg = policies::tiny_vlm_config>
mini_vlm<Cfg> read_mini_vlm_cache(const std::string& path, const std::string& key) {
    mini_vlm<Cfg> out;
    out.pre = policies::load_pretrained_backbone<Cfg>(path);
    const auto& extra = out.pre.meta.extra;
    const auto k = extra.find("cache.key");
    VLAT_CHECK(k != extra.end(), path << ": metadata 'cache.key' missing (not a mini-VLM cache file)");
    VLAT_CHECK(k->second == key, path << ": cache key " << k->second << " differs from this build's " << key << " (stale)");
    const auto w = extra.find("cache.weights");
    VLAT_CHECK(w != extra.end(), path << ": metadata 'cache.weights' missing");
    const std::string got = weights_fingerprint(out.pre.model);
    VLAT_CHECK(w->second == got, path << ": the weights' fingerprint is " << got << ", the file says " << w->second
                                      << " (the tensor data is corrupt)");
    out.scores = detail::scores_from_metadata(extra, path);
    out.path = path;
    out.key = key;
    return out;
}

// The pretrained mini-VLM of `rec`, from cache_dir or pretrained into it (see the file header).
template <class Cfg = policies::tiny_vlm_config>
mini_vlm<Cfg> pretrained_mini_vlm(const std::string& cache_dir, const mini_vlm_recipe& rec, const mini_vlm_log& log = {},
                                  const std::function<void(const vqa_step_log&)>& on_step = {}) {
    rec.validate();
    auto say = [&](const std::string& s) {
        if (log) log(s);
    };
    const std::string key = mini_vlm_key<Cfg>(rec, policies::world_tokenizer());
    const std::string path = mini_vlm_cache_path<Cfg>(cache_dir, rec);
    std::string rejected;
    std::error_code ec;
    if (std::filesystem::exists(path, ec)) {
        try {
            mini_vlm<Cfg> hit = read_mini_vlm_cache<Cfg>(path, key);
            say("pretrained mini-VLM: " + path + " (cached)");
            return hit;
        } catch (const vlat::error& e) {
            rejected = e.what();
            // rejected names the file (every check and load error starts with the path).
            say("pretrained mini-VLM: rejected the cache file: " + rejected + "; pretraining again");
        }
    } else {
        say("pretrained mini-VLM: no cache at " + path + "; pretraining (" + std::to_string(rec.steps) + " steps x batch " +
            std::to_string(rec.batch) + ")");
    }
    mini_vlm<Cfg> out = pretrain_mini_vlm<Cfg>(rec, on_step);
    std::filesystem::create_directories(cache_dir, ec);
    VLAT_CHECK(!ec, "pretrained_mini_vlm: cannot create the cache directory " << cache_dir << ": " << ec.message());
    std::map<std::string, std::string> extra = detail::scores_metadata(out.scores);
    extra["cache.key"] = key;
    extra["cache.weights"] = weights_fingerprint(out.pre.model);
    extra["cache.recipe"] = rec.to_json().dump();
    policies::save_pretrained_backbone(path, out.pre.model, out.pre.tokenizer, extra);
    out.pre.meta.extra = extra;
    out.path = path;
    out.key = key;
    out.rejected = rejected;
    say("pretrained mini-VLM: wrote " + path + " (" + detail::fixed6(out.seconds).substr(0, detail::fixed6(out.seconds).find('.') + 2) +
        " s of pretraining)");
    return out;
}

// Copies the pretrained backbone into policy p (p.backbone has config Cfg, or Cfg with another
// proprio input, and the same vocabulary).
template <class Policy, class Cfg>
void load_backbone_weights(Policy& p, const policies::pretrained_backbone<Cfg>& pre) {
    using dst_t = std::remove_cvref_t<decltype(p.backbone)>;
    static_assert(std::is_same_v<dst_t, policies::backbone<Cfg>> ||
                      policies::backbone_carries_over<typename dst_t::config, Cfg>(),
                  "load_backbone_weights: the policy's backbone config differs from the pretrained one");
    VLAT_CHECK(p.backbone.vocab_size() == pre.model.vocab_size(), "load_backbone_weights: the policy's vocabulary has "
                                                                       << p.backbone.vocab_size() << " words, the pretrained backbone's "
                                                                       << pre.model.vocab_size());
    if constexpr (std::is_same_v<dst_t, policies::backbone<Cfg>>)
        p.backbone = pre.model;
    else
        policies::copy_backbone_weights(p.backbone, pre.model);
}

}  // namespace vlat::recipes
