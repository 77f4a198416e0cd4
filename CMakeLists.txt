cmake_minimum_required(VERSION 3.21...3.25)  # 3.21: PROJECT_IS_TOP_LEVEL
project(vlat VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Header-only C++20 tensors, layers and policies for vision-language-action models")

option(VLAT_BUILD_TESTS      "Build the Catch2 tests"                     ${PROJECT_IS_TOP_LEVEL})
option(VLAT_BUILD_BENCHMARKS "Build the Google Benchmark binaries"        ${PROJECT_IS_TOP_LEVEL})
option(VLAT_BUILD_EXAMPLES   "Build the examples"                         ${PROJECT_IS_TOP_LEVEL})
option(VLAT_INSTALL          "Generate install and export rules"          ${PROJECT_IS_TOP_LEVEL})
option(VLAT_NATIVE           "Compile vlat's own tests, benches and examples with -march=native" ON)
option(VLAT_WERROR           "Turn warnings into errors in vlat's own tests, benches and examples" OFF)
option(VLAT_SLOW_TESTS       "Register [slow] test cases with ctest"      OFF)
option(VLAT_EXTERN_KERNELS   "Compile the native GEMM and attention kernels once for vlat's own tests and examples" ON)

include(GNUInstallDirs)

# The version lives in two places (here and vlat/core/version.hpp); refuse to configure when they differ.
file(STRINGS ${PROJECT_SOURCE_DIR}/include/vlat/core/version.hpp _vlat_version_lines REGEX "^#define VLAT_VERSION_(MAJOR|MINOR|PATCH) ")
string(REGEX REPLACE "[^0-9;]*([0-9]+)" "\\1" _vlat_header_version "${_vlat_version_lines}")
string(REPLACE ";" "." _vlat_header_version "${_vlat_header_version}")
if(NOT _vlat_header_version STREQUAL PROJECT_VERSION)
  message(FATAL_ERROR "vlat: include/vlat/core/version.hpp says version ${_vlat_header_version}, CMakeLists.txt says ${PROJECT_VERSION}")
endif()

find_package(Eigen3 3.4 REQUIRED CONFIG)

add_library(vlat INTERFACE)
add_library(vlat::vlat ALIAS vlat)
target_compile_features(vlat INTERFACE cxx_std_20)
target_include_directories(vlat INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(vlat INTERFACE Eigen3::Eigen)
find_package(Threads REQUIRED)
target_link_libraries(vlat INTERFACE Threads::Threads)

if(PROJECT_IS_TOP_LEVEL)
  set(CMAKE_CXX_EXTENSIONS OFF)  # -std=c++20, not gnu++20
  if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
  endif()
endif()

# Flags for vlat's own executables only. The INTERFACE target carries no compile options: a
# consumer chooses its own -march (a binary built with -march=native on one machine may not run
# on the next), and its own warning level.
# With VLAT_EXTERN_KERNELS (docs/building.md, "Compile time") a target is compiled with the macro
# of that name and linked to vlat_kernel_instances, the one TU that holds the native GEMM engine
# and fused attention kernels, instead of compiling them itself; HEADER_ONLY opts a target out
# (header hygiene, ISA flag sets, fuzzers, benchmarks: they build exactly what a user's TU does).
function(vlat_target_defaults target)
  cmake_parse_arguments(arg "HEADER_ONLY" "" "" ${ARGN})
  target_link_libraries(${target} PRIVATE vlat::vlat)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic
    $<$<BOOL:${VLAT_NATIVE}>:-march=native> $<$<BOOL:${VLAT_WERROR}>:-Werror>)
  if(VLAT_EXTERN_KERNELS AND NOT arg_HEADER_ONLY)
    if(NOT TARGET vlat_kernel_instances)
      file(CONFIGURE OUTPUT ${PROJECT_BINARY_DIR}/vlat_kernel_instances.cpp
           CONTENT "// Generated: the compiled-once kernels of VLAT_EXTERN_KERNELS.\n#include <vlat/kernels/instantiate.hpp>\n")
      add_library(vlat_kernel_instances STATIC ${PROJECT_BINARY_DIR}/vlat_kernel_instances.cpp)
      vlat_target_defaults(vlat_kernel_instances HEADER_ONLY)
    endif()
    target_compile_definitions(${target} PRIVATE VLAT_EXTERN_KERNELS)
    target_link_libraries(${target} PRIVATE vlat_kernel_instances)
  endif()
endfunction()

if(VLAT_BUILD_TESTS)
  include(CTest)
  if(BUILD_TESTING)
    add_subdirectory(tests)
  endif()
endif()
if(VLAT_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
if(VLAT_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()

# Package: share/ (not lib/) and ARCH_INDEPENDENT because the library is headers only; the
# build-tree export lets consumers find_package(vlat) against a build directory without installing.
if(VLAT_INSTALL)
  include(CMakePackageConfigHelpers)
  set(VLAT_CMAKE_DIR ${CMAKE_INSTALL_DATADIR}/cmake/vlat)
  install(TARGETS vlat EXPORT vlatTargets)
  install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(EXPORT vlatTargets NAMESPACE vlat:: DESTINATION ${VLAT_CMAKE_DIR})
  configure_package_config_file(cmake/vlatConfig.cmake.in ${PROJECT_BINARY_DIR}/vlatConfig.cmake
    INSTALL_DESTINATION ${VLAT_CMAKE_DIR})
  write_basic_package_version_file(${PROJECT_BINARY_DIR}/vlatConfigVersion.cmake
    COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
  install(FILES ${PROJECT_BINARY_DIR}/vlatConfig.cmake ${PROJECT_BINARY_DIR}/vlatConfigVersion.cmake
    DESTINATION ${VLAT_CMAKE_DIR})
  install(FILES LICENSE README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
  export(EXPORT vlatTargets NAMESPACE vlat:: FILE ${PROJECT_BINARY_DIR}/vlatTargets.cmake)
endif()
