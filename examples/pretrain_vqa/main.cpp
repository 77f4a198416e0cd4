// pretrain_vqa -- the shared pretrained mini-VLM (recipes/pretrained.hpp): pretrains
// policies::tiny_vlm on visual question answering about tabletop scenes, prints the held-out
// accuracy per question type beside the majority-answer baseline, and stores the backbone in the
// cache the recipes read (recipes::pretrained_mini_vlm). A valid cache file of the same recipe is
// reused unless --rebuild; a stale or corrupt one is reported and replaced.
//   usage: pretrain_vqa [--steps N] [--seed S] [--train-inits N] [--lr X] [--quick] [--rebuild]
//                       [--cache DIR] [--out DIR] [--threads T] [--help]
//   defaults: recipes::mini_vlm_recipe (6000 steps of batch 32, peak lr 2e-3, warmup 5 %, cosine
//   to 1e-5, seed 1, training scenes from init ids 50..61 of all 40 tasks, held-out scenes from
//   init ids 0..1), the build directory's vlat_cache/, 2 threads. --quick: the recipes' --quick
//   mini-VLM (60 steps, one init state per task): a smoke run, not a pretraining.
// --out DIR also writes DIR/backbone_vqa.safetensors (policies::load_pretrained_backbone reads
// it). Exits with 1 unless (except --quick) the held-out accuracy beats the per-type majority
// answers.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "../common/args.hpp"
#include "../common/cache.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/recipes/vqa.hpp"

namespace {

struct args {
    vlat::recipes::mini_vlm_recipe recipe;
    std::string cache = vlat::examples::default_cache_dir(), out;
    bool quick = false, rebuild = false;
    std::size_t threads = 2;
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    vlat::examples::usage_exit("pretrain_vqa", why,
                        "usage: pretrain_vqa [--steps N] [--seed S] [--train-inits N] [--lr X] [--quick] [--rebuild]\n"
                        "                    [--cache DIR] [--out DIR] [--threads T]\n"
                        "  --steps N        training steps of batch 32 (default 6000; --quick 60)\n"
                        "  --seed S         seed of the scenes, the initialisation and the minibatches (default 1)\n"
                        "  --train-inits N  training scenes from init ids 50 .. 50+N-1 of every task (default 12)\n"
                        "  --lr X           peak learning rate (default 2e-3)\n"
                        "  --quick          the recipes' --quick mini-VLM: a smoke run, not a pretraining\n"
                        "  --rebuild        pretrain even when the cache holds a valid file of this recipe\n"
                        "  --cache DIR      the cache directory (default $VLAT_CACHE_DIR, else the build's vlat_cache/)\n"
                        "  --out DIR        also write DIR/backbone_vqa.safetensors\n"
                        "  --threads T      kernel threads (default 2)\n");
}

args parse(int argc, char** argv) {
    args a;
    std::size_t steps = 0;
    int train_inits = 0;
    std::uint64_t seed = 0;
    double lr = 0;
    vlat::examples::flag_table flags(usage);
    flags.number("--steps", steps)
        .number("--seed", seed)
        .number("--train-inits", train_inits)
        .number("--lr", lr)
        .text("--cache", a.cache)
        .text("--out", a.out)
        .number("--threads", a.threads)
        .toggle("--quick", a.quick)
        .toggle("--rebuild", a.rebuild)
        .parse(argc, argv);
    if (a.quick) a.recipe = vlat::recipes::mini_vlm_recipe::quick();
    if (steps) a.recipe.steps = steps;
    if (seed) a.recipe.seed = seed;
    if (train_inits) a.recipe.train_inits = train_inits;
    if (lr != 0) a.recipe.lr = lr;
    if (a.threads < 1 || !(a.recipe.lr > 0) || a.recipe.steps < 20) usage("--steps must be >= 20, --threads >= 1 and --lr > 0");
    try {
        a.recipe.validate();
    } catch (const vlat::error& e) {
        usage(e.what());
    }
    return a;
}

}  // namespace

static int run(int argc, char** argv) {
    using namespace vlat;
    using namespace vlat::policies;
    using namespace vlat::recipes;
    const args a = parse(argc, argv);
    kernels::set_default_threads(a.threads);

    const auto log = [](const std::string& s) {
        std::printf("%s\n", s.c_str());
        std::fflush(stdout);
    };
    const std::size_t every = std::max<std::size_t>(1, a.recipe.steps / 15);
    double win = 0;
    std::size_t win_n = 0;
    const auto on_step = [&](const vqa_step_log& l) {
        win += l.loss;
        ++win_n;
        if ((l.step + 1) % every == 0 || l.step + 1 == a.recipe.steps) {
            std::printf("step %5zu  loss %.4f  lr %.2e  |g| %.3f  %.1f s\n", l.step + 1, win / double(win_n), l.lr, l.grad_norm, l.seconds);
            std::fflush(stdout);
            win = 0;
            win_n = 0;
        }
    };
    if (a.rebuild) {
        std::error_code ec;
        std::filesystem::remove(mini_vlm_cache_path(a.cache, a.recipe), ec);
    }
    const mini_vlm<> vlm = pretrained_mini_vlm(a.cache, a.recipe, log, on_step);

    // The held-out table (the scores stored with the file) and the training accuracy.
    vqa_options to;
    to.seed = a.recipe.seed;
    to.init_begin = sim::demo_pool_begin;
    to.init_count = a.recipe.train_inits;
    to.mid_states = a.recipe.mid_states;
    vqa_options eo = to;
    eo.seed = a.recipe.seed + 1000;
    eo.init_begin = 0;
    eo.init_count = a.recipe.heldout_inits;
    const word_tokenizer& tok = vlm.pre.tokenizer;
    const vqa_set train_set = make_vqa_set(tok, to);
    const vqa_set eval_set = make_vqa_set(tok, eo);
    const vqa_scores fit = vqa_accuracy(vlm.pre.model, train_set);
    const vqa_scores held = vqa_accuracy(vlm.pre.model, eval_set);
    const vqa_majority maj = vqa_majority_baseline(eval_set);
    std::printf("\nrecipe %s, key %s\ntrain %zu questions on %zu scenes (init ids %d..%d), held-out %zu on %zu scenes (init ids 0..%d)\n",
                a.recipe.to_json().dump().c_str(), vlm.key.c_str(), train_set.samples.size(), train_set.scenes.size(), to.init_begin,
                to.init_begin + to.init_count - 1, eval_set.samples.size(), eval_set.scenes.size(), eo.init_count - 1);
    std::printf("\n| type | held-out questions | majority answer (share) | held-out accuracy | train accuracy |\n|---|---|---|---|---|\n");
    for (vqa_type t : all_vqa_types) {
        const auto k = static_cast<std::size_t>(t);
        std::printf("| %s | %zu | %s (%.1f %%) | %.1f %% | %.1f %% |\n", std::string(vqa_type_name(t)).c_str(), held.count[k],
                    maj.answer[k].c_str(), 100 * maj.share[k], 100 * vlm.scores.heldout[k], 100 * fit.accuracy(t));
    }
    std::printf("| all | %zu | per-type majority %.1f %% | %.1f %% | %.1f %% |\n", held.total, 100 * maj.overall, 100 * vlm.scores.heldout_all,
                100 * fit.accuracy());
    if (vlm.built) std::printf("\npretraining: %zu steps of batch %zu, peak lr %.1e, in %.1f s\n", a.recipe.steps, a.recipe.batch, a.recipe.lr, vlm.seconds);
    // The stored scores are those of these weights on this held-out set.
    const bool same = held.accuracy() == vlm.scores.heldout_all || std::abs(held.accuracy() - vlm.scores.heldout_all) < 5e-7;

    if (!a.out.empty()) {
        std::filesystem::create_directories(a.out);
        const std::string path = (std::filesystem::path(a.out) / "backbone_vqa.safetensors").string();
        save_pretrained_backbone(path, vlm.pre.model, tok, vlm.pre.meta.extra);
        std::printf("\nsaved %s\n", path.c_str());
    }
    if (!same) std::fprintf(stderr, "pretrain_vqa: the stored held-out accuracy %.6f differs from the re-scored %.6f\n", vlm.scores.heldout_all, held.accuracy());
    return same && (a.quick || held.accuracy() > maj.overall) ? 0 : 1;
}

int main(int argc, char** argv) {
    try {
        return run(argc, argv);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "pretrain_vqa: %s\n", e.what());
        return vlat::examples::exit_runtime;
    }
}
