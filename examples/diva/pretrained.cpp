// examples/diva/pretrained.cpp -- the DIVA models whose backbone starts from the pretrained
// mini-VLM: policies::tiny_vlm's 3 blocks and widths, its text slot extended by the 8 action
// positions, no CLS query, its vocabulary extended by the 64 codes and MASK; the conv head.
#include <cstdio>

#include "../common/comm.hpp"
#include "run.hpp"

namespace vlat::diva_example {
namespace {

using pre_cfg = policies::backbone_config<D, 4, 4 * D, policies::tiny_vlm_config::n_blocks, Lw + La, 0, 1, true, false, gelu_erf,
                                          64, patch, 8>;
static_assert(policies::backbone_extends<pre_cfg, policies::tiny_vlm_config>(),
              "diva: the pretrained variants' backbone must extend the mini-VLM's");
static_assert(policies::tiny_vlm_config::text_tokens == Lw, "diva: the mini-VLM's text slot is the instruction slot");
using bb_t = policies::backbone<pre_cfg>;
using conv_head = heads::diva_conv_head<D, La, C, 7, 128>;
using conv_model = recipes::diva<bb_t, tok_t, conv_head, Lw>;
using words_model = recipes::diva<bb_t, tok_words_t, conv_head, Lw>;

}  // namespace

void run_pretrained(const variant& v, const run_context& ctx, const tok_t& tok, std::uint64_t sd, seed_result& sr) {
    VLAT_CHECK(ctx.mini_vlm, "diva: variant " << v.key << " needs the pretrained mini-VLM");
    VLAT_CHECK(!v.dp, "diva: variant " << v.key << ": the pretrained backbone is built with the conv head only");
    if (v.word_codes)
        run_model<words_model>(v, ctx, tok, sd, sr, ctx.mini_vlm);
    else
        run_model<conv_model>(v, ctx, tok, sd, sr, ctx.mini_vlm);
}

std::unique_ptr<recipes::mini_vlm<>> load_mini_vlm(train::communicator& comm, const std::string& cache_dir,
                                                   const recipes::mini_vlm_recipe& rec) {
    auto log = [](const std::string& m) { std::fprintf(stderr, "diva: %s\n", m.c_str()); };
    auto vlm = std::make_unique<recipes::mini_vlm<>>(
        examples::root_first(comm, [&] { return recipes::pretrained_mini_vlm(cache_dir, rec, log); }));
    VLAT_CHECK(vlm->pre.tokenizer.to_string() == policies::world_tokenizer().to_string(),
               "diva: the mini-VLM's vocabulary differs from the world tokenizer's");
    std::fprintf(stderr, "diva: mini-VLM %s, held-out VQA %.1f%% (majority %.1f%%)\n", vlm->key.c_str(), 100 * vlm->scores.heldout_all,
                 100 * vlm->scores.majority_all);
    return vlm;
}

}  // namespace vlat::diva_example
