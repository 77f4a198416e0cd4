// vlat/recipes.hpp -- the five published training recipes on the policy skeleton, VQA
// pretraining, and the experiment harness (docs/recipes/).
#pragma once
#include "vlat/recipes/actalign.hpp"
#include "vlat/recipes/action_heads.hpp"
#include "vlat/recipes/anchor_align.hpp"
#include "vlat/recipes/diva.hpp"
#include "vlat/recipes/harness.hpp"
#include "vlat/recipes/latent_action_model.hpp"
#include "vlat/recipes/pretrained.hpp"
#include "vlat/recipes/runs.hpp"
#include "vlat/recipes/univla.hpp"
#include "vlat/recipes/vqa.hpp"
