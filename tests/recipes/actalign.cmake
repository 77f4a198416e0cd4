# The ActAlign experiment on its CI-sized settings (1 spatial task, 10 demonstrations, 300 steps,
# the flow / separate-decoder / ActAlign variants, one seed): the whole pipeline, tables and plots.
# --fresh so that the test trains and evaluates every run whatever an earlier ctest left in the
# directory; the resume test then runs the same command without it and must load all three runs
# and reach the end (the last line of the tables; a pass expression overrides the exit code).
if(VLAT_BUILD_EXAMPLES)
  set(_actalign_quick --quick --out ${CMAKE_CURRENT_BINARY_DIR}/actalign_quick
                      --json ${CMAKE_CURRENT_BINARY_DIR}/actalign_quick/results.json)
  add_test(NAME example_actalign_quick COMMAND actalign ${_actalign_quick} --fresh)
  set_tests_properties(example_actalign_quick PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_SETUP actalign_quick_runs)
  add_test(NAME example_actalign_quick_resume COMMAND actalign ${_actalign_quick})
  set_tests_properties(example_actalign_quick_resume PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_REQUIRED actalign_quick_runs
                       PASS_REGULAR_EXPRESSION "\\[actalign\\] 3/3 runs resumed.*evaluation [0-9]+ s in all")
  # The level sweep from the quick runs' checkpoints: every axis at level 2 on the main table's
  # ids must reproduce the stored runs' numbers exactly (else the command fails naming the run),
  # plus one point at level 5; the sweep's own store lives in DIR/sweep/.
  add_test(NAME example_actalign_quick_sweep COMMAND actalign --quick --out ${CMAKE_CURRENT_BINARY_DIR}/actalign_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/actalign_quick/sweep.json --sweep-levels 2,robot_init=5 --fresh-sweep)
  set_tests_properties(example_actalign_quick_sweep PROPERTIES LABELS recipes TIMEOUT 600
                       FIXTURES_REQUIRED actalign_quick_runs
                       PASS_REGULAR_EXPRESSION "actalign sweep\\] 3/3 runs done.*Success per axis and level.*robot_init \\| 5 .*evaluation [0-9]+ s in all")
  # A floor: ActAlign (shared decoder) alone at the flagship's quick budget (3000 x 16 steps) on
  # the quick data (1 task, 10 demonstrations), from the quick mini-VLM, ten clean episodes (init
  # ids 10..19): 10/10 with the pretrained start (175 s of training; 8/10 from scratch at
  # 279261a); a policy that learned nothing succeeds in none.
  add_test(NAME example_actalign_floor
           COMMAND actalign --quick --only actalign --steps 3000 --batch 16 --eval-inits 10 --min-success 0.3 --fresh
                   --out ${CMAKE_CURRENT_BINARY_DIR}/actalign_floor)
  set_tests_properties(example_actalign_floor PROPERTIES LABELS recipes TIMEOUT 900)
endif()
