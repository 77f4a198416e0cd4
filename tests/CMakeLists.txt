# One Catch2 main TU shared by every test executable; one executable per area folder
# (tests/<area>/*_test.cpp -> vlat_tests_<area>); every TEST_CASE is a ctest entry.
# An area may add its own rules in tests/<area>/extra.cmake (fixtures, example runs, ...).
find_package(Catch2 2.13 REQUIRED CONFIG)
# vlat_catch_discover: catch_discover_tests that also registers test names holding ';'.
include(${CMAKE_CURRENT_SOURCE_DIR}/support/catch_discover.cmake)

add_library(vlat_catch_main OBJECT catch_main.cpp)
target_link_libraries(vlat_catch_main PUBLIC Catch2::Catch2)
target_compile_features(vlat_catch_main PUBLIC cxx_std_20)

# Release builds compile the unit tests and doc examples at -Og instead of -O3 (the last -O
# wins): a third less compile time than -O2, for about 18 s more of test run time in all. The
# kernels they call are compiled once at -O3 (vlat_kernel_instances). The examples, whose ctest
# runs train policies for minutes, keep -O3; at -O2 their training loops ran 28% slower
# (docs/building.md, "Compile time").
set(VLAT_TEST_OPT_LEVEL "-Og" CACHE STRING "optimisation flag of the unit tests and doc examples in Release builds")
set(VLAT_TEST_OPT $<$<CONFIG:Release>:${VLAT_TEST_OPT_LEVEL}>)
# g++ 12 at -Og warns "'__Y' may be used uninitialized" inside its own AVX-512 intrinsics (the
# deliberate `__m256d __Y = __Y;` of _mm256_undefined_pd, inlined from Eigen's predux): GCC bug
# 105593, fixed in g++ 13. Only that build turns the warning off; -O3 and the sanitizer build keep it.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13 AND VLAT_TEST_OPT_LEVEL STREQUAL "-Og")
  list(APPEND VLAT_TEST_OPT $<$<CONFIG:Release>:-Wno-maybe-uninitialized>)
endif()
target_compile_options(vlat_catch_main PRIVATE ${VLAT_TEST_OPT})

set(VLAT_TEST_DATA_DIR ${CMAKE_CURRENT_SOURCE_DIR}/data)
if(VLAT_SLOW_TESTS)
  set(VLAT_TEST_SPEC "")
else()
  set(VLAT_TEST_SPEC "~[slow]")
endif()

function(vlat_add_test_executable name)
  add_executable(${name} ${ARGN})
  vlat_target_defaults(${name})
  target_link_libraries(${name} PRIVATE vlat_catch_main)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/tests)
  target_compile_definitions(${name} PRIVATE VLAT_TEST_DATA_DIR="${VLAT_TEST_DATA_DIR}")
  target_compile_options(${name} PRIVATE ${VLAT_TEST_OPT})
  # Each TEST_CASE carries the executable's name as its label (ctest -L '^vlat_tests_io$').
  vlat_catch_discover(${name} SPEC "${VLAT_TEST_SPEC}" TIMEOUT 600 LABELS ${name})
endfunction()

# Compile-fail test (Eigen's failtest): tests/failtest/<name>.cpp must build as-is (<name>_ok) and
# must fail to build with VLAT_SHOULD_FAIL_TO_BUILD defined (<name>_ko).
function(vlat_add_failtest src)
  get_filename_component(name ${src} NAME_WE)
  foreach(kind ok ko)
    add_executable(failtest_${name}_${kind} ${src})
    vlat_target_defaults(failtest_${name}_${kind})
    set_target_properties(failtest_${name}_${kind} PROPERTIES EXCLUDE_FROM_ALL TRUE EXCLUDE_FROM_DEFAULT_BUILD TRUE)
    add_test(NAME failtest_${name}_${kind}
             COMMAND ${CMAKE_COMMAND} --build ${PROJECT_BINARY_DIR} --target failtest_${name}_${kind})
  endforeach()
  target_compile_definitions(failtest_${name}_ko PRIVATE VLAT_SHOULD_FAIL_TO_BUILD)
  set_tests_properties(failtest_${name}_ko PROPERTIES WILL_FAIL TRUE)
endfunction()
file(GLOB _failtests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/failtest/*.cpp)
foreach(f IN LISTS _failtests)
  vlat_add_failtest(${f})
endforeach()

# MPI tests (optional: only when CMake finds MPI, e.g. Debian's libopenmpi-dev + openmpi-bin):
# vlat_add_mpi_test(name source) builds a plain executable linked to MPI and runs it on 2 ranks
# of this machine (--oversubscribe: CI machines may report fewer slots than 2) with the extra
# arguments given after ARGS. Open MPI refuses to start as root unless both
# OMPI_ALLOW_RUN_AS_ROOT variables are set; they do nothing for other users. The project enables
# only CXX, so MPI is found through its CXX component, with the deprecated C++ bindings skipped.
set(MPI_CXX_SKIP_MPICXX ON)
find_package(MPI 3.0 COMPONENTS CXX QUIET)
set(VLAT_MPI_TESTS OFF)
if(MPI_CXX_FOUND AND MPIEXEC_EXECUTABLE)
  set(VLAT_MPI_TESTS ON)
endif()
set(VLAT_MPI_ENV "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_btl_vader_single_copy_mechanism=none")
set(VLAT_MPIEXEC_NP2 ${MPIEXEC_NUMPROC_FLAG} 2 --oversubscribe ${MPIEXEC_PREFLAGS})
function(vlat_add_mpi_test name src)
  cmake_parse_arguments(arg "" "EXE;LABELS" "ARGS" ${ARGN})
  add_executable(${arg_EXE} ${src})
  vlat_target_defaults(${arg_EXE})
  target_link_libraries(${arg_EXE} PRIVATE MPI::MPI_CXX)
  target_compile_definitions(${arg_EXE} PRIVATE OMPI_SKIP_MPICXX=1 MPICH_SKIP_MPICXX=1)
  add_test(NAME ${name} COMMAND ${MPIEXEC_EXECUTABLE} ${VLAT_MPIEXEC_NP2} $<TARGET_FILE:${arg_EXE}> ${MPIEXEC_POSTFLAGS} ${arg_ARGS})
  set_tests_properties(${name} PROPERTIES LABELS "${arg_LABELS};mpi" TIMEOUT 120 ENVIRONMENT "${VLAT_MPI_ENV}")
endfunction()

file(GLOB _areas LIST_DIRECTORIES true RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/*)
list(SORT _areas)
foreach(area IN LISTS _areas)
  # consumer/ is a separate downstream project, driven by its own rules below.
  if(IS_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/${area} AND NOT area MATCHES "^(data|consumer|failtest|support)$")
    file(GLOB _srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/*_test.cpp)
    if(_srcs)
      vlat_add_test_executable(vlat_tests_${area} ${_srcs})
    endif()
    if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/extra.cmake)
      include(${CMAKE_CURRENT_SOURCE_DIR}/${area}/extra.cmake)
    endif()
  endif()
endforeach()

include(${CMAKE_CURRENT_SOURCE_DIR}/consumer/extra.cmake)
