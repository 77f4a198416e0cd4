// vlat/vlat.hpp -- the whole library. Users include this or a module umbrella (vlat/core.hpp, ...).
#pragma once
#include "vlat/core.hpp"
#include "vlat/kernels.hpp"
#if __has_include("vlat/layers.hpp")
#include "vlat/layers.hpp"
#endif
#if __has_include("vlat/train.hpp")
#include "vlat/train.hpp"
#endif
#if __has_include("vlat/io.hpp")
#include "vlat/io.hpp"
#endif
#if __has_include("vlat/heads.hpp")
#include "vlat/heads.hpp"
#endif
#if __has_include("vlat/sim.hpp")
#include "vlat/sim.hpp"
#endif
#if __has_include("vlat/analysis.hpp")
#include "vlat/analysis.hpp"
#endif
#if __has_include("vlat/policies.hpp")
#include "vlat/policies.hpp"
#endif
#define VLAT_VERSION_MAJOR 0
#define VLAT_VERSION_MINOR 1
#define VLAT_VERSION_PATCH 0
