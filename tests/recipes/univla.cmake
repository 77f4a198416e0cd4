# The UniVLA experiment on its CI-sized settings (1 spatial task, 10 demonstrations, LAM 150
# steps per stage, policy 100 + 100 steps, one seed): the three LAMs, every policy variant, JSON.
# The second entry runs the same command again: every run comes from the run store.
if(VLAT_BUILD_EXAMPLES)
  set(_univla_quick --quick --out ${CMAKE_CURRENT_BINARY_DIR}/univla_quick
                    --json ${CMAKE_CURRENT_BINARY_DIR}/univla_quick/results.json)
  add_test(NAME example_univla_quick COMMAND univla ${_univla_quick} --fresh)
  set_tests_properties(example_univla_quick PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_SETUP univla_quick_runs)
  add_test(NAME example_univla_quick_resume COMMAND univla ${_univla_quick})
  set_tests_properties(example_univla_quick_resume PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_REQUIRED univla_quick_runs
                       PASS_REGULAR_EXPRESSION "\\[univla\\] 13/13 runs resumed.*wall [0-9]+ s, CPU")
endif()
