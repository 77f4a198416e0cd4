// vlat/core.hpp -- module umbrella: tensors, params, workspace, RNG, checks, concepts, version.
#pragma once
#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/version.hpp"
#include "vlat/core/workspace.hpp"
