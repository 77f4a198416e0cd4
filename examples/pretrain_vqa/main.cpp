// pretrain_vqa -- pretrains the miniature VLM (policies::tiny_vlm_config) from scratch on visual
// question answering about tabletop scenes, prints the held-out accuracy per question type beside
// the majority-answer baseline, and saves the backbone with its vocabulary.
//   usage: pretrain_vqa [--steps N] [--seed S] [--out DIR] [--quick] [--lr X] [--threads T] [--help]
//   defaults: 1500 steps of batch 32, peak lr 2e-3 (warmup 5 %, cosine to 1e-5), seed 1, DIR = .,
//   1 thread. --quick: one init state per task, 60 steps (a smoke run, not a pretraining).
// Train scenes come from init states 50.. of every task (the demonstration pool), held-out scenes
// from init states 0.. (the evaluation states). Writes DIR/backbone_vqa.safetensors, which
// policies::load_pretrained_backbone reads. Exits with 1 unless the reloaded checkpoint scores the
// same and (except --quick) the held-out accuracy beats the per-type majority answers.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "../common/args.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies.hpp"
#include "vlat/recipes/vqa.hpp"

namespace {

struct args {
    std::size_t steps = 1500;
    std::uint64_t seed = 1;
    std::string out = ".";
    bool quick = false;
    std::size_t threads = 1;
    double lr = 2e-3;
};

[[noreturn]] void usage(const std::string& why) {
    // why == "": --help, on stdout with exit 0; else a usage error on stderr with exit 2.
    vlat::examples::usage_exit("pretrain_vqa", why,
                        "usage: pretrain_vqa [--steps N] [--seed S] [--out DIR] [--quick] [--lr X] [--threads T]\n"
                        "  --steps N    training steps of batch 32 (default 1500; --quick 60)\n"
                        "  --seed S     seed of the scenes and the initialisation (default 1)\n"
                        "  --out DIR    where backbone_vqa.safetensors is written (default .)\n"
                        "  --quick      one init state per task, 60 steps: a smoke run, not a pretraining\n"
                        "  --lr X       peak learning rate (default 2e-3)\n"
                        "  --threads T  kernel threads (default 1)\n");
}

args parse(int argc, char** argv) {
    args a;
    bool steps_given = false;
    vlat::examples::flag_table flags(usage);
    flags.with_value("--steps",
                     [&](const std::string& f, const std::string& v) {
                         a.steps = vlat::examples::flag_integer<std::size_t>(f, v, usage);
                         steps_given = true;
                     })
        .number("--seed", a.seed)
        .text("--out", a.out)
        .number("--lr", a.lr)
        .number("--threads", a.threads)
        .toggle("--quick", a.quick)
        .parse(argc, argv);
    if (a.quick && !steps_given) a.steps = 60;
    if (a.steps < 1 || a.threads < 1 || !(a.lr > 0)) usage("--steps and --threads must be >= 1 and --lr > 0");
    return a;
}

}  // namespace

static int run(int argc, char** argv) {
    using namespace vlat;
    using namespace vlat::policies;
    using namespace vlat::recipes;
    const args a = parse(argc, argv);
    kernels::set_default_threads(a.threads);

    const word_tokenizer tok = world_tokenizer();
    vqa_options to;
    to.seed = a.seed;
    to.init_begin = sim::demo_pool_begin;
    to.init_count = a.quick ? 1 : 6;
    to.mid_states = a.quick ? 1 : 3;
    vqa_options eo = to;
    eo.seed = a.seed + 1000;
    eo.init_begin = 0;
    eo.init_count = a.quick ? 1 : 2;
    const vqa_set train_set = make_vqa_set(tok, to);
    const vqa_set eval_set = make_vqa_set(tok, eo);
    std::printf("vocabulary %zu words; train %zu questions on %zu scenes (init ids %d..%d), held-out %zu on %zu scenes (init ids %d..%d)\n",
                tok.size(), train_set.samples.size(), train_set.scenes.size(), to.init_begin, to.init_begin + to.init_count - 1,
                eval_set.samples.size(), eval_set.scenes.size(), eo.init_begin, eo.init_begin + eo.init_count - 1);

    tiny_vlm bb(tok.size());
    rng r(a.seed);
    bb.init(r);
    vqa_train_options o;
    o.steps = a.steps;
    o.lr = a.lr;
    o.warmup = std::max<std::size_t>(1, a.steps / 20);
    o.seed = a.seed;
    const std::size_t every = std::max<std::size_t>(1, a.steps / 15);
    double win = 0;
    std::size_t win_n = 0;
    double seconds = 0;
    train_vqa(bb, train_set, o, [&](const vqa_step_log& l) {
        win += l.loss;
        ++win_n;
        seconds = l.seconds;
        if ((l.step + 1) % every == 0 || l.step + 1 == a.steps) {
            std::printf("step %5zu  loss %.4f  lr %.2e  |g| %.3f  %.1f s\n", l.step + 1, win / double(win_n), l.lr, l.grad_norm, l.seconds);
            std::fflush(stdout);
            win = 0;
            win_n = 0;
        }
    });

    const auto pred = vqa_predict(bb, eval_set);
    const vqa_scores held = vqa_score(eval_set, pred);
    const vqa_scores fit = vqa_accuracy(bb, train_set);
    const vqa_majority maj = vqa_majority_baseline(eval_set);
    std::printf("\n| type | held-out questions | majority answer (share) | held-out accuracy | train accuracy |\n|---|---|---|---|---|\n");
    for (vqa_type t : all_vqa_types) {
        const auto k = static_cast<std::size_t>(t);
        std::printf("| %s | %zu | %s (%.1f %%) | %.1f %% | %.1f %% |\n", std::string(vqa_type_name(t)).c_str(), held.count[k],
                    maj.answer[k].c_str(), 100 * maj.share[k], 100 * held.accuracy(t), 100 * fit.accuracy(t));
    }
    std::printf("| all | %zu | per-type majority %.1f %% | %.1f %% | %.1f %% |\n", held.total, 100 * maj.overall, 100 * held.accuracy(),
                100 * fit.accuracy());
    std::printf("\ntraining: %zu steps of batch %zu, peak lr %.1e, in %.1f s\n", a.steps, o.batch, o.lr, seconds);
    std::printf("\nheld-out examples:\n");
    for (std::size_t i = 0; i < eval_set.samples.size() && i < 8; ++i) {
        const auto& s = eval_set.samples[i * (eval_set.samples.size() / 8)];
        const std::size_t j = i * (eval_set.samples.size() / 8);
        std::printf("  %-60s -> %-8s (truth %s)\n", s.question.c_str(), tok.word(pred[j]).c_str(), s.answer.c_str());
    }

    std::filesystem::create_directories(a.out);
    const std::string path = (std::filesystem::path(a.out) / "backbone_vqa.safetensors").string();
    char acc[64];
    std::snprintf(acc, sizeof acc, "%.4f", held.accuracy());
    save_pretrained_backbone(path, bb, tok,
                             {{"vqa.steps", std::to_string(a.steps)}, {"vqa.seed", std::to_string(a.seed)}, {"vqa.heldout_accuracy", acc}});
    const auto back = load_pretrained_backbone<tiny_vlm_config>(path);
    const vqa_scores again = vqa_accuracy(back.model, eval_set);
    std::printf("\nsaved %s (reloaded: held-out accuracy %.1f %%)\n", path.c_str(), 100 * again.accuracy());
    // Exit 1 when the reloaded checkpoint scores differently or (except --quick) when the held-out
    // accuracy does not beat the per-type majority answers.
    return again.total_correct == held.total_correct && (a.quick || held.accuracy() > maj.overall) ? 0 : 1;
}

int main(int argc, char** argv) {
    try {
        return run(argc, argv);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "pretrain_vqa: %s\n", e.what());
        return vlat::examples::exit_runtime;
    }
}
