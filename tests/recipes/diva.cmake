# The DIVA experiment on its CI-sized settings (1 spatial task, 10 demonstrations, 150 steps per
# model, one seed): stage-1 tokenizer, the five ablation models, PD / STU / SGU, latency, JSON.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_diva_quick
           COMMAND diva --quick --out ${CMAKE_CURRENT_BINARY_DIR}/diva_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/diva_quick/results.json)
  set_tests_properties(example_diva_quick PROPERTIES LABELS recipes TIMEOUT 600)
endif()
