// vlat/policies.hpp -- module umbrella: the tiny VLM backbone, its tokenizer and vocabulary, the
// pretrained-backbone presets, VQA pretraining, the policy template, the recipe helpers and the
// recipes (ActAlign, Anchor-and-Align, DIVA, the action-head study, UniVLA and its latent action model).
#pragma once
#include "vlat/policies/actalign.hpp"
#include "vlat/policies/anchor_align.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/diva.hpp"
#include "vlat/policies/latent_action_model.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/recipe.hpp"
#include "vlat/policies/regression_vla.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/policies/univla.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/policies/vqa.hpp"
