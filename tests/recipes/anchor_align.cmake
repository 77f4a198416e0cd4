# The Anchor-and-Align experiment on its CI-sized settings (task 0 of libero_spatial, 8
# demonstrations, the --quick mini-VLM from the build's cache (a 60-step smoke pretraining, made on
# first use), 100 finetuning steps of batch 8 per variant, all six variants, one seed): the whole
# pipeline, tables, plots and JSON.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_anchor_align_quick
           COMMAND anchor_align --quick --out ${CMAKE_CURRENT_BINARY_DIR}/anchor_align_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/anchor_align_quick/results.json)
  set_tests_properties(example_anchor_align_quick PROPERTIES LABELS recipes TIMEOUT 600)
endif()
