// vlat/policies/tokenizer.hpp -- word-level tokenizer over the tabletop world's vocabulary.
//
// A word is a maximal run of ASCII letters and digits, lower-cased; every other character
// separates words ("Put the bowl on the plate." -> put the bowl on the plate). The vocabulary is
// built from a corpus (instructions, their rewrites, VQA questions and answers) plus the words
// every recipe needs whether or not the corpus has them: the six direction words (up, down, left,
// right, front, back) and yes/no. Ids:
//   0 <pad>   padding of a fixed-length text slot
//   1 <unk>   any word outside the vocabulary (lenient encode)
//   2..       the words in lexicographic order, so the ids do not depend on corpus order.
// The vocabulary serialises to one word per line (to_string / from_string), which is how a
// backbone checkpoint carries it (metadata key "vocabulary"). A vocabulary holds at most
// max_vocabulary_words words (specials included): the embedding and LM head are sized from it, so
// a file's word list must not decide how much memory a load takes.
#pragma once

#include <algorithm>
#include <cctype>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "vlat/core/assert.hpp"

namespace vlat::policies {

// The tabletop vocabulary has a few hundred words; 65,536 leaves room for any corpus of the world
// and bounds a text embedding of D = 128 floats to 32 MiB.
inline constexpr std::size_t max_vocabulary_words = 65536;

class word_tokenizer {
public:
    static constexpr std::int32_t pad_id = 0;
    static constexpr std::int32_t unk_id = 1;
    static constexpr std::string_view pad_token = "<pad>";
    static constexpr std::string_view unk_token = "<unk>";
    // Words always present (ACL direction targets and VQA yes/no answers).
    static constexpr std::string_view required_words[] = {"up", "down", "left", "right", "front", "back", "yes", "no"};

    word_tokenizer() { build({}); }
    // Builds the vocabulary from every word of every text in corpus, plus required_words.
    explicit word_tokenizer(std::span<const std::string> corpus) { build(corpus); }

    // Splits text into lower-cased words (see the file header).
    static std::vector<std::string> split(std::string_view text) {
        std::vector<std::string> out;
        std::string cur;
        for (char ch : text) {
            const auto u = static_cast<unsigned char>(ch);
            if (std::isalnum(u) && u < 128) {
                cur.push_back(static_cast<char>(std::tolower(u)));
            } else if (!cur.empty()) {
                out.push_back(std::move(cur));
                cur.clear();
            }
        }
        if (!cur.empty()) out.push_back(std::move(cur));
        return out;
    }

    std::size_t size() const noexcept { return words_.size(); }
    bool contains(std::string_view word) const { return index_.count(std::string(word)) != 0; }

    // Id of one word (already split and lower-cased); unk_id when absent, or an error naming the
    // word when strict.
    std::int32_t id(std::string_view word, bool strict = false) const {
        const auto it = index_.find(std::string(word));
        if (it != index_.end()) return it->second;
        VLAT_CHECK(!strict, "word_tokenizer: unknown word '" << word << "' (vocabulary of " << size() << " words)");
        return unk_id;
    }
    const std::string& word(std::int32_t id) const {
        VLAT_CHECK(id >= 0 && std::size_t(id) < size(), "word_tokenizer: id " << id << " outside vocabulary [0, " << size() << ")");
        return words_[std::size_t(id)];
    }

    // text -> ids, one per word. strict: an unknown word throws naming the word and the text.
    std::vector<std::int32_t> encode(std::string_view text, bool strict = false) const {
        std::vector<std::int32_t> ids;
        for (const auto& w : split(text)) {
            const auto it = index_.find(w);
            if (it != index_.end()) {
                ids.push_back(it->second);
            } else {
                VLAT_CHECK(!strict, "word_tokenizer: unknown word '" << w << "' in \"" << text << "\"");
                ids.push_back(unk_id);
            }
        }
        return ids;
    }
    // text -> exactly out.size() ids, padded with pad_id; valid[t] = 1 for a word, 0 for padding
    // (valid may be empty). A text longer than the slot throws (naming both lengths).
    void encode_padded(std::string_view text, std::span<std::int32_t> out, std::span<std::uint8_t> valid = {},
                       bool strict = false) const {
        VLAT_CHECK(valid.empty() || valid.size() == out.size(),
                   "word_tokenizer::encode_padded: valid has " << valid.size() << " entries, ids " << out.size());
        const auto ids = encode(text, strict);
        VLAT_CHECK(ids.size() <= out.size(), "word_tokenizer::encode_padded: \"" << text << "\" has " << ids.size()
                                                 << " words, the text slot holds " << out.size());
        for (std::size_t t = 0; t < out.size(); ++t) {
            out[t] = t < ids.size() ? ids[t] : pad_id;
            if (!valid.empty()) valid[t] = t < ids.size() ? 1 : 0;
        }
    }
    // ids -> words joined by single spaces; padding is skipped.
    std::string decode(std::span<const std::int32_t> ids) const {
        std::string s;
        for (auto i : ids) {
            if (i == pad_id) continue;
            if (!s.empty()) s.push_back(' ');
            s += word(i);
        }
        return s;
    }

    // One word per line, id order (specials included).
    std::string to_string() const {
        std::string s;
        for (const auto& w : words_) s.append(w).push_back('\n');
        return s;
    }
    // Number of words from_string(s) would read (one per line, a final newline optional), counted
    // without building anything.
    static std::size_t count_words(std::string_view s) noexcept {
        if (s.empty()) return 0;
        const auto lines = static_cast<std::size_t>(std::count(s.begin(), s.end(), '\n'));
        return s.back() == '\n' ? lines : lines + 1;
    }
    // Inverse of to_string; checks the special tokens and the size cap, rejects duplicates (naming
    // the line).
    static word_tokenizer from_string(std::string_view s) {
        const std::size_t n = count_words(s);
        VLAT_CHECK(n <= max_vocabulary_words, "word_tokenizer::from_string: vocabulary has " << n << " words, more than the limit of "
                                                  << max_vocabulary_words << " (max_vocabulary_words)");
        word_tokenizer t;
        t.words_.clear();
        t.index_.clear();
        std::size_t line = 0, pos = 0;
        while (pos < s.size()) {
            const std::size_t nl = s.find('\n', pos);
            const std::string w(s.substr(pos, nl == std::string_view::npos ? std::string_view::npos : nl - pos));
            pos = nl == std::string_view::npos ? s.size() : nl + 1;
            VLAT_CHECK(!w.empty(), "word_tokenizer::from_string: empty word on line " << line + 1);
            VLAT_CHECK(t.index_.emplace(w, std::int32_t(t.words_.size())).second,
                       "word_tokenizer::from_string: duplicate word '" << w << "' on line " << line + 1);
            t.words_.push_back(w);
            ++line;
        }
        VLAT_CHECK(t.words_.size() >= 2 && t.words_[0] == pad_token && t.words_[1] == unk_token,
                   "word_tokenizer::from_string: the first two lines must be " << pad_token << " and " << unk_token);
        return t;
    }

private:
    void build(std::span<const std::string> corpus) {
        std::vector<std::string> all;
        for (const auto& text : corpus)
            for (auto& w : split(text)) all.push_back(std::move(w));
        for (auto w : required_words) all.emplace_back(w);
        std::sort(all.begin(), all.end());
        all.erase(std::unique(all.begin(), all.end()), all.end());
        words_.clear();
        index_.clear();
        words_.emplace_back(pad_token);
        words_.emplace_back(unk_token);
        words_.insert(words_.end(), all.begin(), all.end());
        for (std::size_t i = 0; i < words_.size(); ++i) index_.emplace(words_[i], std::int32_t(i));
    }

    std::vector<std::string> words_;
    std::unordered_map<std::string, std::int32_t> index_;
};

}  // namespace vlat::policies
