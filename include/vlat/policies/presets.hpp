// vlat/policies/presets.hpp -- the miniature pretrained VLM: its config, text slot, checkpoint.
//
// tiny_vlm_config: D = 128, 4 heads, MLP 512, 3 pre-LayerNorm blocks, a 20-token text slot, one
// CLS query, the wrist camera on, an untied LM head, GELU (erf), 64 x 64 frames in 16 x 16 patches
// and the 8-D proprio slot: 16 + 16 patches + 1 proprio + 20 words + 1 CLS = 54 tokens. It is the
// flagship policy's backbone, so a pretrained tiny_vlm drops into every policy built on it.
//
// Text slot (encode_text_slot / encode_instruction): the text is split into words as
// word_tokenizer::split does and the FIRST L words are kept; the rest are dropped (right
// truncation, reported in text_slot::dropped). Unknown words map to <unk>; padding is <pad> with
// valid = 0. The last valid position (text_slot::last) is where VQA answers are read and where
// later recipes read their language-side predictions; an empty text has no valid position.
//
// Checkpoint (save_pretrained_backbone / load_pretrained_backbone): io::save_checkpoint with the
// model config as JSON (backbone_config_json) and the vocabulary as word_tokenizer::to_string in
// metadata "vocabulary". Loading reads the file once; before anything is sized from the
// vocabulary it counts the words (at most max_vocabulary_words) and compares the count with the
// header's shape of "text_embed.weight" (and "lm_head.weight" when untied), so a file whose word
// list does not fit its tensors is rejected in bounded memory. Then it checks the config against
// Cfg (naming the first field that differs), builds the tokenizer, sizes the text embedding and LM
// head and loads every weight strictly, rejecting NaN / Inf values unless
// checkpoint_options::allow_non_finite is set.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/tokenizer.hpp"

namespace vlat::policies {

// D=128, 4 heads, MLP 512, 3 blocks, 20 text tokens, 1 CLS, wrist camera on, untied LM head.
using tiny_vlm_config = backbone_config<128, 4, 512, 3, 20, 1, 1, true, false, gelu_erf, 64, 16, 8>;
using tiny_vlm = backbone<tiny_vlm_config>;

// Encodes text into a fixed slot: ids (L) and valid (L, or empty). Returns the number of words kept.
inline std::size_t encode_text_slot(const word_tokenizer& tok, std::string_view text, std::span<std::int32_t> ids,
                                    std::span<std::uint8_t> valid = {}, std::size_t* dropped = nullptr) {
    VLAT_CHECK(valid.empty() || valid.size() == ids.size(),
               "encode_text_slot: valid has " << valid.size() << " entries, ids " << ids.size());
    const auto words = word_tokenizer::split(text);
    const std::size_t kept = words.size() < ids.size() ? words.size() : ids.size();
    for (std::size_t t = 0; t < ids.size(); ++t) {
        ids[t] = t < kept ? tok.id(words[t]) : word_tokenizer::pad_id;
        if (!valid.empty()) valid[t] = t < kept ? 1 : 0;
    }
    if (dropped) *dropped = words.size() - kept;
    return kept;
}

template <std::size_t L>
struct text_slot {
    std::array<std::int32_t, L> ids{};
    std::array<std::uint8_t, L> valid{};
    std::size_t words = 0;    // valid positions 0 .. words - 1
    std::size_t dropped = 0;  // words cut by the truncation
    // Index (within the slot) of the last valid token.
    std::size_t last() const {
        VLAT_CHECK(words > 0, "text_slot::last: the text has no words");
        return words - 1;
    }
};

template <std::size_t L = tiny_vlm_config::text_tokens>
text_slot<L> encode_instruction(const word_tokenizer& tok, std::string_view text) {
    text_slot<L> s;
    s.words = encode_text_slot(tok, text, s.ids, s.valid, &s.dropped);
    return s;
}

// ---- checkpoint ---------------------------------------------------------------------------------

inline constexpr std::string_view vocabulary_key = "vocabulary";

template <class Cfg>
io::json::value backbone_config_json(std::size_t vocab_size) {
    using io::json::value;
    value v = value::make_object();
    auto num = [](std::size_t x) { return value::make_number(std::uint64_t(x)); };
    v.set("model", value::make_string("vlat.backbone"));
    v.set("dim", num(Cfg::dim));
    v.set("n_heads", num(Cfg::n_heads));
    v.set("mlp_dim", num(Cfg::mlp_dim));
    v.set("n_blocks", num(Cfg::n_blocks));
    v.set("text_tokens", num(Cfg::text_tokens));
    v.set("n_cls", num(Cfg::n_cls));
    v.set("cls_repeat", num(Cfg::cls_repeat));
    v.set("wrist", value::make_bool(Cfg::wrist));
    v.set("tied_lm_head", value::make_bool(Cfg::tied_lm_head));
    v.set("activation", value::make_string(Cfg::act::name));
    v.set("image_size", num(Cfg::image_size));
    v.set("patch", num(Cfg::patch));
    v.set("proprio_dim", num(Cfg::proprio_dim));
    // Only when not the default, so that the JSON (and the mini-VLM cache keys made from it) of
    // every linear-proprio config stays as it was.
    if constexpr (backbone<Cfg>::xval_proprio) v.set("proprio_input", value::make_string(proprio_input_name(backbone<Cfg>::proprio_in)));
    v.set("vocab_size", num(vocab_size));
    return v;
}

// Options of load_pretrained_backbone and load_policy.
struct checkpoint_options {
    bool allow_non_finite = false;  // load NaN / +-Inf weights as they are (default: an error naming the tensor)
};

namespace detail {

// The word list of checkpoint f, checked against the file's header before anything is built from
// it: at most max_vocabulary_words words, and the tensors "<prefix>text_embed.weight" (and
// "<prefix>lm_head.weight" for an untied head) of shape [words, D]. Errors start with `where`.
template <class Backbone>
std::string_view checked_vocabulary(const io::safetensors_view& f, const std::string& where, const std::string& prefix) {
    const auto it = f.metadata().find(std::string(vocabulary_key));
    VLAT_CHECK(it != f.metadata().end(), where << ": metadata '" << vocabulary_key << "' missing");
    const std::string_view vocab = it->second;
    const std::size_t n = word_tokenizer::count_words(vocab);
    VLAT_CHECK(n <= max_vocabulary_words, where << ": vocabulary has " << n << " words, more than the limit of " << max_vocabulary_words
                                                << " (max_vocabulary_words)");
    const std::vector<std::size_t> want{n, Backbone::D};
    auto check = [&](const std::string& name) {
        VLAT_CHECK(f.contains(name), where << ": tensor '" << name << "' missing (the vocabulary of " << n << " words needs "
                                           << io::shape_string(want) << ")");
        const io::tensor_entry& e = f.entry(name);
        VLAT_CHECK(io::same_shape(e.shape, want), where << ": vocabulary has " << n << " words but tensor '" << name << "' is "
                                          << io::shape_string(e.shape) << " (expected " << io::shape_string(want) << ")");
    };
    check(prefix + "text_embed.weight");
    if constexpr (!Backbone::tied_lm_head) check(prefix + "lm_head.weight");
    return vocab;
}

inline io::load_options weight_load_options(const checkpoint_options& opt) {
    io::load_options o;
    o.allow_non_finite = opt.allow_non_finite;
    return o;
}

}  // namespace detail

// extra: more metadata pairs (e.g. the training command and accuracy), stored verbatim.
template <class Cfg>
void save_pretrained_backbone(const std::string& path, const backbone<Cfg>& bb, const word_tokenizer& tok,
                              const std::map<std::string, std::string>& extra = {}) {
    VLAT_CHECK(bb.vocab_size() == tok.size(), "save_pretrained_backbone: backbone vocabulary " << bb.vocab_size()
                                                   << " != tokenizer vocabulary " << tok.size());
    io::checkpoint_meta meta;
    meta.config = backbone_config_json<Cfg>(tok.size());
    meta.extra = extra;
    meta.extra[std::string(vocabulary_key)] = tok.to_string();
    io::save_checkpoint(path, bb, meta);
}

template <class Cfg>
struct pretrained_backbone {
    backbone<Cfg> model;
    word_tokenizer tokenizer;
    io::checkpoint_meta meta;
};

// Reads a checkpoint written by save_pretrained_backbone into a backbone of config Cfg.
template <class Cfg = tiny_vlm_config>
pretrained_backbone<Cfg> load_pretrained_backbone(const std::string& path, const checkpoint_options& opt = {}) {
    const std::string where = "load_pretrained_backbone: " + path;
    const io::safetensors_view f = io::safetensors_view::load(path);  // the only read of the file
    const std::string_view vocab = detail::checked_vocabulary<backbone<Cfg>>(f, where, "");
    const auto ct = f.metadata().find("vlat.config");
    VLAT_CHECK(ct != f.metadata().end(), where << ": metadata 'vlat.config' missing");
    const io::json::value config = io::json::parse(ct->second);
    VLAT_CHECK(config.is_object(), where << ": config is not a JSON object");
    const io::json::value want = backbone_config_json<Cfg>(word_tokenizer::count_words(vocab));
    for (const auto& [key, v] : want.as_object()) {
        const io::json::value* got = config.find(key);
        VLAT_CHECK(got != nullptr && got->dump() == v.dump(), where << ": config '" << key << "' is "
                                                                    << (got ? got->dump() : std::string("missing"))
                                                                    << ", this build expects " << v.dump());
    }
    pretrained_backbone<Cfg> out;
    try {
        out.tokenizer = word_tokenizer::from_string(vocab);
        out.model.set_vocab(out.tokenizer.size());
        out.meta = io::load_checkpoint(f, out.model, detail::weight_load_options(opt));
    } catch (const vlat::error& e) {
        throw vlat::error(path + ": " + e.what());
    }
    return out;
}

}  // namespace vlat::policies
