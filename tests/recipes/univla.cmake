# The UniVLA experiment on its CI-sized settings (task 0 of libero_spatial, 10 demonstrations and
# their video from two embodiments, short LAM / pretraining / decoder runs, one seed): every
# variant of the three tables and the data-efficiency curve, JSON and the SVG.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_univla_quick
           COMMAND univla --quick --out ${CMAKE_CURRENT_BINARY_DIR}/univla_quick
                   --json ${CMAKE_CURRENT_BINARY_DIR}/univla_quick/results.json)
  set_tests_properties(example_univla_quick PROPERTIES LABELS recipes TIMEOUT 600)
endif()
