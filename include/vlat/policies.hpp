// vlat/policies.hpp -- module umbrella: the tiny VLM backbone, its tokenizer and vocabulary, the
// pretrained-backbone presets and VQA pretraining.
#pragma once
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/policies/vqa.hpp"
