# The MLP regression example as a short smoke test: it exits non-zero unless its test loss halves.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_train_mlp_regression COMMAND train_mlp_regression 400 1)
  set_tests_properties(example_train_mlp_regression PROPERTIES LABELS train TIMEOUT 120)
endif()

# Data-parallel training over MPI on 2 ranks (vlat_add_mpi_test, tests/CMakeLists.txt):
# tests/train/mpi_trainer_main.cpp (the trainer on a small MLP), and the flagship trained on 2
# ranks against one process on the same minibatches (tests/train/flagship_data_parallel.sh).
if(VLAT_MPI_TESTS)
  vlat_add_mpi_test(train_mpi_data_parallel_np2 ${CMAKE_CURRENT_LIST_DIR}/mpi_trainer_main.cpp EXE vlat_mpi_trainer LABELS train)
  if(VLAT_BUILD_EXAMPLES)
    add_executable(vlat_tensors_close ${CMAKE_CURRENT_LIST_DIR}/tensors_close_main.cpp)
    vlat_target_defaults(vlat_tensors_close)
    list(JOIN VLAT_MPIEXEC_NP2 " " _np2)
    add_test(NAME example_train_flow_policy_data_parallel_np2
             COMMAND bash ${CMAKE_CURRENT_LIST_DIR}/flagship_data_parallel.sh $<TARGET_FILE:train_flow_policy>
                     ${MPIEXEC_EXECUTABLE} "${_np2}" $<TARGET_FILE:vlat_tensors_close>
                     ${CMAKE_CURRENT_BINARY_DIR}/flagship_data_parallel)
    set_tests_properties(example_train_flow_policy_data_parallel_np2 PROPERTIES LABELS "train;mpi;examples" TIMEOUT 300
                         ENVIRONMENT "${VLAT_MPI_ENV}")
  endif()
endif()
