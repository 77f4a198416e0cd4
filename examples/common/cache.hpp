// examples/common/cache.hpp -- where the examples keep the pretrained mini-VLM cache:
// $VLAT_CACHE_DIR when set, else the build directory's vlat_cache/ (VLAT_DEFAULT_CACHE_DIR, set by
// examples/CMakeLists.txt), else ./vlat_cache.
#pragma once

#include <cstdlib>
#include <string>

namespace vlat::examples {

inline std::string default_cache_dir() {
    if (const char* env = std::getenv("VLAT_CACHE_DIR"); env != nullptr && *env != '\0') return env;
#ifdef VLAT_DEFAULT_CACHE_DIR
    return VLAT_DEFAULT_CACHE_DIR;
#else
    return "vlat_cache";
#endif
}

}  // namespace vlat::examples
