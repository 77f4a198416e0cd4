# Each recipe adds its example run in tests/recipes/<recipe>.cmake.
file(GLOB _recipe_rules CONFIGURE_DEPENDS ${CMAKE_CURRENT_LIST_DIR}/*.cmake)
list(REMOVE_ITEM _recipe_rules ${CMAKE_CURRENT_LIST_DIR}/extra.cmake)
list(SORT _recipe_rules)
foreach(f IN LISTS _recipe_rules)
  include(${f})
endforeach()

# run_jobs_resumable over 2 MPI ranks, each with its own run store (tests/recipes/mpi_runs_main.cpp).
if(VLAT_MPI_TESTS)
  vlat_add_mpi_test(recipes_mpi_runs_np2 ${CMAKE_CURRENT_LIST_DIR}/mpi_runs_main.cpp EXE vlat_mpi_runs LABELS recipes
                    ARGS ${CMAKE_CURRENT_BINARY_DIR}/mpi_runs)
endif()
