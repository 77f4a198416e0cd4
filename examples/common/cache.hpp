// examples/common/cache.hpp -- where the examples keep the pretrained mini-VLM cache:
// $VLAT_CACHE_DIR when set, else the build directory's vlat_cache/ (VLAT_DEFAULT_CACHE_DIR, set by
// examples/CMakeLists.txt), else ./vlat_cache; and which mini-VLM a run reads (the quick one with
// --quick, else the default recipe).
#pragma once

#include <cstdlib>
#include <string>

#include "vlat/recipes/pretrained.hpp"

namespace vlat::examples {

inline std::string default_cache_dir() {
    if (const char* env = std::getenv("VLAT_CACHE_DIR"); env != nullptr && *env != '\0') return env;
#ifdef VLAT_DEFAULT_CACHE_DIR
    return VLAT_DEFAULT_CACHE_DIR;
#else
    return "vlat_cache";
#endif
}

inline recipes::mini_vlm_recipe mini_vlm_recipe_for(bool quick) { return quick ? recipes::mini_vlm_recipe::quick() : recipes::mini_vlm_recipe{}; }

}  // namespace vlat::examples
