# The Anchor-and-Align experiment on its CI-sized settings (task 0 of libero_spatial, 8
# demonstrations, the --quick mini-VLM from the build's cache (a 60-step smoke pretraining, made on
# first use), 100 finetuning steps of batch 8 per variant, all six variants, one seed): the whole
# pipeline, tables, plots and JSON. --fresh so that the test finetunes, evaluates and analyses
# every run whatever an earlier ctest left in the directory; the resume test then runs the same
# command without it and must load all six runs and reach the end (the last line of the tables;
# a pass expression overrides the exit code).
if(VLAT_BUILD_EXAMPLES)
  set(_anchor_align_quick --quick --out ${CMAKE_CURRENT_BINARY_DIR}/anchor_align_quick
                          --json ${CMAKE_CURRENT_BINARY_DIR}/anchor_align_quick/results.json)
  add_test(NAME example_anchor_align_quick COMMAND anchor_align ${_anchor_align_quick} --fresh)
  set_tests_properties(example_anchor_align_quick PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_SETUP anchor_align_quick_runs)
  add_test(NAME example_anchor_align_quick_resume COMMAND anchor_align ${_anchor_align_quick})
  set_tests_properties(example_anchor_align_quick_resume PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_REQUIRED anchor_align_quick_runs
                       PASS_REGULAR_EXPRESSION "\\[anchor_align\\] 6/6 runs resumed.*analyses [0-9]+ s, wall [0-9]+ s")
  # A floor: the action-only baseline alone at the flagship's quick budget (3000 x 16 steps) on the
  # quick data (task 0, 8 demonstrations, the quick mini-VLM), ten clean episodes (init ids
  # 10..19): 3/10 at b8d6545 (119 s of CPU); a policy that learned nothing succeeds in none.
  add_test(NAME example_anchor_align_floor
           COMMAND anchor_align --quick --only action_only --steps 3000 --batch 16 --eval-inits 10 --min-success 0.1 --fresh
                   --out ${CMAKE_CURRENT_BINARY_DIR}/anchor_align_floor)
  set_tests_properties(example_anchor_align_floor PROPERTIES LABELS recipes TIMEOUT 900)
endif()
