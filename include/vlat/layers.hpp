// vlat/layers.hpp -- module umbrella: layer templates with explicit backward passes.
#pragma once
#include "vlat/layers/common.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/linear.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/layers/norm.hpp"
#include "vlat/layers/sequential.hpp"
#include "vlat/layers/attention.hpp"
#include "vlat/layers/lora.hpp"
#include "vlat/layers/transformer_block.hpp"
#include "vlat/layers/conv.hpp"
#include "vlat/layers/number_embedding.hpp"
#include "vlat/layers/time_embedding.hpp"
