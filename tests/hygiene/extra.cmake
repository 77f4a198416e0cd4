# Header hygiene: every public header under include/vlat/ must compile on its own (it includes
# what it uses) and twice in a row (include guard). One generated TU per header, compiled as an
# OBJECT library in the default build with vlat's warning flags, so a header that fails breaks
# the build and therefore scripts/test.sh. The glob re-runs at build time (CONFIGURE_DEPENDS), so
# new headers are picked up without touching this file.
#
# Excluded: include/vlat/kernels/arch/<isa>/ -- internal, not self-contained by design. They
# specialise simd::vec declared in kernels/simd/vec.hpp, which includes exactly the one matching
# the -m flags of the build; they are compiled here through simd/vec.hpp (x86 ISAs the build
# enables) and by scripts/check_aarch64.sh (NEON).
file(GLOB_RECURSE _vlat_headers CONFIGURE_DEPENDS RELATIVE ${PROJECT_SOURCE_DIR}/include
     ${PROJECT_SOURCE_DIR}/include/vlat/*.hpp)
list(FILTER _vlat_headers EXCLUDE REGEX "^vlat/kernels/arch/")
list(SORT _vlat_headers)

set(_hygiene_tus "")
foreach(h IN LISTS _vlat_headers)
  string(MAKE_C_IDENTIFIER "${h}" _id)
  set(_tu ${CMAKE_CURRENT_BINARY_DIR}/hygiene/${_id}.cpp)
  # file(CONFIGURE) rewrites only on change, so re-configuring does not recompile every TU.
  file(CONFIGURE OUTPUT ${_tu} CONTENT "#include <${h}>\n#include <${h}>\n")
  list(APPEND _hygiene_tus ${_tu})
endforeach()

# Drop TUs of headers that were removed since the last configure.
file(GLOB _stale ${CMAKE_CURRENT_BINARY_DIR}/hygiene/*.cpp)
list(REMOVE_ITEM _stale ${_hygiene_tus})
if(_stale)
  file(REMOVE ${_stale})
endif()

if(_hygiene_tus)
  add_library(vlat_header_hygiene OBJECT ${_hygiene_tus})
  vlat_target_defaults(vlat_header_hygiene HEADER_ONLY)
  # These TUs only prove that headers compile; -O0 (last -O wins) spares the optimiser's time,
  # which matters once heavy headers (Eigen-based sim/) take tens of seconds each.
  target_compile_options(vlat_header_hygiene PRIVATE -O0)
endif()

# AArch64 / NEON: the SIMD, RNG, kernel and layer tests cross-compiled and run under qemu
# (scripts/check_aarch64.sh; docs/building.md has what runs and how long it takes). Objects are
# kept in the build tree, so later runs recompile only what changed. Skipped (exit 77) when the
# cross compiler, qemu or ninja is not installed.
add_test(NAME aarch64_neon_simd
  COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/check_aarch64.sh --no-install ${CMAKE_CURRENT_BINARY_DIR}/aarch64)
set_tests_properties(aarch64_neon_simd PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1800 LABELS portability)

# x86 ISA flag combinations: the SIMD tests TU (every ABI the flags enable, instantiated) is
# compiled once per -m combination a user may pick, independent of VLAT_NATIVE, so an ABI whose
# intrinsics need a flag the selection in kernels/simd/abi.hpp does not require fails the build
# here instead of in a user's. Compile-only: the build machine may lack the instructions.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(_isa_variants "baseline:" "avx2:-mavx2 -mfma" "avx512f_only:-mavx512f" "avx512:-mavx512f -mfma"
                    "x86_64_v4:-march=x86-64-v4" "no_simd:-mavx512f -mfma -DVLAT_NO_SIMD")
  foreach(v IN LISTS _isa_variants)
    string(FIND "${v}" ":" _colon)
    string(SUBSTRING "${v}" 0 ${_colon} _name)
    math(EXPR _colon "${_colon} + 1")
    string(SUBSTRING "${v}" ${_colon} -1 _flags)
    separate_arguments(_kv UNIX_COMMAND "${_flags}")
    add_library(vlat_isa_${_name} OBJECT ${PROJECT_SOURCE_DIR}/tests/kernels/simd_test.cpp)
    target_link_libraries(vlat_isa_${_name} PRIVATE vlat::vlat Catch2::Catch2)
    target_include_directories(vlat_isa_${_name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
    # -O0 is enough: a target-option mismatch in an always_inline intrinsic is an error at -O0 too.
    target_compile_options(vlat_isa_${_name} PRIVATE -O0 -Wall -Wextra -Wpedantic ${_kv}
      $<$<BOOL:${VLAT_WERROR}>:-Werror>)
  endforeach()
endif()

# The dependency rule of include/vlat/ (tests/hygiene/include_rules.cmake has the table): every
# header's #include lines, checked in ctest. The second entry runs the same check on a small tree
# written here with a layer that includes a policy and a kernel that includes Eigen, and passes
# only when the check names both.
add_test(NAME include_rules
         COMMAND ${CMAKE_COMMAND} -DVLAT_INCLUDE_ROOT=${PROJECT_SOURCE_DIR}/include
                 -P ${CMAKE_CURRENT_LIST_DIR}/include_rules.cmake)
set_tests_properties(include_rules PROPERTIES LABELS hygiene)
set(_bad_root ${CMAKE_CURRENT_BINARY_DIR}/include_rules_bad)
file(CONFIGURE OUTPUT ${_bad_root}/vlat/layers/upward.hpp
     CONTENT "#pragma once\n#include \"vlat/core/tensor.hpp\"\n#include \"vlat/policies/policy.hpp\"\n")
file(CONFIGURE OUTPUT ${_bad_root}/vlat/kernels/eigen.hpp CONTENT "#pragma once\n#include <Eigen/Core>\n")
file(CONFIGURE OUTPUT ${_bad_root}/vlat/sim/ok.hpp
     CONTENT "#pragma once\n#include \"vlat/core/assert.hpp\"\n#include \"vlat/io/file.hpp\"\n#include <Eigen/Core>\n")
add_test(NAME include_rules_rejects_violations
         COMMAND ${CMAKE_COMMAND} -DVLAT_INCLUDE_ROOT=${_bad_root} -P ${CMAKE_CURRENT_LIST_DIR}/include_rules.cmake)
set_tests_properties(include_rules_rejects_violations PROPERTIES LABELS hygiene
  PASS_REGULAR_EXPRESSION "2 include\\(s\\) against the dependency rule:.*vlat/kernels/eigen.hpp:2: kernels must not include <Eigen/Core>.*vlat/layers/upward.hpp:3: layers must not include vlat/policies/policy.hpp")
