// vlat/core/version.hpp -- the library's version (CMakeLists.txt's project version must agree;
// configuring fails when they differ).
#pragma once

#include <string>

#define VLAT_VERSION_MAJOR 0
#define VLAT_VERSION_MINOR 1
#define VLAT_VERSION_PATCH 0

namespace vlat {

// "MAJOR.MINOR.PATCH"
inline std::string version_string() {
    return std::to_string(VLAT_VERSION_MAJOR) + "." + std::to_string(VLAT_VERSION_MINOR) + "." + std::to_string(VLAT_VERSION_PATCH);
}

}  // namespace vlat
