# Fuzz target of the demonstration dataset reader (sim/dataset.hpp; fuzz/fuzz_targets.cmake).
include(${PROJECT_SOURCE_DIR}/fuzz/fuzz_targets.cmake)
vlat_add_fuzz_target(dataset)
