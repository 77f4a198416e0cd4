# The action-head study on its CI-sized settings (action_heads --quick: 1 task, few demonstrations,
# 200 steps per head, 1 seed): every head trains and is evaluated, tables, JSON and plots are
# written. At 200 steps no head succeeds, so it checks that the study runs end to end, not a rate.
# --fresh so that the test trains every run whatever an earlier ctest left in the directory; the
# resume test then runs the same command without it and must load all fifteen runs (nine
# heads, six ablation rows of l1: normalization, history, trunk, 50% of the demonstrations, the
# backbone from scratch and frozen) and print the tables to the end. The heads start from the
# quick mini-VLM (recipes::mini_vlm_recipe::quick), pretrained into the build's vlat_cache/ on
# first use. A pass expression overrides the
# exit code, so the fail expression catches the example's error line.
if(VLAT_BUILD_EXAMPLES)
  set(_action_heads_quick --quick --out ${CMAKE_CURRENT_BINARY_DIR}/action_heads_quick
                          --json ${CMAKE_CURRENT_BINARY_DIR}/action_heads_quick/results.json)
  add_test(NAME example_action_heads_quick COMMAND action_heads ${_action_heads_quick} --fresh)
  set_tests_properties(example_action_heads_quick PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_SETUP action_heads_quick_runs)
  add_test(NAME example_action_heads_quick_resume COMMAND action_heads ${_action_heads_quick})
  set_tests_properties(example_action_heads_quick_resume PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_REQUIRED action_heads_quick_runs
                       PASS_REGULAR_EXPRESSION "\\[action_heads\\] 15/15 runs resumed.*Total [0-9]+ s"
                       FAIL_REGULAR_EXPRESSION "action_heads: |unusable stored result|it will be run again")
  # A floor: the MSE head alone at the flagship's quick budget (3000 x 16 steps) on the quick data
  # (task 0, 8 demonstrations, the quick mini-VLM), ten episodes (init ids 10..19): 3/10 at
  # 8ce313f + --min-success (101 s of training); a policy that learned nothing succeeds in none.
  # After the quick run, which leaves the quick mini-VLM in the build's cache.
  add_test(NAME example_action_heads_floor
           COMMAND action_heads --quick --heads mse --no-ablations --steps 3000 --batch 16 --eval-inits 10 --min-success 0.1
                   --fresh --out ${CMAKE_CURRENT_BINARY_DIR}/action_heads_floor)
  set_tests_properties(example_action_heads_floor PROPERTIES LABELS recipes TIMEOUT 900
                       FIXTURES_REQUIRED action_heads_quick_runs)
endif()
