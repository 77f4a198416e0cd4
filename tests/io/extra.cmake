# Fuzz targets of the readers in io/ (fuzz/fuzz_targets.cmake has the rules):
#   safetensors  the safetensors reader and its JSON parser
#   json         io/json.hpp and the checkpoint JSON read on top of it (config, normalization,
#                normalizer statistics, trainer state)
include(${PROJECT_SOURCE_DIR}/fuzz/fuzz_targets.cmake)
vlat_add_fuzz_target(safetensors)
vlat_add_fuzz_target(json)
