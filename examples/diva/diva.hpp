// examples/diva/diva.hpp -- what the DIVA experiment's translation units share: the model types,
// the options, the variants, the decoders and one (variant, seed) run.
//   main.cpp        flags, the run store, the tables
//   scratch.cpp     the backbone trained from its initialisation (2 blocks) and stage 1
//   pretrained.cpp  the backbone from the pretrained mini-VLM (3 blocks, recipes/pretrained.hpp)
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "vlat/heads/action_tokenizer.hpp"
#include "vlat/heads/masked_decoding.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/recipes/diva.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/sim/dataset.hpp"
#include "vlat/sim/eval.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/train/comm.hpp"

namespace vlat::diva_example {

inline double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

// The flagship's observation path (64x64 agentview + wrist in 16x16 patches, proprio, 20-word
// slot) plus 8 action positions, no CLS (61 tokens), D = 128, 4 heads, MLP 512.
// Tokenizer: chunk 16 x 7 -> 8 tokens over K = 64 codes (latent 32, width 64).
constexpr std::size_t D = 128, C = 16, patch = 16, Lw = 20, La = 8, K = 64;
using tok_t = heads::action_tokenizer<C, 7, La, K, 32, 64>;
// The same over latents of width D, for a codebook of word embedding rows.
using tok_words_t = heads::action_tokenizer<C, 7, La, K, D, 64>;

struct options {
    bool quick = false, fresh = false;
    int seeds = 3;
    std::vector<sim::suite> suites;
    int tasks = 0, demos = 0, eval_inits = 0, eval_first = 10, threads = 2, jobs = 2, latency_reps = 0;
    std::uint64_t steps = 0;
    std::size_t batch = 0;
    std::size_t flow_steps = 40;  // the DP head's Euler steps per chunk at inference
    recipes::mask_schedule mask = recipes::mask_schedule::uniform;  // --mask uniform|fixed
    double mask_ratio = 0.5;                                         // --mask-ratio: alpha of --mask fixed
    double lr = 1e-3, min_success = -1;
    std::string out = "diva_out", json, cache;
    std::vector<std::string> only;  // variant keys; empty = all
};

struct variant {
    std::string key, label;
    recipes::diva_mode mode;
    bool dp;          // diffusion-policy head (else convolutional)
    bool pretrained;  // the backbone starts from the pretrained mini-VLM (else from its initialisation)
    bool word_codes = false;  // codes = rows of the word vocabulary (a frozen codebook of pretrained embeddings)
    bool extra = false;       // not in the default set (--only picks it; --quick runs every variant)
};

struct decoder_spec {
    std::string key, label;
    heads::decode_options opt;
};
inline decoder_spec pd() { return {"PD", "PD (1 step)", {heads::unmask_strategy::parallel, 0, 4}}; }
inline decoder_spec stu(std::size_t steps) {
    return {"STU-" + std::to_string(steps), "STU (" + std::to_string(steps) + " steps)", {heads::unmask_strategy::token, steps, 4}};
}
inline decoder_spec sgu(std::size_t groups) {
    return {"SGU-" + std::to_string(groups), "SGU (G = " + std::to_string(groups) + ")", {heads::unmask_strategy::group, 0, groups}};
}
inline const std::vector<decoder_spec>& latency_decoders() {
    static const std::vector<decoder_spec> v = {pd(), stu(2), stu(4), stu(8), sgu(2), sgu(4)};
    return v;
}

// One (variant, seed) run, as stored in DIR/runs/.
struct seed_result {
    sim::rate sr;                                // SGU (G = 4), or the head alone (plain)
    std::map<std::string, sim::rate> by_decoder;  // latent models: PD, STU-8, SGU-4
    double ce = 0, recon = 0, reg = 0;           // mean of the last 10% of steps
    double train_seconds = 0, eval_seconds = 0;
    recipes::tokenizer_report stage1;            // this seed's tokenizer (curve not stored)
    recipes::tokenizer_report stage1_words;      // the word-codebook tokenizer (variants with codes in the vocabulary)
    std::vector<std::pair<std::size_t, double>> latency;  // seed 1's latent models: (calls, ms) per latency_decoders()
};

// What every run of one invocation shares.
struct run_context {
    const options* o = nullptr;
    const sim::dataset* demos = nullptr;
    std::vector<sim::episode_spec> specs;  // the evaluation episodes
    policies::execution_config ex;
    std::vector<decoder_spec> compared;    // the latent models' decoders (PD, STU-8, SGU-4)
    std::size_t kernel_threads = 1;
    int eval_threads = 1;
    const policies::tiny_vlm* mini_vlm = nullptr;  // the pretrained backbone (pretrained variants)
};

// Stage 1 of seed sd: the tokenizer on every normalized chunk (normalizers from the same
// demonstrations); deterministic in sd, so every run of a seed trains the same tokenizer.
recipes::tokenizer_report train_stage1(tok_t& tok, const sim::dataset& demos, std::uint64_t sd, bool quick);

// Stage 2 of one run: trains the variant's model with tokenizer tok and evaluates it (and, for
// seed 1's latent models, its latency); sr.stage1 is left to the caller.
void run_scratch(const variant& v, const run_context& ctx, const tok_t& tok, std::uint64_t sd, seed_result& sr);
void run_pretrained(const variant& v, const run_context& ctx, const tok_t& tok, std::uint64_t sd, seed_result& sr);
// The pretrained mini-VLM of recipe rec from cache_dir, or pretrained into it (rank 0 first).
std::unique_ptr<recipes::mini_vlm<>> load_mini_vlm(train::communicator& comm, const std::string& cache_dir,
                                                   const recipes::mini_vlm_recipe& rec);

}  // namespace vlat::diva_example
