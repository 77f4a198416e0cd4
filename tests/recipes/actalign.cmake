# The ActAlign experiment on its CI-sized settings (1 spatial task, 10 demonstrations, 300 steps,
# the flow / separate-decoder / ActAlign variants, one seed): the whole pipeline, tables and plots.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_actalign_quick
           COMMAND actalign --quick --out ${CMAKE_CURRENT_BINARY_DIR}/actalign_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/actalign_quick/results.json)
  set_tests_properties(example_actalign_quick PROPERTIES LABELS recipes TIMEOUT 600)
endif()
