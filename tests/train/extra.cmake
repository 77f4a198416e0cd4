# The MLP regression example as a short smoke test: it exits non-zero unless its test loss halves.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_train_mlp_regression COMMAND train_mlp_regression 400 1)
  set_tests_properties(example_train_mlp_regression PROPERTIES LABELS train TIMEOUT 120)
endif()
