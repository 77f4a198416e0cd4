# The action-head study on its CI-sized settings (action_heads --quick: 1 task, few demonstrations,
# about 200 steps per head, 1 seed): every head trains and is evaluated, tables, JSON and plots
# are written. It checks that the study runs end to end, not a success rate.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_action_heads_quick
           COMMAND action_heads --quick
                   --out ${CMAKE_CURRENT_BINARY_DIR}/action_heads_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/action_heads_quick/results.json)
  set_tests_properties(example_action_heads_quick PROPERTIES LABELS recipes TIMEOUT 600)
endif()
