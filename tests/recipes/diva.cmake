# The DIVA experiment on its CI-sized settings (1 spatial task, 10 demonstrations, 150 steps per
# model, one seed): stage-1 tokenizer, the eleven models (three on the quick mini-VLM), PD /
# STU / SGU, latency, JSON.
# The second entry runs the same command again: every run comes from the run store.
if(VLAT_BUILD_EXAMPLES)
  set(_diva_quick --quick --out ${CMAKE_CURRENT_BINARY_DIR}/diva_quick
                  --json ${CMAKE_CURRENT_BINARY_DIR}/diva_quick/results.json)
  add_test(NAME example_diva_quick COMMAND diva ${_diva_quick} --fresh)
  set_tests_properties(example_diva_quick PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_SETUP diva_quick_runs)
  add_test(NAME example_diva_quick_resume COMMAND diva ${_diva_quick})
  set_tests_properties(example_diva_quick_resume PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_REQUIRED diva_quick_runs
                       PASS_REGULAR_EXPRESSION "\\[diva\\] 11/11 runs resumed.*wall [0-9]+ s in all")
  # The CNN-head baseline alone at the flagship's quick budget (3000 x 16 steps) on ten episodes:
  # 4/10 at a26b5e9 (init ids 10..19); a policy that learned nothing succeeds in none.
  add_test(NAME example_diva_baseline_floor
           COMMAND diva --quick --only plain-conv --steps 3000 --batch 16 --eval-inits 10 --min-success 0.1 --fresh
                   --out ${CMAKE_CURRENT_BINARY_DIR}/diva_floor)
  set_tests_properties(example_diva_baseline_floor PROPERTIES LABELS recipes TIMEOUT 900)
endif()
