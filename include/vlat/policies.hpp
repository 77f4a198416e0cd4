// vlat/policies.hpp -- module umbrella: the tiny VLM backbone and its tokenizer.
#pragma once
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/tokenizer.hpp"
