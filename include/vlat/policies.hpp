// vlat/policies.hpp -- module umbrella: what a user deploys. The tiny VLM backbone, its tokenizer
// and the world vocabulary, the pretrained-backbone presets, the normalizer, the policy template
// with its session and checkpoints, demonstrations as training samples, and the closed-loop
// runners. The recipes built on them are in vlat/recipes.hpp.
#pragma once
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/demo_set.hpp"
#include "vlat/policies/normalizer.hpp"
#include "vlat/policies/policy.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/runner.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/policies/vocabulary.hpp"
