# The MLP regression example as a short smoke test: it exits non-zero unless its test loss halves.
if(VLAT_BUILD_EXAMPLES)
  add_test(NAME example_train_mlp_regression COMMAND train_mlp_regression 400 1)
  set_tests_properties(example_train_mlp_regression PROPERTIES LABELS train TIMEOUT 120)
endif()

# Data-parallel training over MPI (optional: only when CMake finds MPI, e.g. Debian's
# libopenmpi-dev + openmpi-bin): tests/train/mpi_trainer_main.cpp on 2 ranks of this machine
# (--oversubscribe: CI machines may report fewer slots than 2). Open MPI refuses to start as root
# unless both OMPI_ALLOW_RUN_AS_ROOT variables are set; they do nothing for other users.
# The project enables only CXX, so MPI is found through its CXX component, with the deprecated
# C++ bindings skipped (the code uses the C API).
set(MPI_CXX_SKIP_MPICXX ON)
find_package(MPI 3.0 COMPONENTS CXX QUIET)
if(MPI_CXX_FOUND AND MPIEXEC_EXECUTABLE)
  add_executable(vlat_mpi_trainer ${CMAKE_CURRENT_LIST_DIR}/mpi_trainer_main.cpp)
  vlat_target_defaults(vlat_mpi_trainer)
  target_link_libraries(vlat_mpi_trainer PRIVATE MPI::MPI_CXX)
  target_compile_definitions(vlat_mpi_trainer PRIVATE OMPI_SKIP_MPICXX=1 MPICH_SKIP_MPICXX=1)
  add_test(NAME train_mpi_data_parallel_np2
           COMMAND ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} 2 --oversubscribe ${MPIEXEC_PREFLAGS}
                   $<TARGET_FILE:vlat_mpi_trainer> ${MPIEXEC_POSTFLAGS})
  set_tests_properties(train_mpi_data_parallel_np2 PROPERTIES LABELS "train;mpi" TIMEOUT 120
    ENVIRONMENT "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_btl_vader_single_copy_mechanism=none")
endif()
