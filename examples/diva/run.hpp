// examples/diva/run.hpp -- one (variant, seed) run of the DIVA experiment for a model type M:
// stage 2 training, the closed-loop evaluation and the latency rows. Included by the translation
// unit that instantiates M (scratch.cpp, pretrained.cpp).
#pragma once

#include <algorithm>
#include <cstdio>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "diva.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/train/trainer.hpp"

namespace vlat::diva_example {

template <class M>
std::vector<float> all_chunks(const sim::dataset& demos, const M& m) {
    const policies::demo_set<M> set(demos, m, {.shift = 0});
    typename M::batch b;
    b.resize(1);
    rng r(0);
    std::vector<float> x;
    x.reserve(set.size() * C * 7);
    for (std::size_t i = 0; i < set.size(); ++i) {
        set.fill(b, 0, i, r);
        x.insert(x.end(), b.actions.begin(), b.actions.end());
    }
    return x;
}

template <class M>
double median_ms(const M& m, const typename M::batch& b, const heads::decode_options& opt, int reps, std::size_t& calls) {
    workspace ws;
    rng r(1);
    std::vector<float> y(C * 7);
    std::vector<double> t;
    for (int i = 0; i < reps + 3; ++i) {
        ws.reset();
        const double t0 = now();
        calls = m.predict(b, {y.data(), C}, ws, r, 0.f, &opt);
        if (i >= 3) t.push_back(1e3 * (now() - t0));
    }
    std::sort(t.begin(), t.end());
    return t[t.size() / 2];
}

template <class M>
struct trained {
    std::unique_ptr<M> model;
    double ce = 0, recon = 0, reg = 0, seconds = 0;
    recipes::tokenizer_report stage1;  // models with codes in the word vocabulary: their own stage 1
};

// The stage-1 settings of every tokenizer of the experiment.
inline recipes::tokenizer_training stage1_options(bool quick) {
    recipes::tokenizer_training to;
    to.batch = 32;
    to.warmup = quick ? 100 : 200;
    to.min_steps = quick ? 200 : 600;
    to.max_steps = quick ? 600 : 3000;
    return to;
}

// The 64 code words: the words least used in the instructions of every task of the four suites
// (recipes::least_used_words).
inline std::vector<std::int32_t> code_words() {
    std::vector<std::string> texts;
    for (sim::suite s : sim::all_suites)
        for (int k = 0; k < sim::tasks_per_suite; ++k) texts.push_back(sim::get_task(s, k).language);
    return recipes::least_used_words(policies::world_tokenizer(), texts, K);
}

// The model of variant v for seed sd: initialised from sd; with a pretrained backbone pre, every
// backbone weight the mini-VLM has (policies::copy_backbone_prefix: its word rows, its positions
// of the image, wrist, proprio and the 20 word slots; the action positions and the code and MASK
// rows stay as initialised), else sin-cos patch positions.
template <class M>
trained<M> train_variant(const variant& v, const run_context& ctx, const tok_t& tok, std::uint64_t sd,
                         const policies::tiny_vlm* pre) {
    const options& o = *ctx.o;
    const sim::dataset& demos = *ctx.demos;
    trained<M> t;
    recipes::diva_config dc;
    dc.mode = v.mode;
    dc.schedule = o.mask;
    dc.mask_ratio = float(o.mask_ratio);
    constexpr bool word_codes = !std::is_same_v<typename M::tokenizer_t, tok_t>;
    if constexpr (word_codes) dc.code_words = code_words();
    t.model = std::make_unique<M>(policies::world_tokenizer(), dc);
    M& m = *t.model;
    rng init_rng(sd);
    m.init(init_rng);
    if constexpr (requires { m.head.flow.cfg.num_steps; }) m.head.flow.cfg.num_steps = o.flow_steps;
    if constexpr (policies::backbone_extends<typename M::backbone_t::config, policies::tiny_vlm_config>()) {
        VLAT_CHECK(pre, "diva: " << v.key << ": a model built on the mini-VLM's backbone needs it");
        VLAT_CHECK(pre->vocab_size() == m.words(), "diva: the mini-VLM has " << pre->vocab_size() << " words, the model "
                                                                          << m.words() << " (the world tokenizer's)");
        policies::copy_backbone_prefix(m.backbone, *pre);
    } else {
        VLAT_CHECK(!pre, "diva: " << v.key << ": the model's backbone does not extend the mini-VLM's");
        recipes::sincos_patch_positions(m);
    }
    recipes::fit_normalizers(m, demos);
    if constexpr (word_codes) {
        // Stage 1 against the frozen codebook of the code words' (pretrained) embedding rows.
        (void)tok;
        m.tie_codebook_to_embeddings();
        const auto x = all_chunks(demos, m);
        rng r(sd * 7919);
        t.stage1 = recipes::train_action_tokenizer(m.action_tokenizer, matrix_view<const float, 7>(x.data(), x.size() / 7),
                                                   stage1_options(o.quick), r);
        t.stage1.curve.clear();
    } else {
        m.action_tokenizer = tok;
    }
    m.freeze_tokenizer_encoder();
    const policies::demo_set<M> data(demos, m, {.shift = 0});
    const std::string dir = o.out + "/" + v.key + "/seed" + std::to_string(sd);
    auto tc = recipes::recipe_trainer_config(o.steps, o.lr, sd, dir);
    train::trainer<M> tr(m, tc);
    workspace ws;
    typename M::batch b;
    std::uint64_t tail = 0;
    const std::uint64_t tail_from = o.steps - std::max<std::uint64_t>(1, o.steps / 10);
    const double t0 = now();
    tr.run(
        [&](M& mm, std::uint64_t step, rng& r) {
            data.sample(b, o.batch, r);
            ws.reset();
            const auto l = mm.loss_and_backward(b, ws, r);
            if (step >= tail_from) {
                t.ce += l.ce;
                t.recon += l.recon;
                t.reg += l.reg;
                ++tail;
            }
            return double(l.total);
        },
        nullptr, nullptr);
    t.seconds = now() - t0;
    const double n = double(std::max<std::uint64_t>(tail, 1));
    t.ce /= n;
    t.recon /= n;
    t.reg /= n;
    return t;
}

// Trains and evaluates model type M for variant v and seed sd into sr (stage 1 is the caller's).
template <class M>
void run_model(const variant& v, const run_context& ctx, const tok_t& tok, std::uint64_t sd, seed_result& sr,
               const policies::tiny_vlm* pre) {
    const options& o = *ctx.o;
    auto t = train_variant<M>(v, ctx, tok, sd, pre);
    if constexpr (!std::is_same_v<typename M::tokenizer_t, tok_t>) sr.stage1_words = t.stage1;
    sr.ce = t.ce;
    sr.recon = t.recon;
    sr.reg = t.reg;
    sr.train_seconds = t.seconds;
    const double t2 = now();
    M& m = *t.model;
    if (v.mode == recipes::diva_mode::latent) {
        for (const auto& dspec : ctx.compared) {
            m.cfg.decoding = dspec.opt;
            const auto r = recipes::success_of(recipes::evaluate(m, ctx.specs, ctx.ex, sd, ctx.eval_threads, ctx.kernel_threads));
            sr.by_decoder[dspec.key] = r;
            if (dspec.key == "SGU-4") sr.sr = r;
        }
        m.cfg.decoding = sgu(4).opt;
    } else {
        sr.sr = recipes::success_of(recipes::evaluate(m, ctx.specs, ctx.ex, sd, ctx.eval_threads, ctx.kernel_threads));
    }
    sr.eval_seconds = now() - t2;
    if (sd == 1 && v.mode == recipes::diva_mode::latent && !v.pretrained) {
        // Batch 1, kernels on one thread (with --jobs 1 the pool is set to 1 and back).
        if (o.jobs == 1) kernels::set_default_threads(1);
        typename M::batch b;
        const policies::demo_set<M> set(*ctx.demos, m, {.shift = 0});
        rng r(3);
        b.resize(1);
        set.fill(b, 0, set.size() / 2, r);
        for (const auto& dspec : latency_decoders()) {
            std::size_t calls = 0;
            const double ms = median_ms(m, b, dspec.opt, o.latency_reps, calls);
            sr.latency.push_back({calls, ms});
        }
        if (o.jobs == 1) kernels::set_default_threads(ctx.kernel_threads);
    }
    std::fprintf(stderr, "diva: %s seed %llu: %s, train %.0f s, eval %.0f s\n", v.key.c_str(), (unsigned long long)sd,
                 sim::format_rate(sr.sr).c_str(), t.seconds, sr.eval_seconds);
}

}  // namespace vlat::diva_example
