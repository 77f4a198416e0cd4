// vlat/heads.hpp -- module umbrella: action heads and action tokenizers (docs/heads.md).
#pragma once
#include "vlat/heads/action_tokenizer.hpp"
#include "vlat/heads/bin_token.hpp"
#include "vlat/heads/bins.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/heads/expectation.hpp"
#include "vlat/heads/flow_matching.hpp"
#include "vlat/heads/latent_action_decoder.hpp"
#include "vlat/heads/masked_decoding.hpp"
#include "vlat/heads/masked_diffusion.hpp"
#include "vlat/heads/number.hpp"
#include "vlat/heads/regression.hpp"
#include "vlat/heads/vq_codebook.hpp"
