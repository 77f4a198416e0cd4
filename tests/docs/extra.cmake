# Documentation examples: in docs/*.md, a ```cpp block on the line right after a line that is
# exactly the marker
#   <!-- vlat:example -->
# is a complete program. It is extracted into the build tree, compiled with vlat's flags and run
# as ctest `docs_<page>_<k>` (docs/recipes/<page>.md: `docs_recipes_<page>_<k>`; k counts
# examples within the page from 1), so the examples in the docs cannot drift from the code: exit
# code 0 passes. Blocks without the marker are not compiled.
file(GLOB _doc_pages CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/docs/*.md ${PROJECT_SOURCE_DIR}/docs/recipes/*.md)
set(_marker "\n<!-- vlat:example -->")  # only at the start of a line, not quoted in prose
set(_fence "```cpp\n")
string(LENGTH "${_marker}" _marker_len)
string(LENGTH "${_fence}" _fence_len)
foreach(md IN LISTS _doc_pages)
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${md})
  # docs/<page>.md -> <page>, docs/recipes/<page>.md -> recipes_<page>
  file(RELATIVE_PATH _page ${PROJECT_SOURCE_DIR}/docs ${md})
  string(REGEX REPLACE "\\.md$" "" _page "${_page}")
  string(MAKE_C_IDENTIFIER "${_page}" _page)
  file(READ ${md} _rest)
  set(_k 0)
  while(TRUE)
    string(FIND "${_rest}" "${_marker}" _pos)
    if(_pos EQUAL -1)
      break()
    endif()
    math(EXPR _pos "${_pos} + ${_marker_len}")
    string(SUBSTRING "${_rest}" ${_pos} -1 _rest)
    string(FIND "${_rest}" "${_fence}" _open)
    if(NOT _open EQUAL 1)  # exactly one newline between the marker and the fence
      message(FATAL_ERROR "${md}: the example marker must be followed on the next line by a ```cpp block")
    endif()
    math(EXPR _open "${_open} + ${_fence_len}")
    string(SUBSTRING "${_rest}" ${_open} -1 _rest)
    string(FIND "${_rest}" "\n```" _close)
    if(_close EQUAL -1)
      message(FATAL_ERROR "${md}: unterminated ```cpp block after the example marker")
    endif()
    string(SUBSTRING "${_rest}" 0 ${_close} _code)
    string(SUBSTRING "${_rest}" ${_close} -1 _rest)
    math(EXPR _k "${_k} + 1")

    set(_name docs_${_page}_${_k})
    set(_src ${CMAKE_CURRENT_BINARY_DIR}/docs/${_name}.cpp)
    set(_content "// Extracted from docs/${_page}.md (example ${_k}); edit the page, not this file.\n${_code}\n")
    set(_old "")
    if(EXISTS ${_src})
      file(READ ${_src} _old)
    endif()
    if(NOT _old STREQUAL _content)  # rewrite only on change: no needless recompiles
      file(WRITE ${_src} "${_content}")
    endif()
    add_executable(${_name} ${_src})
    vlat_target_defaults(${_name})
    target_compile_options(${_name} PRIVATE ${VLAT_TEST_OPT})
    add_test(NAME ${_name} COMMAND ${_name})
    set_tests_properties(${_name} PROPERTIES LABELS docs TIMEOUT 120)
  endwhile()
endforeach()
