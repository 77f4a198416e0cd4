// examples/diva/scratch.cpp -- the DIVA models whose backbone trains from its initialisation
// (2 blocks), and stage 1.
#include "run.hpp"
#include "vlat/heads/flow_matching.hpp"

namespace vlat::diva_example {
namespace {

// Heads: conv1d 128 -> 128 (kernel 3) + linear to 2 steps x 7 per position; flow head of width
// 64, 2 blocks cross-attending to the 8 action hidden states.
using bb_cfg = policies::backbone_config<D, 4, 4 * D, 2, Lw + La, 0, 1, true, false, gelu_erf, 64, patch, 8>;
using bb_t = policies::backbone<bb_cfg>;
using conv_head = heads::diva_conv_head<D, La, C, 7, 128>;
using dp_head = heads::diva_flow_head<heads::flow_matching_head<D, C, 7, 64, 4, 256, 2>>;
using conv_model = recipes::diva<bb_t, tok_t, conv_head, Lw>;
using dp_model = recipes::diva<bb_t, tok_t, dp_head, Lw>;

}  // namespace

recipes::tokenizer_report train_stage1(tok_t& tok, const sim::dataset& demos, std::uint64_t sd, bool quick) {
    conv_model ref(policies::world_tokenizer());
    recipes::fit_normalizers(ref, demos);
    const auto x = all_chunks(demos, ref);
    rng r(sd * 7919);
    tok.init(r);
    return recipes::train_action_tokenizer(tok, matrix_view<const float, 7>(x.data(), x.size() / 7), stage1_options(quick), r);
}

void run_scratch(const variant& v, const run_context& ctx, const tok_t& tok, std::uint64_t sd, seed_result& sr) {
    if (v.dp)
        run_model<dp_model>(v, ctx, tok, sd, sr, nullptr);
    else
        run_model<conv_model>(v, ctx, tok, sd, sr, nullptr);
}

}  // namespace vlat::diva_example
