// Backbone and tokenizer: gradients, prefix-LM mask effect, hidden states, save/load.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/io/params.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/train/grad_check.hpp"

using namespace vlat;
using namespace vlat::test;
using policies::word_tokenizer;

namespace {

// 8x8 frames in 4x4 patches (4 patches), D = 8, 2 heads, 2 blocks, 3 text tokens, 2 CLS queries
// repeated twice, wrist camera: every token kind and both CLS features in a few hundred params.
using tiny_cfg = policies::backbone_config<8, 2, 16, 2, 3, 2, 2, true, false, gelu_erf, 8, 4, 8>;
// Tied LM head, no CLS and no proprio slot (the unmasked path).
using tiny_tied_cfg = policies::backbone_config<8, 2, 16, 1, 3, 0, 1, false, true, gelu_erf, 8, 4, 0>;
// tiny_cfg with the proprio numbers as xVal [NUM] tokens: 8 proprio tokens instead of 1 (T = 23).
using tiny_xval_cfg = policies::with_proprio_input<tiny_cfg, policies::proprio_input::xval>;
// The option as backbone_config's trailing parameter, with 3 proprio numbers.
using tiny_xval3_cfg = policies::backbone_config<8, 2, 16, 2, 3, 2, 2, true, false, gelu_erf, 8, 4, 3,
                                                 lora_config{.rank = 0}, policies::proprio_input::xval>;
constexpr std::size_t tiny_vocab = 7;

template <class BB>
struct tiny_inputs {
    std::size_t B;
    std::vector<float> image, wrist, proprio;
    std::vector<std::int32_t> text;
    std::vector<std::uint8_t> valid;
    explicit tiny_inputs(std::size_t batch, std::uint64_t seed)
        : B(batch),
          image(random_vector(batch * BB::image_dim, seed, 0.f, 1.f)),
          wrist(random_vector(batch * BB::image_dim, seed + 1, 0.f, 1.f)),
          proprio(random_vector(batch * BB::proprio_dim, seed + 2)) {
        for (std::size_t i = 0; i < batch * BB::text_tokens; ++i) {
            text.push_back(std::int32_t(2 + i % (tiny_vocab - 2)));
            valid.push_back(i % BB::text_tokens == BB::text_tokens - 1 ? 0 : 1);  // last word slot padded
        }
    }
    typename BB::input in() const {
        typename BB::input x;
        x.batch = B;
        x.image = {image.data(), B};
        if constexpr (BB::has_wrist) x.wrist = {wrist.data(), B};
        if constexpr (BB::has_proprio) x.proprio = {proprio.data(), B};
        x.text = text;
        x.text_valid = valid.data();
        return x;
    }
};

template <class BB>
BB make_tiny(std::uint64_t seed) {
    BB bb(tiny_vocab);
    rng r(seed);
    bb.init(r);
    // Larger positions and CLS than the N(0, 0.02) default so that their gradients are well
    // above the checker's absolute floor.
    r.fill_normal(bb.pos_embed.value.span(), 0.f, 0.5f);
    if constexpr (BB::n_cls > 0) r.fill_normal(bb.cls_token.value.span(), 0.f, 0.5f);
    r.fill_normal(bb.text_embed.weight.value.span(), 0.f, 0.5f);
    if constexpr (BB::xval_proprio) {
        r.fill_normal(bb.proprio_xval.num_embed.value.span(), 0.f, 0.5f);
        r.fill_normal(bb.proprio_xval.slot_embed.value.span(), 0.f, 0.5f);
    }
    return bb;
}

// Loss L = sum(dy * out) + sum(dz * lm_logits(out[CLS rows])) + sum(dh1 * h_1): exercises the
// blocks, the final norm, the LM head and an extra gradient on a hidden state (layer-wise
// alignment losses) together; dL/dout, dL/dz and dL/dh_1 are the fixed random projections.
template <class BB>
grad_check_report check_backbone(BB& bb, std::uint64_t seed, std::size_t batch = 2) {
    constexpr auto lay = BB::layout();
    tiny_inputs<BB> x(batch, seed);
    const std::size_t n = x.B * BB::T, V = bb.vocab_size();
    auto dy = random_vector(n * BB::D, seed + 10);
    auto dz = random_vector(x.B * V, seed + 11);
    auto dh1 = random_vector(n * BB::D, seed + 12);
    std::vector<float> dimage(x.image.size()), dwrist(x.wrist.size()), dproprio(x.proprio.size());
    workspace ws;
    auto run = [&](bool back) {
        ws.reset();
        typename BB::cache c;
        bb.forward(x.in(), c, ws);
        // One LM row per sequence: the first CLS token (or the last text token without CLS).
        const std::size_t t_lm = lay.cls.size() ? lay.cls.begin : lay.text.end - 1;
        auto h = ws.alloc_matrix<float, BB::D>(x.B);
        for (std::size_t b = 0; b < x.B; ++b) std::copy_n(c.out.row(BB::row(b, t_lm)), BB::D, h.row(b));
        auto z = ws.alloc_dmatrix<float>(x.B, V);
        typename BB::lm_cache lc;
        bb.lm_forward(h, z, lc, ws);
        double s = 0;
        for (std::size_t i = 0; i < n * BB::D; ++i) s += double(dy[i]) * c.out.data()[i];
        for (std::size_t i = 0; i < x.B * V; ++i) s += double(dz[i]) * z.data()[i];
        for (std::size_t i = 0; i < n * BB::D; ++i) s += double(dh1[i]) * BB::hidden(c, 1).data()[i];
        if (back) {
            auto dout = ws.alloc_matrix<float, BB::D>(n);
            std::copy(dy.begin(), dy.end(), dout.data());
            auto dh = ws.alloc_matrix<float, BB::D>(x.B);
            bb.lm_backward(lc, dmatrix_view<const float>(dz.data(), x.B, V), dh, ws);
            for (std::size_t b = 0; b < x.B; ++b)
                for (std::size_t j = 0; j < BB::D; ++j) dout(BB::row(b, t_lm), j) += dh(b, j);
            typename BB::input_grad g;
            g.dimage = {dimage.data(), x.B};
            if constexpr (BB::has_wrist) g.dwrist = {dwrist.data(), x.B};
            if constexpr (BB::has_proprio) g.dproprio = {dproprio.data(), x.B};
            std::vector<matrix_view<const float, BB::D>> dhidden(BB::n_blocks + 1);
            dhidden[1] = {dh1.data(), n};
            bb.backward(c, dout, ws, dhidden, g);
        }
        return s;
    };
    std::vector<grad_input> inputs = {{"image", x.image, dimage}};
    if constexpr (BB::has_proprio) inputs.push_back({"proprio", x.proprio, dproprio});
    if constexpr (BB::has_wrist) inputs.push_back({"wrist", x.wrist, dwrist});
    // abs_floor 2e-2 instead of 1e-2: the loss sums 32 token rows through up to 4 attention/MLP
    // stages, so each float32 central difference carries ~1e-4 of rounding noise (measured: a
    // 1.3e-4 gap on a 7e-3 derivative); larger derivatives are still held to 1% relative.
    grad_check_options o;
    o.abs_floor = 2e-2;
    return check_gradients(bb, [&] { return run(false); }, [&] { run(true); }, std::span<const grad_input>(inputs), o);
}

template <class BB>
std::vector<float> forward_out(const BB& bb, const typename BB::input& in) {
    workspace ws;
    typename BB::cache c;
    bb.forward(in, c, ws);
    return {c.out.data(), c.out.data() + c.out.rows() * BB::D};
}

template <class A, class B>
bool weights_equal(const A& a, const B& b) {
    std::map<std::string, std::vector<float>> wa, wb;
    a.visit_params([&](std::string_view n, const auto& p) { wa[std::string(n)].assign(p.value.begin(), p.value.end()); });
    b.visit_params([&](std::string_view n, const auto& p) { wb[std::string(n)].assign(p.value.begin(), p.value.end()); });
    return wa == wb;
}

double max_diff_rows(const std::vector<float>& a, const std::vector<float>& b, std::size_t r0, std::size_t r1,
                     std::size_t D) {
    double m = 0;
    for (std::size_t i = r0 * D; i < r1 * D; ++i) m = std::max(m, double(std::fabs(a[i] - b[i])));
    return m;
}

}  // namespace

TEST_CASE("word_tokenizer: round trip, required words, unknown words", "[policies]") {
    const std::vector<std::string> corpus = {"Pick up the black bowl and place it on the plate.",
                                             "What colour is the bowl?", "put the bowl on top of the cabinet"};
    const word_tokenizer tok(corpus);
    for (auto w : word_tokenizer::required_words) CHECK(tok.contains(w));
    CHECK(tok.word(word_tokenizer::pad_id) == "<pad>");
    CHECK(tok.word(word_tokenizer::unk_id) == "<unk>");

    const auto ids = tok.encode("Pick up the BLACK bowl, and place it on the plate!");
    CHECK(std::none_of(ids.begin(), ids.end(), [](auto i) { return i == word_tokenizer::unk_id; }));
    CHECK(tok.decode(ids) == "pick up the black bowl and place it on the plate");

    // Lexicographic ids: the vocabulary does not depend on corpus order.
    std::vector<std::string> reversed(corpus.rbegin(), corpus.rend());
    CHECK(word_tokenizer(reversed).to_string() == tok.to_string());

    const auto unk = tok.encode("pick the zebra");
    REQUIRE(unk.size() == 3);
    CHECK(unk[2] == word_tokenizer::unk_id);
    CHECK_THROWS_WITH(tok.encode("pick the zebra", true), Catch::Contains("unknown word 'zebra'"));
    CHECK_THROWS_WITH(tok.id("giraffe", true), Catch::Contains("'giraffe'"));

    std::int32_t slot[6];
    std::uint8_t valid[6];
    tok.encode_padded("the bowl", slot, valid);
    CHECK(slot[1] == tok.id("bowl"));
    CHECK(slot[2] == word_tokenizer::pad_id);
    CHECK(int(valid[1]) == 1);
    CHECK(int(valid[2]) == 0);
    CHECK_THROWS_WITH(tok.encode_padded("a b c d e f g", slot), Catch::Contains("7 words"));

    const auto back = word_tokenizer::from_string(tok.to_string());
    CHECK(back.size() == tok.size());
    CHECK(back.encode("place it on the plate") == tok.encode("place it on the plate"));
    CHECK_THROWS_WITH(word_tokenizer::from_string("<pad>\n<unk>\nbowl\nbowl\n"), Catch::Contains("duplicate word 'bowl'"));
}

TEST_CASE("backbone: token layout and parameter names", "[policies]") {
    using BB = policies::backbone<tiny_cfg>;
    constexpr auto lay = BB::layout();
    STATIC_REQUIRE(lay.image.begin == 0);
    STATIC_REQUIRE(lay.image.size() == 4);
    STATIC_REQUIRE(lay.wrist.begin == 4);
    STATIC_REQUIRE(lay.proprio.begin == 8);
    STATIC_REQUIRE(lay.text.begin == 9);
    STATIC_REQUIRE(lay.cls.begin == 12);
    STATIC_REQUIRE(lay.cls.size() == 4);  // 2 queries x 2 repeats
    STATIC_REQUIRE(BB::T == 16);

    BB bb(tiny_vocab);
    std::vector<std::string> names;
    bb.visit_params([&](std::string_view n, auto&) { names.emplace_back(n); });
    for (const char* want : {"patch_embed.proj.weight", "wrist_patch_embed.proj.bias", "proprio_proj.weight",
                             "text_embed.weight", "cls_token", "pos_embed", "blocks.0.attn.q_proj.weight",
                             "blocks.1.mlp.fc2.bias", "final_norm.weight", "lm_head.weight"})
        CHECK(std::count(names.begin(), names.end(), want) == 1);

    policies::backbone<tiny_tied_cfg> tied(tiny_vocab);
    bool has_lm = false;
    tied.visit_params([&](std::string_view n, auto&) { has_lm |= n == "lm_head.weight"; });
    CHECK_FALSE(has_lm);
    STATIC_REQUIRE(policies::backbone<tiny_tied_cfg>::T == 4 + 3);  // no proprio, no CLS
    CHECK(tied.lm_weight().data() == tied.text_embed.weight.value.data());
}

TEST_CASE("backbone: gradients (untied LM head, wrist, repeated CLS)", "[policies]") {
    auto bb = make_tiny<policies::backbone<tiny_cfg>>(test_seed(1));
    const auto rep = check_backbone(bb, test_seed(2));
    INFO(rep.str());
    CHECK(rep.passed());
}

TEST_CASE("backbone: gradients (tied LM head)", "[policies]") {
    auto bb = make_tiny<policies::backbone<tiny_tied_cfg>>(test_seed(3));
    const auto rep = check_backbone(bb, test_seed(4));
    INFO(rep.str());
    CHECK(rep.passed());
    // The tied table receives both the lookup and the LM-head gradient.
    REQUIRE(rep.find("text_embed.weight"));
}

TEST_CASE("backbone: prefix-LM mask -- CLS sees the prefix, the prefix never sees CLS", "[policies]") {
    using BB = policies::backbone<tiny_cfg>;
    constexpr auto lay = BB::layout();
    const auto bb = make_tiny<BB>(test_seed(5));
    tiny_inputs<BB> x(1, test_seed(6));
    const auto base = forward_out(bb, x.in());

    // Perturbing the CLS queries leaves every prefix token exactly unchanged.
    auto moved = bb;
    // (a random change: a constant shift would vanish in the first LayerNorm)
    rng r(test_seed(50));
    for (auto& v : moved.cls_token.value.span()) v += r.normal();
    const auto a = forward_out(moved, x.in());
    CHECK(max_diff_rows(base, a, 0, lay.cls.begin, BB::D) == 0.0);
    CHECK(max_diff_rows(base, a, lay.cls.begin, lay.cls.end, BB::D) > 1e-3);

    // Changing a (valid) word changes the CLS outputs.
    auto x2 = x;
    x2.text[0] = x.text[0] == 2 ? 3 : 2;
    const auto b = forward_out(bb, x2.in());
    CHECK(max_diff_rows(base, b, lay.cls.begin, lay.cls.end, BB::D) > 1e-3);

    // A padded word is invisible to every other token (only its own row changes).
    auto x3 = x;
    const std::size_t pad_slot = BB::text_tokens - 1;
    x3.text[pad_slot] = x.text[pad_slot] == 2 ? 3 : 2;
    const auto c = forward_out(bb, x3.in());
    const std::size_t pad_row = lay.text.begin + pad_slot;
    CHECK(max_diff_rows(base, c, 0, pad_row, BB::D) == 0.0);
    CHECK(max_diff_rows(base, c, pad_row + 1, BB::T, BB::D) == 0.0);

    // Caller-supplied flags: a causal text (1 on every text token) hides later words from earlier ones.
    std::vector<std::uint8_t> flags(BB::T, 0);
    for (std::size_t t = lay.text.begin; t < lay.cls.end; ++t) flags[t] = 1;
    auto xin = x.in();
    xin.ar_flags = flags.data();
    const auto causal = forward_out(bb, xin);
    auto x4 = x;
    x4.text[1] = x.text[1] == 2 ? 3 : 2;
    auto xin4 = x4.in();
    xin4.ar_flags = flags.data();
    const auto causal4 = forward_out(bb, xin4);
    CHECK(max_diff_rows(causal, causal4, 0, lay.text.begin + 1, BB::D) == 0.0);
    CHECK(max_diff_rows(causal, causal4, lay.text.begin + 1, lay.text.begin + 2, BB::D) > 1e-3);
}

TEST_CASE("backbone: hidden states h_0 .. h_N", "[policies]") {
    using BB = policies::backbone<tiny_cfg>;
    constexpr auto lay = BB::layout();
    const auto bb = make_tiny<BB>(test_seed(7));
    tiny_inputs<BB> x(2, test_seed(8));
    workspace ws;
    BB::cache c;
    bb.forward(x.in(), c, ws);
    STATIC_REQUIRE(std::tuple_size_v<decltype(c.hidden)> == BB::n_blocks + 1);
    CHECK_THROWS_WITH(BB::hidden(c, BB::n_blocks + 1), Catch::Contains("layer 3 of 2 blocks"));
    for (std::size_t l = 0; l <= BB::n_blocks; ++l) CHECK(BB::hidden(c, l).rows() == 2 * BB::T);

    // h_0 of sequence 1's CLS copy k = cls_token[k % n_cls] + pos_embed[t] (independent recomputation).
    for (std::size_t k = 0; k < lay.cls.size(); ++k)
        for (std::size_t j = 0; j < BB::D; ++j) {
            const std::size_t t = lay.cls.begin + k;
            CHECK(BB::hidden(c, 0)(BB::row(1, t), j) ==
                  Approx(bb.cls_token.value[(k % BB::n_cls) * BB::D + j] + bb.pos_embed.value[t * BB::D + j]));
        }
    // h_N is what the final norm normalises: out rows have zero mean (final_norm weight 1, bias 0).
    double mean = 0;
    for (std::size_t j = 0; j < BB::D; ++j) mean += c.out(3, j);
    CHECK(std::fabs(mean) < 1e-5);
    // h_2 = block_1(h_1), recomputed outside the backbone.
    workspace ws2;
    BB::block_t::cache bc;
    BB::block_t::context ctx;
    ctx.batch = 2;
    ctx.mask = c.mask;
    tensor<float, BB::D> y(2 * BB::T);
    bb.blocks[1].forward(BB::hidden(c, 1), ctx, y.view(), bc, ws2);
    CHECK(max_abs_diff(std::span<const float>(y.data(), y.rows() * BB::D),
                       std::span<const float>(BB::hidden(c, 2).data(), 2 * BB::T * BB::D)) == 0.0);
}

TEST_CASE("backbone: save/load round trip", "[policies]") {
    using BB = policies::backbone<tiny_cfg>;
    const auto bb = make_tiny<BB>(test_seed(9));
    const auto path = (std::filesystem::temp_directory_path() / "vlat_policies_backbone.safetensors").string();
    io::save_params(path, bb);
    BB back(tiny_vocab);
    io::load_params(path, back);
    std::filesystem::remove(path);
    tiny_inputs<BB> x(1, test_seed(10));
    CHECK(forward_out(bb, x.in()) == forward_out(back, x.in()));

    BB wrong(tiny_vocab + 1);
    io::save_params(path, bb);
    CHECK_THROWS_WITH(io::load_params(path, wrong), Catch::Contains("text_embed.weight"));
    std::filesystem::remove(path);
}

TEST_CASE("backbone: bad input is named", "[policies]") {
    using BB = policies::backbone<tiny_cfg>;
    const auto bb = make_tiny<BB>(test_seed(11));
    tiny_inputs<BB> x(2, test_seed(12));
    auto in = x.in();
    in.text = std::span<const std::int32_t>(x.text.data(), 5);
    workspace ws;
    BB::cache c;
    CHECK_THROWS_WITH(bb.forward(in, c, ws), Catch::Contains("text has 5 ids"));
    auto in2 = x.in();
    x.text[0] = 99;
    CHECK_THROWS_WITH(bb.forward(in2, c, ws), Catch::Contains("id 99"));
}

TEST_CASE("backbone: xval proprio -- one [NUM] token per number, layout and names", "[policies][xval]") {
    using BB = policies::backbone<tiny_xval_cfg>;
    constexpr auto lay = BB::layout();
    STATIC_REQUIRE(BB::xval_proprio);
    STATIC_REQUIRE(!policies::backbone<tiny_cfg>::xval_proprio);
    STATIC_REQUIRE(lay.proprio.begin == 8);
    STATIC_REQUIRE(lay.proprio.size() == 8);
    STATIC_REQUIRE(lay.text.begin == 16);
    STATIC_REQUIRE(lay.cls.begin == 19);
    STATIC_REQUIRE(BB::T == policies::backbone<tiny_cfg>::T + 7);
    STATIC_REQUIRE(policies::backbone<tiny_xval3_cfg>::xval_proprio);
    STATIC_REQUIRE(policies::backbone<tiny_xval3_cfg>::layout().proprio.size() == 3);

    auto bb = make_tiny<BB>(test_seed(20));
    std::vector<std::string> names;
    bb.visit_params([&](std::string_view n, auto&) { names.emplace_back(n); });
    CHECK(std::count(names.begin(), names.end(), "proprio_xval.num_embed") == 1);
    CHECK(std::count(names.begin(), names.end(), "proprio_xval.slot_embed") == 1);
    CHECK(std::count(names.begin(), names.end(), "proprio_proj.weight") == 0);

    // h_0 at proprio token i of sequence b = v[b, i] * num_embed + slot_embed[i] + pos_embed[t].
    tiny_inputs<BB> x(2, test_seed(21));
    workspace ws;
    BB::cache c;
    bb.forward(x.in(), c, ws);
    const auto h0 = BB::hidden(c, 0);
    for (std::size_t b = 0; b < 2; ++b)
        for (std::size_t i = 0; i < BB::proprio_dim; ++i)
            for (std::size_t j = 0; j < BB::D; ++j) {
                const float tok = x.proprio[b * BB::proprio_dim + i] * bb.proprio_xval.num_embed.value[j] +
                                  bb.proprio_xval.slot_embed.value[i * BB::D + j];
                const float want = tok + bb.pos_embed.value[(lay.proprio.begin + i) * BB::D + j];
                CHECK(h0(BB::row(b, lay.proprio.begin + i), j) == want);
            }

    // The config JSON names the input only when it is not the default (cache keys unchanged).
    CHECK(policies::backbone_config_json<tiny_xval_cfg>(tiny_vocab).find("proprio_input")->as_string() == "xval");
    CHECK(policies::backbone_config_json<tiny_cfg>(tiny_vocab).find("proprio_input") == nullptr);
}

TEST_CASE("backbone: gradients (xval proprio)", "[policies][xval]") {
    // One sequence of 23 tokens: with two (46 rows) the float central differences sit at the
    // checker's noise edge (measured over 4 seed pairs: one tensor per pair above the 1%
    // tolerance, a different one each time and never an xval parameter, 1.1-3.0% on the three
    // looked at, the error growing as eps^2 above eps 1e-2 and with rounding below); with one
    // sequence it passed on 6 of 6 seed pairs. The
    // batch mapping is checked by the closed-form test above (B = 2) and the layer's own
    // gradient check (B = 2).
    auto bb = make_tiny<policies::backbone<tiny_xval_cfg>>(test_seed(22));
    const auto rep = check_backbone(bb, test_seed(23), 1);
    INFO(rep.str());
    CHECK(rep.passed());
    REQUIRE(rep.find("proprio_xval.num_embed"));
    REQUIRE(rep.find("proprio_xval.slot_embed"));
    REQUIRE(rep.find("proprio"));
}

TEST_CASE("backbone: a linear-proprio backbone's weights carry over to its xval twin", "[policies][xval]") {
    using BL = policies::backbone<tiny_cfg>;
    using BX = policies::backbone<tiny_xval_cfg>;
    STATIC_REQUIRE(policies::same_backbone_but_proprio_input<tiny_xval_cfg, tiny_cfg>());
    STATIC_REQUIRE(!policies::same_backbone_but_proprio_input<tiny_xval_cfg, tiny_tied_cfg>());
    const auto src = make_tiny<BL>(test_seed(24));
    auto dst = make_tiny<BX>(test_seed(25));
    const auto num = dst.proprio_xval.num_embed.value;
    const auto slot = dst.proprio_xval.slot_embed.value;
    policies::copy_backbone_weights(dst, src);
    // Every shared name is copied, the xval tables stay as initialised.
    std::map<std::string, std::vector<float>> from;
    src.visit_params([&](std::string_view n, const auto& p) { from[std::string(n)].assign(p.value.begin(), p.value.end()); });
    dst.visit_params([&](std::string_view n, const auto& p) {
        if (n == "pos_embed" || n.starts_with("proprio_")) return;
        INFO(n);
        CHECK(std::vector<float>(p.value.begin(), p.value.end()) == from.at(std::string(n)));
    });
    CHECK(std::equal(num.begin(), num.end(), dst.proprio_xval.num_embed.value.begin()));
    CHECK(std::equal(slot.begin(), slot.end(), dst.proprio_xval.slot_embed.value.begin()));
    // Positions per token range; the one pretrained proprio position on every number token.
    constexpr auto ll = BL::layout(), lx = BX::layout();
    constexpr std::size_t D = BL::D;
    auto row = [](const auto& bb, std::size_t t) { return std::vector<float>(bb.pos_embed.value.data() + t * D, bb.pos_embed.value.data() + (t + 1) * D); };
    for (std::size_t t = 0; t < ll.image.size(); ++t) CHECK(row(dst, lx.image.begin + t) == row(src, ll.image.begin + t));
    for (std::size_t t = 0; t < ll.wrist.size(); ++t) CHECK(row(dst, lx.wrist.begin + t) == row(src, ll.wrist.begin + t));
    for (std::size_t t = 0; t < ll.text.size(); ++t) CHECK(row(dst, lx.text.begin + t) == row(src, ll.text.begin + t));
    for (std::size_t t = 0; t < ll.cls.size(); ++t) CHECK(row(dst, lx.cls.begin + t) == row(src, ll.cls.begin + t));
    for (std::size_t t = 0; t < lx.proprio.size(); ++t) CHECK(row(dst, lx.proprio.begin + t) == row(src, ll.proprio.begin));

    BX other(tiny_vocab + 1);
    CHECK_THROWS_WITH(policies::copy_backbone_weights(other, src), Catch::Contains("vocabulary has 8 words, the source's 7"));
}

TEST_CASE("backbone: weights carry over to a backbone whose CLS queries are repeated more often", "[policies]") {
    // tiny_cfg (2 queries, 2 copies each) into the same backbone with 3 copies of each query.
    using rep_cfg = policies::backbone_config<8, 2, 16, 2, 3, 2, 3, true, false, gelu_erf, 8, 4, 8>;
    using BS = policies::backbone<tiny_cfg>;
    using BR = policies::backbone<rep_cfg>;
    STATIC_REQUIRE(policies::backbone_carries_over<rep_cfg, tiny_cfg>());
    STATIC_REQUIRE(policies::backbone_carries_over<tiny_xval_cfg, tiny_cfg>());
    STATIC_REQUIRE(!policies::same_backbone_but_proprio_input<rep_cfg, tiny_cfg>());
    STATIC_REQUIRE(!policies::backbone_carries_over<rep_cfg, tiny_tied_cfg>());
    const auto src = make_tiny<BS>(test_seed(26));
    auto dst = make_tiny<BR>(test_seed(27));
    const auto before = dst.pos_embed.value;
    policies::copy_backbone_weights(dst, src);
    std::map<std::string, std::vector<float>> from;
    src.visit_params([&](std::string_view n, const auto& p) { from[std::string(n)].assign(p.value.begin(), p.value.end()); });
    dst.visit_params([&](std::string_view n, const auto& p) {
        if (n == "pos_embed") return;
        INFO(n);
        CHECK(std::vector<float>(p.value.begin(), p.value.end()) == from.at(std::string(n)));
    });
    constexpr auto ls = BS::layout(), lr = BR::layout();
    constexpr std::size_t D = BS::D;
    REQUIRE(lr.cls.size() == 6);
    auto row = [](const auto& bb, std::size_t t) { return std::vector<float>(bb.pos_embed.value.data() + t * D, bb.pos_embed.value.data() + (t + 1) * D); };
    for (std::size_t t = 0; t < ls.image.size(); ++t) CHECK(row(dst, lr.image.begin + t) == row(src, ls.image.begin + t));
    for (std::size_t t = 0; t < ls.text.size(); ++t) CHECK(row(dst, lr.text.begin + t) == row(src, ls.text.begin + t));
    for (std::size_t t = 0; t < ls.proprio.size(); ++t) CHECK(row(dst, lr.proprio.begin + t) == row(src, ls.proprio.begin + t));
    // CLS token k * 2 + q (copy k of query q): the mean of src's copies of q plus dst's own row.
    for (std::size_t k = 0; k < 3; ++k)
        for (std::size_t q = 0; q < 2; ++q)
            for (std::size_t j = 0; j < D; ++j) {
                const std::size_t t = lr.cls.begin + k * 2 + q;
                const float* s0 = src.pos_embed.value.data();
                const double mean = (double(s0[(ls.cls.begin + q) * D + j]) + double(s0[(ls.cls.begin + 2 + q) * D + j])) / 2;
                INFO("copy " << k << " of query " << q << ", column " << j);
                CHECK(dst.pos_embed.value.data()[t * D + j] == Approx(mean + double(before.data()[t * D + j])).margin(1e-7));
            }
    // The copies of one query still differ.
    CHECK(row(dst, lr.cls.begin) != row(dst, lr.cls.begin + 2));
}

TEST_CASE("backbone: a shallower backbone takes the source's first blocks and its final norm", "[policies]") {
    using one_cfg = policies::backbone_config<8, 2, 16, 1, 3, 2, 2, true, false, gelu_erf, 8, 4, 8>;
    using BS = policies::backbone<tiny_cfg>;
    using B1 = policies::backbone<one_cfg>;
    STATIC_REQUIRE(policies::backbone_carries_over<one_cfg, tiny_cfg>());
    STATIC_REQUIRE(!policies::backbone_carries_over<tiny_cfg, one_cfg>());  // no blocks to take
    const auto src = make_tiny<BS>(test_seed(28));
    auto dst = make_tiny<B1>(test_seed(29));
    policies::copy_backbone_weights(dst, src);
    std::map<std::string, std::vector<float>> from;
    src.visit_params([&](std::string_view n, const auto& p) { from[std::string(n)].assign(p.value.begin(), p.value.end()); });
    std::size_t copied = 0;
    dst.visit_params([&](std::string_view n, const auto& p) {
        INFO(n);
        CHECK_FALSE(n.starts_with("blocks.1."));
        CHECK(std::vector<float>(p.value.begin(), p.value.end()) == from.at(std::string(n)));  // same layout: pos_embed too
        ++copied;
    });
    CHECK(copied > 0);
    CHECK(std::equal(dst.final_norm.weight.value.begin(), dst.final_norm.weight.value.end(), src.final_norm.weight.value.begin()));
}

TEST_CASE("backbone: a pretrained backbone's weights carry over to one with more text positions, no CLS and more vocabulary", "[policies]") {
    // tiny_cfg with 5 text positions instead of 3 and no CLS query (DIVA's layout over a VLM).
    using ext_cfg = policies::backbone_config<8, 2, 16, 2, 5, 0, 1, true, false, gelu_erf, 8, 4, 8>;
    using BS = policies::backbone<tiny_cfg>;
    using BE = policies::backbone<ext_cfg>;
    STATIC_REQUIRE(policies::backbone_extends<ext_cfg, tiny_cfg>());
    STATIC_REQUIRE(policies::backbone_extends<tiny_cfg, tiny_cfg>());
    STATIC_REQUIRE(!policies::backbone_extends<tiny_cfg, ext_cfg>());  // a shorter text slot
    STATIC_REQUIRE(!policies::backbone_extends<ext_cfg, tiny_tied_cfg>());
    const auto src = make_tiny<BS>(test_seed(40));
    BE dst(tiny_vocab + 3);
    rng r(test_seed(41));
    dst.init(r);
    const BE before = dst;
    policies::copy_backbone_prefix(dst, src);
    constexpr std::size_t D = BS::D;
    std::map<std::string, std::vector<float>> from;
    src.visit_params([&](std::string_view n, const auto& p) { from[std::string(n)].assign(p.value.begin(), p.value.end()); });
    dst.visit_params([&](std::string_view n, const auto& p) {
        if (n == "pos_embed") return;
        INFO(n);
        const auto& f = from.at(std::string(n));
        if (n == "text_embed.weight" || n == "lm_head.weight") {
            REQUIRE(p.size() == (tiny_vocab + 3) * D);
            CHECK(std::vector<float>(p.value.begin(), p.value.begin() + tiny_vocab * D) == f);
            return;
        }
        CHECK(std::vector<float>(p.value.begin(), p.value.end()) == f);
    });
    // The new vocabulary rows keep their initialisation.
    CHECK(std::equal(dst.text_embed.weight.value.begin() + tiny_vocab * D, dst.text_embed.weight.value.end(),
                     before.text_embed.weight.value.begin() + tiny_vocab * D));
    CHECK(std::equal(dst.lm_head_weight.value.begin() + tiny_vocab * D, dst.lm_head_weight.value.end(),
                     before.lm_head_weight.value.begin() + tiny_vocab * D));
    constexpr auto ls = BS::layout(), le = BE::layout();
    STATIC_REQUIRE(le.cls.size() == 0);
    auto row = [](const auto& bb, std::size_t t) { return std::vector<float>(bb.pos_embed.value.data() + t * D, bb.pos_embed.value.data() + (t + 1) * D); };
    for (std::size_t t = 0; t < ls.image.size(); ++t) CHECK(row(dst, le.image.begin + t) == row(src, ls.image.begin + t));
    for (std::size_t t = 0; t < ls.wrist.size(); ++t) CHECK(row(dst, le.wrist.begin + t) == row(src, ls.wrist.begin + t));
    CHECK(row(dst, le.proprio.begin) == row(src, ls.proprio.begin));
    for (std::size_t t = 0; t < ls.text.size(); ++t) CHECK(row(dst, le.text.begin + t) == row(src, ls.text.begin + t));
    for (std::size_t t = ls.text.size(); t < le.text.size(); ++t) CHECK(row(dst, le.text.begin + t) == row(before, le.text.begin + t));

    BE small(tiny_vocab - 1);
    CHECK_THROWS_WITH(policies::copy_backbone_prefix(small, src), Catch::Contains("6 rows, fewer than the source's 7"));
}

TEST_CASE("backbone: xval proprio, bad proprio input is named", "[policies][xval]") {
    using BB = policies::backbone<tiny_xval_cfg>;
    const auto bb = make_tiny<BB>(test_seed(26));
    tiny_inputs<BB> x(2, test_seed(27));
    auto in = x.in();
    in.proprio = {x.proprio.data(), 1};
    workspace ws;
    BB::cache c;
    CHECK_THROWS_WITH(bb.forward(in, c, ws), Catch::Contains("proprio has 1 rows, batch is 2"));
}

TEST_CASE("backbone: xval proprio checkpoints load strictly", "[policies][xval]") {
    using BX = policies::backbone<tiny_xval_cfg>;
    const word_tokenizer tok(std::vector<std::string>{"pick up the bowl"});
    BX bb(tok.size());
    rng r(test_seed(28));
    bb.init(r);
    const auto path = (std::filesystem::temp_directory_path() / "vlat_policies_backbone_xval.safetensors").string();
    policies::save_pretrained_backbone(path, bb, tok);
    const auto back = policies::load_pretrained_backbone<tiny_xval_cfg>(path);
    CHECK(weights_equal(back.model, bb));
    // A linear-proprio checkpoint is not an xval one: the config says which input it has.
    policies::backbone<tiny_cfg> lin(tok.size());
    lin.init(r);
    policies::save_pretrained_backbone(path, lin, tok);
    CHECK_THROWS_WITH(policies::load_pretrained_backbone<tiny_xval_cfg>(path),
                      Catch::Contains("config 'proprio_input' is missing, this build expects \"xval\""));
    std::filesystem::remove(path);
}
