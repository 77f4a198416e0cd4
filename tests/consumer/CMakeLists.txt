# A downstream project that uses vlat the way a library user would. CONSUMER_MODE selects how:
#   find_package      find_package(vlat) from vlat_DIR / CMAKE_PREFIX_PATH (build tree or install)
#   add_subdirectory  add_subdirectory(${VLAT_SOURCE_DIR})
#   fetchcontent      FetchContent_Declare(vlat SOURCE_DIR ${VLAT_SOURCE_DIR}) + MakeAvailable
#   fetchcontent_url  FetchContent_Declare(vlat URL ${VLAT_URL}) (a source tarball) + MakeAvailable
# It sets no -march and no C++ standard of its own: everything must come from vlat::vlat.
cmake_minimum_required(VERSION 3.21...3.25)
project(vlat_consumer LANGUAGES CXX)

set(CONSUMER_MODE "find_package" CACHE STRING "find_package | add_subdirectory | fetchcontent | fetchcontent_url")
set(VLAT_EXPECTED_VERSION "" CACHE STRING "version the consumer must see")
set(VLAT_EXPECTED_DIR_PREFIX "" CACHE PATH "find_package mode: vlat_DIR must lie under this path")

if(CONSUMER_MODE STREQUAL "find_package")
  find_package(vlat ${VLAT_EXPECTED_VERSION} EXACT REQUIRED CONFIG)
  message(STATUS "vlat ${vlat_VERSION} from ${vlat_DIR}")
  if(VLAT_EXPECTED_DIR_PREFIX)
    file(REAL_PATH "${vlat_DIR}" _found)
    file(REAL_PATH "${VLAT_EXPECTED_DIR_PREFIX}" _want)
    string(FIND "${_found}/" "${_want}/" _pos)
    if(NOT _pos EQUAL 0)
      message(FATAL_ERROR "vlat was found at ${_found}, expected under ${_want}")
    endif()
  endif()
elseif(CONSUMER_MODE STREQUAL "add_subdirectory")
  add_subdirectory(${VLAT_SOURCE_DIR} vlat EXCLUDE_FROM_ALL)
elseif(CONSUMER_MODE STREQUAL "fetchcontent")
  include(FetchContent)
  FetchContent_Declare(vlat SOURCE_DIR ${VLAT_SOURCE_DIR})
  FetchContent_MakeAvailable(vlat)
elseif(CONSUMER_MODE STREQUAL "fetchcontent_url")
  include(FetchContent)
  FetchContent_Declare(vlat URL ${VLAT_URL})
  FetchContent_MakeAvailable(vlat)
else()
  message(FATAL_ERROR "unknown CONSUMER_MODE '${CONSUMER_MODE}'")
endif()

if(NOT TARGET vlat::vlat)
  message(FATAL_ERROR "vlat::vlat is not defined in mode ${CONSUMER_MODE}")
endif()
# The library must not impose code-generation or warning flags on its users.
get_target_property(_opts vlat::vlat INTERFACE_COMPILE_OPTIONS)
if(_opts)
  message(FATAL_ERROR "vlat::vlat carries compile options '${_opts}'; it must carry none")
endif()

# CONSUMER_EXTERN_KERNELS: the opt-in compiled-once kernels (docs/building.md, "Compile time"):
# the macro on every TU and vlat/kernels/instantiate.hpp in exactly one of them.
option(CONSUMER_EXTERN_KERNELS "Build consumer_app with VLAT_EXTERN_KERNELS and instances.cpp" OFF)
if(CONSUMER_EXTERN_KERNELS)
  add_executable(consumer_app main.cpp instances.cpp)
  target_compile_definitions(consumer_app PRIVATE VLAT_EXTERN_KERNELS)
else()
  add_executable(consumer_app main.cpp)
endif()
target_link_libraries(consumer_app PRIVATE vlat::vlat)
# vlat's headers must be warning-free for users with strict flags (under add_subdirectory they
# are plain -I, not -isystem, so any warning in them fails this build).
target_compile_options(consumer_app PRIVATE -Wall -Wextra -Wpedantic -Werror)
if(VLAT_EXPECTED_VERSION)
  target_compile_definitions(consumer_app PRIVATE VLAT_EXPECTED_VERSION="${VLAT_EXPECTED_VERSION}")
endif()
