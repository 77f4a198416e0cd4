// vlat/vlat.hpp -- the whole library. Users include this or a module umbrella (vlat/core.hpp, ...).
#pragma once
#include "vlat/core.hpp"
#include "vlat/kernels.hpp"
#include "vlat/layers.hpp"
#include "vlat/train.hpp"
#include "vlat/io.hpp"
#include "vlat/heads.hpp"
#include "vlat/sim.hpp"
#include "vlat/policies.hpp"
#include "vlat/recipes.hpp"
#include "vlat/analysis.hpp"
#include "vlat/core/version.hpp"
