# The flagship on its CI-sized settings: 2 spatial tasks, 20 demonstrations each, 500 steps, 10
# init states per task. It exits non-zero unless the trained policy succeeds in at least 30% of
# the 20 episodes (the random policy succeeds in none; see docs/policies.md).
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_train_flow_policy_quick
           COMMAND train_flow_policy --quick --seed 7 --min-success 0.3
                   --out ${CMAKE_CURRENT_BINARY_DIR}/train_flow_policy_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/train_flow_policy_quick/results.json)
  set_tests_properties(example_train_flow_policy_quick PROPERTIES LABELS policies TIMEOUT 600)
endif()
