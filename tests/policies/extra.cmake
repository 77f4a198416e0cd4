# The flagship on its CI-sized settings: 2 spatial tasks, 20 demonstrations each, 3000 steps of
# batch 16, 10 init states per task (about two minutes on 2 cores). It exits non-zero unless the
# trained policy succeeds in at least 30% of the 20 episodes (the random policy succeeds in none;
# docs/policies.md has the measured rate).
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_train_flow_policy_quick
           COMMAND train_flow_policy --quick --seed 7 --min-success 0.3
                   --out ${CMAKE_CURRENT_BINARY_DIR}/train_flow_policy_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/train_flow_policy_quick/results.json)
  set_tests_properties(example_train_flow_policy_quick PROPERTIES LABELS policies TIMEOUT 600)
endif()
