// vlat/policies/vocabulary.hpp -- the word tokenizer over the tabletop world's language.
//
// world_tokenizer() is the word_tokenizer built from sim::world_corpus() (sim/language.hpp): every
// instruction, perturbed instruction, VQA question and answer word of the world. Ids are sorted by
// word, so they depend only on the set of words; a checkpoint carries the vocabulary it was
// trained with anyway (metadata "vocabulary").
#pragma once

#include <string>
#include <vector>

#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/language.hpp"

namespace vlat::policies {

inline word_tokenizer world_tokenizer() {
    const std::vector<std::string> corpus = sim::world_corpus();
    return word_tokenizer(corpus);
}

}  // namespace vlat::policies
