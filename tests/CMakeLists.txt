# One Catch2 main TU shared by every test executable; one executable per area folder
# (tests/<area>/*_test.cpp -> vlat_tests_<area>); every TEST_CASE is a ctest entry.
# An area may add its own rules in tests/<area>/extra.cmake (fixtures, example runs, ...).
find_package(Catch2 2.13 REQUIRED CONFIG)
include(Catch)

add_library(vlat_catch_main OBJECT catch_main.cpp)
target_link_libraries(vlat_catch_main PUBLIC Catch2::Catch2)
target_compile_features(vlat_catch_main PUBLIC cxx_std_20)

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
  catch_discover_tests(${name} TEST_SPEC ${VLAT_TEST_SPEC} PROPERTIES TIMEOUT 600)
endfunction()

file(GLOB _areas LIST_DIRECTORIES true RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/*)
list(SORT _areas)
foreach(area IN LISTS _areas)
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
