# Registers every TEST_CASE of a Catch2 executable as its own ctest entry, like Catch2's
# catch_discover_tests, but for any test name: a name holding ';' (a CMake list separator) is one
# entry that runs exactly that test case, where the stock script split it into two entries that
# each matched no test case and therefore passed without running anything.
#
# Function (from tests/CMakeLists.txt):
#   vlat_catch_discover(<target> SPEC <catch test spec> TIMEOUT <s> LABELS <labels...>)
# After every link, this file runs in script mode (cmake -P) and lists the test cases with
# `<exe> <spec> --list-test-names-only`; ctest includes the generated file. Until the executable
# is built, a single entry <target>_NOT_BUILT fails, so a missing build cannot pass silently.
# In a ctest name, ';' becomes ','; the Catch filter keeps the exact name, with ',', '[' and ']'
# escaped (Catch reads them as spec syntax).

if(CMAKE_SCRIPT_MODE_FILE)
  execute_process(COMMAND "${EXE}" ${SPEC} --list-test-names-only
                  OUTPUT_VARIABLE out RESULT_VARIABLE rc WORKING_DIRECTORY "${WORKDIR}")
  # Catch returns the number of test cases (modulo 256): anything but a number is a failure.
  if(NOT rc MATCHES "^[0-9]+$")
    message(FATAL_ERROR "${EXE} --list-test-names-only failed (${rc}):\n${out}")
  endif()
  string(REPLACE ";" "\\;" out "${out}")
  string(REPLACE "\n" ";" lines "${out}")
  set(script "")
  foreach(name IN LISTS lines)
    if(name STREQUAL "")
      continue()
    endif()
    set(filter "${name}")
    foreach(c , [ ])
      string(REPLACE "${c}" "\\${c}" filter "${filter}")
    endforeach()
    string(REPLACE ";" "," test "${name}")
    string(APPEND script
      "add_test([==[${test}]==] [==[${EXE}]==] [==[${filter}]==])\n"
      "set_tests_properties([==[${test}]==] PROPERTIES WORKING_DIRECTORY [==[${WORKDIR}]==] TIMEOUT ${TIMEOUT} LABELS [==[${LABELS}]==])\n")
  endforeach()
  if(script STREQUAL "")
    message(FATAL_ERROR "${EXE} ${SPEC}: no test cases")
  endif()
  file(WRITE "${OUT}" "${script}")
  return()
endif()

function(vlat_catch_discover target)
  cmake_parse_arguments(PARSE_ARGV 1 arg "" "SPEC;TIMEOUT" "LABELS")
  set(_out ${CMAKE_CURRENT_BINARY_DIR}/${target}_tests.cmake)
  set(_include ${CMAKE_CURRENT_BINARY_DIR}/${target}_include.cmake)
  add_custom_command(TARGET ${target} POST_BUILD BYPRODUCTS ${_out}
    COMMAND ${CMAKE_COMMAND} -DEXE=$<TARGET_FILE:${target}> "-DSPEC=${arg_SPEC}" -DTIMEOUT=${arg_TIMEOUT}
            "-DLABELS=${arg_LABELS}" -DWORKDIR=${CMAKE_CURRENT_BINARY_DIR} -DOUT=${_out}
            -P ${CMAKE_CURRENT_FUNCTION_LIST_FILE}
    VERBATIM)
  file(WRITE ${_include}
    "if(EXISTS [==[${_out}]==])\n  include([==[${_out}]==])\nelse()\n  add_test(${target}_NOT_BUILT ${target}_NOT_BUILT)\nendif()\n")
  set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${_include})
endfunction()
